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

from dataclasses import dataclass, field

import numpy as np

from jlm_env.rotations import Y_UP_TO_Z_UP

_MIRROR_Z = np.diag([1.0, 1.0, -1.0])  # Unity (left-handed, +Z forward) <-> OpenXR (right-handed, -Z forward)


def _quadratic_form() -> tuple[np.ndarray, np.ndarray]:
    """``R = I + 2 Q`` of a unit quaternion (w, x, y, z), ``Q`` linear in its products: (16, 9) taking
    the flattened outer product ``q q^T`` to ``Q`` flattened, with one product per pair (x y, not also
    y x), so each entry is the textbook two-term sum (``-(y y + z z)``, ``x y - w z``, ...)."""
    w, x, y, z = range(4)
    terms = {  # entry of Q: ((a, b, sign), ...) for the products q_a q_b
        (0, 0): ((y, y, -1), (z, z, -1)),
        (0, 1): ((x, y, 1), (w, z, -1)),
        (0, 2): ((x, z, 1), (w, y, 1)),
        (1, 0): ((x, y, 1), (w, z, 1)),
        (1, 1): ((x, x, -1), (z, z, -1)),
        (1, 2): ((y, z, 1), (w, x, -1)),
        (2, 0): ((x, z, 1), (w, y, -1)),
        (2, 1): ((y, z, 1), (w, x, 1)),
        (2, 2): ((x, x, -1), (y, y, -1)),
    }
    form = np.zeros((16, 9))
    for (i, j), products in terms.items():
        for a, b, sign in products:
            form[4 * a + b, 3 * i + j] = sign
    return form, np.eye(3).ravel()


_QUADRATIC, _IDENTITY = _quadratic_form()


def _unit(q: np.ndarray) -> np.ndarray:
    """(..., n) rows divided by their norms (as ``np.linalg.norm(q, axis=-1)`` computes them)."""
    return q / np.sqrt(np.add.reduce(q * q, axis=-1, keepdims=True))


def _rotations(q: np.ndarray, form: np.ndarray, constant: np.ndarray) -> np.ndarray:
    """(..., 4) scalar-first quaternions (normalised here) -> (..., 3, 3) ``constant + 2 form(q q^T)``: a
    handful of numpy calls for any batch (a live frame converts three)."""
    q = _unit(q)
    products = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
    return (constant + 2 * (products @ form)).reshape(q.shape[:-1] + (3, 3))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) scalar-first quaternions (normalised here) -> (..., 3, 3). Plain numpy: a live frame
    converts a handful of rotations, where ``jlm_env.rotations``' scipy calls cost more than the maths."""
    return _rotations(np.asarray(q, dtype=np.float64), _QUADRATIC, _IDENTITY)


#: Shepperd's method on the entries m00, m01, ..., m22 of flattened matrices, from two gathers: the
#: diagonal, signed for the terms t0 = 1 + m00 + m11 + m22, t1 = 1 + m00 - m11 - m22,
#: t2 = 1 - m00 + m11 - m22 and t3 = 1 - m00 - m11 + m22 (m00 four times, then m11, then m22; a - b is
#: a + (-b) exactly) ...
_DIAGONAL = np.repeat([0, 4, 8], 4)
_DIAGONAL_SIGNS = np.array([1.0, 1, -1, -1, 1, -1, 1, -1, 1, -1, -1, 1])[:, None]
#: ... and the pairs m21 - m12, m02 - m20, m10 - m01, m01 + m10, m02 + m20, m12 + m21 ...
_PAIR_FIRST, _PAIR_SECOND = np.array([7, 2, 3, 1, 2, 5]), np.array([5, 6, 1, 3, 6, 7])
_PAIR_SIGNS = np.array([-1.0, -1, -1, 1, 1, 1])[:, None]
#: ... candidate k (4 q_k times the quaternion) is row k of these indices into (t0..t3, the pairs).
_CANDIDATES = np.array([[0, 4, 5, 6], [4, 1, 7, 8], [5, 7, 2, 9], [6, 8, 9, 3]])


