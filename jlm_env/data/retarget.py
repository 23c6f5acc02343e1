"""Retargeting a source skeleton's motion onto the SMPL 22-joint body (the recipe of shared/data/README.md).

Both BVH and ASF/AMC describe a tree of joints whose rest frames are all identity (world-aligned), so one
:class:`SourceMotion` serves both. Per mapped SMPL joint j, A_j is the minimal rotation taking the SMPL rest
bone (j -> its child) onto the source rest bone (mapped joint -> mapped child); then the SMPL global
rotation is ``G_smpl,j = G_src,m(j) A_j`` and the local one ``G_parent^T G_j``, so every mapped SMPL bone
points exactly where the source bone points. The root translation is the source root position in metres
times the leg-length ratio; the Y-up -> Z-up turn Rx(+90) goes on the root.

Feet (``feet=``): aligning the ankle by its bone alone leaves the SMPL heel box tilted about 19 deg on a
planted CMU foot (its rest frame is world-aligned while the CMU rest legs are splayed 20 deg, and its foot
bone is flatter than SMPL's ankle -> toe line), so the capture sinks into the floor. Under ``"sole"`` (the
default) and ``"shin"``, A_ankle and A_toe instead take the SMPL rest sole (level: normal +Y, the humanoid's
heel and toe boxes are axis-aligned with their bottoms level; heading along the horizontal part of the
ankle -> toe offset) onto the source foot's sole (:func:`source_soles`: normal minus the rest shin, refined
under ``"sole"`` to the floor normal each joint sees on the clip's planted frames; heading along the source
foot bone). The SMPL ankle -> toe line then lies in the plane of the source foot bone and sole normal, at
SMPL's own pitch above the sole rather than the source bone's; every other mapped bone direction stays
exact. ``"bone"`` is the earlier rule (A_ankle the minimal rotation onto the foot bone, A_toe = I), kept
for comparison.
"""

from __future__ import annotations

import codecs
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jlm_env import skeleton_tables
from jlm_env.motion import MotionClip
from jlm_env.rotations import Y_UP_TO_Z_UP, rotation_between
from jlm_env.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, Skeleton, forward_kinematics, local_rotations


class MotionImportError(ValueError):
    """A motion file could not be read; the message names the file and the line, frame or key."""


#: Frame rates a motion file may declare (Hz): outside them the file is refused, not resampled (a rate of
#: 0.001 would otherwise ask for billions of frames).
SOURCE_FPS_RANGE = (1.0, 1000.0)
#: Most frames a clip may have, read or after resampling (2 million: over 9 hours at 60 fps).
MAX_FRAMES = 2_000_000


def check_frame_count(where: str, num_frames: int, what: str = "frame count") -> int:
    """``num_frames``, or a :class:`MotionImportError` when it exceeds :data:`MAX_FRAMES`."""
    if num_frames > MAX_FRAMES:
        raise MotionImportError(f"{where}: {what} {num_frames} exceeds the limit of {MAX_FRAMES} frames")
    return int(num_frames)


