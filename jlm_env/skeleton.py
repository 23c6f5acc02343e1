"""The SMPL 22-joint body: names, tree, joint groups, rest offsets and batched forward kinematics.

Frames: rest offsets are in the SMPL rest frame (Y-up, x left, z forward); a clip's world is Z-up and the
Y-up -> Z-up turn lives in the root rotation, as in AMASS. Forward kinematics is one matrix product per
joint over all frames at once (no Python loop over frames); its torch twin is ``policies.geometry``.
"""

from __future__ import annotations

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
    return np.ascontiguousarray(np.moveaxis(x, axis, 0))


def _global_joint_major(loc: np.ndarray, parents: tuple[int, ...]) -> np.ndarray:
    glob = np.empty_like(loc)
    glob[0] = loc[0]
    for j in range(1, loc.shape[0]):
        glob[j] = glob[parents[j]] @ loc[j]  # (out= takes a slow non-BLAS path)
    return glob


def global_rotations(local: np.ndarray, parents: tuple[int, ...] = PARENTS) -> np.ndarray:
    """(..., J, 3, 3) local rotations -> global rotations along the tree."""
    glob = _global_joint_major(_joint_major(np.asarray(local), -3), parents)
    return np.ascontiguousarray(np.moveaxis(glob, 0, -3))


def local_rotations(glob: np.ndarray, parents: tuple[int, ...] = PARENTS) -> np.ndarray:
    """Inverse of :func:`global_rotations`: local = G_parent^T G_j."""
    g = _joint_major(np.asarray(glob), -3)
    loc = np.empty_like(g)
    loc[0] = g[0]
    for j in range(1, g.shape[0]):
        loc[j] = np.swapaxes(g[parents[j]], -1, -2) @ g[j]
    return np.ascontiguousarray(np.moveaxis(loc, 0, -3))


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
    per_frame = offsets.ndim > 2
    off = _joint_major(offsets, -2) if per_frame else offsets
    pos = np.empty((local.shape[-3],) + local.shape[:-3] + (3,), dtype=local.dtype)
    pos[0] = 0.0 if root_translation is None else root_translation
    for j in range(1, local.shape[-3]):
        p = parents[j]
        step = (glob[p] @ off[j][..., None])[..., 0] if per_frame else glob[p] @ off[j]
        pos[j] = pos[p] + step
    # Views back to frame-major order (a copy of the rotations would cost more than the FK itself).
    return np.moveaxis(pos, 0, -2), np.moveaxis(glob, 0, -3)
