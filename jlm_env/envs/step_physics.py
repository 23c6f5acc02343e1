"""Per-step MuJoCo check of the environment: the same measurements as :meth:`Replayer.replay`, one frame at
a time, collected so the episode's physical metrics come out of the same function the harness uses.

Per step: ``qpos`` from the pose (``Replayer.qpos_from_pose``), ``mj_kinematics``, then the exact geom bottom
heights (``Replayer``'s formula). No ``mj_collision`` per step: contacts are read from the foot heights, as
:func:`jlm_env.metrics.physical.foot_contact` does. At the episode's end the root residual is solved once
over the stored frames (what ``replay(residual=True)`` does), giving a :class:`EpisodeReplay` that
:func:`jlm_env.metrics.physical.physical_metrics` accepts.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from jlm_env.metrics.physical import CONTACT_HEIGHT
from jlm_env.physics.replay import Replayer
from jlm_env.skeleton import NUM_JOINTS

#: FOOT_GEOMS columns (L_Ankle, L_Foot, R_Ankle, R_Foot) in the env's contact order, joints (7, 8, 10, 11).
CONTACT_ORDER = np.array([0, 2, 1, 3])  # an index array (a list would be converted again on every step)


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

    def frames(self, start: int, stop: int) -> EpisodeReplay:
        """Frames ``start..stop-1`` as a replay of them alone would give them: the same per-frame arrays,
        and the residual NaN at the first and last frame (no second difference there)."""
        force = None
        if self.residual_force is not None:
            force = self.residual_force[start:stop].copy()
            force[[0, -1]] = np.nan
        return replace(
            self,
            lowest_height=self.lowest_height[start:stop],
            foot_height=self.foot_height[start:stop],
            foot_geom_height=self.foot_geom_height[start:stop],
            foot_geom_xy=self.foot_geom_xy[start:stop],
            residual_force=force,
        )

    def without_residual(self) -> EpisodeReplay:
        return replace(self, residual_force=None)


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
        state["_data_views"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.replayer = Replayer()
        if self._offsets is not None:
            self.replayer.set_offsets(self._offsets)
        self._bind_views()

    def _bind_views(self) -> None:
        """Views used every step, made once (MjData's arrays never move; each view costs as much as the
        small copy done through it):

        - ``_quat_views``: per joint (SMPL order), its quaternion in ``qpos`` and its (9,) row of the
          matrix buffer ``_mats`` that :meth:`_fill_quats` converts into it;
        - ``_data_views``: ``qpos``, the root position in it and the humanoid geoms' frames."""
        r = self.replayer
        d = r.data
        self._mats = np.zeros((NUM_JOINTS, 9))
        quats = [d.qpos[int(c) : int(c) + 4] for c in r.quat_columns.reshape(-1, 4)[:, 0]]
        self._quat_views = list(zip(quats, self._mats, strict=True))
        ids, cols = r.geom_ids, r.root_position_columns
        geoms = slice(ids[0], ids[-1] + 1) if (np.diff(ids) == 1).all() else ids
        root = slice(cols[0], cols[0] + 3) if (np.diff(cols) == 1).all() else cols
        self._data_views = (d.qpos, d.qpos[root], d.geom_xpos[geoms], d.geom_xmat[geoms])

    def begin(self, num_frames: int, floor_height: float) -> None:
        r = self.replayer
        G = len(r.geom_ids)
        self._floor = float(floor_height)
        self._qpos = np.zeros((num_frames, r.model.nq))
        self._bind_views()
        self._xpos = np.zeros((num_frames, G, 3))
        self._xmat = np.zeros((num_frames, G, 9))
        self._bottom = np.zeros((num_frames, G))
        self._lowest = np.zeros(num_frames)
        self._foot = np.zeros((num_frames, 4))
        self._foot_xy = np.zeros((num_frames, 4, 2))
        self._n = 0

    def step(
        self, k: int, root_translation: np.ndarray, local_rotations: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """Frame k of the episode: returns (contacts (4,) bool in joint order 7, 8, 10, 11, penetration m)."""
        r = self.replayer
        qpos, root, geom_xpos, geom_xmat = self._data_views
        root[:] = root_translation
        root[2] -= self._floor
        self._fill_quats(local_rotations)
        self._qpos[k] = qpos
        mujoco.mj_kinematics(r.model, r.data)
        xpos, xmat = self._xpos[k], self._xmat[k]
        xpos[:] = geom_xpos
        xmat[:] = geom_xmat
        # exact bottom heights (replay()'s formula), kept for the episode's residual
        bottom = self._bottom[k]
        bottom[:] = r.geom_bottoms(xpos, xmat)
        lowest = float(bottom.min())
        self._lowest[k] = lowest
        feet = bottom[r.foot_cols]
        self._foot[k] = feet
        self._foot_xy[k] = xpos[r.foot_cols, :2]
        self._n = k + 1
        return feet[CONTACT_ORDER] < CONTACT_HEIGHT, max(0.0, -lowest)

    def _fill_quats(self, local: np.ndarray) -> None:
        """The joint quaternions of ``Replayer.qpos_from_pose`` for one frame, written into ``data.qpos``
        with MuJoCo's own matrix -> quaternion per joint (batched numpy costs more for a single frame).
        A quaternion may differ from the batched one in sign only (the same rotation)."""
        self._mats.reshape(NUM_JOINTS, 3, 3)[:] = local
        for quat, mat in self._quat_views:
            mujoco.mju_mat2Quat(quat, mat)

    def episode(self, fps: float, residual: bool = True) -> EpisodeReplay:
        """The arrays of the frames stepped so far (and the root residual over them)."""
        n = self._n
        force = None
        if residual:
            r = self.replayer
            solver = r.residual_solver
            near = r.support_points_near(self._xpos[:n], self._xmat[:n], bottom=self._bottom[:n])
            force = solver.fit(solver.root_wrench(self._qpos[:n], fps), *near).force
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
    ) -> EpisodeReplay:
        """The ground truth replayed the batched way (:meth:`Replayer.replay`, without the contact lists
        the metrics do not read), as the arrays :meth:`episode` gives."""
        r = self.replayer.replay(
            root_translation, local_rotations, self._floor, fps, residual=residual, contacts=False
        )
        return EpisodeReplay(
            fps=r.fps,
            body_weight=r.body_weight,
            lowest_height=r.lowest_height,
            foot_height=r.foot_height,
            foot_geom_height=r.foot_geom_height,
            foot_geom_xy=r.foot_geom_xy,
            residual_force=r.residual_force,
        )
