"""Live tracking: end-to-end latency (client send -> body received) over loopback, several clients at once,
and onnxruntime against PyTorch per frame (docs/live.md).

* ``tracker_ms``: ``act`` per frame alone, one thread: PyTorch ``jlm:small`` and its ONNX export run by
  onnxruntime (``policies.onnx_tracker``), same frames; goal: onnxruntime no slower. ``pytorch_batch4``:
  ``act_batch`` of four streams at once (what the server runs for four clients in step), per batch.
* ``latency_90hz``: ``jlm-env serve`` in a subprocess pinned to one core (tracker work on its event loop,
  one intra-op thread), one client (this process, on the other core) streaming a clip at 90 Hz in real
  time; p50/p90/p99/max in ms; goal p50 <= 6 ms, p99 <= 15 ms. With the PyTorch tracker and the ONNX one,
  each also with ``--busy-poll`` (``latency_90hz_*_busy_poll``: the server's loop never sleeps).
* ``four_clients_60hz``: four clients at 60 Hz each at once (started together, so in step), the server
  on every core: PyTorch with its tracker work on the event loop (the default; each round of four frames
  one batched step), onnxruntime (no batched step) with a worker per core; ``missed``
  counts frames whose body did not come back within one frame period (16.7 ms) or at all (``late`` +
  ``dropped`` + ``lost``); goal: none. ``four_clients_60hz_staggered``: the same, the clients a quarter
  period apart (out of step, as independent headsets are: a frame is batched only with those that
  arrived while the server was busy). PyTorch also with ``--workers 1`` (``*_workers1``: the batch in a
  worker thread, the event loop reading and sending meanwhile, the two taking the GIL from each other).
``pytorch_compiled``: the same PyTorch tracker served with ``--compile`` (its streaming steps, one stream
and a batch of streams, compiled at startup and shared by the sessions), in every case the plain one runs
in but ``_workers1``, and four clients also with ``--busy-poll --arrival client``
(``*_pytorch_compiled_busy_poll``: the server's loop never sleeps, and arrival times come from the
clients' clocks); ``tracker_ms`` has its ``act`` and its batch of four too.
``four_clients_60hz_floor_tpose``: the four clients in step against ``tpose``, a tracker that costs
nothing, as a control: what it misses is the machine's (and the measuring client's), not a tracker's
(``four_clients_60hz_staggered_floor_tpose``: the same, staggered).
The measuring client keeps no bodies (``stream(..., keep_bodies=False)``), so that its own garbage
collections do not pause it.

Each case also records the server's own work per frame from its ``/stats`` (parse, session, tracker,
reply; wall and CPU ms of its thread, a batch's time shared among its frames), the batch sizes, and the
tracker's CPU ms: on a machine that others load, CPU time is what the server costs, and the wall-clock
latency shows the contention on top (``load_average_1min``).

``goals``: each server judged against the three goals above, also printed as a table at the end.

Everything talks to 127.0.0.1; every stream is a bounded clip with timeouts. ``python -m bench live``;
``JLM_BENCH_LIVE_SECONDS`` sets the clip length (default 10 s).
"""

from __future__ import annotations

import asyncio
import gc
import json
import os
import statistics
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

from bench.common import write_result
from jlm_env.live.client import Replay, load_clip, replay_messages, stream, summary
from jlm_env.pipeline import clip_signals
from jlm_env.trackers import make_tracker

SECONDS = float(os.environ.get("JLM_BENCH_LIVE_SECONDS", "10"))


def bench_clip():
    """CMU 07_05 (a walk) when the data is there, else a synthetic clip."""
    try:
        clip, name = load_clip("07_05"), "CMU 07_05"
    except (ValueError, FileNotFoundError):
        from tests.conftest import make_synthetic_clip

        clip, name = make_synthetic_clip(int(SECONDS * 60) + 1), "synthetic"
    while clip.num_frames < SECONDS * clip.fps + 1:  # loop a short clip: back and forth keeps it smooth
        clip = clip.with_(
            root_translation=np.concatenate([clip.root_translation, clip.root_translation[::-1]]),
            local_rotations=np.concatenate([clip.local_rotations, clip.local_rotations[::-1]]),
            contacts=None,
        )
    return clip[: int(SECONDS * clip.fps) + 1], name


