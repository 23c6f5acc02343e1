"""BVH reader: any joint set, any channel order (position channels on any joint), End Sites, CRLF and
Latin-1 files; and the import of a BVH trial onto SMPL-22 (cgspeed CMU defaults).

Rotation channels are intrinsic Euler angles in the listed order (``Zrotation Yrotation Xrotation`` gives
R = Rz Ry Rx), in degrees. Position channels replace the joint's OFFSET on their axes (the usual reading of
root channels; cgspeed root offsets are zero).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jlm_env.data.importers import ImportOptions, register_importer
from jlm_env.data.retarget import (
    CMU_BVH_MAP,
    SOURCE_FPS_RANGE,
    JointMap,
    MotionImportError,
    SourceMotion,
    read_text,
    retarget,
)
from jlm_env.motion import MotionClip
from jlm_env.skeleton import Skeleton

#: Metres per cgspeed BVH unit (shared/data/README.md).
CGSPEED_SCALE = 0.056444
_ROT = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_POS = {"xposition": 0, "yposition": 1, "zposition": 2}


@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    line: int
    end_site: bool = False


def _tokens(lines: list[str], start: int, stop: int) -> list[tuple[str, int]]:
    """(token, 1-based line number) of lines[start:stop], with braces split off."""
    out = []
    for i in range(start, stop):
        for tok in lines[i].replace("{", " { ").replace("}", " } ").split():
            out.append((tok, i + 1))
    return out


def _parse_hierarchy(path: Path, toks: list[tuple[str, int]]) -> list[_Joint]:
    joints: list[_Joint] = []
    stack: list[int] = []  # open joints
    pos = 0

    def take(what: str) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(toks):
            last = toks[-1][1] if toks else 1
            raise MotionImportError(f"{path}: line {last}: file ends inside HIERARCHY (expected {what})")
        pos += 1
        return toks[pos - 1]

    def number(what: str) -> float:
        tok, line = take(what)
        try:
            value = float(tok)
        except ValueError:
            raise MotionImportError(
                f"{path}: line {line}: expected a number for {what}, got {tok!r}"
            ) from None
        if not math.isfinite(value):
            raise MotionImportError(f"{path}: line {line}: {what} is not finite ({tok})")
        return value

    while pos < len(toks):
        tok, line = take("a joint")
        key = tok.upper()
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not stack):
                raise MotionImportError(
                    f"{path}: line {line}: {tok} {'outside' if key == 'JOINT' else 'inside'} a joint"
                )
            name, _ = take("a joint name")
            if any(j.name == name for j in joints):
                raise MotionImportError(f"{path}: line {line}: joint name {name!r} appears twice")
            parent = stack[-1] if stack else -1
            joints.append(_Joint(name, parent, np.zeros(3), [], line))
        elif key == "END":
            site, _ = take("'Site'")
            if site.upper() != "SITE" or not stack:
                raise MotionImportError(f"{path}: line {line}: misplaced 'End {site}'")
            parent = stack[-1]
            joints.append(_Joint(f"{joints[parent].name}_End", parent, np.zeros(3), [], line, end_site=True))
        elif key == "{":
            if not joints or (stack and stack[-1] == len(joints) - 1):
                raise MotionImportError(f"{path}: line {line}: '{{' without a joint")
            stack.append(len(joints) - 1)
            continue
        elif key == "}":
            if not stack:
                raise MotionImportError(f"{path}: line {line}: unbalanced '}}'")
            stack.pop()
            if not stack:  # the root closed: the hierarchy is complete
                break
            continue
        elif key == "OFFSET":
            if not stack:
                raise MotionImportError(f"{path}: line {line}: OFFSET outside a joint")
            joints[stack[-1]].offset = np.array([number("OFFSET x"), number("OFFSET y"), number("OFFSET z")])
            continue
        elif key == "CHANNELS":
            if not stack or joints[stack[-1]].end_site:
                raise MotionImportError(f"{path}: line {line}: CHANNELS outside a joint")
            count_tok, _ = take("a channel count")
            if not count_tok.isdigit():
                raise MotionImportError(
                    f"{path}: line {line}: CHANNELS count must be an integer, got {count_tok!r}"
                )
            names = [take("a channel name")[0] for _ in range(int(count_tok))]
            bad = [c for c in names if c.lower() not in _ROT and c.lower() not in _POS]
            if bad:
                raise MotionImportError(
                    f"{path}: line {line}: unknown channel(s) {bad} (CHANNELS says {count_tok}; "
                    "is the count right?)"
                )
            joints[stack[-1]].channels = [c.lower() for c in names]
            continue
        else:
            raise MotionImportError(f"{path}: line {line}: unexpected {tok!r} in HIERARCHY")
    if stack:
        raise MotionImportError(
            f"{path}: HIERARCHY ends with {len(stack)} unclosed '{{' (joint {joints[stack[-1]].name!r})"
        )
    if not joints:
        raise MotionImportError(f"{path}: HIERARCHY has no ROOT joint")
    return joints


def read_bvh(path: str | Path, scale: float = CGSPEED_SCALE) -> SourceMotion:
    """Parse a BVH file into a :class:`SourceMotion` (source units; ``scale`` = metres per unit)."""
    path = Path(path)
    lines = read_text(path)
    heads = [i for i, ln in enumerate(lines) if ln.strip().upper() == "HIERARCHY"]
    motion = [i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION"]
    if not heads:
        raise MotionImportError(f"{path}: line 1: no HIERARCHY section (not a BVH file?)")
    if not motion:
        raise MotionImportError(f"{path}: line {len(lines)}: no MOTION section (truncated file?)")
    m = motion[0]
    joints = _parse_hierarchy(path, _tokens(lines, heads[0] + 1, m))

    def header(i: int, key: str) -> str:
        if i >= len(lines) or not lines[i].strip().lower().startswith(key.lower()):
            raise MotionImportError(f"{path}: line {i + 1}: expected '{key}' after MOTION")
        return lines[i].split(":", 1)[1].strip()

    frames_txt, time_txt = header(m + 1, "Frames:"), header(m + 2, "Frame Time:")
    if not frames_txt.isdigit():
        raise MotionImportError(f"{path}: line {m + 2}: frame count must be an integer, got {frames_txt!r}")
    try:
        frame_time = float(time_txt)
    except ValueError:
        raise MotionImportError(
            f"{path}: line {m + 3}: missing or non-numeric frame time {time_txt!r}"
        ) from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise MotionImportError(
            f"{path}: line {m + 3}: Frame Time must be a positive number of seconds, got {time_txt!r}"
        )
    lo, hi = SOURCE_FPS_RANGE
    if not lo <= 1.0 / frame_time <= hi:
        raise MotionImportError(
            f"{path}: line {m + 3}: Frame Time {time_txt} s is {1.0 / frame_time:.4g} fps, outside "
            f"{lo:g} to {hi:g} fps (Frame Time {1.0 / hi:g} to {1.0 / lo:g} s)"
        )
    num_frames = int(frames_txt)
    if num_frames == 0:
        raise MotionImportError(f"{path}: line {m + 2}: the file has zero frames")
    first = m + 3
    data_lines = lines[first:]
    while data_lines and not data_lines[-1].strip():
        data_lines.pop()
    if len(data_lines) < num_frames:
        raise MotionImportError(
            f"{path}: line {first + len(data_lines)}: truncated: Frames: says {num_frames}, "
            f"the file has {len(data_lines)} frame lines"
        )
    if len(data_lines) > num_frames:
        raise MotionImportError(
            f"{path}: line {first + num_frames + 1}: {len(data_lines) - num_frames} lines "
            f"after the {num_frames} frames that Frames: announces"
        )
    num_channels = sum(len(j.channels) for j in joints)
    values = _parse_frames(path, data_lines, first + 1, num_channels)
    fps = 1.0 / frame_time
    if abs(fps - round(fps)) < 0.01:  # "Frame Time: .0083333" means 120 fps, not 120.0005
        fps = float(round(fps))
    return _to_source(path, joints, values, fps, scale)


def _parse_frames(path: Path, data_lines: list[str], first_line: int, num_channels: int) -> np.ndarray:
    """(F, C) floats; errors name the line (and frame) that is wrong."""
    flat: np.ndarray | None
    try:  # fast C parser; on any problem the per-line pass below finds and names the bad line
        flat = np.loadtxt(data_lines, dtype=np.float64, comments=None, ndmin=2).ravel()
    except ValueError:
        flat = None
    if flat is None or flat.size != len(data_lines) * num_channels:
        for k, ln in enumerate(data_lines):
            parts = ln.split()
            if len(parts) != num_channels:
                raise MotionImportError(
                    f"{path}: line {first_line + k} (frame {k}): {len(parts)} values, the "
                    f"HIERARCHY declares {num_channels} channels"
                )
            for p in parts:
                try:
                    float(p)
                except ValueError:
                    raise MotionImportError(
                        f"{path}: line {first_line + k} (frame {k}): non-numeric value {p!r}"
                    ) from None
        raise MotionImportError(
            f"{path}: line {first_line}: frame data do not parse as {num_channels} numbers per line"
        )
    values = flat.reshape(len(data_lines), num_channels)
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise MotionImportError(f"{path}: line {first_line + k} (frame {k}): NaN or infinite value")
    return values


def _axis_rotations(deg: np.ndarray, axis: str) -> np.ndarray:
    """(N,) degrees -> (N, 3, 3) rotations about one axis."""
    r = np.radians(deg)
    c, s = np.cos(r), np.sin(r)
    out = np.zeros(deg.shape + (3, 3))
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    k = 3 - i - j
    out[:, k, k] = 1.0
    out[:, i, i] = c
    out[:, j, j] = c
    out[:, i, j] = -s
    out[:, j, i] = s
    return out


def euler_intrinsic(deg: np.ndarray, order: str) -> np.ndarray:
    """(N, k) degrees -> (N, 3, 3) = R_order[0] R_order[1] ... (intrinsic, as BVH channels); the same as
    ``euler_to_matrix`` (scipy), about 10x faster for the BVH's many small batches."""
    out = _axis_rotations(deg[:, 0], order[0])
    for n, axis in enumerate(order[1:], start=1):
        out = out @ _axis_rotations(deg[:, n], axis)
    return out


