"""`jlm-env evaluate --workers N` and `--backend ray` (jlm_env.evaluation.parallel): the serial run's
metrics.json and per_clip.csv, resuming with the missing clips only, and a failing clip reported as a
serial run reports it."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from jlm_env.cli import main
from jlm_env.evaluation import parallel
from jlm_env.trackers import Tracker

CLIPS = ["09_10", "08_10", "07_10"]
RUN = ["evaluate", "--clips", *CLIPS, "--videos", "0", "--quiet"]
#: Physics on, a learned tracker with its shipped weights.
SCORED = [*RUN, "--tracker", "tpose", "--tracker", "avatarposer", "--max-frames", "120"]
#: Wall-clock fields: the only ones of metrics.json that a parallel run changes; and the commit, which
#: changes between any two runs when the checkout does (as it may while these tests run).
TIMED = ("created", "timings_s", "git_commit")
FAIL = "JLM_ENV_TEST_FAIL_SHORT"  # set: the trackers below fail on clips of under 100 frames (09_10)


def _local_ray(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ray, or a skip; its local clusters on the loopback interface, with no usage report."""
    monkeypatch.setenv(*parallel.RAY_LOOPBACK)  # before Ray is first imported
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    pytest.importorskip("ray")


def _metrics(root: Path) -> dict:
    doc = json.loads((root / "metrics.json").read_text())
    return {k: v for k, v in doc.items() if k not in TIMED}


def _per_clip(root: Path) -> list[list[str]]:
    """per_clip.csv without its timing columns (``*_s``)."""
    rows = [line.split(",") for line in (root / "per_clip.csv").read_text().splitlines()]
    keep = [i for i, name in enumerate(rows[0]) if not name.endswith("_s")]
    return [[row[i] for i in keep] for row in rows]


def _clip_files(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in sorted((root / "clips").rglob("*.json"))}


@pytest.fixture(scope="module")
def serial(shared_data, tmp_path_factory) -> Path:
    """The serial run, its torch on one thread as a worker's: torch's CPU kernels sum in an order that
    depends on the thread count, so the learned trackers' last bits do too (docs/parallel.md)."""
    import torch

    out = tmp_path_factory.mktemp("parallel") / "serial"
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert main([*SCORED, "--out", str(out)]) == 0
    finally:
        torch.set_num_threads(before)
    return out


def test_two_workers_write_the_serial_metrics(serial, tmp_path):
    out = tmp_path / "w2"
    assert main([*SCORED, "--workers", "2", "--out", str(out)]) == 0
    assert _metrics(out) == _metrics(serial)
    assert _per_clip(out) == _per_clip(serial)
    keys = [set(json.loads((root / "metrics.json").read_text())) for root in (out, serial)]
    assert keys[0] == keys[1] and set(TIMED) <= keys[0]


def test_a_parallel_run_resumes_with_the_missing_clips_only(serial, tmp_path):
    out = tmp_path / "resumed"
    shutil.copytree(serial, out)
    missing = ["clips/avatarposer/08_10.json", "clips/_ground_truth/07_10.json", "clips/tpose/07_10.json"]
    for name in [*missing, "metrics.json", "per_clip.csv"]:
        (out / name).unlink()
    kept = _clip_files(out)
    assert main([*SCORED, "--workers", "2", "--out", str(out)]) == 0
    assert _metrics(out) == _metrics(serial)
    now = _clip_files(out)
    assert {k: now[k] for k in kept} == kept  # not redone
    assert sorted(set(now) - set(kept)) == sorted(missing)


class ShortClipNaN(Tracker):
    """The rest pose; NaN on clips of under 100 frames while $JLM_ENV_TEST_FAIL_SHORT is set."""

    name = "short-clip-nan"

    def reset(self) -> None:
        pass

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self.predict(observation[None])[0]

    def predict(self, signals: np.ndarray) -> np.ndarray:
        pose = np.tile(np.array([1, 0, 0, 0, 1, 0], np.float32), (len(signals), 22))
        return pose * np.nan if os.environ.get(FAIL) and len(signals) < 100 else pose


class ShortClipRaises(ShortClipNaN):
    name = "short-clip-raises"

    def predict(self, signals: np.ndarray) -> np.ndarray:
        if os.environ.get(FAIL) and len(signals) < 100:
            raise RuntimeError("the plugin's own bug")
        return super().predict(signals)


@pytest.mark.parametrize(
    "kind, backend", [("ShortClipNaN", "process"), ("ShortClipRaises", "process"), ("ShortClipRaises", "ray")]
)
def test_a_failing_clip_in_a_worker_fails_as_in_a_serial_run_and_the_rerun_resumes(
    shared_data, tmp_path, capsys, monkeypatch, kind, backend
):
    if backend == "ray":
        _local_ray(monkeypatch)
    argv = [*RUN, "--tracker", f"{__name__}:{kind}", "--no-physics"]
    parallel_argv = [*argv, "--workers", "2", "--backend", backend, "--out", str(tmp_path / "w2")]
    monkeypatch.setenv(FAIL, "1")  # the workers inherit it
    code = main([*argv, "--out", str(tmp_path / "serial")])
    serial_err = capsys.readouterr().err
    assert code == main(parallel_argv) != 0
    err = capsys.readouterr().err
    assert err == serial_err and "Traceback" not in err
    assert err.splitlines()[0].startswith("jlm-env evaluate: error: ") and "on clip 09_10" in err
    assert f"{__name__}:{kind}" in err or "short-clip-nan" in err  # the tracker, by its spec or its name
    # The longer clips started first: one at least was done and saved before 09_10 failed.
    done = _clip_files(tmp_path / "w2")
    assert done and not any("09_10" in name for name in done)
    monkeypatch.delenv(FAIL)
    assert main(parallel_argv) == 0
    assert main([*argv, "--out", str(tmp_path / "clean")]) == 0
    assert _metrics(tmp_path / "w2") == _metrics(tmp_path / "clean")
    now = _clip_files(tmp_path / "w2")
    assert {k: now[k] for k in done} == done  # kept, not redone


def test_worker_options_are_checked_before_anything_is_written(shared_data, tmp_path, capsys, monkeypatch):
    cases = {
        "--workers must be 0": ["--workers", "-1"],
        "--ray-address needs --backend ray": ["--ray-address", "127.0.0.1:6379"],
    }
    monkeypatch.setitem(sys.modules, "ray", None)  # Ray not installed
    cases["--backend ray needs Ray, an optional dependency: pip install 'jlm-env[ray]'"] = [
        "--backend",
        "ray",
    ]
    for expected, extra in cases.items():
        out = tmp_path / "run"
        assert main([*RUN, "--tracker", "tpose", *extra, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1, err
        assert not out.exists()


def test_a_tracker_object_that_cannot_be_pickled_is_named(tmp_path):
    class Local(ShortClipNaN):  # defined in a function: pickle cannot find it again
        name = "local"

    with pytest.raises(ValueError, match="tracker 'local' is an object that cannot be sent"):
        parallel.make_pool("process", 2, parallel.TrackerSetup({"local": Local()}))
    assert parallel.make_pool("process", 1, parallel.TrackerSetup({"local": Local()})) is None  # serial


def test_a_local_ray_cluster_writes_the_serial_metrics(serial, tmp_path, monkeypatch, capsys):
    _local_ray(monkeypatch)
    out = tmp_path / "ray"
    assert main([*SCORED, "--backend", "ray", "--workers", "2", "--out", str(out)]) == 0, (
        capsys.readouterr().err
    )
    assert _metrics(out) == _metrics(serial)
    assert _per_clip(out) == _per_clip(serial)
