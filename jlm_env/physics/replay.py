"""Kinematic replay of a pose sequence on the MuJoCo SMPL humanoid: where the body meets the floor.

No simulation: each frame sets ``qpos`` from the pose and runs ``mj_kinematics`` + ``mj_collision``. Geom
bottom heights are computed analytically (exact for capsules, boxes and spheres) from
``geom_xpos``/``geom_xmat`` in numpy over all frames at once; ``mj_collision`` gives the floor contact lists
(pairs within the floor gap, 5 cm, with signed distance). The clip's floor is handled by shifting the body
down by ``floor_height`` so the model's floor stays at z = 0; every height here is relative to the floor.
Metric arithmetic lives in :mod:`jlm_env.metrics.physical`; this module only measures.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from jlm_env.paths import asset_path
from jlm_env.physics.residual import SUPPORT_HEIGHT, NewtonEulerRows, ResidualSolver
from jlm_env.rotations import matrix_to_quat, quat_to_matrix, rotation_between
from jlm_env.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

MODEL_FILE = "smpl_humanoid.xml"
#: Foot geoms in the order of :attr:`ReplayResult.foot_geom_height` (heel box, toe box per side).
FOOT_GEOMS: tuple[str, ...] = ("L_Ankle", "L_Foot", "R_Ankle", "R_Foot")
#: Which foot (0 left, 1 right) each of ``FOOT_GEOMS`` belongs to.
FOOT_OF_GEOM: tuple[int, ...] = (0, 0, 1, 1)
#: m: a geom's analytic bottom and its lowest support point agree to rounding (~1e-16 m); geoms whose
#: bottom is within this of a height are the ones whose points are worked out (:meth:`support_points_near`).
_BOTTOM_MARGIN = 1e-9
_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def matrices_to_quats(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions wxyz with w >= 0, by Shepperd's method: the largest
    of the trace and the diagonal picks the stable formula, the result is normalised, nothing is
    orthonormalised (a matrix off a rotation by e gives a quaternion off by O(e)).

    scipy's ``Rotation.from_matrix(assume_valid=True)`` is this method in compiled code, 5x faster than
    numpy (scipy's default also checks determinants and orthonormalises); a scipy without
    ``assume_valid`` gets :func:`shepperd_quats`, the same numbers to rounding."""
    R = np.asarray(R, dtype=np.float64)
    from scipy.spatial.transform import Rotation

    try:
        rot = Rotation.from_matrix(R.reshape(-1, 3, 3), assume_valid=True)
        q = rot.as_quat(canonical=True, scalar_first=True)
    except TypeError:  # an older scipy
        return shepperd_quats(R)
    return q.reshape(R.shape[:-2] + (4,))


