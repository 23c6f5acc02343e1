"""The live benchmark's verdicts: each goal judged from a run's figures (docs/live.md, "Benchmarks")."""

from __future__ import annotations

from bench.live import goals, goals_table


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
    assert four["onnxruntime"] == {"in_step": 0, "staggered": 0, "met": True}
    assert four["pytorch_compiled"] == {"in_step": 0, "staggered": 3, "met": False}
    assert four["floor_tpose"] == {"in_step": 0, "met": True}  # a staggered name is not a server
    assert g["onnxruntime_no_slower"] == {"onnxruntime": 3.5, "pytorch": 3.2, "met": False}
    table = goals_table(g)
    assert "0, 3  NOT met" in table and "3.50 against 3.20 ms  NOT met" in table
