"""The live benchmark's verdicts: each goal judged from a run's figures (docs/live.md, "Benchmarks")."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from bench.live import goals, goals_table

ROOT = Path(__file__).resolve().parent.parent


def _clients(*missed: int) -> dict:
    return {"clients": [{"missed": {"total": m}} for m in missed], "server": {}}


def test_goals_judge_each_server_from_its_figures() -> None:
    results = {
        "tracker_ms": {"pytorch": {"wall_p50": 3.2}, "onnxruntime": {"wall_p50": 3.5}},
        "latency_90hz_pytorch": {"latency_ms": {"p50": 6.4, "p99": 9.0}},
        "latency_90hz_onnxruntime": {"latency_ms": {"p50": 3.9, "p99": 15.0}},
        "latency_90hz_empty": {"latency_ms": {"p50": None, "p99": None}},
        "four_clients_60hz_onnxruntime": _clients(0, 0, 0, 0),
        "four_clients_60hz_staggered_onnxruntime": _clients(0, 0, 0, 0),
        "four_clients_60hz_pytorch_compiled": _clients(0, 0, 0, 0),
        "four_clients_60hz_staggered_pytorch_compiled": _clients(0, 2, 0, 3),
        "four_clients_60hz_floor_tpose": _clients(0, 0, 0, 0),
    }
    g = goals(results)
    assert g["latency_90hz"]["pytorch"]["met"] is False  # p50 over 6 ms
    assert g["latency_90hz"]["onnxruntime"]["met"] is True  # p99 of exactly 15 ms is within the goal
    assert g["latency_90hz"]["empty"]["met"] is False  # no latencies is not a pass
    four = g["four_clients_60hz"]
    assert set(four) == {"onnxruntime", "pytorch_compiled", "floor_tpose"}  # "staggered_..." is not a server
    assert four["onnxruntime"] == {"in_step": 0, "staggered": 0, "met": True}
    assert four["pytorch_compiled"] == {"in_step": 0, "staggered": 3, "met": False}
    assert four["floor_tpose"] == {"in_step": 0, "met": False}  # no staggered run: the goal not shown
    assert g["onnxruntime_no_slower"] == {"onnxruntime": 3.5, "pytorch": 3.2, "met": False}
    table = goals_table(g)
    assert "0, 3  NOT met" in table and "3.50 against 3.20 ms  NOT met" in table


def test_history_rows_mark_the_runs_that_met_the_four_client_goal() -> None:
    """``scripts/live_goals.py --history``: one row per committed run, a server bold where none missed."""
    spec = importlib.util.spec_from_file_location("live_goals", ROOT / "scripts" / "live_goals.py")
    live_goals = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(live_goals)
    machine = {
        "cpu": "AMD EPYC 7B13 64-Core Processor",
        "date": "2026-12-24T03:57:44+00:00",
        "git_commit": "abc1234",
    }
    results = {
        "four_clients_60hz_onnxruntime": _clients(0, 0, 0, 0),
        "four_clients_60hz_staggered_onnxruntime": _clients(0, 0, 0, 0),
        "four_clients_60hz_pytorch": _clients(1, 0, 0, 0),
        "four_clients_60hz_staggered_pytorch": _clients(0, 7, 2, 0),
    }
    rows = live_goals.history_table([{"machine": machine, "results": results}]).splitlines()
    assert len(rows) == 3 and rows[0].startswith("| run (code) |")
    cells = [c.strip() for c in rows[2].strip("|").split("|")]
    assert cells[:2] == ["abc1234", "AMD EPYC, 2026-12-24T03:57"]
    by_server = dict(zip(live_goals.SERVERS, cells[2:], strict=True))
    assert by_server["onnxruntime"] == "**0 / 0**" and by_server["pytorch"] == "1 / 7"
    assert by_server["pytorch_compiled"] == "-"
