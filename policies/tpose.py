"""The floor of usefulness: the SMPL rest pose, upright, turned to where the head looks.

Root orientation = Rz(heading) @ Y_UP_TO_Z_UP, every other joint at rest. The heading is the yaw of the
tracked head rotation: the head's rest forward axis (+z of the SMPL rest frame) projected on the floor, or
its left axis (+x) when the head looks straight up or down.
"""

from __future__ import annotations

import numpy as np

from jlm_env.pose import rotations_to_pose
from jlm_env.rotations import Y_UP_TO_Z_UP, rot6d_to_matrix
from jlm_env.signals import ROT
from jlm_env.skeleton import NUM_JOINTS
from jlm_env.trackers import FixedTracker, Tracker, check_observation, check_signals


def heading(head_rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) global head rotations -> (...,) yaw (rad) of the body that faces the same way.

    A body with root Rz(yaw) @ Y_UP_TO_Z_UP faces Rz(yaw) @ (0, -1, 0) (the rest forward +z turned Z-up)."""
    fwd = head_rotation[..., :, 2]
    left = head_rotation[..., :, 0]
    from_fwd = np.arctan2(fwd[..., 1], fwd[..., 0]) + np.pi / 2
    from_left = np.arctan2(left[..., 1], left[..., 0])
    flat = np.hypot(fwd[..., 0], fwd[..., 1]) < 1e-3
    return np.where(flat, from_left, from_fwd)


def tpose_poses(signals: np.ndarray) -> np.ndarray:
    """(T, 54) -> (T, 132): rest pose turned to each frame's head heading."""
    head = rot6d_to_matrix(np.asarray(signals, dtype=np.float64)[..., ROT][..., 0:6])
    yaw = heading(head)
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.zeros(yaw.shape + (3, 3))
    rz[..., 0, 0], rz[..., 0, 1], rz[..., 1, 0], rz[..., 1, 1], rz[..., 2, 2] = c, -s, s, c, 1.0
    local = np.broadcast_to(np.eye(3), yaw.shape + (NUM_JOINTS, 3, 3)).copy()
    local[..., 0, :, :] = rz @ Y_UP_TO_Z_UP
    return rotations_to_pose(local)


class TPoseTracker(Tracker):
    """Rest pose facing the head's heading; causal, one frame, no weights."""

    name = "tpose"
    window = 1
    causal = True

    def reset(self) -> None:
        pass  # stateless

    def act(self, observation: np.ndarray) -> np.ndarray:
        return tpose_poses(check_observation(observation)[None])[0]

    def predict(self, signals: np.ndarray) -> np.ndarray:
        return tpose_poses(check_signals(signals))


REGISTRATION = FixedTracker(
    name="tpose",
    summary="the rest pose turned to the head's heading (no learning)",
    demo_rank=0,
    factory=TPoseTracker,
)