def _to_source(
    path: Path, joints: list[_Joint], values: np.ndarray, fps: float, scale: float
) -> SourceMotion:
    F, J = values.shape[0], len(joints)
    offsets = np.stack([j.offset for j in joints])
    local = np.broadcast_to(np.eye(3), (F, J, 3, 3)).copy()
    translations = None
    root_translation = np.broadcast_to(offsets[0], (F, 3)).copy()
    col = 0
    for k, joint in enumerate(joints):
        cols = range(col, col + len(joint.channels))
        col += len(joint.channels)
        rot = [(c, _ROT[ch]) for c, ch in zip(cols, joint.channels, strict=True) if ch in _ROT]
        pos = [(c, _POS[ch]) for c, ch in zip(cols, joint.channels, strict=True) if ch in _POS]
        if rot:
            order = "".join(axis for _, axis in rot)
            local[:, k] = euler_intrinsic(values[:, [c for c, _ in rot]], order)
        if pos:
            if k == 0:
                for c, axis in pos:
                    root_translation[:, axis] = values[:, c]
            else:
                if translations is None:
                    translations = np.broadcast_to(offsets, (F, J, 3)).copy()
                for c, axis in pos:
                    translations[:, k, axis] = values[:, c]
    return SourceMotion(
        names=[j.name for j in joints],
        parents=tuple(j.parent for j in joints),
        offsets=offsets,
        local_rotations=local,
        root_translation=root_translation,
        fps=fps,
        source=str(path),
        translations=translations,
        end_sites={j.name for j in joints if j.end_site},
        unit_scale=scale,
        metadata={"format": "bvh"},
    )