def per_frame_ms(tracker, signals: np.ndarray) -> dict[str, float]:
    """Wall and CPU (this thread's) ms of ``act`` per frame, median and mean."""
    tracker.reset()
    tracker.prime(signals[: tracker.window])
    wall, cpu = [], []
    for f in signals[tracker.window :]:
        w0, c0 = time.perf_counter(), time.thread_time()
        tracker.act(f)
        wall.append((time.perf_counter() - w0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return {
        "wall_p50": round(statistics.median(wall), 3),
        "wall_mean": round(statistics.fmean(wall), 3),
        "cpu_p50": round(statistics.median(cpu), 3),
    }


def server_stats(url: str) -> dict:
    """The server's ``/stats`` (its own work per frame, wall and CPU ms)."""
    http = url.replace("ws://", "http://").rsplit("/", 1)[0] + "/stats"
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    with opener.open(http, timeout=10) as r:
        doc = json.load(r)
    keys = ("work_wall_ms", "work_cpu_ms", "batch_sizes", "batch_wall_ms", "dropped")
    return {k: doc[k] for k in keys if k in doc}


def per_batch_ms(tracker, signals: np.ndarray, streams: int = 4) -> dict[str, float]:
    """Wall and CPU ms of one ``act_batch`` of ``streams`` sessions (each its own place in the clip)."""
    from jlm_env.live.server import session_tracker

    sessions = [session_tracker(tracker) for _ in range(streams)]
    offsets = [k * 7 for k in range(streams)]
    for s, a in zip(sessions, offsets, strict=True):
        s.prime(signals[a : a + tracker.window])
    wall, cpu = [], []
    for k in range(tracker.window, len(signals) - offsets[-1]):
        obs = np.stack([signals[k + a] for a in offsets])
        w0, c0 = time.perf_counter(), time.thread_time()
        tracker.act_batch(sessions, obs)
        wall.append((time.perf_counter() - w0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return {
        "streams": streams,
        "wall_p50": round(statistics.median(wall), 3),
        "cpu_p50": round(statistics.median(cpu), 3),
    }


LATENCY_GOAL_MS = {"p50": 6.0, "p99": 15.0}
FOUR_CLIENT_CASES = (("in_step", "four_clients_60hz_"), ("staggered", "four_clients_60hz_staggered_"))


def goals(results: dict) -> dict:
    """The three live goals (docs/live.md, "Benchmarks") judged from a run's ``results``, server by server.

    ``latency_90hz``: p50 <= 6 ms and p99 <= 15 ms (one client, one core). ``four_clients_60hz``: no frame
    missed by any client, in step and staggered (``missed`` is the most any one client missed in each).
    ``onnxruntime_no_slower``: ``act`` per frame (wall p50) of onnxruntime against eager PyTorch.
    The ``floor_tpose`` servers are a control and are judged too: a miss there is the machine's."""
    latency = {}
    for key, r in results.items():
        if key.startswith("latency_90hz_"):
            pct = r["latency_ms"]
            met = all(pct[k] is not None and pct[k] <= v for k, v in LATENCY_GOAL_MS.items())
            latency[key.removeprefix("latency_90hz_")] = {"p50": pct["p50"], "p99": pct["p99"], "met": met}
    four: dict[str, dict] = {}
    for key, r in results.items():
        for case, prefix in FOUR_CLIENT_CASES:
            name = key.removeprefix(prefix)
            if key.startswith(prefix) and not name.startswith("staggered_"):
                four.setdefault(name, {})[case] = max(c["missed"]["total"] for c in r["clients"])
    for entry in four.values():  # a run that lacks one of the two cases has not shown the goal
        entry["met"] = len(entry) == len(FOUR_CLIENT_CASES) and all(v == 0 for v in entry.values())
    out: dict = {"latency_90hz": latency, "four_clients_60hz": four}
    ms = results.get("tracker_ms", {})
    if "onnxruntime" in ms and "pytorch" in ms:
        onnx, torch_ms = ms["onnxruntime"]["wall_p50"], ms["pytorch"]["wall_p50"]
        out["onnxruntime_no_slower"] = {"onnxruntime": onnx, "pytorch": torch_ms, "met": onnx <= torch_ms}
    return out


def goals_table(judged: dict) -> str:
    """``goals`` as lines to read at the end of a run: each server, its figures, met or not."""
    lines = ["goal: one client at 90 Hz, p50 <= 6 ms and p99 <= 15 ms"]
    for name, g in judged["latency_90hz"].items():
        figures = " / ".join("-" if g[k] is None else f"{g[k]:.2f}" for k in LATENCY_GOAL_MS)
        lines.append(f"  {name:<40} {figures:>15} ms  {'met' if g['met'] else 'NOT met'}")
    lines.append("goal: four clients at 60 Hz, none missed (the most one client missed: in step, staggered)")
    for name, g in judged["four_clients_60hz"].items():
        counts = ", ".join(str(g.get(case, "-")) for case, _ in FOUR_CLIENT_CASES)
        lines.append(f"  {name:<40} {counts:>14}  {'met' if g['met'] else 'NOT met'}")
    if "onnxruntime_no_slower" in judged:
        g = judged["onnxruntime_no_slower"]
        lines.append(
            f"goal: onnxruntime per frame no slower than PyTorch: {g['onnxruntime']:.2f} against "
            f"{g['pytorch']:.2f} ms  {'met' if g['met'] else 'NOT met'}"
        )
    return "\n".join(lines)


def run_streams(url: str, clip, rate: float, clients: int, stagger: float = 0.0) -> list[dict]:
    """``clients`` streams of ``clip`` at once, client k starting ``k * stagger`` periods after the first."""
    messages = replay_messages(clip, Replay("openxr", rate=rate, clock_offset=1000.0))

    async def one(k: int):
        await asyncio.sleep(k * stagger / rate)
        return await stream(url, messages, "openxr", speed=1.0, timeout=20.0, keep_bodies=False)

    async def all_streams():
        return await asyncio.gather(*(one(k) for k in range(clients)))

    return [summary(r, 1.0 / rate) for r in asyncio.run(all_streams())]


def main() -> None:
    from tests.live_helpers import serve_process

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    from policies.export_onnx import export_onnx
    from policies.onnx_tracker import OnnxTracker

    torch.set_num_threads(1)
    clip, source = bench_clip()
    cpus = sorted(os.sched_getaffinity(0))
    server_cpu, client_cpus = {cpus[0]}, set(cpus[1:]) or {cpus[0]}
    results: dict = {"clip": f"{source}, {SECONDS:g} s", "one_core_server_cpu": sorted(server_cpu)}
    results["load_average_1min_start"] = round(os.getloadavg()[0], 2)
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path = export_onnx(make_tracker("jlm"), Path(tmp) / "jlm.onnx")
        signals = clip_signals(clip)
        results["tracker_ms"] = {
            "pytorch": per_frame_ms(make_tracker("jlm"), signals),
            "onnxruntime": per_frame_ms(OnnxTracker(onnx_path), signals),
            "pytorch_batch4": per_batch_ms(make_tracker("jlm"), signals),
        }
        compiled = make_tracker("jlm", compile=True)
        compiled.warm_up(max_batch=4)
        results["tracker_ms"]["pytorch_compiled"] = per_frame_ms(compiled, signals)
        results["tracker_ms"]["pytorch_compiled_batch4"] = per_batch_ms(compiled, signals)
        # the measuring client too: its full collections over torch's and the export's objects stopped
        # all four streams for up to 256 ms, whose frames then came in a burst (docs/live.md, "Pauses")
        gc.collect()
        gc.freeze()
        trackers = {
            "pytorch": ["--tracker", "jlm"],
            "pytorch_compiled": ["--tracker", "jlm", "--compile"],
            "onnxruntime": ["--tracker", "policies.onnx_tracker:OnnxTracker", "--weights", str(onnx_path)],
        }
        for name, args in trackers.items():
            # one client at 90 Hz, the server on one core, tracker work on its event loop (nothing to overlap)
            # (and the same with --busy-poll: the loop never sleeps, so the core stays awake between frames)
            os.sched_setaffinity(0, client_cpus)
            for suffix, poll in (("", []), ("_busy_poll", ["--busy-poll"])):
                with serve_process(*args, "--workers", "0", *poll, timeout=600.0, cpus=server_cpu) as url:
                    run_streams(url, clip[:61], 60.0, 1)  # warm-up
                    results[f"latency_90hz_{name}{suffix}"] = dict(
                        run_streams(url, clip, 90.0, 1)[0], server=server_stats(url)
                    )
            # four clients at 60 Hz, the server on every core: PyTorch runs a round of the four frames as
            # one batch on its event loop (the default); onnxruntime, which has no batched step, runs frames
            # side by side in a worker per core. PyTorch also with the batch in a worker thread
            # (``_workers1``: the event loop reading and sending meanwhile, the two sharing the GIL), and
            # compiled also with ``--busy-poll`` (its batches cost less after no sleep) and arrival times by
            # the client's clock (without them a polling server's rounds split; docs/live.md)
            os.sched_setaffinity(0, set(cpus))
            on_loop = ("", ["--workers", "0"])
            variants = {
                "pytorch": [on_loop, ("_workers1", ["--workers", "1"])],
                "pytorch_compiled": [
                    on_loop,
                    ("_busy_poll", ["--workers", "0", "--busy-poll", "--arrival", "client"]),
                ],
            }.get(name, [("", ["--workers", str(len(cpus))])])
            for suffix, options in variants:
                for case, stagger in (("four_clients_60hz", 0.0), ("four_clients_60hz_staggered", 0.25)):
                    with serve_process(*args, *options, timeout=600.0) as url:
                        run_streams(url, clip[:61], 60.0, 1)
                        results[f"{case}_{name}{suffix}"] = {
                            "clients": run_streams(url, clip, 60.0, 4, stagger),
                            "server": server_stats(url),
                        }
    # the floor: the same four clients in step, the same server, and a tracker that costs nothing (tpose):
    # frames late here are the machine's and the measuring client's, not any tracker's
    floors = (("four_clients_60hz_floor_tpose", 0.0), ("four_clients_60hz_staggered_floor_tpose", 0.25))
    for case, stagger in floors:
        with serve_process("--tracker", "tpose", timeout=600.0) as url:
            run_streams(url, clip[:61], 60.0, 1)
            results[case] = {"clients": run_streams(url, clip, 60.0, 4, stagger), "server": server_stats(url)}
    results["load_average_1min"] = round(os.getloadavg()[0], 2)
    results["goals"] = goals(results)
    write_result("live", results)
    print(goals_table(results["goals"]))
