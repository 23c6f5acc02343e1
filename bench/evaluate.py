"""The whole cmu-sample test evaluation of every built-in tracker (those with weights), in both modes:
wall seconds and frames per second per tracker, physics replay included; and the batched run again with
2 worker processes (``evaluate --workers 2``), its speed-up over 1 and whether its figures agree.

``python -m bench evaluate``; ``python -m bench.evaluate --max-frames 300`` for a quick run (``--tracker``
and ``--weights NAME=PATH`` pick other trackers or weight files; ``--modes batched`` one mode; ``--bf16``
adds a batched run with the learned trackers under bf16 autocast, ``evaluate --bf16``, and how far its
MPJPE is from fp32's; ``--workers N`` the parallel run's workers, 0 none).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from bench.common import write_result
from jlm_env.evaluation.cli import EvaluationRequest, run_evaluation
from jlm_env.evaluation.results import GROUND_TRUTH
from jlm_env.trackers import demo_trackers


def measure(
    mode: str,
    max_frames: int | None = None,
    trackers: Sequence[str] | None = None,
    weights: dict[str, str] | None = None,
    bf16: bool = False,
    workers: int = 1,
    threads: int = 0,
) -> dict[str, object]:
    """One fresh evaluation run (no videos) in ``mode`` with ``workers`` worker processes (1: serial);
    per-tracker inference/physics seconds (summed over clips: with workers, more than the wall time).
    ``threads``: torch's intra-op threads of a serial run (0: torch's default; a worker always uses 1)."""
    import torch

    default_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory(prefix=f"bench-evaluate-{mode}-") as tmp:
        t0 = time.perf_counter()
        out = run_evaluation(
            EvaluationRequest(
                trackers=trackers if trackers is not None else demo_trackers(),
                out=Path(tmp) / "run",
                mode=mode,
                max_frames=max_frames,
                videos=0,
                skip_missing_weights=True,
                weights=dict(weights or {}),
                bf16=bf16,
                progress=True,
                workers=workers,
            )
        )
        wall = time.perf_counter() - t0
    torch.set_num_threads(default_threads)
    frames = int(out.doc["frames"])
    per_tracker = {}
    for name, t in out.doc["timings_s"].items():
        busy = t["inference"] + t["physics"]
        per_tracker[name] = {
            "inference_s": round(t["inference"], 2),
            "physics_s": round(t["physics"], 2),
            "frames_per_s": round(frames / busy, 1) if busy > 0 else None,
            "inference_frames_per_s": round(frames / t["inference"], 1)
            if name != GROUND_TRUTH and t["inference"]
            else None,
            "MPJPE_cm": round(out.doc["trackers"].get(name, out.doc["ground_truth"])["MPJPE"], 3),
        }
    return {
        "workers": workers,
        "torch_threads": threads or default_threads if workers == 1 else 1,
        "wall_s": round(wall, 1),
        "frames": frames,
        "clips": max(out.doc["num_clips"].values()),
        "skipped": sorted(out.skipped),
        "trackers": per_tracker,
    }


def main(
    max_frames: int | None = None,
    trackers: Sequence[str] | None = None,
    weights: dict[str, str] | None = None,
    modes: Sequence[str] = ("batched", "streaming"),
    bf16: bool = False,
    workers: int = 2,
) -> None:
    results: dict[str, object] = {}
    for mode in modes:
        results[mode] = one = measure(mode, max_frames, trackers, weights)
        if mode == "batched" and workers > 1:  # right after the serial run, on the same machine
            results[f"batched_{workers}_workers"] = many = measure(
                "batched", max_frames, trackers, weights, workers=workers
            )
            results[f"speed_up_{workers}_workers"] = round(one["wall_s"] / many["wall_s"], 2)  # type: ignore[operator]
            # Against one worker as the workers run (one thread): what adding workers buys. The serial run
            # above already spreads the learned trackers' matrix products over the machine's threads.
            results["batched_1_worker_1_thread"] = single = measure(
                "batched", max_frames, trackers, weights, threads=1
            )
            results[f"speed_up_{workers}_workers_vs_1_worker_1_thread"] = round(
                single["wall_s"] / many["wall_s"],
                2,  # type: ignore[operator]
            )
            # Equal but for the learned trackers' last bits: a worker runs torch on one thread
            # (docs/parallel.md).
            results["workers_agree_MPJPE"] = all(
                abs(v["MPJPE_cm"] - one["trackers"][n]["MPJPE_cm"]) < 1e-3  # type: ignore[index]
                for n, v in many["trackers"].items()  # type: ignore[union-attr]
            )
    if set(modes) == {"batched", "streaming"}:
        b, s = results["batched"]["trackers"], results["streaming"]["trackers"]  # type: ignore[index]
        results["modes_agree_MPJPE"] = all(abs(b[n]["MPJPE_cm"] - s[n]["MPJPE_cm"]) < 1e-3 for n in b)
    if bf16:
        results["batched_bf16"] = bb = measure("batched", max_frames, trackers, weights, bf16=True)
        if "batched" in results:
            b = results["batched"]["trackers"]  # type: ignore[index]
            results["bf16_minus_fp32_MPJPE_cm"] = {
                n: round(v["MPJPE_cm"] - b[n]["MPJPE_cm"], 4) for n, v in bb["trackers"].items() if n in b
            }  # type: ignore[union-attr]
    if weights:
        results["weights"] = dict(weights)
    write_result("evaluate" if max_frames is None else f"evaluate-max{max_frames}", results)


if __name__ == "__main__":
    from jlm_env.evaluation.cli import _weights

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--tracker", action="append", default=None)
    ap.add_argument("--weights", action="append", default=[], metavar="NAME=PATH")
    ap.add_argument("--modes", nargs="+", choices=("batched", "streaming"), default=["batched", "streaming"])
    ap.add_argument("--bf16", action="store_true", help="also a batched run under bf16 autocast")
    ap.add_argument("--workers", type=int, default=2, help="the parallel batched run's workers (0/1: none)")
    a = ap.parse_args()
    main(a.max_frames, a.tracker or demo_trackers(), _weights(a.weights), a.modes, a.bf16, a.workers)