def read_text(path: str | Path) -> list[str]:
    """Lines of a text file (UTF-8, else Latin-1; a UTF-8 or UTF-16 byte-order mark is honoured and
    dropped; CRLF/CR/LF all accepted)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise MotionImportError(f"{path}: cannot read ({err.strerror})") from None
    if raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        try:
            return raw.decode("utf-16").splitlines()
        except UnicodeDecodeError as err:
            raise MotionImportError(
                f"{path}: has a UTF-16 byte-order mark but is not UTF-16 ({err})"
            ) from None
    if raw.startswith(codecs.BOM_UTF8):
        raw = raw[len(codecs.BOM_UTF8) :]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.splitlines()


@dataclass
class SourceMotion:
    """A motion on the source skeleton, in source units (not metres) and the source world frame.

    Attributes:
        names: joint names (topological order: ``parents[j] < j``).
        parents: parent index of each joint (-1 for the root).
        offsets: (J, 3) rest offsets from the parent joint; rest orientation of every joint = identity.
        local_rotations: (F, J, 3, 3) rotation of each joint relative to its parent.
        root_translation: (F, 3) root joint position.
        fps: frame rate.
        translations: optional (F, J, 3) per-frame offsets (joints with position channels), else None.
        end_sites: names of joints that are end sites (no rotation of their own).
        unit_scale: metres per source unit.
    """

    names: list[str]
    parents: tuple[int, ...]
    offsets: np.ndarray
    local_rotations: np.ndarray
    root_translation: np.ndarray
    fps: float
    source: str = ""
    translations: np.ndarray | None = None
    end_sites: set[str] = field(default_factory=set)
    unit_scale: float = 1.0
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.local_rotations.shape[0])

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise MotionImportError(
                f"{self.source}: no joint named {name!r} (joints: {', '.join(self.names)})"
            ) from None

    def rest_positions(self) -> np.ndarray:
        """(J, 3) rest joint positions relative to the root (source units)."""
        pos = np.zeros((len(self.names), 3))
        for j, p in enumerate(self.parents):
            if p >= 0:
                pos[j] = pos[p] + self.offsets[j]
        return pos

    def forward_kinematics(self, frames: slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Global joint positions (F, J, 3) (source units) and rotations (F, J, 3, 3)."""
        off = self.offsets if self.translations is None else self.translations[frames]
        return forward_kinematics(
            self.local_rotations[frames], self.root_translation[frames], off, self.parents
        )

    def drop_frames(self, keep: np.ndarray | slice) -> SourceMotion:
        """The motion restricted to frames ``keep`` (a slice or an index/bool array)."""
        return SourceMotion(
            names=self.names,
            parents=self.parents,
            offsets=self.offsets,
            local_rotations=self.local_rotations[keep],
            root_translation=self.root_translation[keep],
            fps=self.fps,
            source=self.source,
            translations=None if self.translations is None else self.translations[keep],
            end_sites=self.end_sites,
            unit_scale=self.unit_scale,
            metadata=dict(self.metadata),
        )


# ---------------------------------------------------------------------------------------- joint maps

#: SMPL joint -> the child whose bone defines its A_j (22/23 are the SMPL hand joints, outside the 22).
PRIMARY_CHILD: dict[int, int] = {
    1: 4,
    2: 5,
    3: 6,
    4: 7,
    5: 8,
    6: 9,
    7: 10,
    8: 11,
    9: 12,
    12: 15,
    13: 16,
    14: 17,
    16: 18,
    17: 19,
    18: 20,
    19: 21,
    20: 22,
    21: 23,
}
#: Names of the two SMPL joints past the 22 that a joint map may use to give the wrist bones' ends.
HAND_NAMES: dict[str, int] = {"L_Hand": 22, "R_Hand": 23}
_ALL_NAMES: tuple[str, ...] = JOINT_NAMES + tuple(HAND_NAMES)