def shepperd_quats(R: np.ndarray) -> np.ndarray:
    """:func:`matrices_to_quats` in numpy."""
    R = np.asarray(R, dtype=np.float64)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Four candidate solutions, each stable when its leading component is the largest.
    cand = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], axis=-1),
            np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1),
            np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], axis=-1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(
        np.stack([cand[..., 0, 0], cand[..., 1, 1], cand[..., 2, 2], cand[..., 3, 3]], axis=-1), axis=-1
    )
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _corner_points(xpos: np.ndarray, R: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(..., 8, 3) world corners of boxes at (..., 3) with rotations (..., 3, 3), corners (..., 3, 8)."""
    return xpos[..., None, :] + np.swapaxes(np.matmul(R, corners), -1, -2)


def _cap_points(xpos: np.ndarray, R: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(..., 2, 3) bottoms of the end caps of capsules at (..., 3), rotations (..., 3, 3), sizes (..., 3)."""
    axis = R[..., 2] * size[..., 1, None]
    down = size[..., 0, None, None] * np.array([0.0, 0.0, 1.0])
    return np.stack([xpos + axis, xpos - axis], axis=-2) - down


def _sphere_points(xpos: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(..., 1, 3) bottoms of spheres at (..., 3) with sizes (..., 3)."""
    return (xpos - size[..., 0, None] * np.array([0.0, 0.0, 1.0]))[..., None, :]


def default_model_path() -> Path:
    """The packaged humanoid (``assets/smpl_humanoid.xml``)."""
    return asset_path(MODEL_FILE)


@dataclass
class FrameResult:
    """One frame's floor interaction (heights in metres relative to the floor; negative = below it)."""

    lowest_height: float  # lowest point of any humanoid geom
    lowest_geom: str  # the geom holding it
    foot_height: np.ndarray  # (2,) lowest foot-geom bottom, left/right
    foot_geom_height: np.ndarray  # (4,) bottoms of FOOT_GEOMS
    foot_geom_xy: np.ndarray  # (4, 2) horizontal centres of FOOT_GEOMS (world, metres)
    geom_bottom: np.ndarray  # (G,) bottoms of all humanoid geoms
    contact_geom: np.ndarray  # (n,) index into Replayer.geom_names of each floor contact (within 5 cm)
    contact_dist: np.ndarray  # (n,) signed distance (negative = penetration)
    contact_pos: np.ndarray  # (n, 3)
    site_xpos: dict[str, np.ndarray] = field(
        default_factory=dict
    )  # sites' world positions (floor-shifted back)


@dataclass
class ReplayResult:
    """A whole sequence's floor interaction; arrays are per frame (T first). Contacts are flat lists with the
    frame index of each entry. Residual arrays are None when the replay ran without the residual."""

    fps: float
    floor_height: float
    body_weight: float  # N
    geom_names: tuple[str, ...]  # humanoid geoms, column order of geom_bottom
    lowest_height: np.ndarray  # (T,)
    lowest_geom: np.ndarray  # (T,) int index into geom_names
    geom_bottom: np.ndarray  # (T, G)
    foot_height: np.ndarray  # (T, 2)
    foot_geom_height: np.ndarray  # (T, 4)
    foot_geom_xy: np.ndarray  # (T, 4, 2)
    contact_frame: np.ndarray  # (N,)
    contact_geom: np.ndarray  # (N,) index into geom_names
    contact_dist: np.ndarray  # (N,)
    contact_pos: np.ndarray  # (N, 3) (floor at z = 0)
    qpos: np.ndarray  # (T, nq) floor-shifted (floor at z = 0)
    residual_force: np.ndarray | None = None  # (T,) N, NaN where undefined (first/last frame)
    residual_torque: np.ndarray | None = None  # (T,) N m about the centre of mass
    root_force: np.ndarray | None = None  # (T, 3) N the motion needs (gravity included), contacts off

    @property
    def num_frames(self) -> int:
        return int(self.lowest_height.shape[0])

    def contacts_at(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(geom index, signed distance, position) of the floor contacts of frame ``t``."""
        sel = self.contact_frame == t
        return self.contact_geom[sel], self.contact_dist[sel], self.contact_pos[sel]


class Replayer:
    """Replays poses on the humanoid. One instance owns one ``MjModel``/``MjData``; not thread-safe."""

    def __init__(self, model_path: str | os.PathLike | None = None) -> None:
        path = Path(model_path) if model_path is not None else default_model_path()
        try:
            self.model = mujoco.MjModel.from_xml_path(os.fspath(path))
        except ValueError as err:
            raise ValueError(f"{path}: cannot load the humanoid model: {err}") from None
        self.model_path = path
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.body_ids = np.array([self._id(mujoco.mjtObj.mjOBJ_BODY, n, path) for n in JOINT_NAMES])
        if m.nq != 7 + 4 * (NUM_JOINTS - 1):
            raise ValueError(f"{path}: expected a free root and 21 ball joints (nq 91), got nq {m.nq}")
        # qpos columns of every joint's quaternion, in SMPL order (body order in the XML differs).
        jnt = [self._id(mujoco.mjtObj.mjOBJ_JOINT, n, path) for n in ("root",) + JOINT_NAMES[1:]]
        adr = [int(m.jnt_qposadr[jnt[0]]) + 3] + [int(m.jnt_qposadr[i]) for i in jnt[1:]]
        self._quat_cols = (np.array(adr)[:, None] + np.arange(4)).reshape(-1)
        self._root_pos_cols = int(m.jnt_qposadr[jnt[0]]) + np.arange(3)
        self._quat_adr = tuple(adr)
        floor = self._id(mujoco.mjtObj.mjOBJ_GEOM, "floor", path)
        self.floor_geom = floor
        self._listed_within = float(m.geom_margin[floor] + m.geom_gap[floor])
        self.geom_ids = np.array([g for g in range(m.ngeom) if g != floor])
        self.geom_names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in self.geom_ids)
        self._geom_col = np.full(m.ngeom, -1)
        self._geom_col[self.geom_ids] = np.arange(len(self.geom_ids))
        types = m.geom_type[self.geom_ids]
        known = (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE)
        if not np.isin(types, known).all():
            bad = self.geom_names[int(np.argmin(np.isin(types, known)))]
            raise ValueError(f"{path}: geom {bad!r} is not a capsule, box or sphere")
        self._caps = np.flatnonzero(types == mujoco.mjtGeom.mjGEOM_CAPSULE)
        self._boxes = np.flatnonzero(types == mujoco.mjtGeom.mjGEOM_BOX)
        self._spheres = np.flatnonzero(types == mujoco.mjtGeom.mjGEOM_SPHERE)
        self.foot_cols = np.array([self.geom_names.index(n) for n in FOOT_GEOMS])
        self.site_names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in range(m.nsite))
        self.body_weight = float(m.body_mass.sum() * np.linalg.norm(m.opt.gravity))
        # Rest geometry of the packaged skeleton, so per-clip offsets can move the shapes along.
        self._rest_body_pos = m.body_pos.copy()
        self._rest_geom_pos = m.geom_pos.copy()
        self._rest_geom_quat = m.geom_quat.copy()
        self._rest_geom_size = m.geom_size.copy()
        self._rest_site_pos = m.site_pos.copy()
        self._residual: ResidualSolver | None = None
        self._refresh_shapes()

    @property
    def quat_columns(self) -> np.ndarray:
        """(88,) qpos columns of the 22 joint quaternions (root first, then SMPL order), 4 per joint."""
        return self._quat_cols

    @property
    def root_position_columns(self) -> np.ndarray:
        """(3,) qpos columns of the root (pelvis) position."""
        return self._root_pos_cols

    @property
    def residual_solver(self) -> ResidualSolver:
        """The root-residual physics on this replayer's model (built on first use)."""
        if self._residual is None:
            self._residual = ResidualSolver(self.model)
        return self._residual

    def _id(self, kind: mujoco.mjtObj, name: str, path: Path) -> int:
        """Id of a named model element; a clear error naming the file if it is missing."""
        i = mujoco.mj_name2id(self.model, kind, name)
        if i < 0:
            raise ValueError(f"{path}: the humanoid has no {kind.name[6:].lower()} named {name!r}")
        return int(i)

    # --------------------------------------------------------------------------------------- skeleton
    @property
    def offsets(self) -> np.ndarray:
        """(22, 3) current rest offsets (row 0: zero; the pelvis is placed by the free joint)."""
        off = self.model.body_pos[self.body_ids].copy()
        off[0] = 0.0
        return off

    def set_offsets(self, offsets: np.ndarray) -> None:
        """Use a clip's skeleton without rebuilding the XML: set ``body_pos`` of bodies 1..21 to ``offsets``.

        Shapes follow their bone: each geom/site of a body with one child is rotated and scaled by the
        similarity that maps the packaged bone (joint -> child) onto the new one (capsule half-lengths are
        scaled; radii, box sizes and masses stay)."""
        offsets = np.asarray(offsets, dtype=np.float64)
        if offsets.shape != (NUM_JOINTS, 3) or not np.isfinite(offsets).all():
            raise ValueError(f"offsets must be finite (22, 3), got {offsets.shape}")
        m = self.model
        kids: list[list[int]] = [[] for _ in range(NUM_JOINTS)]
        for j in range(1, NUM_JOINTS):
            kids[PARENTS[j]].append(j)
        m.geom_pos[:] = self._rest_geom_pos
        m.geom_quat[:] = self._rest_geom_quat
        m.geom_size[:] = self._rest_geom_size
        m.site_pos[:] = self._rest_site_pos
        for j in range(NUM_JOINTS):
            b = self.body_ids[j]
            if j > 0:
                m.body_pos[b] = offsets[j]
            if len(kids[j]) != 1:
                continue
            old = self._rest_body_pos[self.body_ids[kids[j][0]]]
            new = offsets[kids[j][0]]
            scale = np.linalg.norm(new) / max(np.linalg.norm(old), 1e-9)
            R = rotation_between(old, new)
            if np.allclose(R, np.eye(3)) and abs(scale - 1.0) < 1e-12:
                continue
            qR = matrix_to_quat(R)
            for g in np.flatnonzero(m.geom_bodyid == b):
                m.geom_pos[g] = scale * R @ self._rest_geom_pos[g]
                mujoco.mju_mulQuat(m.geom_quat[g], qR, self._rest_geom_quat[g])
                if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                    m.geom_size[g, 1] = self._rest_geom_size[g, 1] * scale
            for s in np.flatnonzero(m.site_bodyid == b):
                m.site_pos[s] = scale * R @ self._rest_site_pos[s]
        # Bounding volumes for the collision broad/mid phase follow the moved geoms (MuJoCo 4 changelog).
        mujoco.mj_setConst(m, self.data)
        self._refresh_shapes()

    # -------------------------------------------------------------------------------------------- qpos
    def qpos_from_pose(
        self, root_translation: np.ndarray, local_rotations: np.ndarray, floor_height: float = 0.0
    ) -> np.ndarray:
        """(T, nq) qpos of a pose sequence (vectorised); the body is shifted down by ``floor_height``."""
        trans = np.asarray(root_translation, dtype=np.float64)
        rot = np.asarray(local_rotations, dtype=np.float64)
        if trans.ndim != 2 or trans.shape[1] != 3:
            raise ValueError(f"root_translation must be (T, 3), got {trans.shape}")
        if rot.shape != (trans.shape[0], NUM_JOINTS, 3, 3):
            raise ValueError(f"local_rotations must be ({trans.shape[0]}, 22, 3, 3), got {rot.shape}")
        bad = ~(np.isfinite(trans).all(axis=1) & np.isfinite(rot).reshape(len(rot), -1).all(axis=1))
        if bad.any():
            raise ValueError(f"pose has NaN/inf at frame {int(np.argmax(bad))}")
        qpos = np.empty((trans.shape[0], self.model.nq))
        qpos[:, self._root_pos_cols] = trans - np.array([0.0, 0.0, float(floor_height)])
        qpos[:, self._quat_cols] = matrices_to_quats(rot).reshape(len(rot), -1)
        return qpos

    def pose_from_qpos(self, qpos: np.ndarray, floor_height: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`qpos_from_pose`: (root_translation (T, 3), local_rotations (T, 22, 3, 3))."""
        qpos = np.atleast_2d(np.asarray(qpos, dtype=np.float64))
        trans = qpos[:, self._root_pos_cols] + np.array([0.0, 0.0, float(floor_height)])
        quats = qpos[:, self._quat_cols].reshape(len(qpos), NUM_JOINTS, 4)
        return trans, quat_to_matrix(quats)

    # ------------------------------------------------------------------------------------------ replay
    def _refresh_shapes(self) -> None:
        """Per-geom extents for the analytic bottoms: lowest z = centre z - sum_i |R[2, i]| ext_i - radius,
        with ext = half sizes (box), (0, 0, half-length) (capsule), 0 (sphere); exact for all three."""
        m = self.model
        size = m.geom_size[self.geom_ids]
        types = m.geom_type[self.geom_ids]
        box = types == mujoco.mjtGeom.mjGEOM_BOX
        cap = types == mujoco.mjtGeom.mjGEOM_CAPSULE
        self._ext = np.where(box[:, None], size, 0.0)
        self._ext[cap, 2] = size[cap, 1]
        self._rad = np.where(box, 0.0, size[:, 0])

    def geom_bottoms(self, xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
        """(..., G) exact lowest z of each humanoid geom from (..., G, 3) centres and (..., G, 9) rotations
        (``data.geom_xpos``/``geom_xmat`` at the columns ``geom_ids``)."""
        return xpos[..., 2] - (np.abs(xmat[..., 6:9]) * self._ext).sum(axis=-1) - self._rad

    def support_points(self, xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
        """(..., K, 3) geom bottom points that can carry contact: the 8 corners of each box, the bottom of
        each capsule end cap and of each sphere (world, floor at z = 0)."""
        size = self.model.geom_size[self.geom_ids]
        lead = xpos.shape[:-2]
        R = xmat.reshape(lead + (-1, 3, 3))
        b, c, s = self._boxes, self._caps, self._spheres
        parts = (
            _corner_points(xpos[..., b, :], R[..., b, :, :], self._corner_offsets(size)),
            _cap_points(xpos[..., c, :], R[..., c, :, :], size[c]),
            _sphere_points(xpos[..., s, :], size[s]),
        )
        return np.concatenate([a.reshape(lead + (-1, 3)) for a in parts], axis=-2)

    def support_points_near(
        self,
        xpos: np.ndarray,
        xmat: np.ndarray,
        height: float = SUPPORT_HEIGHT,
        bottom: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The support points below ``height`` of frames (T, G, 3) / (T, G, 9) as (frame index (P,), point
        (P, 3)), frame-major and in :meth:`support_points`' order within a frame: the numbers of
        ``support_points(xpos, xmat)`` masked by ``z < height``, worked out only for the geoms whose
        analytic bottom (``bottom`` (T, G) when known, else :meth:`geom_bottoms`) comes that low (a few
        per frame, not every corner and cap of the body)."""
        if bottom is None:
            bottom = self.geom_bottoms(xpos, xmat)
        near = bottom < height + _BOTTOM_MARGIN
        size = self.model.geom_size[self.geom_ids]
        corners = self._corner_offsets(size)
        frames, columns, points = [], [], []
        first = 0  # the geom kind's first column in support_points
        for kind, per in ((self._boxes, 8), (self._caps, 2), (self._spheres, 1)):
            f, k = np.nonzero(near[:, kind])
            g = kind[k]
            if per == 8:
                pts = _corner_points(xpos[f, g], xmat[f, g].reshape(-1, 3, 3), corners[k])
            elif per == 2:
                pts = _cap_points(xpos[f, g], xmat[f, g].reshape(-1, 3, 3), size[g])
            else:
                pts = _sphere_points(xpos[f, g], size[g])
            frames.append(np.repeat(f, per))
            columns.append((first + per * k[:, None] + np.arange(per)).reshape(-1))
            points.append(pts.reshape(-1, 3))
            first += per * len(kind)
        frame_of, column, pts = (np.concatenate(a) for a in (frames, columns, points))
        below = pts[:, 2] < height
        frame_of, column, pts = frame_of[below], column[below], pts[below]
        order = np.argsort(frame_of * first + column, kind="stable")
        return frame_of[order], pts[order]

    def _corner_offsets(self, size: np.ndarray) -> np.ndarray:
        """(boxes, 3, 8) each box's corners in its own frame, one per column."""
        return (_BOX_CORNERS[None] * size[self._boxes, None, :]).transpose(0, 2, 1)

    def frame(
        self, root_translation: np.ndarray, local_rotations: np.ndarray, floor_height: float = 0.0
    ) -> FrameResult:
        """One frame (the environment's per-step check). Same numbers as one frame of :meth:`replay`, with
        per-call overheads kept small (``mju_mat2Quat`` per joint instead of batched numpy)."""
        trans = np.asarray(root_translation, dtype=np.float64)
        rot = np.asarray(local_rotations, dtype=np.float64)
        if trans.shape != (3,) or rot.shape != (NUM_JOINTS, 3, 3):
            raise ValueError(
                f"frame needs root_translation (3,) and local_rotations (22, 3, 3), got "
                f"{trans.shape} and {rot.shape}"
            )
        if not (np.isfinite(trans).all() and np.isfinite(rot).all()):
            raise ValueError("frame: pose has NaN/inf")
        m, d = self.model, self.data
        qpos = d.qpos
        qpos[self._root_pos_cols] = trans
        qpos[self._root_pos_cols[2]] -= float(floor_height)
        flat = rot.reshape(NUM_JOINTS, 9)
        for j, a in enumerate(self._quat_adr):
            mujoco.mju_mat2Quat(qpos[a : a + 4], flat[j])
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        xpos, xmat = d.geom_xpos[self.geom_ids], d.geom_xmat[self.geom_ids]
        bottom = self.geom_bottoms(xpos, xmat)
        low = int(np.argmin(bottom))
        fg = bottom[self.foot_cols]
        geom, dist, pos = self._read_contacts()
        site = d.site_xpos.copy()
        site[:, 2] += float(floor_height)
        return FrameResult(
            lowest_height=float(bottom[low]),
            lowest_geom=self.geom_names[low],
            foot_height=np.array([min(fg[0], fg[1]), min(fg[2], fg[3])]),
            foot_geom_height=fg,
            foot_geom_xy=xpos[self.foot_cols, :2].copy(),
            geom_bottom=bottom,
            contact_geom=geom,
            contact_dist=dist,
            contact_pos=pos,
            site_xpos=dict(zip(self.site_names, site, strict=True)),
        )

    def _read_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Floor contacts of the current ``data`` as (geom column, signed distance, position)."""
        n = self.data.ncon
        if n == 0:
            return np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 3))
        con = self.data.contact
        g, dist = con.geom, con.dist
        keep = ((g[:, 0] == self.floor_geom) | (g[:, 1] == self.floor_geom)) & (dist < self._listed_within)
        other = g[:, 0] + g[:, 1] - self.floor_geom
        return self._geom_col[other[keep]], dist[keep], con.pos[keep]

    def _floor_contacts(
        self, counts: np.ndarray, geoms: list, dists: list, poss: list
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Raw per-frame contact buffers -> floor contacts within the gap: (frame, geom column, dist, pos)."""
        if not geoms:
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 3))
        frame = np.repeat(np.arange(len(counts)), counts)
        g = np.concatenate(geoms)
        dist = np.concatenate(dists)
        pos = np.concatenate(poss)
        # Box-plane collision also reports box corners beyond the gap; keep the documented list only.
        keep = ((g[:, 0] == self.floor_geom) | (g[:, 1] == self.floor_geom)) & (dist < self._listed_within)
        other = g[:, 0] + g[:, 1] - self.floor_geom  # the humanoid geom of a floor pair
        return frame[keep], self._geom_col[other[keep]], dist[keep], pos[keep]

    def replay(
        self,
        root_translation: np.ndarray,
        local_rotations: np.ndarray,
        floor_height: float = 0.0,
        fps: float = 60.0,
        residual: bool = True,
        contacts: bool = True,
    ) -> ReplayResult:
        """Replay a sequence: kinematics + collision per frame, heights in numpy over all frames, and (if
        ``residual``) the root residual force of :mod:`jlm_env.physics.residual`. ``contacts=False`` skips
        ``mj_collision``: the contact lists come back empty, every height and the residual are the same
        (what :func:`jlm_env.metrics.physical.physical_metrics` reads)."""
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        qpos = self.qpos_from_pose(root_translation, local_rotations, floor_height)
        T = len(qpos)
        m, d = self.model, self.data
        # The per-frame loop only copies MuJoCo's buffers (whole arrays: cheaper than fancy indexing);
        # selection, filtering and all arithmetic happen in numpy over all frames afterwards. With the
        # residual, frames 1..T-2 also take their Newton-Euler rows here, on the kinematics just done.
        solver = self.residual_solver if residual else None
        rows = None
        if solver is not None and solver.rne_only and T >= 3:
            rows = NewtonEulerRows(solver, d, *solver.differences(qpos, fps))
        xpos_all = np.empty((T, m.ngeom, 3))
        xmat_all = np.empty((T, m.ngeom, 9))
        counts = np.zeros(T, dtype=int)
        geoms, dists, poss = [], [], []
        d_qpos, d_xpos, d_xmat = d.qpos, d.geom_xpos, d.geom_xmat
        for t in range(T):
            d_qpos[:] = qpos[t]
            mujoco.mj_kinematics(m, d)
            xpos_all[t] = d_xpos
            xmat_all[t] = d_xmat
            if contacts:
                mujoco.mj_collision(m, d)
                n = d.ncon
                if n:
                    con = d.contact
                    counts[t] = n
                    geoms.append(con.geom.copy())
                    dists.append(con.dist.copy())
                    poss.append(con.pos.copy())
            if rows is not None and 0 < t < T - 1:
                rows.take(t - 1)
        xpos, xmat = xpos_all[:, self.geom_ids], xmat_all[:, self.geom_ids]
        frame, geom, dist, pos = self._floor_contacts(counts, geoms, dists, poss)
        bottom = self.geom_bottoms(xpos, xmat)
        fg = bottom[:, self.foot_cols]
        result = ReplayResult(
            fps=float(fps),
            floor_height=float(floor_height),
            body_weight=self.body_weight,
            geom_names=self.geom_names,
            lowest_height=bottom.min(axis=1),
            lowest_geom=bottom.argmin(axis=1),
            geom_bottom=bottom,
            foot_height=np.stack([fg[:, :2].min(axis=1), fg[:, 2:].min(axis=1)], axis=1),
            foot_geom_height=fg,
            foot_geom_xy=xpos[:, self.foot_cols, :2].copy(),
            contact_frame=frame,
            contact_geom=geom,
            contact_dist=dist,
            contact_pos=pos,
            qpos=qpos,
        )
        if solver is not None:
            wrench = rows.wrench() if rows is not None else solver.root_wrench(qpos, fps)
            res = solver.fit(wrench, *self.support_points_near(xpos, xmat, bottom=bottom))
            result.residual_force, result.residual_torque, result.root_force = (
                res.force,
                res.torque,
                res.root_force,
            )
        return result
