"""The live protocol's messages: JSON text frames over a WebSocket, parsed into dataclasses with errors that
name the field (docs/live.md, "Messages").

Client -> server: ``hello`` (optional, picks the convention; resets the stream), ``frame`` (a timestamp and
the head, left- and right-hand poses, each hand with a ``tracked`` flag) and ``reset``. Server -> client:
``welcome``, ``body`` (one per frame), ``reset`` and ``error``. A malformed message gets an ``error`` reply
naming what is wrong and changes nothing else.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

PROTOCOL_VERSION = 1
DEVICES: tuple[str, ...] = ("head", "left", "right")
#: Digits kept in the numbers of a reply (micrometres, 1e-6 of a quaternion component).
REPLY_DIGITS = 6


class ProtocolError(ValueError):
    """A message that breaks the protocol; the text says which field and how."""


@dataclass(frozen=True)
class DevicePose:
    """One tracked device as sent: position (3,) and wire-order quaternion (4,) in the client's convention.
    ``tracked=False`` (a lost hand) may come without a pose (both None)."""

    position: np.ndarray | None
    orientation: np.ndarray | None
    tracked: bool = True


@dataclass(frozen=True)
class Frame:
    """``{"type": "frame", "time": s, "head": {...}, "left": {...}, "right": {...}, "seq": n}``."""

    time: float
    head: DevicePose
    left: DevicePose
    right: DevicePose
    seq: int | None = None


@dataclass(frozen=True)
class Hello:
    """``{"type": "hello", "convention": "openxr"}``: picks the convention (None: the server's default)."""

    convention: str | None = None


@dataclass(frozen=True)
class Reset:
    """``{"type": "reset"}``: forget the stream (the next frame starts a new one)."""


Message = Frame | Hello | Reset

_FIELDS: dict[str, tuple[str, ...]] = {
    "frame": ("type", "seq", "time", "head", "left", "right"),
    "hello": ("type", "convention", "protocol"),
    "reset": ("type",),
}
_POSE_FIELDS = ("position", "orientation", "tracked")


def _reject_constant(name: str) -> float:
    raise ProtocolError(f"non-finite number {name}: JSON numbers must be finite")


_DECODER = json.JSONDecoder(parse_constant=_reject_constant)


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"{where}: expected a number, got {json.dumps(value)[:40]}")
    if not math.isfinite(value):
        raise ProtocolError(f"{where}: expected a finite number, got {value}")
    return float(value)


#: The types ``json`` gives a JSON number (``bool`` is not one: ``type(True)`` is ``bool``).
_NUMBER_TYPES = frozenset((int, float))


def _finite_numbers(value: list) -> bool:
    """Whether every item is a finite int or float, in two C-level passes (a frame has 21 such numbers:
    checking each by :func:`_number` cost more than parsing the JSON). A finite sum means finite items;
    an overflowing sum or a huge int only sends the caller to the item-by-item check."""
    if not set(map(type, value)) <= _NUMBER_TYPES:
        return False
    try:
        return math.isfinite(sum(value))
    except OverflowError:
        return False


def _vector(value: Any, n: int, where: str, key: str, what: str) -> np.ndarray:
    """``n`` finite numbers as (n,) floats, or an error naming ``where.key`` (and the item)."""
    if type(value) is list and len(value) == n and _finite_numbers(value):
        return np.array(value, dtype=np.float64)
    where = f"{where}.{key}"  # only on the way to an error: a frame's fields cost no formatting
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} items" if isinstance(value, list) else json.dumps(value)[:40]
        raise ProtocolError(f"{where}: expected {n} numbers {what}, got {got}")
    return np.array([_number(v, f"{where}[{i}]") for i, v in enumerate(value)])


def _check_fields(obj: dict[str, Any], allowed: tuple[str, ...], where: str) -> None:
    unknown = [k for k in obj if k not in allowed]
    if unknown:
        raise ProtocolError(f"{where}: unknown field {unknown[0]!r} (fields: {', '.join(allowed)})")


