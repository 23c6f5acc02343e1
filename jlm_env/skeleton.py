"""The SMPL 22-joint body: names, tree, joint groups, rest offsets and batched forward kinematics.

Frames: rest offsets are in the SMPL rest frame (Y-up, x left, z forward); a clip's world is Z-up and the
Y-up -> Z-up turn lives in the root rotation, as in AMASS. Forward kinematics is one matrix product per
run of the tree (joints whose parents all come before them: 7 runs of SMPL's 21) over all frames at once
(no Python loop over frames); its torch twin is ``policies.geometry``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from jlm_env import skeleton_tables

NUM_JOINTS = 22

JOINT_NAMES: tuple[str, ...] = (
    "Pelvis",
    "L_Hip",
    "R_Hip",
    "Spine1",
    "L_Knee",
    "R_Knee",
    "Spine2",
    "L_Ankle",
    "R_Ankle",
    "Spine3",
    "L_Foot",
    "R_Foot",
    "Neck",
    "L_Collar",
    "R_Collar",
    "Head",
    "L_Shoulder",
    "R_Shoulder",
    "L_Elbow",
    "R_Elbow",
    "L_Wrist",
    "R_Wrist",
)
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)

# Joint groups (docs/conventions.md sections 1 and 6).
HEAD, LEFT_WRIST, RIGHT_WRIST = 15, 20, 21
TRACKED: tuple[int, ...] = (HEAD, LEFT_WRIST, RIGHT_WRIST)
HANDS: tuple[int, ...] = (LEFT_WRIST, RIGHT_WRIST)
TOES: tuple[int, ...] = (10, 11)
JLM_UPPER: tuple[int, ...] = (0, 3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)
JLM_LOWER: tuple[int, ...] = (1, 2, 4, 5, 7, 8, 10, 11)
AGROL_UPPER: tuple[int, ...] = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)
AGROL_LOWER: tuple[int, ...] = (0, 1, 2, 4, 5, 7, 8, 10, 11)
ROOT: tuple[int, ...] = (0,)

#: Left/right partner of every joint (itself for the spine), for mirroring.
MIRROR: tuple[int, ...] = tuple(
    JOINT_NAMES.index(n.replace("L_", "#").replace("R_", "L_").replace("#", "R_")) for n in JOINT_NAMES
)

GENDERS = ("neutral", "male", "female")


def children(parents: tuple[int, ...] = PARENTS) -> list[list[int]]:
    """Children of each joint."""
    out: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            out[p].append(j)
    return out


@dataclass(frozen=True)
class Skeleton:
    """Rest offsets of one body: ``offsets[j]`` is joint j's rest position relative to its parent
    (metres, SMPL rest frame); ``offsets[0]`` is the pelvis rest position (informational: a clip's
    root translation is the pelvis position itself)."""

    offsets: np.ndarray  # (22, 3)
    name: str = "neutral"
    parents: tuple[int, ...] = field(default=PARENTS)

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, dtype=np.float64)
        if off.shape != (NUM_JOINTS, 3) or not np.all(np.isfinite(off)):
            raise ValueError(f"skeleton {self.name!r}: offsets must be finite (22, 3), got {off.shape}")
        object.__setattr__(self, "offsets", off)

    @classmethod
    def smpl(cls, gender: str = "neutral") -> Skeleton:
        """Mean-shape SMPL skeleton of a gender ('neutral', 'male', 'female')."""
        table = {
            "neutral": skeleton_tables.NEUTRAL_OFFSETS,
            "male": skeleton_tables.MALE_OFFSETS,
            "female": skeleton_tables.FEMALE_OFFSETS,
        }
        if gender not in table:
            raise ValueError(f"unknown gender {gender!r}; expected one of {GENDERS}")
        return cls(np.array(table[gender][:NUM_JOINTS]), name=gender)

    def rest_positions(self) -> np.ndarray:
        """(22, 3) rest joint positions relative to the pelvis (SMPL rest frame)."""
        pos = np.zeros((NUM_JOINTS, 3))
        for j in range(1, NUM_JOINTS):
            pos[j] = pos[self.parents[j]] + self.offsets[j]
        return pos

    def leg_length(self) -> float:
        """Hip-to-ankle length plus the hip offset's vertical part (metres), for retarget scaling."""
        o = self.offsets
        return float(abs(o[1, 1]) + np.linalg.norm(o[4]) + np.linalg.norm(o[7]))

    def bone_lengths(self) -> np.ndarray:
        """(22,) distance from each joint to its parent (0 for the root)."""
        lengths = np.linalg.norm(self.offsets, axis=-1)
        lengths[0] = 0.0
        return lengths


# ------------------------------------------------------------------------------------------ kinematics


def _joint_major(x: np.ndarray, axis: int) -> np.ndarray:
    """Joint axis first and contiguous: per-joint slices are then contiguous, which makes numpy's
    stacked 3x3 products about 10x faster than on strided slices."""
    return np.ascontiguousarray(_move(x, axis % x.ndim, 0))


def _move(x: np.ndarray, source: int, dest: int) -> np.ndarray:
    """``np.moveaxis`` for non-negative axes, as one transpose (moveaxis costs several us per call, which
    a live server's forward kinematics of a frame or four notices)."""
    order = [i for i in range(x.ndim) if i != source]
    order.insert(dest, source)
    return x.transpose(order)


