"""Root residual: the external force a motion needs that floor contact cannot explain ("force from nowhere").

1. Inverse dynamics with contacts disabled: ``mj_inverse`` on qpos, qvel and qacc from finite differences
   (backward velocity, second-difference acceleration: exactly what MuJoCo's Euler integrator produces when
   one frame is one step) gives the generalized force the motion needs. Its 6 free-joint components are the
   net external wrench on the body (gravity included); the joint torques are free (muscles).
2. Contact can only push: non-negative least squares over friction-pyramid edge forces (``mu``, 4 edges) at
   the support points (geom bottom points within ``support_height`` of the floor) explains what it can of
   that wrench (force, and torque about the centre of mass divided by ``torque_length``).
3. What is left is the residual: its force part in N (and its torque part in N m).

Not used on purpose: ``mj_inverse`` with MuJoCo's soft contacts, whose forces depend on penetration depth
and solver settings rather than on what the motion needs.

Cost: the per-frame loop only calls MuJoCo and copies out the free joint's rows, the root's pose and the
centre of mass; every other step is numpy over all frames. Where nothing passive or constrained acts on the
body as a whole (:func:`root_rows_are_rne`, true for the SMPL humanoid), the free joint's rows of
``mj_inverse`` are those of the recursive Newton-Euler pass alone, and the loop runs just the stages that
pass needs (``mj_kinematics``, ``mj_comPos``, ``mj_comVel``, ``mj_rne``: about half of ``mj_inverse``'s
time, which also builds and factorises the mass matrix); a loop that runs ``mj_kinematics`` itself (the
replay's) takes the other three stages per frame with :class:`NewtonEulerRows` instead of a second pass.
The contact fit (:meth:`ResidualSolver.fit`) keeps one Lawson-Hanson solve per frame over the columns of
the points near the floor, through scipy's compiled routine (:func:`nnls_solution`: nnls's numbers without
its per-call checks). It stays per frame: a numpy Lawson-Hanson batched over the frames measured no faster.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import nnls

from jlm_env.skeleton import NUM_JOINTS

SUPPORT_HEIGHT = 0.02  # m
FRICTION = 1.0
TORQUE_LENGTH = 1.0  # m: torque (N m) / this length is weighed like force (N) in the fit


@dataclass
class ResidualResult:
    """Per-frame residual; frames 0 and T-1 (no second difference) are NaN."""

    force: np.ndarray  # (T,) N, |force the motion needs minus what contact explains|
    torque: np.ndarray  # (T,) N m, the same for the torque about the centre of mass
    root_force: np.ndarray  # (T, 3) N, net external force the motion needs (contacts off)
    root_torque: np.ndarray  # (T, 3) N m, net external torque about the centre of mass
    contact_force: np.ndarray  # (T, 3) N, the part contact explains
    body_weight: float  # N


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_velocity(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vector v (local frame) with q2 = q1 * exp(v), shortest way (as ``mju_quat2Vel``)."""
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    q2 = q2 / np.linalg.norm(q2, axis=-1, keepdims=True)
    return _unit_quat_velocity(q1, q2)