def _plain_pose(value: Any) -> DevicePose | None:
    """A tracked pose as clients send nearly every one, in one go: exactly ``position`` (3 numbers) and
    ``orientation`` (4, of norm within 10 % of 1), all finite. None for anything else, which
    :func:`_pose` checks field by field (for its error, or a pose in another form)."""
    if type(value) is not dict or len(value) != 2:
        return None
    position, orientation = value.get("position"), value.get("orientation")
    if type(position) is not list or type(orientation) is not list:
        return None
    numbers = position + orientation
    if len(position) != 3 or len(numbers) != 7 or not _finite_numbers(numbers):
        return None
    both = np.array(numbers, dtype=np.float64)
    q = both[3:]
    norm = math.sqrt(q.dot(q))
    if not 0.9 <= norm <= 1.1:
        return None
    return DevicePose(both[:3], q if norm == 1.0 else q / norm)


def _pose(value: Any, where: str, may_be_lost: bool) -> DevicePose:
    plain = _plain_pose(value)
    if plain is not None:
        return plain
    if not isinstance(value, dict):
        raise ProtocolError(f"{where}: expected an object with position and orientation")
    _check_fields(value, _POSE_FIELDS if may_be_lost else _POSE_FIELDS[:2], where)
    tracked = value.get("tracked", True)
    if not isinstance(tracked, bool):
        raise ProtocolError(f"{where}.tracked: expected true or false, got {json.dumps(tracked)[:40]}")
    if not tracked and "position" not in value and "orientation" not in value:
        return DevicePose(None, None, False)
    for key in ("position", "orientation"):
        if key not in value:
            raise ProtocolError(f"{where}: missing field {key!r}")
    position = _vector(value["position"], 3, where, "position", "[x, y, z] (metres)")
    q = _vector(value["orientation"], 4, where, "orientation", "(a unit quaternion)")
    norm = math.sqrt(q.dot(q))  # np.linalg.norm's own sum for a vector, without its checks
    if not 0.9 <= norm <= 1.1:
        raise ProtocolError(f"{where}.orientation: quaternion norm {norm:.3g} is not 1 (a unit quaternion)")
    return DevicePose(position, q if norm == 1.0 else q / norm, tracked)


def parse_message(text: str | bytes) -> Message:
    """One client message -> :class:`Frame`, :class:`Hello` or :class:`Reset`, or :class:`ProtocolError`."""
    if isinstance(text, bytes):
        raise ProtocolError("binary message: the protocol is JSON text messages")
    try:
        # one decoder for all messages (json.loads builds one per call when given parse_constant); a
        # non-str or a BOM takes json.loads, for its own errors
        if type(text) is str and not text.startswith("\ufeff"):
            obj = _DECODER.decode(text)
        else:
            obj = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as err:
        raise ProtocolError(f"not JSON: {err}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"expected a JSON object, got {type(obj).__name__}")
    kind = obj.get("type")
    if kind not in _FIELDS:
        raise ProtocolError(
            f"field 'type': expected one of {', '.join(_FIELDS)}, got {json.dumps(kind)[:40]}"
        )
    _check_fields(obj, _FIELDS[kind], kind)
    if kind == "hello":
        conv = obj.get("convention")
        if conv is not None and not isinstance(conv, str):
            raise ProtocolError(f"hello.convention: expected a name, got {json.dumps(conv)[:40]}")
        version = obj.get("protocol", PROTOCOL_VERSION)
        if version != PROTOCOL_VERSION:
            raise ProtocolError(
                f"hello.protocol: this server speaks version {PROTOCOL_VERSION}, got {version}"
            )
        return Hello(conv)
    if kind == "reset":
        return Reset()
    seq = obj.get("seq")
    if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int)):
        raise ProtocolError(f"frame.seq: expected an integer, got {json.dumps(seq)[:40]}")
    for key in ("time",) + DEVICES:
        if key not in obj:
            raise ProtocolError(f"frame: missing field {key!r}")
    return Frame(
        time=_number(obj["time"], "frame.time"),
        head=_pose(obj["head"], "frame.head", may_be_lost=False),
        left=_pose(obj["left"], "frame.left", may_be_lost=True),
        right=_pose(obj["right"], "frame.right", may_be_lost=True),
        seq=seq,
    )