@dataclass(frozen=True)
class JointMap:
    """SMPL joint name -> source joint name. ``L_Hand``/``R_Hand`` name the source joint at the end of
    the wrist bone. SMPL joints left out keep their parent's orientation (local identity).

    Attributes:
        mapping: the map.
        name: what it is for (recorded in clip metadata).
        scale: metres per source unit, or None to use the reader's own unit.
    """

    mapping: dict[str, str]
    name: str = "custom"
    scale: float | None = None

    def __post_init__(self) -> None:
        unknown = [k for k in self.mapping if k not in _ALL_NAMES]
        if unknown:
            raise MotionImportError(
                f"joint map {self.name!r}: unknown SMPL joint name(s) {unknown}; "
                f"expected names from {', '.join(_ALL_NAMES)}"
            )
        if "Pelvis" not in self.mapping:
            raise MotionImportError(f"joint map {self.name!r}: the key 'Pelvis' (the root) is required")

    @classmethod
    def from_json(cls, path: str | Path) -> JointMap:
        """Read ``{"smpl_joint": "source_joint", ...}`` (optionally ``"scale": metres_per_unit``)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise MotionImportError(f"{path}: cannot read the joint map ({err})") from None
        if not isinstance(data, dict):
            raise MotionImportError(f"{path}: a joint map must be a JSON object {{smpl_joint: source_joint}}")
        scale = data.pop("scale", None)
        for k, v in data.items():
            if not isinstance(v, str):
                raise MotionImportError(
                    f"{path}: key {k!r} must map to a source joint name (a string), got {v!r}"
                )
        if scale is not None and not (
            isinstance(scale, (int, float))
            and not isinstance(scale, bool)
            and math.isfinite(scale)
            and scale > 0
        ):
            raise MotionImportError(f"{path}: key 'scale' must be a positive number, got {scale!r}")
        try:
            return cls(dict(data), name=str(path), scale=None if scale is None else float(scale))
        except MotionImportError as err:
            raise MotionImportError(f"{path}: {err}") from None

    def source_index(self, src: SourceMotion) -> dict[int, int]:
        """SMPL joint index (0..23) -> source joint index; unknown source names raise naming the key."""
        out = {}
        for smpl_name, src_name in self.mapping.items():
            if src_name not in src.names:
                raise MotionImportError(
                    f"{src.source}: joint map {self.name!r} key {smpl_name!r} names source joint "
                    f"{src_name!r}, "
                    f"which the file does not have (joints: {', '.join(src.names)})"
                )
            out[_ALL_NAMES.index(smpl_name)] = src.names.index(src_name)
        return out


#: The CMU "cgspeed" BVH skeleton (shared/data/README.md): Spine3 <- Neck (lowerneck), wrist <- FingerBase.
CMU_BVH_MAP = JointMap(
    {
        "Pelvis": "Hips",
        "L_Hip": "LeftUpLeg",
        "R_Hip": "RightUpLeg",
        "Spine1": "LowerBack",
        "L_Knee": "LeftLeg",
        "R_Knee": "RightLeg",
        "Spine2": "Spine",
        "L_Ankle": "LeftFoot",
        "R_Ankle": "RightFoot",
        "Spine3": "Neck",
        "L_Foot": "LeftToeBase",
        "R_Foot": "RightToeBase",
        "Neck": "Neck1",
        "L_Collar": "LeftShoulder",
        "R_Collar": "RightShoulder",
        "Head": "Head",
        "L_Shoulder": "LeftArm",
        "R_Shoulder": "RightArm",
        "L_Elbow": "LeftForeArm",
        "R_Elbow": "RightForeArm",
        "L_Wrist": "LeftFingerBase",
        "R_Wrist": "RightFingerBase",
        "L_Hand": "LeftHandIndex1",
        "R_Hand": "RightHandIndex1",
    },
    name="cmu-bvh",
)


def cmu_asf_map(spine3: str = "lowerneck") -> JointMap:
    """The CMU ASF skeleton map; ``spine3`` is ``"lowerneck"`` (as for the BVH) or ``"thorax"``."""
    if spine3 not in ("lowerneck", "thorax"):
        raise ValueError(f"spine3 must be 'lowerneck' or 'thorax', got {spine3!r}")
    m = {
        "Pelvis": "root",
        "Spine1": "lowerback",
        "Spine2": "upperback",
        "Spine3": spine3,
        "Neck": "upperneck",
        "Head": "head",
    }
    for side in "lr":
        S = side.upper()
        m.update(
            {
                f"{S}_Hip": f"{side}femur",
                f"{S}_Knee": f"{side}tibia",
                f"{S}_Ankle": f"{side}foot",
                f"{S}_Foot": f"{side}toes",
                f"{S}_Collar": f"{side}clavicle",
                f"{S}_Shoulder": f"{side}humerus",
                f"{S}_Elbow": f"{side}radius",
                f"{S}_Wrist": f"{side}hand",
                f"{S}_Hand": f"{side}fingers",
            }
        )
    return JointMap(m, name=f"cmu-asf ({spine3})")


# ------------------------------------------------------------------------------------------ retarget


@dataclass(frozen=True)
class Bone:
    """A retargeted bone: SMPL joint ``joint`` -> ``child`` (22/23 = hands), source ``src_joint`` ->
    ``src_child``.

    ``segments`` counts the source bones of non-zero length between the two source joints. With one, the
    source bone turns rigidly with ``src_joint`` and the SMPL bone copies its direction exactly; with more
    (e.g. ASF upperback + thorax for Spine2 -> Spine3) the direction is exact only at rest."""

    joint: int
    child: int
    src_joint: int
    src_child: int
    segments: int = 1

    @property
    def name(self) -> str:
        return f"{_ALL_NAMES[self.joint]}->{_ALL_NAMES[self.child]}"


def mapped_bones(src: SourceMotion, joint_map: JointMap) -> list[Bone]:
    """The SMPL bones whose direction the retargeting copies from the source."""
    idx = joint_map.source_index(src)
    bones = []
    for j, c in PRIMARY_CHILD.items():
        if j not in idx or c not in idx:
            continue
        k, path = idx[c], []
        while k != idx[j]:
            if k < 0:
                raise MotionImportError(
                    f"{src.source}: joint map {joint_map.name!r}: source joint "
                    f"{src.names[idx[c]]!r} ({_ALL_NAMES[c]}) is not below {src.names[idx[j]]!r} "
                    f"({_ALL_NAMES[j]})"
                )
            path.append(k)
            k = src.parents[k]
        segments = sum(1 for k in path if np.linalg.norm(src.offsets[k]) > 1e-9)
        if segments == 1 and np.linalg.norm(src.offsets[path[-1]]) <= 1e-9:
            segments = 2  # the one bone hangs below an intermediate joint that rotates on its own
        bones.append(Bone(j, c, idx[j], idx[c], segments))
    return bones


def hand_offsets(skeleton: Skeleton) -> np.ndarray | None:
    """(2, 3) SMPL wrist -> hand rest offsets for the mean-shape skeletons, None for other skeletons."""
    tables = {
        "neutral": skeleton_tables.NEUTRAL_OFFSETS,
        "male": skeleton_tables.MALE_OFFSETS,
        "female": skeleton_tables.FEMALE_OFFSETS,
    }
    table = tables.get(skeleton.name)
    if table is None or not np.allclose(np.array(table[:NUM_JOINTS]), skeleton.offsets):
        return None
    return np.array(table[NUM_JOINTS : NUM_JOINTS + 2])


def _leg_length(rest: np.ndarray, pelvis: int, hip: int, knee: int, ankle: int) -> float:
    """Same measure as :meth:`Skeleton.leg_length`: hip drop + thigh + shin."""
    return float(
        abs(rest[hip, 1] - rest[pelvis, 1])
        + np.linalg.norm(rest[knee] - rest[hip])
        + np.linalg.norm(rest[ankle] - rest[knee])
    )


UP_AXES: dict[str, np.ndarray] = {"y": Y_UP_TO_Z_UP, "z": np.eye(3)}

#: How :func:`retarget` aligns ankles and toes (module docstring): ``"sole"`` (default), ``"shin"`` (the
#: sole by the rest rule only) or ``"bone"`` (the ankle -> toe bone only, as before soles).
FOOT_MODES: tuple[str, ...] = ("sole", "shin", "bone")
#: (ankle, knee, toe) SMPL joints of the left and right foot.
FEET: tuple[tuple[int, int, int], ...] = ((7, 4, 10), (8, 5, 11))
#: The sole normal of the SMPL rest template (rest frame, Y up): its feet stand flat.
REST_UP = np.array([0.0, 1.0, 0.0])


def sole_frame(normal: np.ndarray, forward: np.ndarray) -> np.ndarray | None:
    """(3, 3) rotation whose columns are a sole's forward, normal and lateral (forward x normal) axes:
    ``forward`` made perpendicular to ``normal``. None when the two are (nearly) parallel."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    f = np.asarray(forward, dtype=np.float64)
    f = f - np.dot(f, n) * n
    if np.linalg.norm(f) < 1e-6 * max(np.linalg.norm(forward), 1e-12):
        return None
    f = f / np.linalg.norm(f)
    return np.stack([f, n, np.cross(f, n)], axis=1)


