"""Per-frame streaming latency of every tracker and configuration, on 1 and 2 threads, fp32 and bf16.

For each (tracker, threads, dtype): the stream is primed with a full window of a real CMU clip (07_01 walk,
every second frame = 60 fps; a synthetic clip without the data), then ``act`` is timed frame by frame. The
bf16 runs also report how far their poses are from the same tracker's fp32 poses on the same frames, as
joint positions after head alignment (FK on the tracker's skeleton, both bodies' heads on the tracked head).
Models use the shipped weights when present, else a fresh initialisation (latency does not depend on the
values; the bf16 deviation of untrained weights is only indicative). Goals: jlm:small <= 5 ms/frame on one
thread; jlm:paper <= 150 ms/frame on 2 threads with bf16 and within 5 mm of its fp32 output.

It also times a stock ``nn.TransformerEncoderLayer`` of jlm:paper's size (width 512, 8 heads, feed-forward
2048, over 45 x 41 tokens) in fp32, under bf16 autocast and with its weights cast to bf16 once, on the same
machine in the same run: the bf16/fp32 speed-up this CPU offers, beside the one jlm:paper gets. Since this
machine kind's speed drifts by up to 1.45x between minutes, ``paper_vs_plain/threadsN`` also measures the
two side by side: rounds of one jlm:paper frame in fp32, one in bf16 and the stock layer in its three
modes, one after another, the ratios taken within each round, then their median; with ``stock_layers_x12``,
what twelve stock bf16 layers (jlm:paper runs twelve per frame) cost in the same rounds. The jlm trackers
also run ``bf16_compiled``: bf16 with ``compile=True`` (their steady streaming step through
``torch.compile``, compiled during the warm-up; ``policies.jlm.JLMTracker``), in the rounds too, and
jlm:small also ``fp32_compiled`` (what ``jlm-env serve --compile`` runs; ``vs_fp32_eager_mm``: its distance
from the eager poses).

``python -m bench trackers``; ``JLM_BENCH_TRACKERS=jlm:small,jlm:paper`` restricts the set (``none``: only the
plain layer) and writes ``bench/results/trackers-<set>.json`` instead of ``trackers.json``.
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np
import torch

from bench.common import write_result
from jlm_env.paths import shared_data_dir
from jlm_env.pose import head_aligned_translation, pose_to_rotations
from jlm_env.signals import POS, sparse_signal
from jlm_env.skeleton import Skeleton, forward_kinematics

#: tracker -> frames timed per setting (the paper model takes ~1 s per fp32 frame on this machine kind).
FRAMES = {"tpose": 200, "avatarposer": 60, "agrol-mlp": 20, "jlm:small": 120, "jlm:paper": 4}
#: settings timed per tracker or family (default fp32 and bf16); jlm also with its compiled steady step,
#: the small one in fp32 too (what ``jlm-env serve --compile`` runs)
DTYPES = {
    "jlm:small": ("fp32", "fp32_compiled", "bf16", "bf16_compiled"),
    "jlm": ("fp32", "bf16", "bf16_compiled"),
}
#: jlm:paper's settings in the interleaved rounds
PAPER_ROUNDS = ("fp32", "bf16", "bf16_compiled")


def setting(dtype: str) -> dict[str, bool]:
    """A setting's name (``fp32``, ``bf16``, ``bf16_compiled``, ...) -> :func:`make`'s keywords."""
    return {"bf16": dtype.startswith("bf16"), "compile": dtype.endswith("_compiled")}


def load_signals() -> tuple[np.ndarray, str]:
    data = shared_data_dir()
    path = None if data is None else data / "cmu-bvh" / "05_01.bvh"
    if path is not None and path.is_file():
        from jlm_env.data.dataset import read_motion_file

        clip = read_motion_file(path)
        glob, pos = clip.global_rotations[::2], clip.joint_positions[::2]
        return sparse_signal(glob, pos), "CMU 05_01 at 60 fps (stride 2)"
    from tests.conftest import make_synthetic_clip

    clip = make_synthetic_clip(400)
    return sparse_signal(clip.global_rotations, clip.joint_positions), "synthetic clip"


def make(spec: str, bf16: bool, compile: bool = False):  # noqa: A002 - torch.compile's name
    """(tracker, where its weights came from); ``compile``: the jlm trackers' compiled steady step."""
    from jlm_env.trackers import make_tracker
    from policies.registration import learned

    if spec == "tpose":
        return make_tracker("tpose"), "none"
    registration, config = learned(spec)
    kwargs = {"compile": True} if compile else {}
    if registration.default_weights(config).is_file():
        return make_tracker(spec, bf16=bf16, **kwargs), registration.default_weights(config).name
    torch.manual_seed(0)
    model = registration.build_model(config).eval()
    return registration.tracker_for(model, spec, bf16=bf16, **kwargs), "random-init"