def _entries_to_quat(entries: np.ndarray) -> np.ndarray:
    """(9, n) entries m00, m01, ..., m22 of n rotations -> (4, n) scalar-first quaternions with w >= 0
    (Shepperd's method: each matrix from its largest diagonal combination, so no branch divides by a
    small number). Entries first: each numpy call runs along all the matrices at once."""
    n = entries.shape[1]
    signed = entries.take(_DIAGONAL, 0) * _DIAGONAL_SIGNS
    t = 1 + signed[0:4] + signed[4:8] + signed[8:12]
    pairs = entries.take(_PAIR_FIRST, 0) + entries.take(_PAIR_SECOND, 0) * _PAIR_SIGNS
    terms = np.concatenate([t, pairs]).reshape(-1)
    diagonal = signed[0::4]  # m00, m11, m22
    trace = diagonal[0] + diagonal[1] + diagonal[2]
    best = np.concatenate([trace[None], diagonal]).argmax(0)
    q = terms[_CANDIDATES[best].T * n + np.arange(n)]  # each matrix's best candidate
    q = q / np.sqrt(np.add.reduce(q * q, axis=0))
    return np.where(q[0] < 0, -q, q)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) scalar-first quaternions with w >= 0 (Shepperd's method: each
    matrix from its largest diagonal combination, so no branch divides by a small number)."""
    m = np.asarray(R, dtype=np.float64)
    return _entries_to_quat(m.reshape(-1, 9).T).T.reshape(m.shape[:-2] + (4,))


def _linear_map(f) -> np.ndarray:
    """The (9, 9) matrix T of a linear map of 3x3 matrices, on row-major flattened ones: f(R) = R T."""
    basis = np.eye(9).reshape(9, 3, 3)
    return np.stack([np.asarray(f(e), dtype=np.float64).ravel() for e in basis])


@dataclass(frozen=True)
class Convention:
    """One client coordinate convention (see the module docstring)."""

    name: str
    world: np.ndarray  # (3, 3) W: client world -> our world
    local: np.ndarray  # (3, 3) L: our joint frame -> client device/joint frame
    scalar_last: bool  # wire quaternions [x, y, z, w] (True) or [w, x, y, z]
    summary: str
    # derived in __post_init__: the conversions of a live frame folded into one linear map each
    _wire: np.ndarray = field(init=False, repr=False, compare=False)  # wire -> scalar-first order
    _wire_out: np.ndarray = field(init=False, repr=False, compare=False)  # scalar-first -> wire
    _quat_in: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)
    _root_out: np.ndarray = field(init=False, repr=False, compare=False)
    _local_out: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        order = np.array([3, 0, 1, 2] if self.scalar_last else [0, 1, 2, 3])
        # W (I + 2 Q) L = W L + 2 W Q L: the quadratic form and constant of the rotation in ours
        wl = _linear_map(lambda r: self.world @ r @ self.local)
        object.__setattr__(self, "_wire", order)
        object.__setattr__(self, "_wire_out", np.argsort(order))
        object.__setattr__(self, "_quat_in", (_QUADRATIC @ wl, _IDENTITY @ wl))
        object.__setattr__(self, "_root_out", _linear_map(self.rotation_out))
        object.__setattr__(self, "_local_out", _linear_map(self.local_rotation_out))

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

    def device_rotations_in(self, q: np.ndarray) -> np.ndarray:
        """(..., 4) wire-order quaternions -> joint global rotations (..., 3, 3) in ours:
        ``rotation_in(quat_to_matrix(q))`` as one map (docs/live.md, "Conventions"); the same numbers for
        these conventions, whose W and L only permute and negate."""
        return _rotations(np.asarray(q, dtype=np.float64).take(self._wire, -1), *self._quat_in)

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

    def body_quats_out(self, local: np.ndarray) -> np.ndarray:
        """(B, J, 3, 3) local rotations of bodies, joint 0 the global root orientation, in ours ->
        (B, J, 4) wire quaternions (scalar part >= 0): the root by :meth:`rotation_out`, the others by
        :meth:`local_rotation_out`, each a linear map of the flattened matrices (one product for all)."""
        local = np.asarray(local, dtype=np.float64)
        bodies, joints = local.shape[:2]
        flat = local.reshape(bodies, joints, 9)
        entries = self._local_out.T @ flat.reshape(-1, 9).T  # (9, B J)
        entries[:, ::joints] = self._root_out.T @ flat[:, 0].T
        q = _entries_to_quat(entries)
        return (q.take(self._wire_out, 0) if self.scalar_last else q).T.reshape(bodies, joints, 4)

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
