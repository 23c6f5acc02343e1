"""Single-frame 6D -> rotations -> forward kinematics, fast enough for a per-step environment.

The batched :func:`jlm_env.skeleton.forward_kinematics` is built for whole clips; for one frame its
per-joint Python loop dominates. Here the tree is walked by depth level with 4x4 transforms in
preallocated buffers (the SMPL order makes most levels contiguous slices), about 5x faster per frame.
The results equal the batched path to float rounding (tests compare them).
"""

from __future__ import annotations

import numpy as np

from jlm_env.rotations import rot6d_to_matrix
from jlm_env.skeleton import NUM_JOINTS, PARENTS

_EPS = 1e-8


def _index(ids: list[int]) -> slice | list[int]:
    """A slice when ``ids`` is one repeated joint or a contiguous run, else the list (fancy index)."""
    if len(set(ids)) == 1:
        return slice(ids[0], ids[0] + 1)
    if ids == list(range(ids[0], ids[-1] + 1)):
        return slice(ids[0], ids[-1] + 1)
    return ids


def tree_levels(parents: tuple[int, ...] = PARENTS) -> list[tuple[slice | list[int], slice | list[int]]]:
    """(joints, their parents) per depth level of the tree, root excluded."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    levels = []
    for d in range(1, max(depth) + 1):
        js = [j for j in range(len(parents)) if depth[j] == d]
        levels.append(
            (_index(js) if len(js) > 1 else slice(js[0], js[0] + 1), _index([parents[j] for j in js]))
        )
    return levels


class FrameKinematics:
    """Pose (132 numbers) of one frame -> local rotations, joint positions and global rotations.

    Returned arrays are views of internal buffers, overwritten by the next call: copy what you keep."""

    def __init__(self, offsets: np.ndarray, parents: tuple[int, ...] = PARENTS) -> None:
        self._parents = parents
        self._local = np.zeros((NUM_JOINTS, 4, 4))
        self._local[:, 3, 3] = 1.0
        self._glob = np.zeros((NUM_JOINTS, 4, 4))
        self._make_views()
        self.set_offsets(offsets)

    def _make_views(self) -> None:
        """Views of the buffers that every call uses, made once (each view costs as much as the small
        operation done on it): per tree level, (parents' transforms, or their indices where they are not
        a slice; the level's local transforms; where its global transforms go)."""
        g, loc = self._glob, self._local
        self._levels = [
            (g[ps] if isinstance(ps, slice) else ps, loc[js], g[js]) for js, ps in tree_levels(self._parents)
        ]
        self._rot = loc[:, :3, :3]
        self._positions = g[:, :3, 3]
        self._global_rot = g[:, :3, :3]

    def __getstate__(self) -> dict:
        """Pickles the buffers; the views are rebuilt on load (pickled, they would be copies)."""
        state = self.__dict__.copy()
        for name in ("_levels", "_rot", "_positions", "_global_rot"):
            state.pop(name)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_views()

    def set_offsets(self, offsets: np.ndarray) -> None:
        offsets = np.asarray(offsets, dtype=np.float64)
        if offsets.shape != (NUM_JOINTS, 3):
            raise ValueError(f"offsets must be (22, 3), got {offsets.shape}")
        self._local[1:, :3, 3] = offsets[1:]

    def set_pose(self, pose: np.ndarray) -> np.ndarray:
        """Gram-Schmidt of a (132,) pose into the local rotations; returns them (22, 3, 3).

        Zero or parallel 6D columns take :func:`rot6d_to_matrix`'s fallback axes (a proper rotation)."""
        x = np.asarray(pose, dtype=np.float64).reshape(NUM_JOINTS, 2, 3)
        a1, a2 = x[:, 0], x[:, 1]
        n1 = np.sqrt(np.einsum("ij,ij->i", a1, a1))
        b1 = a1 / np.maximum(n1, _EPS)[:, None]
        a2 = a2 - np.einsum("ij,ij->i", b1, a2)[:, None] * b1
        n2 = np.sqrt(np.einsum("ij,ij->i", a2, a2))
        R = self._rot
        if n1.min() <= _EPS or n2.min() <= _EPS:
            R[:] = rot6d_to_matrix(x.reshape(NUM_JOINTS, 6))
            return R
        b2 = a2 / n2[:, None]
        R[:, :, 0] = b1
        R[:, :, 1] = b2
        R[:, 0, 2] = b1[:, 1] * b2[:, 2] - b1[:, 2] * b2[:, 1]
        R[:, 1, 2] = b1[:, 2] * b2[:, 0] - b1[:, 0] * b2[:, 2]
        R[:, 2, 2] = b1[:, 0] * b2[:, 1] - b1[:, 1] * b2[:, 0]
        return R

    def set_rotations(self, local: np.ndarray) -> np.ndarray:
        """Use (22, 3, 3) local rotations as they are."""
        self._rot[:] = local
        return self._rot

    @property
    def local_rotations(self) -> np.ndarray:
        return self._rot

    def forward(self, root_translation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """FK of the current pose: ((22, 3) positions, (22, 3, 3) global rotations)."""
        g = self._glob
        g[0] = self._local[0]
        g[0, :3, 3] = 0.0 if root_translation is None else root_translation
        for parents, local, out in self._levels:
            np.matmul(parents if isinstance(parents, np.ndarray) else g[parents], local, out=out)
        return self._positions, self._global_rot

    @property
    def global_rotations(self) -> np.ndarray:
        """(22, 3, 3) global rotations of the last FK result (a view)."""
        return self._global_rot

    def translate(self, delta: np.ndarray) -> np.ndarray:
        """Shift the last FK result by ``delta`` (3,); returns the positions."""
        self._positions += delta
        return self._positions