def skeleton_for(tracker) -> Skeleton:
    body = getattr(getattr(getattr(tracker, "model", None), "config", None), "body", "neutral")
    return Skeleton.smpl(body)


def aligned_positions(poses: np.ndarray, signals: np.ndarray, skel: Skeleton) -> np.ndarray:
    local = pose_to_rotations(poses)
    root = head_aligned_translation(local, skel.offsets, signals[:, POS][:, 0:3])
    return forward_kinematics(local, root, skel.offsets)[0]


def stream(tracker, s: np.ndarray, start: int, n: int) -> tuple[np.ndarray, list[float], list[float]]:
    tracker.reset()
    tracker.prime(s[start - tracker.window : start])
    poses, wall, cpu = [], [], []
    for f in s[start : start + n]:
        w0, c0 = time.perf_counter(), time.thread_time()
        poses.append(tracker.act(f))
        wall.append((time.perf_counter() - w0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return np.stack(poses), wall, cpu


def plain_layer(threads: int, repeats: int = 5) -> dict[str, float]:
    """ms per forward of a stock encoder layer of jlm:paper's size: fp32, bf16 autocast, bf16 weights."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    layer = torch.nn.TransformerEncoderLayer(512, 8, 2048, dropout=0.1, batch_first=True).eval()
    x = torch.randn(45, 41, 512)
    half = torch.nn.TransformerEncoderLayer(512, 8, 2048, dropout=0.1, batch_first=True).eval()
    half.load_state_dict(layer.state_dict())
    half = half.to(torch.bfloat16)

    def ms(fn) -> float:
        with torch.inference_mode():
            fn()  # warm-up
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                times.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(times)

    def autocast() -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return layer(x)

    fp32, auto, weights = ms(lambda: layer(x)), ms(autocast), ms(lambda: half(x.to(torch.bfloat16)))
    return {
        "fp32_ms": round(fp32, 3),
        "bf16_autocast_ms": round(auto, 3),
        "bf16_weights_ms": round(weights, 3),
        "speedup_autocast": round(fp32 / auto, 2),
        "speedup_weights": round(fp32 / weights, 2),
    }


def paper_vs_plain(threads: int, s: np.ndarray, rounds: int = 8) -> dict[str, float]:
    """jlm:paper streaming and the stock layer interleaved (module docstring): medians over ``rounds``."""
    torch.set_num_threads(threads)
    trackers = {d: make("jlm:paper", **setting(d))[0] for d in PAPER_ROUNDS}
    start = trackers["fp32"].window
    for t in trackers.values():
        t.reset()
        t.prime(s[:start])
        t.act(s[start])  # warm-up
    layer = plain_layer(threads, repeats=1)  # warm-up
    rows = []
    for r in range(rounds):
        frame = s[start + 1 + r]
        row = {}
        for d, t in trackers.items():
            t0 = time.perf_counter()
            t.act(frame)
            row[f"paper_{d}_ms"] = (time.perf_counter() - t0) * 1e3
        layer = plain_layer(threads, repeats=1)
        row.update({k: layer[k] for k in ("fp32_ms", "bf16_autocast_ms", "bf16_weights_ms")})
        rows.append(row)
    med = {k: statistics.median(row[k] for row in rows) for k in rows[0]}
    ours = [row["paper_fp32_ms"] / row["paper_bf16_ms"] for row in rows]
    share = [o / (row["fp32_ms"] / row["bf16_autocast_ms"]) for o, row in zip(ours, rows, strict=True)]
    compiled = [row["paper_fp32_ms"] / row["paper_bf16_compiled_ms"] for row in rows]
    return {
        "rounds": rounds,
        **{k: round(v, 3) for k, v in med.items()},
        "stock_layers_x12_bf16_weights_ms": round(12 * med["bf16_weights_ms"], 1),
        "jlm_paper_speedup_median": round(statistics.median(ours), 2),
        "share_of_autocast_speedup_median": round(statistics.median(share), 2),
        "share_min": round(min(share), 2),
        "share_max": round(max(share), 2),
        "jlm_paper_compiled_speedup_median": round(statistics.median(compiled), 2),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    chosen = os.environ.get("JLM_BENCH_TRACKERS")
    specs = [] if chosen == "none" else chosen.split(",") if chosen else list(FRAMES)
    s, source = load_signals()
    results: dict[str, object] = {
        "signal": source,
        "note": "ms per streamed frame after a primed window; "
        "cpu_ms = thread CPU time (the machine may be shared)",
    }
    for spec in specs:
        n = FRAMES.get(spec, 20)
        for threads in (1, 2):
            torch.set_num_threads(threads)
            fp32_poses = None
            for dtype in DTYPES.get(spec, DTYPES.get(spec.split(":")[0], ("fp32", "bf16"))):
                tracker, weights = make(spec, **setting(dtype))
                start = max(tracker.window, 1)
                if len(s) < start + n:
                    raise ValueError(f"bench signal has {len(s)} frames, {spec} needs {start + n}")
                stream(tracker, s, start, min(2, n))  # warm-up (allocations, oneDNN kernels, compiling)
                poses, wall, cpu = stream(tracker, s, start, n)
                entry = {
                    "ms_per_frame_median": round(statistics.median(wall), 3),
                    "ms_per_frame_mean": round(statistics.fmean(wall), 3),
                    "cpu_ms_per_frame_median": round(statistics.median(cpu), 3),
                    "frames": n,
                    "window": tracker.window,
                    "weights": weights,
                    "load_average_1min": round(os.getloadavg()[0], 2),
                }
                model = getattr(tracker, "model", None)
                if model is not None:
                    entry["parameters"] = sum(p.numel() for p in model.parameters())
                if dtype == "fp32":
                    fp32_poses = poses
                elif spec != "tpose":  # bf16, or fp32 compiled: how far from the eager fp32 poses
                    frames = s[start : start + n]
                    skel = skeleton_for(tracker)
                    d = (
                        np.linalg.norm(
                            aligned_positions(poses, frames, skel)
                            - aligned_positions(fp32_poses, frames, skel),
                            axis=-1,
                        )
                        * 1e3
                    )
                    name = "bf16_vs_fp32" if setting(dtype)["bf16"] else "vs_fp32_eager"
                    entry[f"{name}_mm_mean"] = round(float(d.mean()), 3)
                    entry[f"{name}_mm_max"] = round(float(d.max()), 3)
                results[f"{spec}/threads{threads}/{dtype}"] = entry
                print(spec, threads, dtype, entry, flush=True)
    for threads in (1, 2):
        results[f"plain_layer/threads{threads}"] = layer = plain_layer(threads)
        paper = [results.get(f"jlm:paper/threads{threads}/{d}") for d in ("fp32", "bf16")]
        if all(isinstance(p, dict) for p in paper):
            ours = paper[0]["ms_per_frame_median"] / paper[1]["ms_per_frame_median"]
            layer["jlm_paper_speedup"] = round(ours, 2)
            layer["jlm_paper_share_of_autocast_speedup"] = round(ours / layer["speedup_autocast"], 2)
        print("plain layer", threads, layer, flush=True)
    if "jlm:paper" in specs:
        for threads in (1, 2):
            results[f"paper_vs_plain/threads{threads}"] = side = paper_vs_plain(threads, s)
            print("side by side", threads, side, flush=True)
    # a restricted set goes to its own file: the full run's results stay as they were
    write_result(
        "trackers" if not chosen else "trackers-" + chosen.replace(":", "_").replace(",", "+"), results
    )


if __name__ == "__main__":
    main()
