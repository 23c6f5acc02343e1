"""Differentiable torch twins of the core's numpy geometry: 6D rotations and forward kinematics.

The core (``jlm_env``) is numpy only; the trackers and their losses need the same maps on tensors, with
gradients, so they live here beside them. Conventions as in ``jlm_env.rotations`` and
``jlm_env.skeleton`` (docs/conventions.md sections 1 and 2): 6D = the first two columns of the matrix,
quaternions scalar-first. Gram-Schmidt and quaternion maps come from ``roma``.
"""

from __future__ import annotations

import functools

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


@functools.lru_cache(maxsize=8)
def fk_levels(parents: tuple[int, ...]) -> tuple[tuple[tuple[int, ...], tuple[int, ...]], ...]:
    """The joints of a tree by depth below the root: per level (its joints, the place of each one's parent
    in the level above). Parents must come before their children (as in SMPL's order)."""
    depth, levels = [0] * len(parents), [[0]]
    for j in range(1, len(parents)):
        if not 0 <= parents[j] < j:
            raise ValueError(f"forward_kinematics: joint {j}'s parent {parents[j]} must come before it")
        depth[j] = depth[parents[j]] + 1
        if depth[j] == len(levels):
            levels.append([])
        levels[depth[j]].append(j)
    return tuple(
        (tuple(joints), tuple(levels[d - 1].index(parents[j]) for j in joints))
        for d, joints in enumerate(levels)
        if d > 0
    )


#: SMPL's levels, worked out once: ``torch.compile`` then reads a constant instead of tracing through the
#: cache (which it would warn about at every compilation).
SMPL_LEVELS = fk_levels(PARENTS)


def forward_kinematics(
    local: torch.Tensor,
    root_translation: torch.Tensor | None,
    offsets: torch.Tensor,
    parents: tuple[int, ...] = PARENTS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable twin of :func:`jlm_env.skeleton.forward_kinematics` (same arguments and returns). The
    joints of one depth go together (7 levels for SMPL's 22 joints, not 21 steps: a streamed frame's FK
    is a few dozen small tensor operations, not a hundred)."""
    offsets = offsets.to(local)
    glob = local[..., :1, :, :]
    zero = torch.zeros(local.shape[:-3] + (1, 3), dtype=local.dtype, device=local.device)
    pos = zero if root_translation is None else root_translation.to(local)[..., None, :]
    globs, positions, order = [glob], [pos], [0]
    levels = SMPL_LEVELS if tuple(parents) == PARENTS else fk_levels(tuple(parents))
    for joints, up in levels:
        parent_glob, parent_pos = _take(glob, up, -3), _take(pos, up, -2)
        glob = parent_glob @ _take(local, joints, -3)
        pos = parent_pos + (parent_glob @ _take(offsets, joints, -2)[..., None])[..., 0]
        globs.append(glob)
        positions.append(pos)
        order.extend(joints)
    pos, glob = torch.cat(positions, -2), torch.cat(globs, -3)
    if order != sorted(order):  # levels not in joint order: put the joints back
        back = tuple(sorted(range(len(order)), key=order.__getitem__))
        pos, glob = _take(pos, back, -2), _take(glob, back, -3)
    return pos, glob


def _take(x: torch.Tensor, index: tuple[int, ...], dim: int) -> torch.Tensor:
    """``x`` at these places along ``dim``: a slice when they are consecutive (SMPL's levels mostly are),
    else an index made here (no tensor kept between calls, so tracing for export stays clean)."""
    if list(index) == list(range(index[0], index[0] + len(index))):
        return x.narrow(dim, index[0], len(index))
    return x.index_select(dim, torch.tensor(index, dtype=torch.long, device=x.device))