#: Planted frames (the fit of ``feet="sole"``). A toe is planted when it moves less than 5 mm per 60 fps
#: frame (0.3 m/s) within 3 cm of the clip's floor (the 5th percentile of still toe heights); an ankle when
#: its toe is planted and the ankle, too, is still, within 8 cm of the floor. The floor normal a joint sees
#: on its planted frames must lie within 20 deg of the rule it refines; the fit needs 30 such frames
#: (0.5 s, counted at 60 fps) and takes their median.
PLANTED_STILL = 0.005
PLANTED_TOE_HEIGHT = 0.03
PLANTED_ANKLE_HEIGHT = 0.08
PLANTED_MAX_ANGLE = 20.0
PLANTED_MIN_FRAMES = 30


@dataclass(frozen=True)
class Sole:
    """The sole under one source foot joint, in the source rest frame (where every joint frame is the
    identity, so these are also its directions in that joint's own frame).

    Attributes:
        joint: the SMPL joint it aligns: an ankle (7, 8; the heel box) or a toe (10, 11; the toe box).
        toe: the SMPL toe joint of that foot (its ankle -> toe line gives both soles their heading).
        normal: unit sole normal.
        forward: the source foot bone (ankle -> toe) direction made perpendicular to ``normal``.
        rule: where ``normal`` came from: ``"planted"`` (fitted to the floor normal the joint sees on the
            clip's planted frames), ``"shin"`` (minus the rest shin direction), ``"up"`` (+Y: no knee in
            the map) or, for a toe, ``"ankle"`` (its ankle's normal).
        frames: the planted frames of the fit (0 unless ``rule == "planted"``).
    """

    joint: int
    toe: int
    normal: np.ndarray
    forward: np.ndarray
    rule: str
    frames: int = 0


