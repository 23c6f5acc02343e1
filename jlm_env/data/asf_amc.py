"""Acclaim ASF skeletons and AMC motions (CMU and HDM05 style), and their import onto SMPL-22.

dm_control has an AMC reader (``dm_control.suite.utils.parse_amc``), but it converts straight to its own
CMU humanoid's joints and reads no ASF, so this module parses both files itself.

Acclaim semantics (as in CMU's own viewer): every bone's rest frame is world-aligned; a bone with ``axis``
C and dof angles M has the world rotation ``G = G_parent C M C^-1``, and it ends at
``start + length * G @ direction``. ``dof rx ry rz`` lists the AMC values and applies them in that order
(M = Rz Ry Rx); ``axis a b c XYZ`` (angles about X, Y, Z, applied in the
listed order) likewise gives C = Rz(c) Ry(b) Rx(a). A bone "joint" here is the bone's
start, which is its parent's end (the BVH convention), so the same retargeting serves both formats.
Units: lengths in ``1 / units.length`` inches (CMU: 0.45, so metres = value x 0.056444); angles per
``units.angle`` (an AMC ``:RADIANS``/``:DEGREES`` line wins).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from jlm_env.data.importers import ImportOptions, register_importer
from jlm_env.data.retarget import (
    SOURCE_FPS_RANGE,
    JointMap,
    MotionImportError,
    SourceMotion,
    cmu_asf_map,
    read_text,
    retarget,
)
from jlm_env.motion import MotionClip
from jlm_env.skeleton import Skeleton

INCH = 0.0254
_ROT_DOFS = ("rx", "ry", "rz")
_ALL_DOFS = ("rx", "ry", "rz", "tx", "ty", "tz", "l")


@dataclass
class AsfBone:
    """One ASF bone (directions and axes in the world-aligned rest frame)."""

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray  # (3,) angles
    axis_order: str  # e.g. "XYZ"
    dof: list[str] = field(default_factory=list)
    limits: list[tuple[float, float]] = field(default_factory=list)
    line: int = 0


@dataclass
class AsfSkeleton:
    """A parsed ASF file."""

    path: Path
    name: str
    length_unit: float  # ':units length' (CMU 0.45)
    angle_unit: str  # 'deg' or 'rad'
    root_order: list[str]  # AMC value order of the root, e.g. ['tx', 'ty', 'tz', 'rx', 'ry', 'rz']
    root_axis: str  # rotation order of the root, e.g. 'XYZ'
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: dict[str, AsfBone]
    children: dict[str, list[str]]

    @property
    def metres_per_unit(self) -> float:
        return INCH / self.length_unit

    def order(self) -> list[str]:
        """Bone names in tree (parents first) order, root first; a :class:`MotionImportError` naming the
        bone when ``children`` is not a tree (:func:`read_asf` refuses those; this guards hand-built ones)."""
        out, todo, seen = [], ["root"], {"root"}
        while todo:
            name = todo.pop(0)
            out.append(name)
            for kid in self.children.get(name, []):
                if kid in seen:
                    raise MotionImportError(
                        f"{self.path}: bone {kid!r} is reached twice in :hierarchy (a cycle or two parents)"
                    )
                seen.add(kid)
                todo.append(kid)
        return out


def _floats(path: Path, lineno: int, parts: list[str], what: str) -> np.ndarray:
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise MotionImportError(f"{path}: line {lineno}: non-numeric {what}: {' '.join(parts)!r}") from None
    if not np.isfinite(values).all():
        raise MotionImportError(f"{path}: line {lineno}: {what} is not finite")
    return values


def _check_links(
    path: Path, line: int, parent: str, kids: list[str], parent_of: dict[str, tuple[str, int]]
) -> None:
    """Refuse a :hierarchy line ``parent kid ...`` that would not leave a tree: a loop back to one of the
    parent's ancestors (or the parent itself), the root as a child, a bone given a second parent or listed
    twice. ``parent_of`` holds the links so far (a tree: each bone one parent, no loop)."""
    where = f"{path}: line {line}: :hierarchy"
    if "root" in kids:
        raise MotionImportError(f"{where} makes 'root' a child of {parent!r} (the root has no parent)")
    chain = [parent]  # parent, its parent, ... up to the root (ends: the links so far form a tree)
    while chain[-1] in parent_of:
        chain.append(parent_of[chain[-1]][0])
    for kid in kids:
        if kid in chain:
            loop = " -> ".join([*reversed(chain[: chain.index(kid) + 1]), kid])
            raise MotionImportError(f"{where} makes a cycle: {loop}")
    seen: set[str] = set()
    for kid in kids:
        if kid in parent_of or kid in seen:
            first, first_line = parent_of.get(kid, (parent, line))
            what = "lists it twice" if first == parent else f"gives it a second parent {parent!r}"
            raise MotionImportError(
                f"{where}: bone {kid!r} already has parent {first!r} (line {first_line}); this line {what}"
            )
        seen.add(kid)


def read_asf(path: str | Path) -> AsfSkeleton:
    """Parse an ASF file; errors name the file and line."""
    path = Path(path)
    lines = read_text(path)
    units = {"length": 1.0, "angle": "deg", "mass": 1.0}
    root: dict[str, object] = {
        "order": ["tx", "ty", "tz", "rx", "ry", "rz"],
        "axis": "XYZ",
        "position": np.zeros(3),
        "orientation": np.zeros(3),
    }
    bones: dict[str, AsfBone] = {}
    children: dict[str, list[str]] = {}
    parent_of: dict[str, tuple[str, int]] = {}  # bone -> (its parent, the :hierarchy line saying so)
    name = path.stem
    section = ""
    bone: dict[str, object] | None = None
    in_hierarchy_block = False
    last_key = ""
    for i, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        key = parts[0].lower()
        if text.startswith(":"):
            section = key[1:]
            if section == "name" and len(parts) > 1:
                name = parts[1]
            elif section not in (
                "version",
                "name",
                "units",
                "documentation",
                "root",
                "bonedata",
                "hierarchy",
                "skin",
            ):
                raise MotionImportError(f"{path}: line {i}: unknown ASF section {parts[0]!r}")
            continue
        if section == "units":
            if len(parts) != 2:
                raise MotionImportError(f"{path}: line {i}: expected 'key value' in :units, got {text!r}")
            if key == "angle":
                if parts[1].lower() not in ("deg", "rad"):
                    raise MotionImportError(
                        f"{path}: line {i}: angle unit must be deg or rad, got {parts[1]!r}"
                    )
                units["angle"] = parts[1].lower()
            else:
                value = float(_floats(path, i, parts[1:], f"units {key}")[0])
                if value <= 0:
                    raise MotionImportError(f"{path}: line {i}: units {key} must be positive")
                units[key] = value
        elif section == "root":
            if key == "order":
                order = [p.lower() for p in parts[1:]]
                bad = [p for p in order if p not in _ALL_DOFS]
                if bad:
                    raise MotionImportError(f"{path}: line {i}: unknown root channel(s) {bad}")
                root["order"] = order
            elif key == "axis":
                axis = parts[1].upper() if len(parts) > 1 else ""
                if sorted(axis) != ["X", "Y", "Z"]:
                    raise MotionImportError(
                        f"{path}: line {i}: root axis must be an order of XYZ, got {axis!r}"
                    )
                root["axis"] = axis
            elif key in ("position", "orientation"):
                if len(parts) != 4:
                    raise MotionImportError(f"{path}: line {i}: root {key} needs 3 numbers")
                root[key] = _floats(path, i, parts[1:], f"root {key}")
        elif section == "bonedata":
            if key == "begin":
                bone = {"line": i, "dof": [], "limits": []}
            elif key == "end":
                if bone is None:
                    raise MotionImportError(f"{path}: line {i}: 'end' without 'begin'")
                for need in ("name", "direction", "length", "axis"):
                    if need not in bone:
                        raise MotionImportError(f"{path}: line {bone['line']}: bone block lacks '{need}'")
                b = AsfBone(
                    name=bone["name"],
                    direction=bone["direction"],
                    length=bone["length"],  # type: ignore[arg-type]
                    axis=bone["axis"],
                    axis_order=bone["axis_order"],
                    dof=bone["dof"],  # type: ignore[arg-type]
                    limits=bone["limits"],
                    line=int(bone["line"]),
                )  # type: ignore[arg-type]
                if b.name in bones or b.name == "root":
                    raise MotionImportError(f"{path}: line {b.line}: bone name {b.name!r} appears twice")
                n = float(np.linalg.norm(b.direction))
                if n < 1e-12:
                    raise MotionImportError(f"{path}: line {b.line}: bone {b.name!r} has a zero direction")
                b.direction = b.direction / n
                bones[b.name] = b
                bone = None
            elif bone is None:
                raise MotionImportError(f"{path}: line {i}: {parts[0]!r} outside a begin/end bone block")
            elif key == "id":
                pass
            elif key == "name":
                bone["name"] = parts[1]
            elif key == "direction":
                if len(parts) != 4:
                    raise MotionImportError(f"{path}: line {i}: direction needs 3 numbers")
                bone["direction"] = _floats(path, i, parts[1:], "direction")
            elif key == "length":
                bone["length"] = float(_floats(path, i, parts[1:2], "length")[0])
            elif key == "axis":
                if len(parts) != 5 or sorted(parts[4].upper()) != ["X", "Y", "Z"]:
                    raise MotionImportError(f"{path}: line {i}: axis needs 3 numbers and an order (e.g. XYZ)")
                bone["axis"] = _floats(path, i, parts[1:4], "axis")
                bone["axis_order"] = parts[4].upper()
            elif key == "dof":
                dof = [p.lower() for p in parts[1:]]
                bad = [d for d in dof if d not in _ALL_DOFS]
                if bad:
                    raise MotionImportError(
                        f"{path}: line {i}: unknown dof {bad} (expected {', '.join(_ALL_DOFS)})"
                    )
                bone["dof"] = dof
            elif key == "limits" or (last_key in ("limits", "(") and text.startswith("(")):
                body = text[len("limits") :] if key == "limits" else text
                nums = body.replace("(", " ").replace(")", " ").split()
                try:
                    lo, hi = (float(x) for x in nums)
                except ValueError:
                    raise MotionImportError(
                        f"{path}: line {i}: limits must be '(low high)', got {text!r}"
                    ) from None
                bone["limits"].append((lo, hi))  # type: ignore[union-attr]
                key = "limits"
            elif key in ("bodymass", "cofmass"):
                pass
            else:
                raise MotionImportError(f"{path}: line {i}: unknown bone field {parts[0]!r}")
        elif section == "hierarchy":
            if key == "begin":
                in_hierarchy_block = True
            elif key == "end":
                in_hierarchy_block = False
            elif in_hierarchy_block:
                parent, kids = parts[0], parts[1:]
                for n_ in [parent, *kids]:
                    if n_ != "root" and n_ not in bones:
                        raise MotionImportError(f"{path}: line {i}: hierarchy names unknown bone {n_!r}")
                _check_links(path, i, parent, kids, parent_of)
                parent_of.update((kid, (parent, i)) for kid in kids)
                children.setdefault(parent, []).extend(kids)
        last_key = key
    if bone is not None:
        raise MotionImportError(f"{path}: line {len(lines)}: file ends inside a bone block (truncated?)")
    if not bones:
        raise MotionImportError(f"{path}: no :bonedata bones (not an ASF file?)")
    asf = AsfSkeleton(
        path,
        name,
        float(units["length"]),
        str(units["angle"]),
        list(root["order"]),  # type: ignore[arg-type]
        str(root["axis"]),
        np.asarray(root["position"]),
        np.asarray(root["orientation"]),
        bones,
        children,
    )
    reached = set(asf.order())
    lost = [b for b in bones if b not in reached]
    if lost:
        raise MotionImportError(f"{path}: bone(s) {lost} are not connected to the root in :hierarchy")
    return asf


@dataclass
class AmcMotion:
    """AMC values: ``values[bone]`` is (F, len(dof)) in the ASF dof order (root: the root order)."""

    path: Path
    frame_numbers: np.ndarray
    values: dict[str, np.ndarray]
    angle_unit: str


def _read_amc_regular(
    path: Path, lines: list[str], dofs: dict[str, list[str]], angle_unit: str
) -> AmcMotion | None:
    """Fast path for the usual layout (every frame lists the same bones in the same order): one numpy
    parse per bone. None when the file is not that regular or any value is bad; the line-by-line reader
    then parses it or names the exact line at fault."""
    i = 0
    while i < len(lines):
        text = lines[i].strip()
        if text and not text.startswith(("#", ":")):
            break
        angle_unit = {":RADIANS": "rad", ":DEGREES": "deg"}.get(text.upper(), angle_unit)
        i += 1
    body = [ln.strip() for ln in lines[i:]]
    body = [ln for ln in body if ln]
    if not body or not body[0].isdigit():
        return None
    first = int(body[0])
    try:
        block = body.index(str(first + 1), 1)
    except ValueError:
        block = len(body)
    if len(body) % block:
        return None
    F = len(body) // block
    if body[0::block] != [str(first + k) for k in range(F)]:
        return None
    values: dict[str, np.ndarray] = {}
    seen: set[str] = set()
    for k in range(1, block):
        col = body[k::block]
        name = col[0].split(None, 1)[0]
        if name not in dofs or name in seen:
            return None
        seen.add(name)
        n = len(dofs[name])
        if n == 0:
            if any(c != name for c in col):
                return None
            continue
        prefix = name + " "
        if not all(c.startswith(prefix) for c in col):
            return None
        try:
            arr = np.loadtxt([c[len(prefix) :] for c in col], dtype=np.float64, comments=None, ndmin=2)
        except ValueError:
            return None
        if arr.shape != (F, n) or not np.isfinite(arr).all():
            return None
        values[name] = arr
    if any(d and n not in values for n, d in dofs.items()):
        return None
    return AmcMotion(path, first + np.arange(F), values, angle_unit)


def read_amc(path: str | Path, asf: AsfSkeleton) -> AmcMotion:
    """Parse an AMC file against its skeleton; errors name the file, line and frame."""
    path = Path(path)
    lines = read_text(path)
    dofs = {"root": asf.root_order, **{n: b.dof for n, b in asf.bones.items()}}
    fast = _read_amc_regular(path, lines, dofs, asf.angle_unit)
    if fast is not None:
        return fast
    angle_unit = asf.angle_unit
    frames: list[int] = []
    rows: dict[str, list[list[float]]] = {n: [] for n, d in dofs.items() if d}
    current: dict[str, int] = {}
    frame_line = 0

    def close_frame() -> None:
        missing = [n for n in rows if n not in current]
        if missing:
            raise MotionImportError(
                f"{path}: line {frame_line} (frame {frames[-1]}): no values for bone(s) "
                f"{missing[:5]}{' ...' if len(missing) > 5 else ''} (truncated file?)"
            )

    for i, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        if text.startswith(":"):
            flag = text[1:].upper()
            if flag == "RADIANS":
                angle_unit = "rad"
            elif flag == "DEGREES":
                angle_unit = "deg"
            continue
        parts = text.split()
        if len(parts) == 1 and parts[0].lstrip("-").isdigit():
            if frames:
                close_frame()
            number = int(parts[0])
            if frames and number != frames[-1] + 1:
                raise MotionImportError(f"{path}: line {i}: frame {number} follows frame {frames[-1]}")
            frames.append(number)
            current = {}
            frame_line = i
            continue
        if not frames:
            raise MotionImportError(f"{path}: line {i}: values before the first frame number: {text[:40]!r}")
        bone = parts[0]
        if bone not in dofs:
            raise MotionImportError(
                f"{path}: line {i} (frame {frames[-1]}): unknown bone {bone!r} (not in {asf.path.name})"
            )
        if bone in current:
            raise MotionImportError(f"{path}: line {i} (frame {frames[-1]}): bone {bone!r} given twice")
        if len(parts) - 1 != len(dofs[bone]):
            raise MotionImportError(
                f"{path}: line {i} (frame {frames[-1]}): bone {bone!r} has {len(parts) - 1} "
                f"values, its dof ({' '.join(dofs[bone]) or 'none'}) needs {len(dofs[bone])}"
            )
        try:
            vals = [float(p) for p in parts[1:]]
        except ValueError:
            raise MotionImportError(
                f"{path}: line {i} (frame {frames[-1]}): non-numeric value in {text!r}"
            ) from None
        if not all(math.isfinite(v) for v in vals):
            raise MotionImportError(
                f"{path}: line {i} (frame {frames[-1]}): NaN or infinite value for bone {bone!r}"
            )
        current[bone] = i
        if bone in rows:
            rows[bone].append(vals)
    if not frames:
        raise MotionImportError(f"{path}: no frames (zero-length or not an AMC file)")
    close_frame()
    values = {n: np.asarray(r, dtype=np.float64).reshape(len(frames), len(dofs[n])) for n, r in rows.items()}
    return AmcMotion(path, np.asarray(frames), values, angle_unit)


def _euler(angles: np.ndarray, axes: str, unit: str) -> np.ndarray:
    """Extrinsic rotations applied in the order of ``axes`` (e.g. 'xz': Rz Rx) -> (F, 3, 3)."""
    return Rotation.from_euler(axes.lower(), angles, degrees=unit == "deg").as_matrix()


def _axis_matrix(xyz: np.ndarray, order: str, unit: str) -> np.ndarray:
    """C of an ASF ``axis``/root ``orientation``: angles about X, Y, Z applied in ``order``."""
    return _euler(np.asarray(xyz)[None, ["XYZ".index(a) for a in order]], order, unit)[0]


def to_source(
    asf: AsfSkeleton, amc: AmcMotion, fps: float = 120.0, scale: float | None = None
) -> SourceMotion:
    """ASF + AMC -> :class:`SourceMotion` (joints = bone starts, plus one end site per leaf bone)."""
    order = asf.order()
    parent_of = {c: p for p, cs in asf.children.items() for c in cs}
    names = list(order)
    F = amc.frame_numbers.size
    parents = [-1] + [names.index(parent_of[n]) for n in names[1:]]
    offsets = [np.zeros(3)] + [
        np.zeros(3)
        if parent_of[n] == "root"
        else asf.bones[parent_of[n]].length * asf.bones[parent_of[n]].direction
        for n in names[1:]
    ]
    local = np.broadcast_to(np.eye(3), (F, len(names), 3, 3)).copy()
    # Root: translation channels replace the rest position; rotation C M C^-1 with C from the orientation.
    root_vals = amc.values.get("root", np.zeros((F, 0)))
    trans = np.broadcast_to(asf.root_position, (F, 3)).copy()
    rot_cols = [k for k, d in enumerate(asf.root_order) if d in _ROT_DOFS]
    for k, d in enumerate(asf.root_order):
        if d in ("tx", "ty", "tz"):
            trans[:, "xyz".index(d[1])] = root_vals[:, k]
    C_root = _axis_matrix(asf.root_orientation, asf.root_axis, asf.angle_unit)
    if rot_cols:
        by_axis = {asf.root_order[k][1].upper(): root_vals[:, k] for k in rot_cols}
        axes = "".join(a for a in asf.root_axis if a in by_axis)
        M = _euler(np.stack([by_axis[a] for a in axes], axis=-1), axes, amc.angle_unit)
        local[:, 0] = C_root @ M @ C_root.T
    for j, n in enumerate(names[1:], start=1):
        b = asf.bones[n]
        rdofs = [d for d in b.dof if d in _ROT_DOFS]
        if not rdofs:
            continue
        cols = [b.dof.index(d) for d in rdofs]
        C = _axis_matrix(b.axis, b.axis_order, asf.angle_unit)
        M = _euler(amc.values[n][:, cols], "".join(d[1] for d in rdofs), amc.angle_unit)
        local[:, j] = C @ M @ C.T
    # End sites: the far end of every leaf bone.
    for n in order[1:]:
        if not asf.children.get(n):
            names.append(f"{n}_End")
            parents.append(order.index(n))
            offsets.append(asf.bones[n].length * asf.bones[n].direction)
    J = len(names)
    if J > local.shape[1]:
        local = np.concatenate([local, np.broadcast_to(np.eye(3), (F, J - local.shape[1], 3, 3))], axis=1)
    return SourceMotion(
        names=names,
        parents=tuple(parents),
        offsets=np.stack(offsets),
        local_rotations=local,
        root_translation=trans,
        fps=float(fps),
        source=str(amc.path),
        end_sites={n for n in names if n.endswith("_End")},
        unit_scale=scale if scale is not None else asf.metres_per_unit,
        metadata={"format": "asf-amc", "asf": str(asf.path)},
    )


def find_asf(amc_path: str | Path) -> Path:
    """The skeleton of an AMC file: the .asf in its folder whose name starts the AMC name (longest wins:
    ``01_01.amc`` -> ``01.asf``, ``HDM_bd_01-01_01_120.amc`` -> ``HDM_bd.asf``), else the folder's
    only .asf."""
    amc_path = Path(amc_path)
    asfs = sorted(p for p in amc_path.parent.iterdir() if p.suffix.lower() == ".asf")
    match = [p for p in asfs if amc_path.stem.lower().startswith(p.stem.lower())]
    if match:
        return max(match, key=lambda p: len(p.stem))
    if len(asfs) == 1:
        return asfs[0]
    raise MotionImportError(
        f"{amc_path}: cannot tell which ASF skeleton it uses ({len(asfs)} .asf files in "
        f"{amc_path.parent}, none named as a prefix of {amc_path.name}); pass asf="
    )


def read_asf_amc(
    amc_path: str | Path,
    asf: str | Path | AsfSkeleton | None = None,
    fps: float = 120.0,
    scale: float | None = None,
) -> SourceMotion:
    """Parse an AMC file (and its ASF, found by :func:`find_asf` when not given) into a SourceMotion."""
    lo, hi = SOURCE_FPS_RANGE
    if not (
        isinstance(fps, (int, float)) and not isinstance(fps, bool) and math.isfinite(fps) and lo <= fps <= hi
    ):
        raise MotionImportError(
            f"{amc_path}: AMC files store no frame rate; fps (amc_fps, --amc-fps) must be a number of "
            f"frames per second in {lo:g}..{hi:g}, got {fps!r}"
        )
    skel = asf if isinstance(asf, AsfSkeleton) else read_asf(asf if asf is not None else find_asf(amc_path))
    return to_source(skel, read_amc(amc_path, skel), fps, scale)


def import_amc(
    amc_path: str | Path,
    asf: str | Path | AsfSkeleton | None = None,
    *,
    joint_map: JointMap | None = None,
    skeleton: Skeleton | None = None,
    fps: float = 120.0,
    spine3: str = "lowerneck",
    scale: float | None = None,
    feet: str = "sole",
    clip_id: str | None = None,
) -> MotionClip:
    """Read an ASF/AMC trial and retarget it onto SMPL-22 (default: the CMU ASF map with ``spine3``);
    ``feet`` as for :func:`jlm_env.data.retarget.retarget` ('sole', 'shin' or 'bone')."""
    src = read_asf_amc(amc_path, asf, fps, scale)
    return retarget(
        src, joint_map or cmu_asf_map(spine3), skeleton, feet=feet, clip_id=clip_id or Path(amc_path).stem
    )


@register_importer("asf-amc", (".amc",), "ASF/AMC trials, the .asf found beside each .amc (default: CMU's)")
def _read_with_options(path: Path, options: ImportOptions, clip_id: str) -> MotionClip:
    """:func:`import_amc` with the options' joint map, gender, AMC rate, Spine3 bone, scale and feet."""
    return import_amc(
        path,
        joint_map=options.load_joint_map(),
        skeleton=Skeleton.smpl(options.gender),
        fps=options.amc_fps,
        spine3=options.asf_spine3,
        scale=options.scale,
        feet=options.feet,
        clip_id=clip_id,
    )
