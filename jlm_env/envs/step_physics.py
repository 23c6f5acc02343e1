"""Per-step MuJoCo check of the environment: the same measurements as :meth:`Replayer.replay`, one frame at
a time, collected so the episode's physical metrics come out of the same function the harness uses.

Per step: ``qpos`` from the pose (``Replayer.qpos_from_pose``), ``mj_kinematics``, then the exact geom bottom
heights (``Replayer``'s formula). No ``mj_collision`` per step: contacts are read from the foot heights, as
:func:`jlm_env.metrics.physical.foot_contact` does. At the episode's end the root residual is solved once
over the stored frames (what ``replay(residual=True)`` does), giving a :class:`EpisodeReplay` that
:func:`jlm_env.metrics.physical.physical_metrics` accepts.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from jlm_env.metrics.physical import CONTACT_HEIGHT
from jlm_env.physics.replay import Replayer

#: FOOT_GEOMS columns (L_Ankle, L_Foot, R_Ankle, R_Foot) in the env's contact order, joints (7, 8, 10, 11).
CONTACT_ORDER = [0, 2, 1, 3]


@dataclass
class EpisodeReplay:
    """The replay arrays of an episode's predicted frames (the fields physical_metrics reads)."""

    fps: float
    body_weight: float
    lowest_height: np.ndarray  # (N,) m above the floor
    foot_height: np.ndarray  # (N, 2)
    foot_geom_height: np.ndarray  # (N, 4)
    foot_geom_xy: np.ndarray  # (N, 4, 2)
    residual_force: np.ndarray | None  # (N,) N


class StepPhysics:
    """Owns a :class:`Replayer` (model + data) and the per-episode buffers."""

    def __init__(self) -> None:
        self.replayer = Replayer()
        self._offsets: np.ndarray | None = None
        self._n = 0

    def set_offsets(self, offsets: np.ndarray) -> None:
        self.replayer.set_offsets(offsets)
        self._offsets = np.array(offsets, dtype=np.float64)

    def __getstate__(self) -> dict:
        """Pickles the buffers; the MuJoCo model is rebuilt on load (with the same offsets)."""
        state = self.__dict__.copy()
        state["replayer"] = None
        state["_quat_views"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.replayer = Replayer()
        if self._offsets is not None:
            self.replayer.set_offsets(self._offsets)
        self._quat_views = self._views()

    def _views(self) -> list[np.ndarray]:
        """Views into MjData's qpos, one per joint quaternion (SMPL order)."""
        qpos = self.replayer.data.qpos
        return [qpos[int(c) : int(c) + 4] for c in self.replayer.quat_columns.reshape(-1, 4)[:, 0]]

    def begin(self, num_frames: int, floor_height: float) -> None:
        r = self.replayer
        G = len(r.geom_ids)
        self._floor = float(floor_height)
        self._qpos = np.zeros((num_frames, r.model.nq))
        self._quat_views = self._views()
        self._xpos = np.zeros((num_frames, G, 3))
        self._xmat = np.zeros((num_frames, G, 9))
        self._lowest = np.zeros(num_frames)
        self._foot = np.zeros((num_frames, 4))
        self._foot_xy = np.zeros((num_frames, 4, 2))
        self._n = 0

    def step(
        self, k: int, root_translation: np.ndarray, local_rotations: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """Frame k of the episode: returns (contacts (4,) bool in joint order 7, 8, 10, 11, penetration m)."""
        r = self.replayer
        d = r.data
        self._fill_qpos(root_translation, local_rotations)
        self._qpos[k] = d.qpos
        mujoco.mj_kinematics(r.model, d)
        xpos, xmat = d.geom_xpos[r.geom_ids], d.geom_xmat[r.geom_ids]
        bottom = r.geom_bottoms(xpos, xmat)  # the replayer's exact bottom heights (same formula as replay())
        self._xpos[k] = xpos
        self._xmat[k] = xmat
        lowest = float(bottom.min())
        self._lowest[k] = lowest
        feet = bottom[r.foot_cols]
        self._foot[k] = feet
        self._foot_xy[k] = xpos[r.foot_cols, :2]
        self._n = k + 1
        return feet[CONTACT_ORDER] < CONTACT_HEIGHT, max(0.0, -lowest)

    def _fill_qpos(self, trans: np.ndarray, local: np.ndarray) -> None:
        """``Replayer.qpos_from_pose`` for one frame, written into ``data.qpos`` with MuJoCo's own
        matrix -> quaternion per joint (batched numpy costs more for a single frame). Same layout; a
        quaternion may differ from the batched one in sign only (the same rotation)."""
        r = self.replayer
        qpos = r.data.qpos
        cols = r.root_position_columns
        qpos[cols] = trans
        qpos[cols[2]] -= self._floor
        flat = np.ascontiguousarray(local, dtype=np.float64).reshape(len(local), 9)
        for view, mat in zip(self._quat_views, flat, strict=True):
            mujoco.mju_mat2Quat(view, mat)

    def episode(self, fps: float, residual: bool = True) -> EpisodeReplay:
        """The arrays of the frames stepped so far (and the root residual over them)."""
        n = self._n
        force = None
        if residual:
            points = self.replayer.support_points(self._xpos[:n], self._xmat[:n])
            force = self.replayer.residual_solver.solve(self._qpos[:n], points, fps).force
        foot = self._foot[:n]
        return EpisodeReplay(
            fps=float(fps),
            body_weight=self.replayer.body_weight,
            lowest_height=self._lowest[:n].copy(),
            foot_height=np.stack([foot[:, :2].min(axis=1), foot[:, 2:].min(axis=1)], axis=1),
            foot_geom_height=foot.copy(),
            foot_geom_xy=self._foot_xy[:n].copy(),
            residual_force=force,
        )

    def ground_truth(
        self, root_translation: np.ndarray, local_rotations: np.ndarray, fps: float, residual: bool = True
    ):
        """The ground truth replayed the batched way (:meth:`Replayer.replay`)."""
        return self.replayer.replay(root_translation, local_rotations, self._floor, fps, residual=residual)