def planted_normals(src: SourceMotion, joint_map: JointMap, up: str = "y") -> dict[int, np.ndarray]:
    """SMPL ankle or toe joint -> (n, 3): on each of its planted frames (:data:`PLANTED_STILL` and the
    limits beside it), the source world's up axis seen in the mapped source joint's frame: the floor
    normal in the foot's own coordinates."""
    idx = joint_map.source_index(src)
    unit = joint_map.scale if joint_map.scale is not None else src.unit_scale
    feet = [(ankle, toe) for ankle, _, toe in FEET if ankle in idx and toe in idx]
    if not feet or src.num_frames < 2:
        return {}
    pos, glob = src.forward_kinematics()
    world_up = UP_AXES[up].T @ np.array([0.0, 0.0, 1.0])
    height = pos @ world_up * unit  # (F, J) metres
    step = np.linalg.norm(np.diff(pos, axis=0), axis=-1) * unit * (src.fps / 60.0)
    still = np.concatenate([step[:1], step]) < PLANTED_STILL
    toe_heights = np.concatenate([height[still[:, idx[t]], idx[t]] for _, t in feet])
    if toe_heights.size == 0:
        return {}
    floor = np.percentile(toe_heights, 5)
    out = {}
    for ankle, toe in feet:
        a, t = idx[ankle], idx[toe]
        toe_planted = still[:, t] & (height[:, t] - floor < PLANTED_TOE_HEIGHT)
        planted = {
            toe: toe_planted,
            ankle: toe_planted & still[:, a] & (height[:, a] - floor < PLANTED_ANKLE_HEIGHT),
        }
        for j, mask in planted.items():
            out[j] = np.einsum("nji,j->ni", glob[mask, idx[j]], world_up)  # G^T up
    return out


