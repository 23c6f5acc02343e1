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
"""

from __future__ import annotations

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
    conj = q1 * np.array([1.0, -1.0, -1.0, -1.0])
    dq = _quat_mul(conj, q2)
    dq = np.where(dq[..., :1] < 0, -dq, dq)
    s = np.linalg.norm(dq[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, dq[..., 0])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)  # small angles: v = 2 * vector part
    return dq[..., 1:] * scale[..., None]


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
    lam, _ = nnls(A, np.concatenate([force, torque / torque_length]), maxiter=50 * A.shape[1])
    w = A @ lam
    return w[:3], w[3:] * torque_length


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

    def velocities(self, qpos: np.ndarray, fps: float) -> np.ndarray:
        """(T-1, nv) qvel of each step t -> t+1 (as ``mj_differentiatePos``, vectorised)."""
        nv = self.model.nv
        v = np.empty((len(qpos) - 1, nv))
        v[:, 0:3] = np.diff(qpos[:, 0:3], axis=0)
        qi = self._quat_q[:, None] + np.arange(4)
        quats = qpos[:, qi]  # (T, 22, 4)
        rotv = quat_velocity(quats[:-1], quats[1:])
        vi = self._quat_v[:, None] + np.arange(3)
        v[:, vi] = rotv
        return v * fps

    def root_wrench(self, qpos: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Net external force (T, 3) and torque about the centre of mass (T, 3) the motion needs, and the
        centre of mass (T, 3); NaN at the first and last frame."""
        m, d = self.model, self.data
        T = len(qpos)
        force = np.full((T, 3), np.nan)
        torque = np.full((T, 3), np.nan)
        com = np.full((T, 3), np.nan)
        if T < 3:
            return force, torque, com
        v = self.velocities(qpos, fps)
        qvel = v[:-1]  # velocity at frames 1..T-2 (backward difference)
        qacc = (v[1:] - v[:-1]) * fps
        saved = m.opt.disableflags
        m.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONTACT
        b = self.root_body
        try:
            for i in range(T - 2):
                d.qpos[:] = qpos[i + 1]
                d.qvel[:] = qvel[i]
                d.qacc[:] = qacc[i]
                mujoco.mj_inverse(m, d)
                f = d.qfrc_inverse[0:3]
                tau_origin = d.xmat[b].reshape(3, 3) @ d.qfrc_inverse[3:6]
                c = d.subtree_com[b]
                force[i + 1] = f
                torque[i + 1] = tau_origin + np.cross(d.xpos[b] - c, f)
                com[i + 1] = c
        finally:
            m.opt.disableflags = saved
        return force, torque, com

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
        force, torque, com = self.root_wrench(qpos, fps)
        T = len(qpos)
        explained_f = np.zeros((T, 3))
        explained_t = np.zeros((T, 3))
        near = points[..., 2] < support_height
        frames = np.flatnonzero(near.any(axis=1) & np.isfinite(force[:, 0]))
        if len(frames):
            # Every candidate column of every solved frame at once; the loop only selects and solves.
            A = contact_columns(points[frames], com[frames], mu, torque_length)  # (F, 6, 4K)
            use = np.repeat(near[frames], 4, axis=1)
            b = np.concatenate([force[frames], torque[frames] / torque_length], axis=1)
            for i, t in enumerate(frames):
                At = A[i][:, use[i]]
                lam, _ = nnls(At, b[i], maxiter=50 * At.shape[1])
                w = At @ lam
                explained_f[t], explained_t[t] = w[:3], w[3:] * torque_length
        return ResidualResult(
            force=np.linalg.norm(force - explained_f, axis=1),
            torque=np.linalg.norm(torque - explained_t, axis=1),
            root_force=force,
            root_torque=torque,
            contact_force=explained_f,
            body_weight=self.body_weight,
        )