def seq_of(text: str | bytes) -> int | None:
    """The ``seq`` of a message if one can be read (to tag an error reply), else None."""
    try:
        seq = json.loads(text).get("seq")
    except (ValueError, AttributeError, TypeError):
        return None
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else None


def frame_message(
    time: float, poses: dict[str, tuple[np.ndarray, np.ndarray] | None], seq: int | None = None
) -> str:
    """A client's ``frame`` message: ``poses`` maps head/left/right to (position, wire quaternion), or None
    for a lost hand."""
    obj: dict[str, Any] = {"type": "frame", "seq": seq, "time": time}
    for name in DEVICES:
        pose = poses[name]
        if pose is None:
            obj[name] = {"tracked": False}
        else:
            obj[name] = {
                "position": np.asarray(pose[0]).tolist(),
                "orientation": np.asarray(pose[1]).tolist(),
            }
    return json.dumps(obj)


def _rounded(x: np.ndarray) -> list:
    return np.round(np.asarray(x, dtype=np.float64), REPLY_DIGITS).tolist()


_BODY_FIELDS = ("root_position", "rotations", "positions")


def _nested_format(shape: tuple[int, ...]) -> str:
    """A %-format writing an array of ``shape`` as json.dumps writes its nested lists, each number with
    ``REPLY_DIGITS`` decimals."""
    if not shape:
        return f"%.{REPLY_DIGITS}f"
    return "[" + ", ".join([_nested_format(shape[1:])] * shape[0]) + "]"


@functools.lru_cache(maxsize=16)
def _body_format(shapes: tuple[tuple[int, ...], ...]) -> str:
    """The body fields of a reply, after its other fields, for arrays of these shapes."""
    parts = [f'"{key}": {_nested_format(shape)}' for key, shape in zip(_BODY_FIELDS, shapes, strict=True)]
    return ", " + ", ".join(parts) + "}"


def _body_text(head: str, body: tuple[np.ndarray, np.ndarray, np.ndarray]) -> str | None:
    """``head`` (the reply's other fields as JSON) with the body's fields added: the numbers rounded in
    one call and written by one %-format, not one float repr each (the same values as json.dumps of the
    rounded lists; a number can read 0.500000 instead of 0.5). None for a non-finite number (json.dumps
    writes those)."""
    arrays = [np.asarray(x, dtype=np.float64) for x in body]
    numbers = np.round(np.concatenate([a.ravel() for a in arrays]), REPLY_DIGITS)
    if not np.isfinite(numbers).all():
        return None
    return head[:-1] + _body_format(tuple(a.shape for a in arrays)) % tuple(numbers.tolist())


def body_message(
    seq: int | None,
    time: float,
    frame: int | None,
    frame_time: float | None,
    body: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    hands: tuple[str, str],
    event: str | None,
) -> str:
    """A ``body`` reply. ``body`` is (root position (3,), wire quaternions (22, 4): the root's global
    orientation then 21 local rotations, joint positions (22, 3)), all in the client's convention; None
    before the stream has a pose."""
    obj: dict[str, Any] = {
        "type": "body",
        "seq": seq,
        "time": time,
        "frame": frame,
        "frame_time": frame_time,
        "hands": list(hands),
        "event": event,
    }
    head = json.dumps(obj)
    if body is None:
        return head
    text = _body_text(head, body)
    if text is None:
        root, quats, positions = body
        obj.update(root_position=_rounded(root), rotations=_rounded(quats), positions=_rounded(positions))
        text = json.dumps(obj)
    return text


def is_frame(text: str | bytes) -> bool:
    """Whether a message is a ``frame`` (the kind a server behind may drop)."""
    try:
        return json.loads(text).get("type") == "frame"
    except (ValueError, AttributeError, TypeError):
        return False


def dropped_message(seq: int | None) -> str:
    """The reply to a frame dropped unworked because the server was behind."""
    event = "dropped: the server is behind this stream"
    return json.dumps({"type": "body", "seq": seq, "frame": None, "hands": None, "event": event})


def error_message(error: str, seq: int | None = None) -> str:
    return json.dumps({"type": "error", "seq": seq, "error": error})
