"""Sparse tracking signals: the field's 54-number layout, AvatarJLM's 396 layout, and their inverse.

54 layout (docs/conventions.md section 3), block-major over head, left wrist, right wrist:
    0:18  global 6D rotation              18:36  6D of R(t-1)^T R(t)
    36:45 global position (m)             45:54  p(t) - p(t-1) (m per frame)
396 layout: the same four quantities for all 22 joints, as AvatarJLM's network sees them: joint-major
(22, [rot6, rotvel6, pos3, vel3]). AvatarJLM's *prepared files* store them block-major like the 54 (all 22
rotations, then 22 rotation velocities, 22 positions, 22 velocities) and its data loader reshapes them:
:func:`block_major_to_joint_major` converts such a stored row (docs/protocol.md, step 1).
A clip of T frames gives T-1 signal frames: frame t of the signal describes clip frame t+1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jlm_env.rotations import matrix_to_rot6d, rot6d_to_matrix
from jlm_env.skeleton import NUM_JOINTS, TRACKED

SIGNAL_DIM = 54
FULL_SIGNAL_DIM = NUM_JOINTS * 18  # 396

# Slices of the 54 layout.
ROT = slice(0, 18)
ROT_VEL = slice(18, 36)
POS = slice(36, 45)
VEL = slice(45, 54)


def sparse_signal(glob_rot: np.ndarray, pos: np.ndarray, joints: tuple[int, ...] = TRACKED) -> np.ndarray:
    """(T, 22, 3, 3) global rotations and (T, 22, 3) positions -> (T-1, 54) float32 signal.

    Only ``joints`` (head, left wrist, right wrist) are read, so ``glob_rot``/``pos`` may also hold just
    those three joints when ``joints=(0, 1, 2)``. Written in few numpy calls: a live server forms a frame's
    signal at every frame (``jlm_env.live.session``).
    """
    glob_rot, pos = np.asarray(glob_rot), np.asarray(pos)
    if glob_rot.shape[0] < 2:
        raise ValueError(
            f"sparse signals need at least 2 frames (velocities use t-1), got {glob_rot.shape[0]}"
        )
    if tuple(joints) != tuple(range(glob_rot.shape[1])):
        glob_rot, pos = glob_rot[:, list(joints)], pos[:, list(joints)]
    now, n = glob_rot[1:], glob_rot.shape[0] - 1
    rel = np.swapaxes(glob_rot[:-1], -1, -2) @ now  # R(t-1)^T R(t)
    parts = [matrix_to_rot6d(now), matrix_to_rot6d(rel), pos[1:], pos[1:] - pos[:-1]]
    return np.concatenate([x.reshape(n, -1) for x in parts], -1, dtype=np.float32)


def expand_to_full(signal54: np.ndarray, fill: float = 0.01) -> np.ndarray:
    """(..., 54) -> (..., 396) with the tracked joints in place and every other joint set to ``fill``
    (what AvatarJLM feeds its first layer)."""
    lead = signal54.shape[:-1]
    full = np.full(lead + (NUM_JOINTS, 18), fill, dtype=signal54.dtype)
    s = signal54.reshape(lead + (-1,))
    for k, j in enumerate(TRACKED):
        full[..., j, 0:6] = s[..., 6 * k : 6 * k + 6]
        full[..., j, 6:12] = s[..., 18 + 6 * k : 18 + 6 * k + 6]
        full[..., j, 12:15] = s[..., 36 + 3 * k : 36 + 3 * k + 3]
        full[..., j, 15:18] = s[..., 45 + 3 * k : 45 + 3 * k + 3]
    return full.reshape(lead + (FULL_SIGNAL_DIM,))


def block_major_to_joint_major(stored396: np.ndarray) -> np.ndarray:
    """(..., 396) as AvatarJLM's prepared files store it (22 x 6D rotation, 22 x 6D rotation velocity,
    22 x 3 position, 22 x 3 velocity) -> (..., 396) joint-major, the layout of :func:`expand_to_full`."""
    x = np.asarray(stored396)
    if x.shape[-1] != FULL_SIGNAL_DIM:
        raise ValueError(f"a stored AvatarJLM input row has {FULL_SIGNAL_DIM} numbers, got {x.shape[-1]}")
    lead, J = x.shape[:-1], NUM_JOINTS
    parts = [x[..., : 6 * J], x[..., 6 * J : 12 * J], x[..., 12 * J : 15 * J], x[..., 15 * J :]]
    widths = (6, 6, 3, 3)
    per_joint = [p.reshape(lead + (J, w)) for p, w in zip(parts, widths, strict=True)]
    return np.concatenate(per_joint, axis=-1).reshape(lead + (FULL_SIGNAL_DIM,))


@dataclass
class TrackerPoses:
    """The three tracked poses read back out of a 54-number signal."""

    rotations: np.ndarray  # (..., 3, 3, 3) global rotations of head, left wrist, right wrist
    positions: np.ndarray  # (..., 3, 3) global positions (m)
    rotation_deltas: np.ndarray  # (..., 3, 3, 3) R(t-1)^T R(t)
    velocities: np.ndarray  # (..., 3, 3) p(t) - p(t-1) (m per frame)

    @property
    def previous_positions(self) -> np.ndarray:
        return self.positions - self.velocities

    @property
    def previous_rotations(self) -> np.ndarray:
        return self.rotations @ np.swapaxes(self.rotation_deltas, -1, -2)


def decode_signal(signal54: np.ndarray) -> TrackerPoses:
    """Inverse of :func:`sparse_signal` (Gram-Schmidt on the 6D parts, so noisy signals still decode)."""
    s = np.asarray(signal54, dtype=np.float64)
    lead = s.shape[:-1]
    return TrackerPoses(
        rotations=rot6d_to_matrix(s[..., ROT].reshape(lead + (3, 6))),
        positions=s[..., POS].reshape(lead + (3, 3)),
        rotation_deltas=rot6d_to_matrix(s[..., ROT_VEL].reshape(lead + (3, 6))),
        velocities=s[..., VEL].reshape(lead + (3, 3)),
    )


def encode_tracker_poses(rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Device input: (T, 3, 3, 3) global rotations and (T, 3, 3) positions of head/left/right trackers
    (already in the Z-up world and at the SMPL joints) -> (T-1, 54)."""
    return sparse_signal(rotations, positions, joints=(0, 1, 2))
