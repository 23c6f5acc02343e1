"""Atomic writes: all or nothing, ordinary file permissions, and cleaning a killed writer's temporaries."""

from __future__ import annotations

import os
import stat
import tempfile
import time
from pathlib import Path

import pytest

from jlm_env.io_utils import (
    TEMP_PATTERN,
    atomic_write,
    atomic_write_json,
    atomic_write_text,
    remove_temporaries,
)


def test_a_failed_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = atomic_write_text(tmp_path / "a.txt", "old")

    def crash(f) -> None:
        f.write(b"half of the new")
        raise RuntimeError("crash mid-write")

    with pytest.raises(RuntimeError, match="mid-write"):
        atomic_write(path, crash)
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_files_get_the_umask_permissions_not_mkstemps(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        path = atomic_write_json(tmp_path / "m.json", {"a": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_remove_temporaries_takes_only_our_old_temporaries(tmp_path: Path) -> None:
    fd, ours = tempfile.mkstemp(dir=tmp_path, prefix=".clip.npz.", suffix=".tmp")  # as atomic_write names it
    os.close(fd)
    assert TEMP_PATTERN.match(Path(ours).name)["name"] == "clip.npz"
    other = tmp_path / ".index.json.k3x9_a0b.tmp"
    other.write_text("{")
    not_ours = [tmp_path / n for n in (".notes.tmp", "x.tmp", ".a.tmp", ".clip.npz.TOOLONG123.tmp")]
    for p in not_ours:
        p.write_text("keep")
    (tmp_path / ".dir.npz.abcdefgh.tmp").mkdir()
    assert remove_temporaries(tmp_path, before=time.time() - 3600) == []  # all newer than that
    assert remove_temporaries(tmp_path, time.time() + 1, names=["index.json"]) == [other]
    assert remove_temporaries(tmp_path, time.time() + 1) == [Path(ours)]
    assert all(p.exists() for p in not_ours) and (tmp_path / ".dir.npz.abcdefgh.tmp").is_dir()