def trim_cgspeed(src: SourceMotion) -> SourceMotion:
    """Drop frame 0 (the T-pose cgspeed adds) and then leading frames whose channels are all zero."""
    if src.num_frames < 2:
        raise MotionImportError(
            f"{src.source}: only {src.num_frames} frame(s): nothing left after the T-pose"
        )
    rest = src.drop_frames(slice(1, None))
    eye = np.eye(3)
    zero = np.all(np.abs(rest.local_rotations - eye) < 1e-12, axis=(1, 2, 3)) & np.all(
        np.abs(rest.root_translation) < 1e-12, axis=1
    )
    lead = int(np.argmin(zero)) if not zero.all() else zero.size
    if lead == rest.num_frames:
        raise MotionImportError(f"{src.source}: every frame after the T-pose is all zero")
    out = rest.drop_frames(slice(lead, None))
    out.metadata["dropped_leading_frames"] = 1 + lead
    return out


def import_bvh(
    path: str | Path,
    joint_map: JointMap | None = None,
    skeleton: Skeleton | None = None,
    *,
    scale: float = CGSPEED_SCALE,
    drop_tpose: bool | None = None,
    feet: str = "sole",
    clip_id: str | None = None,
) -> MotionClip:
    """Read a BVH file and retarget it onto SMPL-22 at the file's own frame rate.

    Args:
        joint_map: source joint names (default: the CMU cgspeed map).
        skeleton: target body (default ``Skeleton.smpl("neutral")``).
        scale: metres per BVH unit (cgspeed: 0.056444); a joint map's own ``scale`` wins.
        drop_tpose: drop frame 0 and leading all-zero frames (default: only with the cgspeed map).
        feet: how ankles and toes are aligned, 'sole' (the SMPL soles lie as the source soles do), 'shin'
            or 'bone' (the earlier ankle -> toe bone rule); see :mod:`jlm_env.data.retarget`.
    """
    path = Path(path)
    joint_map = joint_map or CMU_BVH_MAP
    src = read_bvh(path, scale)
    if drop_tpose if drop_tpose is not None else joint_map is CMU_BVH_MAP:
        src = trim_cgspeed(src)
    return retarget(src, joint_map, skeleton, feet=feet, clip_id=clip_id or path.stem)


@register_importer("bvh", (".bvh",), "BVH, any skeleton with a joint map (default: the cgspeed CMU trials)")
def _read_with_options(path: Path, options: ImportOptions, clip_id: str) -> MotionClip:
    """:func:`import_bvh` with the options' joint map, gender, scale (default: cgspeed's) and feet."""
    return import_bvh(
        path,
        options.load_joint_map(),
        Skeleton.smpl(options.gender),
        scale=CGSPEED_SCALE if options.scale is None else options.scale,
        feet=options.feet,
        clip_id=clip_id,
    )