def _fit_normal(normals: np.ndarray, prior: np.ndarray, fps: float) -> tuple[np.ndarray, int] | None:
    """(median of the planted normals within :data:`PLANTED_MAX_ANGLE` of ``prior``, renormalised; their
    number), or None with fewer than :data:`PLANTED_MIN_FRAMES` (counted at 60 fps)."""
    near = normals[normals @ prior > np.cos(np.radians(PLANTED_MAX_ANGLE))]
    if len(near) * 60.0 / fps < PLANTED_MIN_FRAMES:
        return None
    n = np.median(near, axis=0)
    return n / np.linalg.norm(n), len(near)


def source_soles(src: SourceMotion, joint_map: JointMap, up: str = "y", fit: bool = True) -> list[Sole]:
    """The soles under the ankle and toe of each source foot whose ankle and toe are both mapped.

    A sole needs a second direction besides the foot bone, and the source joint frames do not give it:
    they are all world-aligned at rest, while the CMU rest pose (BVH and ASF alike) stands on legs splayed
    20 deg outwards, the foot turned along with the shin (in the ASF, the ankle's ``axis`` is turned by the
    same 20 deg; the BVH keeps no axis). On the planted feet of the 98 CMU BVH trials and the two ASF/AMC
    trials, the floor normal seen in the ankle frame lies 4 to 10 deg (median per subject and foot) from
    minus the rest shin, and 14 to 30 deg from the rest up axis that a bone-only alignment leaves as the
    SMPL sole normal. The rest rule is therefore: the sole is perpendicular to the rest shin (+Y without a
    mapped knee), and the toe's sole is its ankle's. With ``fit``, each normal is refined to the median
    floor normal that joint sees on the clip's planted frames (:func:`planted_normals`), where enough of
    them lie within :data:`PLANTED_MAX_ANGLE` of the rule: over the CMU trials this moves an ankle's normal
    by 5 deg (median; 3.5 to 10 for 80 % of the fitted feet) and a toe's by 9 (3 to 17), the per-subject
    spread of the marker-derived foot frames and the toes' bend while planted."""
    idx = joint_map.source_index(src)
    rest = src.rest_positions()
    seen = planted_normals(src, joint_map, up) if fit else {}
    out = []
    for ankle, knee, toe in FEET:
        if ankle not in idx or toe not in idx:
            continue
        foot = rest[idx[toe]] - rest[idx[ankle]]
        normal, rule = REST_UP, "up"
        if knee in idx:
            shin = rest[idx[ankle]] - rest[idx[knee]]
            if np.linalg.norm(shin) > 1e-9:
                normal, rule = -shin / np.linalg.norm(shin), "shin"
        for j in (ankle, toe):
            fitted = _fit_normal(seen[j], normal, src.fps) if j in seen else None
            n, r, frames = (fitted[0], "planted", fitted[1]) if fitted else (normal, rule, 0)
            frame = sole_frame(n, foot)
            if frame is None:
                raise MotionImportError(
                    f"{src.source}: joint map {joint_map.name!r}: the foot bone of {_ALL_NAMES[ankle]} "
                    f"({src.names[idx[ankle]]!r} -> {src.names[idx[toe]]!r}) is parallel to the "
                    f"{_ALL_NAMES[j]} sole normal ({r}); retarget with feet='bone'"
                )
            out.append(Sole(j, toe, frame[:, 1], frame[:, 0], r, frames))
            normal, rule = frame[:, 1], "ankle"  # the toe's rule: its ankle's sole
    return out


def smpl_sole(skeleton: Skeleton, toe: int) -> np.ndarray:
    """(3, 3) sole frame (columns forward, normal, lateral) of an SMPL foot in its rest pose: level (normal
    +Y; heel and toe alike), heading along the horizontal part of the ankle -> ``toe`` offset."""
    frame = sole_frame(REST_UP, skeleton.offsets[toe])
    if frame is None:
        raise ValueError(f"skeleton {skeleton.name!r}: the ankle -> {JOINT_NAMES[toe]} offset is vertical")
    return frame