@functools.lru_cache(maxsize=16)
def tree_levels(parents: tuple[int, ...]) -> tuple[tuple[int, int, np.ndarray, bool], ...]:
    """The joints in runs ``start:stop`` whose parents all come before ``start`` (the SMPL tree: 7 runs of
    its 21 joints), each with its joints' parents and whether it holds a parent of a later joint: forward
    kinematics then takes one product per run instead of one per joint. Joints must come after their
    parents (as in SMPL)."""
    if any(not 0 <= p < j for j, p in enumerate(parents) if j > 0):
        raise ValueError(f"tree_levels: every joint must come after its parent, got parents {parents}")
    runs, start = [], 1
    for j in range(2, len(parents) + 1):
        if j == len(parents) or parents[j] >= start:
            holds_parent = any(start <= p < j for p in parents)
            runs.append((start, j, _frozen(parents[start:j]), holds_parent))
            start = j
    return tuple(runs)


@functools.lru_cache(maxsize=16)
def _parent_index(parents: tuple[int, ...]) -> np.ndarray:
    """The parents of joints 1.. as an index array."""
    return _frozen(parents[1:])


def _frozen(values: tuple[int, ...]) -> np.ndarray:
    """A read-only index array (the cached ones are shared by every caller)."""
    out = np.array(values, dtype=np.intp)
    out.setflags(write=False)
    return out


def _global_joint_major(loc: np.ndarray, parents: tuple[int, ...], leaves: bool = True) -> np.ndarray:
    """(J, ..., 3, 3) joint-major local rotations -> global ones, a run of the tree at a time (the runs
    that hold no parent only when ``leaves``)."""
    glob = np.empty_like(loc)
    glob[0] = loc[0]
    for start, stop, run_parents, holds_parent in tree_levels(tuple(parents)):
        if leaves or holds_parent:
            glob[start:stop] = glob.take(run_parents, axis=0) @ loc[start:stop]
    return glob


def joint_positions(local: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...] = PARENTS) -> np.ndarray:
    """(..., J, 3, 3) local rotations and (J, 3) rest offsets -> joint positions (..., J, 3), pelvis at the
    origin: :func:`forward_kinematics` without the global rotations (the leaves' then need no product),
    for a caller that needs only positions (the live server's bodies)."""
    local = np.asarray(local)
    glob = _global_joint_major(_joint_major(local, -3), parents, leaves=False)
    pos = _positions(glob, np.asarray(offsets, dtype=local.dtype), parents, None)
    return _move(pos, 0, pos.ndim - 2)


def _positions(
    glob: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...], root: np.ndarray | None
) -> np.ndarray:
    """Joint-major positions from joint-major global rotations, offsets ((J, 3), or joint-major (J, ...,
    3)) and the root's position (None: the origin): each joint is its parent's position plus its offset
    turned by the parent's rotation, one run of the tree at a time."""
    if offsets.ndim == 2:  # one offset per joint, for every frame
        offsets = offsets.reshape(offsets.shape[:1] + (1,) * (glob.ndim - 3) + offsets.shape[1:])
    parents = tuple(parents)  # (a list will do; the runs are cached by the tree)
    steps = (glob.take(_parent_index(parents), axis=0) @ offsets[1:, ..., None])[..., 0]
    pos = np.empty(glob.shape[:-1], dtype=glob.dtype)
    pos[0] = 0.0 if root is None else root
    for start, stop, run_parents, _ in tree_levels(parents):
        pos[start:stop] = pos.take(run_parents, axis=0) + steps[start - 1 : stop - 1]
    return pos


def global_rotations(local: np.ndarray, parents: tuple[int, ...] = PARENTS) -> np.ndarray:
    """(..., J, 3, 3) local rotations -> global rotations along the tree."""
    glob = _global_joint_major(_joint_major(np.asarray(local), -3), parents)
    return np.ascontiguousarray(_move(glob, 0, glob.ndim - 3))


def local_rotations(glob: np.ndarray, parents: tuple[int, ...] = PARENTS) -> np.ndarray:
    """Inverse of :func:`global_rotations`: local = G_parent^T G_j."""
    g = _joint_major(np.asarray(glob), -3)
    loc = np.empty_like(g)
    loc[0] = g[0]
    for j in range(1, g.shape[0]):
        loc[j] = np.swapaxes(g[parents[j]], -1, -2) @ g[j]
    return np.ascontiguousarray(_move(loc, 0, loc.ndim - 3))


def forward_kinematics(
    local: np.ndarray,
    root_translation: np.ndarray | None,
    offsets: np.ndarray,
    parents: tuple[int, ...] = PARENTS,
) -> tuple[np.ndarray, np.ndarray]:
    """Batched FK.

    Args:
        local: (..., J, 3, 3) local rotations (joint 0 = global root orientation).
        root_translation: (..., 3) pelvis world position, or None for a pelvis at the origin.
        offsets: (J, 3) or (..., J, 3) rest offsets.
    Returns:
        (positions (..., J, 3), global rotations (..., J, 3, 3)).
    """
    local = np.asarray(local)
    offsets = np.asarray(offsets, dtype=local.dtype)
    glob = _global_joint_major(_joint_major(local, -3), parents)
    pos = _positions(
        glob, _joint_major(offsets, -2) if offsets.ndim > 2 else offsets, parents, root_translation
    )
    # Views back to frame-major order (a copy of the rotations would cost more than the FK itself).
    return _move(pos, 0, pos.ndim - 2), _move(glob, 0, glob.ndim - 3)
