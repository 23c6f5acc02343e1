"""Coordinate conventions of live clients: how a device pose in a client's frame becomes a tracked joint
in ours, and how a body in ours goes back (docs/live.md, "Conventions"; ours is docs/conventions.md
section 1).

A convention is two fixed matrices and a quaternion order:

* ``world`` (W) maps the client's world coordinates to ours: ``p_ours = W p``;
* ``local`` (L) maps our joint frame (the SMPL rest frame: x to the body's left, y up, z forward) to the
  client's device/joint frame, so that a device's forward and up are the joint's forward and up;
* a rotation (device frame -> client world) becomes the joint's global rotation ``R_ours = W R L``, and
  back ``R = W^T R_ours L^T``; a local joint rotation (parent frame -> child frame, both joint frames)
  goes out as ``L R_local L^T``.

``det(W) det(L) = +1``, so a proper rotation stays one (Unity's left-handed frame has det -1 on both).

* ``openxr``: right-handed, Y up, -Z forward, metres; device frame x right, y up, -z forward;
  quaternions ``[x, y, z, w]`` (as ``XrQuaternionf``);
* ``unity``: left-handed, Y up, +Z forward, metres; device frame x right, y up, +z forward;
  quaternions ``[x, y, z, w]`` (as ``UnityEngine.Quaternion``);
* ``zup``: ours, right-handed, Z up, metres; the SMPL joint frame itself; quaternions ``[w, x, y, z]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jlm_env.rotations import Y_UP_TO_Z_UP

_MIRROR_Z = np.diag([1.0, 1.0, -1.0])  # Unity (left-handed, +Z forward) <-> OpenXR (right-handed, -Z forward)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) scalar-first quaternions (normalised here) -> (..., 3, 3). Plain numpy: a live frame
    converts a handful of rotations, where ``jlm_env.rotations``' scipy calls cost more than the maths."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
    )
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = (
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
    )
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = (
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) scalar-first quaternions with w >= 0 (Shepperd's method: each
    matrix from its largest diagonal combination, so no branch divides by a small number)."""
    m = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    a, b, c = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    d, e, f = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    t0, t1 = 1 + m00 + m11 + m22, 1 + m00 - m11 - m22
    t2, t3 = 1 - m00 + m11 - m22, 1 - m00 - m11 + m22
    # the four candidates (rows) in one array: one stack, not one per row (a server's reply per frame)
    cands = np.stack([t0, a, b, c, a, t1, d, e, b, d, t2, f, c, e, f, t3], -1).reshape(m.shape[:-2] + (4, 4))
    diag = np.stack([m00 + m11 + m22, m00, m11, m22], -1)
    q = np.take_along_axis(cands, np.argmax(diag, axis=-1)[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


@dataclass(frozen=True)
class Convention:
    """One client coordinate convention (see the module docstring)."""

    name: str
    world: np.ndarray  # (3, 3) W: client world -> our world
    local: np.ndarray  # (3, 3) L: our joint frame -> client device/joint frame
    scalar_last: bool  # wire quaternions [x, y, z, w] (True) or [w, x, y, z]
    summary: str

    # ---- wire quaternions <-> matrices (in the client's own frame)

    def quat_to_matrix(self, q: np.ndarray) -> np.ndarray:
        """(..., 4) wire-order quaternions -> (..., 3, 3) matrices, in the client's frame."""
        q = np.asarray(q, dtype=np.float64)
        return quat_to_matrix(q[..., [3, 0, 1, 2]] if self.scalar_last else q)

    def matrix_to_quat(self, R: np.ndarray) -> np.ndarray:
        """(..., 3, 3) -> (..., 4) wire-order quaternions (scalar part >= 0)."""
        q = matrix_to_quat(R)
        return q[..., [1, 2, 3, 0]] if self.scalar_last else q

    # ---- client -> ours (the input direction)

    def position_in(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) client positions -> ours."""
        return np.asarray(p, dtype=np.float64) @ self.world.T

    def rotation_in(self, R: np.ndarray) -> np.ndarray:
        """(..., 3, 3) device rotations (device frame -> client world) -> joint global rotations in ours."""
        return self.world @ np.asarray(R, dtype=np.float64) @ self.local

    def pose_in(self, position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A device pose (position, wire quaternion) -> (joint rotation (3, 3), position (3,)) in ours."""
        return self.rotation_in(self.quat_to_matrix(quat)), self.position_in(position)

    # ---- ours -> client (the output direction)

    def position_out(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) positions in ours -> the client's."""
        return np.asarray(p, dtype=np.float64) @ self.world

    def rotation_out(self, R: np.ndarray) -> np.ndarray:
        """(..., 3, 3) joint global rotations in ours -> client (joint frame -> client world)."""
        return self.world.T @ np.asarray(R, dtype=np.float64) @ self.local.T

    def local_rotation_out(self, R: np.ndarray) -> np.ndarray:
        """(..., 3, 3) local joint rotations (parent joint frame -> joint frame) -> the client's frames."""
        return self.local @ np.asarray(R, dtype=np.float64) @ self.local.T

    def offsets_out(self, offsets: np.ndarray) -> np.ndarray:
        """(J, 3) rest offsets (our joint frame) -> the client's joint frame (to build its rig)."""
        return np.asarray(offsets, dtype=np.float64) @ self.local.T


CONVENTIONS: dict[str, Convention] = {
    "openxr": Convention(
        "openxr",
        world=Y_UP_TO_Z_UP,
        local=np.diag([-1.0, 1.0, -1.0]),
        scalar_last=True,
        summary="OpenXR: right-handed, Y up, -Z forward, metres; quaternions [x, y, z, w]",
    ),
    "unity": Convention(
        "unity",
        world=Y_UP_TO_Z_UP @ _MIRROR_Z,
        local=np.diag([-1.0, 1.0, 1.0]),
        scalar_last=True,
        summary="Unity: left-handed, Y up, +Z forward, metres; quaternions [x, y, z, w]",
    ),
    "zup": Convention(
        "zup",
        world=np.eye(3),
        local=np.eye(3),
        scalar_last=False,
        summary="ours (docs/conventions.md): right-handed, Z up, metres, SMPL joint frames; "
        "quaternions [w, x, y, z]",
    ),
}


def get_convention(name: str) -> Convention:
    """The convention called ``name``, or an error listing the known ones."""
    try:
        return CONVENTIONS[name]
    except KeyError:
        raise ValueError(f"unknown convention {name!r}; known: {', '.join(CONVENTIONS)}") from None
