"""Atomic file writes: a crash leaves the previous file or the complete new one, never half of it."""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, Any


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(f)`` on a temporary file beside ``path``, fsync, then rename it over ``path``. The file
    gets the permissions an ordinary ``open(path, "w")`` would (0666 less the umask), not mkstemp's 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


#: The temporaries :func:`atomic_write` makes beside ``NAME``: ``.NAME.XXXXXXXX.tmp`` (mkstemp's 8 random
#: characters). A process killed mid-write (SIGKILL, power loss) leaves one behind.
TEMP_PATTERN = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp$")


def remove_temporaries(
    folder: str | os.PathLike, before: float, names: Iterable[str] | None = None
) -> list[Path]:
    """Remove the temporaries of :func:`atomic_write` in ``folder`` (only files matching
    :data:`TEMP_PATTERN`, not subfolders) last modified before ``before`` (a ``time.time()``), and only
    those of the files ``names`` when given; returns what was removed. The caller makes sure no live writer
    owns them (e.g. by a lock every writer of the folder holds)."""
    wanted = None if names is None else set(names)
    removed = []
    for path in Path(folder).glob(".*.tmp"):
        m = TEMP_PATTERN.match(path.name)
        if not m or (wanted is not None and m["name"] not in wanted):
            continue
        try:
            if path.is_file() and not path.is_symlink() and path.stat().st_mtime < before:
                path.unlink()
                removed.append(path)
        except FileNotFoundError:  # removed meanwhile
            continue
    return removed


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, inf: "not measured") as None, so that it is standard JSON
    (``json.dumps`` would write bare ``NaN``, which strict parsers reject)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Standard JSON (non-finite floats written as null), atomically."""
    text = json.dumps(json_safe(obj), indent=2, sort_keys=False, allow_nan=False)
    return atomic_write_text(path, text + "\n")
