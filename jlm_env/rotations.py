"""Rotation conversions in numpy: 6D, matrix, axis-angle, quaternion.

Conventions (docs/conventions.md section 2):

* 6D = the first two **columns** of the rotation matrix, ``[R[:, 0], R[:, 1]]``.
* Quaternions are scalar-first ``(w, x, y, z)``, as MuJoCo stores them.
* All functions take any number of leading batch dimensions.

Conversions between matrix, axis-angle and quaternion use scipy's ``Rotation``; only the 6D maps, which it
does not provide in this layout, are written here. The torch twins live with the trackers
(``policies.geometry``), so that the core needs no torch.
"""

from __future__ import annotations

import numpy as np


def _rotation() -> type:
    """scipy's ``Rotation``, imported on first use: it costs about 0.3 s, which commands that convert no
    rotation (``jlm-env --help``) should not pay."""
    from scipy.spatial.transform import Rotation

    return Rotation


def _flat(x: np.ndarray, tail: int) -> tuple[np.ndarray, tuple[int, ...]]:
    lead = x.shape[: x.ndim - tail]
    return x.reshape((-1,) + x.shape[x.ndim - tail :]), lead


def matrix_to_rot6d(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): first column then second column."""
    R = np.asarray(R)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rot6d_to_matrix(d6: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt; degenerate input (zero or parallel columns) still
    yields a proper rotation (a fallback axis is chosen), never NaN."""
    d6 = np.asarray(d6, dtype=np.float64)
    a1, a2 = d6[..., :3], d6[..., 3:6]
    n1 = np.linalg.norm(a1, axis=-1, keepdims=True)
    if n1.size and n1.min() > eps:  # no column degenerate (NaN fails too): the same numbers, no fallbacks
        b1 = a1 / n1
        a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
        n2 = np.linalg.norm(a2, axis=-1, keepdims=True)
        if n2.min() > eps:
            b2 = a2 / n2
            return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)
        a2 = d6[..., 3:6]
    fallback1 = np.broadcast_to(np.array([1.0, 0.0, 0.0]), a1.shape)
    b1 = np.where(n1 > eps, a1 / np.maximum(n1, eps), fallback1)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    n2 = np.linalg.norm(a2, axis=-1, keepdims=True)
    # Fallback for the second column: any unit vector orthogonal to b1.
    helper = np.where(np.abs(b1[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    ortho = helper - np.sum(helper * b1, axis=-1, keepdims=True) * b1
    ortho = ortho / np.linalg.norm(ortho, axis=-1, keepdims=True)
    b2 = np.where(n2 > eps, a2 / np.maximum(n2, eps), ortho)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def rot6d_to_matrix_raw(d6: np.ndarray) -> np.ndarray:
    """The reference implementations' conversion: ``[c1, c2, c1 x c2]`` with no Gram-Schmidt.
    Only for reproducing official outputs; a non-orthonormal input gives a non-rotation."""
    d6 = np.asarray(d6)
    c1, c2 = d6[..., :3], d6[..., 3:6]
    return np.stack([c1, c2, np.cross(c1, c2)], axis=-1)


def rot6d_to_matrix_released(d6: np.ndarray) -> np.ndarray:
    """How the released AvatarJLM test reads a predicted 6D: the raw matrix ``[c1, c2, c1 x c2]`` ->
    quaternion by torchgeometry's ``rotation_matrix_to_quaternion`` (four cases on the diagonal; it assumes
    a rotation) -> axis-angle -> the body model's Rodrigues, i.e. the rotation of the normalised quaternion.
    For a proper rotation it is the identity map; for a non-orthonormal 6D it differs from Gram-Schmidt
    (docs/protocol.md, step 4). Where the released square root would be of a negative number (NaN there),
    the root is clamped at zero."""
    r = rot6d_to_matrix_raw(np.asarray(d6, dtype=np.float64))
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    t0, t1 = 1 + r00 - r11 - r22, 1 - r00 + r11 - r22
    t2, t3 = 1 - r00 - r11 + r22, 1 + r00 + r11 + r22
    q0 = np.stack([r21 - r12, t0, r10 + r01, r02 + r20], -1)
    q1 = np.stack([r02 - r20, r10 + r01, t1, r21 + r12], -1)
    q2 = np.stack([r10 - r01, r02 + r20, r21 + r12, t2], -1)
    q3 = np.stack([t3, r21 - r12, r02 - r20, r10 - r01], -1)
    low_z, x_gt_y, x_lt_neg_y = (r22 < 1e-6)[..., None], (r00 > r11)[..., None], (r00 < -r11)[..., None]
    q = np.where(low_z, np.where(x_gt_y, q0, q1), np.where(x_lt_neg_y, q2, q3))
    t = np.where(low_z[..., 0], np.where(x_gt_y[..., 0], t0, t1), np.where(x_lt_neg_y[..., 0], t2, t3))
    q = 0.5 * q / np.sqrt(np.maximum(t, 1e-24))[..., None]
    return quat_to_matrix(q)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    Rf, lead = _flat(np.asarray(R, dtype=np.float64), 2)
    return _rotation().from_matrix(Rf).as_rotvec().reshape(lead + (3,))


def axis_angle_to_matrix(aa: np.ndarray) -> np.ndarray:
    af, lead = _flat(np.asarray(aa, dtype=np.float64), 1)
    return _rotation().from_rotvec(af).as_matrix().reshape(lead + (3, 3))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) scalar-first, w >= 0."""
    Rf, lead = _flat(np.asarray(R, dtype=np.float64), 2)
    q = _rotation().from_matrix(Rf).as_quat(canonical=True, scalar_first=True)
    return q.reshape(lead + (4,))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) scalar-first -> (..., 3, 3); the quaternion is normalised first."""
    qf, lead = _flat(np.asarray(q, dtype=np.float64), 1)
    return _rotation().from_quat(qf, scalar_first=True).as_matrix().reshape(lead + (3, 3))


def euler_to_matrix(angles: np.ndarray, order: str, degrees: bool = True) -> np.ndarray:
    """Intrinsic Euler angles, e.g. ``order="ZYX"`` gives R = Rz(a) Ry(b) Rx(c) (BVH channel order)."""
    af, lead = _flat(np.asarray(angles, dtype=np.float64), 1)
    return _rotation().from_euler(order.upper(), af, degrees=degrees).as_matrix().reshape(lead + (3, 3))


def rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Minimal rotation (3, 3) taking direction ``u`` onto direction ``v`` (both (3,))."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    nu, nv = np.linalg.norm(u), np.linalg.norm(v)
    if nu < 1e-12 or nv < 1e-12:
        return np.eye(3)
    u, v = u / nu, v / nv
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(np.dot(u, v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # 180 degrees about any axis orthogonal to u.
        helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = np.cross(u, helper)
        axis /= np.linalg.norm(axis)
        return _rotation().from_rotvec(np.pi * axis).as_matrix()
    return _rotation().from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def rot_x(deg: float) -> np.ndarray:
    return _rotation().from_euler("x", deg, degrees=True).as_matrix()


def rot_z(deg: float) -> np.ndarray:
    return _rotation().from_euler("z", deg, degrees=True).as_matrix()


#: Y-up (SMPL rest, BVH) to Z-up (AMASS, MuJoCo) world rotation, Rx(+90 deg).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
