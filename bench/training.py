"""Training throughput of every learned tracker and configuration: samples (windows) and frames per second.

One optimisation step is what ``jlm-env train`` does per step: forward, the tracker's loss, backward, gradient
clipping and Adam, on real augmented ``cmu-sample`` train batches (``policies.data.WindowBatches``; batch
assembly is timed separately). Each (tracker, threads, precision) setting takes one warm-up step and then the
median of the timed steps. Batches: 32 windows (agrol-mlp 8 windows of 196 frames, about the same frames
per step; ``jlm:paper`` 4 windows, since one paper step takes tens of seconds on a CPU).

``python -m bench training``; ``JLM_BENCH_TRACKERS=jlm:small,avatarposer`` restricts the set.
"""

from __future__ import annotations

import os
import statistics
import time

import torch
from torch import nn

from bench.common import write_result

#: tracker -> (windows per batch, timed steps)
SETTINGS = {"avatarposer": (32, 5), "agrol-mlp": (8, 5), "jlm:small": (32, 5), "jlm:paper": (4, 2)}


def step(
    model: nn.Module, loss_fn, optimizer: torch.optim.Optimizer, batch: dict[str, torch.Tensor], bf16: bool
) -> None:
    """One optimisation step: forward, loss, backward, clip, Adam."""
    from policies.losses import make_targets

    with torch.autocast(device_type="cpu", dtype=torch.bfloat16, enabled=bf16):
        outputs = model(batch["signal"])
    loss, _ = loss_fn({k: v.float() for k, v in outputs.items()}, make_targets(batch))
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    optimizer.step()


def main() -> None:
    from jlm_env.paths import shared_data_dir
    from policies.augment import AugmentConfig
    from policies.data import WindowBatches, WindowConfig
    from policies.registration import learned
    from policies.train import load_protocol

    if shared_data_dir() is None:
        raise SystemExit("bench training needs the cmu-sample data (../shared/data or $JLM_ENV_DATA)")
    train_clips, _ = load_protocol("cmu-sample")
    chosen = os.environ.get("JLM_BENCH_TRACKERS")
    specs = chosen.split(",") if chosen else list(SETTINGS)
    results: dict[str, object] = {
        "note": "one optimisation step = forward + loss + backward + clip + Adam; "
        "samples = windows; batch assembly timed apart"
    }
    for spec in specs:
        batch_size, steps = SETTINGS.get(spec, (8, 3))
        torch.manual_seed(0)
        registration, config = learned(spec)
        model = registration.build_model(config).train()
        window = int(model.config.window)
        data = WindowBatches(
            train_clips,
            WindowConfig(window=window, batch_size=batch_size, augment=AugmentConfig(0.5, 180.0)),
            seed=0,
        )
        t0 = time.perf_counter()
        batches = [data[i] for i in range(steps + 1)]
        assembly_ms = (time.perf_counter() - t0) / len(batches) * 1e3
        loss_fn = registration.loss
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)

        for threads in (1, 2):
            torch.set_num_threads(threads)
            for precision in ("fp32", "bf16"):
                step(model, loss_fn, optimizer, batches[0], precision == "bf16")  # warm-up
                times = []
                for batch in batches[1:]:
                    t = time.perf_counter()
                    step(model, loss_fn, optimizer, batch, precision == "bf16")
                    times.append(time.perf_counter() - t)
                s = statistics.median(times)
                entry = {
                    "s_per_step_median": round(s, 3),
                    "windows_per_s": round(batch_size / s, 2),
                    "frames_per_s": round(batch_size * window / s, 1),
                    "batch_windows": batch_size,
                    "window": window,
                    "steps_timed": steps,
                    "batch_assembly_ms": round(assembly_ms, 1),
                    "parameters": sum(p.numel() for p in model.parameters()),
                    "load_average_1min": round(os.getloadavg()[0], 2),
                }
                results[f"{spec}/threads{threads}/{precision}"] = entry
                print(spec, threads, precision, entry, flush=True)
    write_result("training", results)


if __name__ == "__main__":
    main()