def _unit_quat_velocity(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """:func:`quat_velocity` of quaternions already divided by their norms."""
    conj = q1 * np.array([1.0, -1.0, -1.0, -1.0])
    dq = _quat_mul(conj, q2)
    dq = np.where(dq[..., :1] < 0, -dq, dq)
    s = np.linalg.norm(dq[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, dq[..., 0])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)  # small angles: v = 2 * vector part
    return dq[..., 1:] * scale[..., None]


def _compiled_nnls() -> Callable | None:
    """The compiled Lawson-Hanson routine behind ``scipy.optimize.nnls`` (scipy >= 1.15:
    ``x, rnorm, info = routine(A, b, maxiter)``, reading A through its strides) if this scipy has it and it
    answers a small problem exactly as ``nnls`` does, else None (then ``nnls`` itself is called)."""
    try:
        from scipy.optimize._slsqplib import nnls as routine
    except ImportError:
        return None
    A = np.array([[1.0, 0.0, 2.0], [1.0, 0.0, -1.0], [0.0, 1.0, 0.5]])[:, ::-1]
    b = np.array([2.0, 1.0, -1.0])
    try:
        x, rnorm, info = routine(A, b, 9)
    except Exception:  # another calling convention
        return None
    ref, ref_rnorm = nnls(A, b, maxiter=9)
    return routine if np.array_equal(x, ref) and rnorm == ref_rnorm and info == 1 else None


#: ``scipy.optimize.nnls``'s compiled routine, which :func:`nnls_solution` calls directly (None: nnls).
NNLS_ROUTINE = _compiled_nnls()


def nnls_solution(A: np.ndarray, b: np.ndarray, maxiter: int) -> np.ndarray:
    """``scipy.optimize.nnls(A, b, maxiter=maxiter)[0]`` bit for bit, skipping its argument checks and
    copies when :data:`NNLS_ROUTINE` is there: A (m, n) and b (m,) must be finite float64 (any strides)."""
    if NNLS_ROUTINE is None:
        return nnls(A, b, maxiter=maxiter)[0]
    x, _, info = NNLS_ROUTINE(A, b, maxiter)
    if info == 3:
        raise RuntimeError("nnls: maximum number of iterations reached")
    return x


def pyramid_edges(mu: float = FRICTION) -> np.ndarray:
    """(4, 3) unit edge directions of the linearised friction cone of a horizontal floor (normal +z)."""
    t = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    e = t * mu + np.array([0.0, 0.0, 1.0])
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def contact_columns(
    points: np.ndarray, com: np.ndarray, mu: float = FRICTION, torque_length: float = TORQUE_LENGTH
) -> np.ndarray:
    """(..., 6, 4n) wrench of a unit force along each friction-pyramid edge at each of ``points`` (..., n, 3):
    rows = force (3), then torque about ``com`` (..., 3) divided by ``torque_length``; columns point-major."""
    edges = pyramid_edges(mu)
    arms = points - com[..., None, :]
    torques = np.cross(arms[..., :, None, :], edges) / torque_length  # (..., n, 4, 3)
    forces = np.broadcast_to(edges, torques.shape)
    cols = np.concatenate([forces, torques], axis=-1)  # (..., n, 4, 6)
    return np.swapaxes(cols.reshape(cols.shape[:-3] + (-1, 6)), -1, -2)


def explain_wrench(
    force: np.ndarray,
    torque: np.ndarray,
    points: np.ndarray,
    com: np.ndarray,
    mu: float = FRICTION,
    torque_length: float = TORQUE_LENGTH,
) -> tuple[np.ndarray, np.ndarray]:
    """Contact force (3,) and torque about ``com`` (3,) at ``points`` (n, 3) that best explain the wrench
    (force (3,), torque about ``com`` (3,)): NNLS over the friction-pyramid edge forces."""
    if len(points) == 0:
        return np.zeros(3), np.zeros(3)
    A = contact_columns(points, com, mu, torque_length)
    lam = nnls_solution(A, np.concatenate([force, torque / torque_length]), 50 * A.shape[1])
    w = A @ lam
    return w[:3], w[3:] * torque_length


def root_rows_are_rne(model: mujoco.MjModel) -> bool:
    """Whether the free joint's rows of ``mj_inverse`` (contacts off) are the recursive Newton-Euler
    forces plus armature times acceleration: nothing passive or constrained acts on the body as a whole
    (no equality constraints, tendons, flexes, fluid, gravity compensation, and no damping, stiffness or
    friction loss on the free joint). Joint-level damping or limits elsewhere only touch their own rows."""
    root_dofs = slice(int(model.jnt_dofadr[0]), int(model.jnt_dofadr[0]) + 6)
    return bool(
        model.neq == 0
        and model.ntendon == 0
        and model.nflex == 0
        and model.opt.density == 0
        and model.opt.viscosity == 0
        and not model.body_gravcomp.any()
        and not model.dof_damping[root_dofs].any()
        and not model.dof_frictionloss[root_dofs].any()
        and model.jnt_stiffness[0] == 0
    )


class NewtonEulerRows:
    """The free joint's rows of ``mj_inverse`` (contacts off) for frames 1..T-2, taken inside a loop over the
    frames that has just run ``mj_kinematics`` on each frame's qpos: :meth:`take` runs the rest of the
    Newton-Euler pass (``mj_comPos``, ``mj_comVel``, ``mj_rne``) and copies out what :meth:`wrench` needs.
    Only for models whose root rows are those of that pass alone (:func:`root_rows_are_rne`)."""

    def __init__(
        self, solver: ResidualSolver, data: mujoco.MjData, qvel: np.ndarray, qacc: np.ndarray
    ) -> None:
        if not solver.rne_only:
            raise ValueError("the model's root rows are not the Newton-Euler pass alone: use mj_inverse")
        self.solver, self.model, self.data = solver, solver.model, data
        self.qvel, self.qacc = qvel, qacc
        F = len(qvel)
        self.gen, self.rot = np.empty((F, 6)), np.empty((F, 9))
        self.origin, self.centre = np.empty((F, 3)), np.empty((F, 3))
        b = solver.root_body
        # MjData's arrays are fixed views: bound once, not per frame.
        self._views = (data.qvel, data.qacc, data.qfrc_inverse, data.qfrc_inverse[0:6])
        self._body = (data.xmat[b], data.xpos[b], data.subtree_com[b])

    def take(self, i: int) -> None:
        """Row i (frame i + 1, whose kinematics ``data`` holds)."""
        m, d = self.model, self.data
        d_qvel, d_qacc, d_frc, d_frc6 = self._views
        d_xmat, d_xpos, d_com = self._body
        d_qvel[:] = self.qvel[i]
        d_qacc[:] = self.qacc[i]
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_rne(m, d, 1, d_frc)
        self.gen[i] = d_frc6
        self.rot[i] = d_xmat
        self.origin[i] = d_xpos
        self.centre[i] = d_com

    def rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(F, 6) root rows (armature included, as ``mj_inverse`` adds it), (F, 3, 3) root rotation,
        (F, 3) root origin, (F, 3) centre of mass."""
        gen = self.gen + self.model.dof_armature[0:6] * self.qacc[:, 0:6]
        return gen, self.rot.reshape(-1, 3, 3), self.origin, self.centre

    def wrench(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`ResidualSolver.root_wrench` of the frames taken."""
        return self.solver.wrench(*self.rows())


class ResidualSolver:
    """Root-residual physics on a humanoid model (shared with the replayer: contacts are switched off only
    while :meth:`root_wrench` runs)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        if model.nq != 7 + 4 * (NUM_JOINTS - 1) or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(
                "the residual needs the SMPL humanoid: a free root joint first, then ball joints"
            )
        self.model = model
        self.data = mujoco.MjData(model)
        self.root_body = int(model.jnt_bodyid[0])
        balls = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL]
        self._quat_q = np.concatenate([[3], model.jnt_qposadr[balls]]).astype(int)
        self._quat_v = np.concatenate([[3], model.jnt_dofadr[balls]]).astype(int)
        self.body_weight = float(model.body_mass.sum() * np.linalg.norm(model.opt.gravity))
        #: The free joint's rows come from the Newton-Euler pass alone (else: the whole mj_inverse).
        self.rne_only = root_rows_are_rne(model)

    def velocities(self, qpos: np.ndarray, fps: float) -> np.ndarray:
        """(T-1, nv) qvel of each step t -> t+1 (as ``mj_differentiatePos``, vectorised)."""
        nv = self.model.nv
        v = np.empty((len(qpos) - 1, nv))
        v[:, 0:3] = np.diff(qpos[:, 0:3], axis=0)
        qi = self._quat_q[:, None] + np.arange(4)
        quats = qpos[:, qi]  # (T, 22, 4)
        quats = quats / np.linalg.norm(quats, axis=-1, keepdims=True)  # once per frame, not per pair
        rotv = _unit_quat_velocity(quats[:-1], quats[1:])
        vi = self._quat_v[:, None] + np.arange(3)
        v[:, vi] = rotv
        return v * fps

    def differences(self, qpos: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
        """qvel (backward difference) and qacc (second difference) of frames 1..T-2, each (T-2, nv)."""
        v = self.velocities(qpos, fps)
        return v[:-1], (v[1:] - v[:-1]) * fps

    def root_wrench(self, qpos: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Net external force (T, 3) and torque about the centre of mass (T, 3) the motion needs, and the
        centre of mass (T, 3); NaN at the first and last frame."""
        T = len(qpos)
        if T < 3:
            return np.full((T, 3), np.nan), np.full((T, 3), np.nan), np.full((T, 3), np.nan)
        qvel, qacc = self.differences(qpos, fps)
        return self.wrench(*self._free_joint_inverse(qpos[1:-1], qvel, qacc))

    def wrench(
        self, gen: np.ndarray, rot: np.ndarray, origin: np.ndarray, centre: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(force, torque about the centre of mass, centre of mass), each (T, 3) with NaN rows 0 and T-1,
        from frames 1..T-2's root rows of ``qfrc_inverse`` (T-2, 6), root rotation (T-2, 3, 3), root
        origin (T-2, 3) and centre of mass (T-2, 3)."""
        T = len(gen) + 2
        force = np.full((T, 3), np.nan)
        torque = np.full((T, 3), np.nan)
        com = np.full((T, 3), np.nan)
        f = gen[:, 0:3]
        tau_origin = np.matmul(rot, gen[:, 3:6, None])[..., 0]  # the rotational rows are in the root's frame
        force[1:-1] = f
        torque[1:-1] = tau_origin + np.cross(origin - centre, f)
        com[1:-1] = centre
        return force, torque, com

    def _free_joint_inverse(
        self, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Inverse dynamics of each frame (contacts off): the free joint's 6 rows of ``qfrc_inverse``
        (F, 6), the root body's rotation (F, 3, 3) and origin (F, 3), and the centre of mass (F, 3)."""
        m, d = self.model, self.data
        d_qpos = d.qpos
        if self.rne_only:  # contacts play no part in the Newton-Euler pass
            rows = NewtonEulerRows(self, d, qvel, qacc)
            for i in range(len(qpos)):
                d_qpos[:] = qpos[i]
                mujoco.mj_kinematics(m, d)
                rows.take(i)
            return rows.rows()
        F = len(qpos)
        gen = np.empty((F, 6))
        rot = np.empty((F, 9))
        origin = np.empty((F, 3))
        centre = np.empty((F, 3))
        b = self.root_body
        # MjData's arrays are fixed views: bind them once, outside the loop.
        d_qvel, d_qacc, d_frc = d.qvel, d.qacc, d.qfrc_inverse
        d_xmat, d_xpos, d_com = d.xmat[b], d.xpos[b], d.subtree_com[b]
        saved = m.opt.disableflags
        m.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONTACT
        try:
            for i in range(F):
                d_qpos[:] = qpos[i]
                d_qvel[:] = qvel[i]
                d_qacc[:] = qacc[i]
                mujoco.mj_inverse(m, d)
                gen[i] = d_frc[0:6]
                rot[i] = d_xmat
                origin[i] = d_xpos
                centre[i] = d_com
        finally:
            m.opt.disableflags = saved
        return gen, rot.reshape(F, 3, 3), origin, centre

    def solve(
        self,
        qpos: np.ndarray,
        points: np.ndarray,
        fps: float,
        mu: float = FRICTION,
        support_height: float = SUPPORT_HEIGHT,
        torque_length: float = TORQUE_LENGTH,
    ) -> ResidualResult:
        """Residual of a floor-shifted qpos sequence (T, nq) with candidate support points (T, K, 3)."""
        qpos = np.asarray(qpos, dtype=np.float64)
        if points.shape[0] != len(qpos):
            raise ValueError(f"support points have {points.shape[0]} frames, qpos has {len(qpos)}")
        frame_of, point_of = np.nonzero(points[..., 2] < support_height)
        return self.fit(self.root_wrench(qpos, fps), frame_of, points[frame_of, point_of], mu, torque_length)

    def fit(
        self,
        wrench: tuple[np.ndarray, np.ndarray, np.ndarray],
        frame_of: np.ndarray,
        points: np.ndarray,
        mu: float = FRICTION,
        torque_length: float = TORQUE_LENGTH,
    ) -> ResidualResult:
        """The residual of a root wrench (:meth:`root_wrench`'s (force, torque, com)) given the support
        points that may carry force: ``points`` (P, 3), of frames ``frame_of`` (P,), frame-major (as
        ``np.nonzero`` orders them: the column order of each frame's fit)."""
        force, torque, com = wrench
        T = len(force)
        explained_f = np.zeros((T, 3))
        explained_t = np.zeros((T, 3))
        keep = np.isfinite(force[frame_of, 0])  # frames 0 and T-1 have no wrench
        frame_of, points = frame_of[keep], points[keep]
        if len(frame_of):
            # Every pair's 4 columns side by side: a frame's pairs are a column block of (6, 4 P).
            cols = contact_columns(points[:, None], com[frame_of], mu, torque_length)
            cols = cols.transpose(1, 0, 2).reshape(6, -1)
            b = np.concatenate([force, torque / torque_length], axis=1)
            frames, first = np.unique(frame_of, return_index=True)
            lo = (4 * first).tolist()
            hi = [*lo[1:], cols.shape[1]]
            lam = np.zeros(cols.shape[1])
            for t, a, z in zip(frames.tolist(), lo, hi, strict=True):
                lam[a:z] = nnls_solution(cols[:, a:z], b[t], 50 * (z - a))
            w = np.add.reduceat(cols * lam, 4 * first, axis=1).T  # (frames, 6) what contact explains
            explained_f[frames], explained_t[frames] = w[:, :3], w[:, 3:] * torque_length
        return ResidualResult(
            force=np.linalg.norm(force - explained_f, axis=1),
            torque=np.linalg.norm(torque - explained_t, axis=1),
            root_force=force,
            root_torque=torque,
            contact_force=explained_f,
            body_weight=self.body_weight,
        )
