"""Differentiable torch twins of the core's numpy geometry: 6D rotations and forward kinematics.

The core (``jlm_env``) is numpy only; the trackers and their losses need the same maps on tensors, with
gradients, so they live here beside them. Conventions as in ``jlm_env.rotations`` and
``jlm_env.skeleton`` (docs/conventions.md sections 1 and 2): 6D = the first two columns of the matrix,
quaternions scalar-first. Gram-Schmidt and quaternion maps come from ``roma``.
"""

from __future__ import annotations

import roma
import torch

from jlm_env.skeleton import PARENTS


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): first column then second column."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rot6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt (roma's ``special_gramschmidt`` on the 3x2 column matrix)."""
    m = torch.stack([d6[..., :3], d6[..., 3:6]], dim=-1)
    return roma.special_gramschmidt(m)


def rot6d_to_matrix_raw(d6: torch.Tensor) -> torch.Tensor:
    """``[c1, c2, c1 x c2]`` with no Gram-Schmidt, as the released AvatarJLM/AvatarPoser code reads 6D."""
    c1, c2 = d6[..., :3], d6[..., 3:6]
    return torch.stack([c1, c2, torch.cross(c1, c2, dim=-1)], dim=-1)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Scalar-first quaternion -> matrix (roma is scalar-last, so the order is swapped here)."""
    return roma.unitquat_to_rotmat(torch.cat([q[..., 1:], q[..., :1]], dim=-1))


def forward_kinematics(
    local: torch.Tensor,
    root_translation: torch.Tensor | None,
    offsets: torch.Tensor,
    parents: tuple[int, ...] = PARENTS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable twin of :func:`jlm_env.skeleton.forward_kinematics` (same arguments and returns)."""
    offsets = offsets.to(local)
    globs = [local[..., 0, :, :]]
    zero = torch.zeros(local.shape[:-3] + (3,), dtype=local.dtype, device=local.device)
    positions = [zero if root_translation is None else root_translation.to(local)]
    for j in range(1, local.shape[-3]):
        p = parents[j]
        globs.append(globs[p] @ local[..., j, :, :])
        positions.append(positions[p] + (globs[p] @ offsets[..., j, :, None])[..., 0])
    return torch.stack(positions, dim=-2), torch.stack(globs, dim=-3)
