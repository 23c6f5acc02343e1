"""Tracker output <-> body pose, and head alignment (docs/conventions.md section 4).

A tracker outputs 132 numbers per frame: the global root orientation in 6D, then the 21 local joint
rotations (SMPL order 1..21) in 6D. Head alignment places the body so that its head joint lands exactly on
the tracked head position.
"""

from __future__ import annotations

import numpy as np

from jlm_env.recipe import ROTATION_READINGS
from jlm_env.rotations import matrix_to_rot6d, rot6d_to_matrix, rot6d_to_matrix_released
from jlm_env.skeleton import HEAD, NUM_JOINTS, forward_kinematics

POSE_DIM = NUM_JOINTS * 6  # 132


def pose_to_rotations(pose: np.ndarray, reading: str = "gram-schmidt") -> np.ndarray:
    """(..., 132) -> (..., 22, 3, 3) local rotations, read by Gram-Schmidt or as the released AvatarJLM
    test reads them (``reading="released"``: :func:`~jlm_env.rotations.rot6d_to_matrix_released`)."""
    pose = np.asarray(pose)
    if pose.shape[-1] != POSE_DIM:
        raise ValueError(f"a pose has {POSE_DIM} numbers (22 x 6D), got last dimension {pose.shape[-1]}")
    if reading not in ROTATION_READINGS:
        raise ValueError(f"rotation reading must be one of {', '.join(ROTATION_READINGS)}, got {reading!r}")
    d6 = pose.reshape(pose.shape[:-1] + (NUM_JOINTS, 6))
    return rot6d_to_matrix(d6) if reading == "gram-schmidt" else rot6d_to_matrix_released(d6)


def rotations_to_pose(local: np.ndarray) -> np.ndarray:
    """(..., 22, 3, 3) -> (..., 132) float32."""
    d6 = matrix_to_rot6d(local)
    return d6.reshape(d6.shape[:-2] + (POSE_DIM,)).astype(np.float32)


def head_aligned_translation(local: np.ndarray, offsets: np.ndarray, head_position: np.ndarray) -> np.ndarray:
    """Pelvis positions (..., 3) that put the FK head joint of ``local`` on ``head_position`` (..., 3)."""
    pos, _ = forward_kinematics(local, None, offsets)
    return np.asarray(head_position) - pos[..., HEAD, :]