def sole_alignments(soles: list[Sole], skeleton: Skeleton) -> dict[int, np.ndarray]:
    """A_j of the ankle and toe joints under ``feet="sole"``/``"shin"``: the rotation taking the SMPL rest
    sole frame (:func:`smpl_sole`) onto the source sole's (forward, normal, lateral)."""
    out = {}
    for sole in soles:
        theirs = np.stack([sole.forward, sole.normal, np.cross(sole.forward, sole.normal)], axis=1)
        out[sole.joint] = theirs @ smpl_sole(skeleton, sole.toe).T
    return out


def retarget(
    src: SourceMotion,
    joint_map: JointMap,
    skeleton: Skeleton | None = None,
    *,
    up: str = "y",
    scale_legs: bool = True,
    feet: str = "sole",
    clip_id: str = "",
    metadata: dict[str, Any] | None = None,
) -> MotionClip:
    """Retarget ``src`` onto ``skeleton`` (default neutral SMPL) by ``joint_map``; see the module docstring.

    Args:
        up: the source world's up axis ('y': turned to Z-up by Rx(+90); 'z': already Z-up).
        scale_legs: multiply the root translation by SMPL leg length / source leg length.
        feet: how ankles and toes are aligned (module docstring): 'sole' (the SMPL soles lie as the
            source soles do, fitted to the clip's planted frames), 'shin' (the same with the rest rule only:
            sole perpendicular to the rest shin) or 'bone' (the ankle -> toe direction copied exactly, the
            toe's A = I: the behaviour before soles).
    """
    skeleton = skeleton or Skeleton.smpl("neutral")
    if up not in UP_AXES:
        raise ValueError(f"up must be one of {sorted(UP_AXES)}, got {up!r}")
    if feet not in FOOT_MODES:
        raise ValueError(f"feet must be one of {FOOT_MODES}, got {feet!r}")
    if src.num_frames == 0:
        raise MotionImportError(f"{src.source}: the motion has no frames")
    idx = joint_map.source_index(src)
    unit = joint_map.scale if joint_map.scale is not None else src.unit_scale
    if not (math.isfinite(unit) and unit > 0):
        raise MotionImportError(
            f"{src.source}: the unit scale must be a positive number of metres, got {unit!r}"
        )
    rest = src.rest_positions() * unit
    hands = hand_offsets(skeleton)
    smpl_bone = {
        c: (skeleton.offsets[c] if c < NUM_JOINTS else (hands[c - NUM_JOINTS] if hands is not None else None))
        for c in PRIMARY_CHILD.values()
    }

    A = {j: np.eye(3) for j in idx if j < NUM_JOINTS}
    for bone in mapped_bones(src, joint_map):
        target = smpl_bone[bone.child]
        if target is not None:
            A[bone.joint] = rotation_between(target, rest[bone.src_child] - rest[bone.src_joint])
    soles = source_soles(src, joint_map, up, fit=feet == "sole") if feet != "bone" else []
    A.update(sole_alignments(soles, skeleton))

    src_pos, src_glob = src.forward_kinematics()
    turn = UP_AXES[up]
    glob = np.empty((src.num_frames, NUM_JOINTS, 3, 3))
    for j in range(NUM_JOINTS):
        if j in idx:
            glob[:, j] = turn @ src_glob[:, idx[j]] @ A[j]
        else:  # unmapped: rigidly follows its parent
            glob[:, j] = glob[:, PARENTS[j]] if j > 0 else turn
    s = 1.0
    legs = [idx.get(k) for k in (0, 1, 4, 7)]
    if scale_legs and None not in legs:
        s = skeleton.leg_length() / _leg_length(rest, *legs)  # type: ignore[arg-type]
    root = (src_pos[:, idx[0]] * (unit * s)) @ turn.T
    meta = {
        "skeleton": skeleton.name,
        "joint_map": joint_map.name,
        "retarget_scale": s,
        "feet": feet,
        **({"sole_rules": {JOINT_NAMES[s.joint]: s.rule for s in soles}} if soles else {}),
        "unit_scale": unit,
        "source_fps": src.fps,
        **src.metadata,
        **(metadata or {}),
    }
    return MotionClip(
        src.fps,
        root,
        local_rotations(glob),
        skeleton.offsets,
        clip_id=clip_id,
        source=src.source,
        metadata=meta,
    )


