"""Shared benchmark helpers: machine description, timing, and result files."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jlm_env.io_utils import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    for mod in ("numpy", "torch", "mujoco"):
        try:
            info[mod] = __import__(mod).__version__
        except ImportError:
            pass
    try:
        info["git_commit"] = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=RESULTS.parent.parent
        ).stdout.strip()
    except OSError:
        pass
    return info


def best_time(fn: Callable[[], Any], repeat: int = 3, number: int = 1) -> float:
    """Best wall time (s) of ``number`` calls of ``fn`` over ``repeat`` tries."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def write_result(name: str, results: dict[str, Any]) -> Path:
    """Write ``bench/results/NAME.json`` with the machine it ran on, and print it."""
    payload = {"benchmark": name, "machine": machine(), "results": results}
    path = atomic_write_json(RESULTS / f"{name}.json", payload)
    for k, v in results.items():
        print(f"{name}: {k} = {v}")
    return path