def bone_direction_errors(
    src: SourceMotion, clip: MotionClip, joint_map: JointMap, up: str = "y"
) -> dict[str, float]:
    """Largest angle (degrees, over frames) between each mapped SMPL bone of ``clip`` and its source bone.

    ``clip`` must be the un-resampled output of :func:`retarget` for ``src``. Under ``feet="sole"`` the
    ankle -> toe bones keep SMPL's pitch above the sole instead (see :func:`sole_errors`); every other
    bone is exact."""
    if clip.num_frames != src.num_frames:
        raise ValueError(f"{src.source}: clip has {clip.num_frames} frames, source {src.num_frames}")
    hands = hand_offsets(clip.skeleton)
    src_pos, _ = src.forward_kinematics()
    pos, glob = clip.joint_positions, clip.global_rotations
    turn = UP_AXES[up]
    out = {}
    for b in mapped_bones(src, joint_map):
        if b.child < NUM_JOINTS:
            ours = pos[:, b.child] - pos[:, b.joint]
        elif hands is not None:
            ours = glob[:, b.joint] @ hands[b.child - NUM_JOINTS]
        else:
            continue
        theirs = (src_pos[:, b.src_child] - src_pos[:, b.src_joint]) @ turn.T
        ours = ours / np.linalg.norm(ours, axis=-1, keepdims=True)
        theirs = theirs / np.linalg.norm(theirs, axis=-1, keepdims=True)
        cross = np.linalg.norm(np.cross(ours, theirs), axis=-1)
        angle = np.degrees(np.arctan2(cross, np.sum(ours * theirs, axis=-1)))
        out[b.name] = float(angle.max())
    return out


def sole_errors(
    src: SourceMotion, clip: MotionClip, joint_map: JointMap, up: str = "y", fit: bool | None = None
) -> dict[str, tuple[float, float]]:
    """Largest angles (degrees, over frames) between each SMPL foot joint's sole and the source sole:
    ``{"L_Ankle": (normal, heading), ...}`` for the ankles and toes. The SMPL sole is the rest sole
    (:func:`smpl_sole`) turned by the joint's global rotation; the source sole is :func:`source_soles`'
    (fitted unless ``fit`` is False; default: as ``clip`` was made, i.e. not for ``feet="shin"``) turned by
    the mapped source joint's. Zero under ``feet="sole"`` and ``"shin"`` (``clip`` the un-resampled output
    of :func:`retarget` for ``src``); 12 to 19 deg on CMU feet under ``"bone"``."""
    if clip.num_frames != src.num_frames:
        raise ValueError(f"{src.source}: clip has {clip.num_frames} frames, source {src.num_frames}")
    idx = joint_map.source_index(src)
    _, src_glob = src.forward_kinematics()
    glob = clip.global_rotations
    turn = UP_AXES[up]

    def angle(u: np.ndarray, v: np.ndarray) -> float:
        cross = np.linalg.norm(np.cross(u, v), axis=-1)
        return float(np.degrees(np.arctan2(cross, np.sum(u * v, axis=-1))).max())

    out = {}
    if fit is None:
        fit = clip.metadata.get("feet", "sole") != "shin"
    for sole in source_soles(src, joint_map, up, fit=fit):
        ours = glob[:, sole.joint] @ smpl_sole(clip.skeleton, sole.toe)
        theirs = turn @ src_glob[:, idx[sole.joint]]
        out[JOINT_NAMES[sole.joint]] = (
            angle(ours[..., 1], theirs @ sole.normal),
            angle(ours[..., 0], theirs @ sole.forward),
        )
    return out
