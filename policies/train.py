"""Training of the learned trackers: the whole loop in one place (nanoGPT style).

Any tracker with a :class:`~policies.registration.LearnedTracker` registration trains here; its model,
named configurations and loss come from the registration. One run = one folder (``--out runs/NAME``):
``train.csv`` (loss terms per logged step), ``val.csv`` (MPJPE/MPJRE/Jitter... of head-aligned predictions
on the protocol's test split, causal windows), TensorBoard events (``tb/``, when tensorboard is installed),
``checkpoint.pt`` (everything needed to resume exactly: model, optimizer, scheduler, step, python/numpy/
torch RNG states, data sampler state), and at the end ``last.pt`` / ``best.pt`` in the weight-file format
of :func:`policies.registration.save_weights`.

Exact resume: each batch is a pure function of (seed, rank, step) (:mod:`policies.data`), dropout draws
from the torch RNG whose state is checkpointed, and the DataLoader gets its own generator so creating it
does not consume the global RNG. A run killed after a checkpoint and resumed logs the same losses, bit for
bit, as a straight run (on the same machine and thread count).

Multi-GPU / multi-node: launch with ``torchrun --nproc_per_node N -m jlm_env.cli train ...``; ranks use
DDP (NCCL on CUDA, gloo on CPU); each rank draws its own batches (rank is part of the batch seed).
"""

from __future__ import annotations

import csv
import functools
import hashlib
import inspect
import math
import os
import random
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from jlm_env.io_utils import atomic_write, atomic_write_json
from jlm_env.metrics.kinematic import mean_over_sequences
from jlm_env.metrics.robustness import OVER_SEQUENCES
from jlm_env.motion import MotionClip
from jlm_env.pipeline import clip_signals, motion_scores, place_on_clip
from jlm_env.trackers import Tracker
from policies.augment import AugmentConfig
from policies.data import WindowBatches, WindowConfig, to_device
from policies.losses import make_targets, random_token_mask
from policies.registration import LearnedTracker, learned, save_weights
from policies.train_config import TrainConfig, model_overrides

#: consecutive non-finite steps tolerated (skipped) before training stops with an error.
MAX_BAD_STEPS = 10
#: metrics written to val.csv (the first one picks the best checkpoint).
VAL_METRICS: tuple[str, ...] = (
    "MPJPE",
    "MPJRE",
    "Jitter",
    "MPJVE",
    "H-PE",
    "U-PE",
    "L-PE",
    "Flips",
    "MaxTurn",
)


# ----------------------------------------------------------------------------------------- evaluation


def evaluate_tracker(
    tracker: Tracker, clips: Sequence[MotionClip], max_frames: int = 0, progress: bool = False
) -> dict[str, float]:
    """The kinematic and robustness metrics of head-aligned ``tracker.predict`` over clips (means, total
    flips, largest turn), each clip cut to its first ``max_frames`` predicted frames (0 = all): the
    harness's pipeline without physics."""
    rows = []
    for clip in tqdm(clips, desc="eval", leave=False, disable=not progress):
        if max_frames > 0:
            clip = clip[: max_frames + 1]
        rows.append(motion_scores(place_on_clip(tracker.predict(clip_signals(clip)), clip), clip))
    return mean_over_sequences(rows, OVER_SEQUENCES)


def _pick(clips: Sequence[MotionClip], n: int) -> list[MotionClip]:
    """``n`` clips spread evenly over the list (all if n <= 0)."""
    if n <= 0 or n >= len(clips):
        return list(clips)
    return [clips[i] for i in np.linspace(0, len(clips) - 1, n).round().astype(int)]


def load_protocol(protocol: str) -> tuple[list[MotionClip], list[MotionClip]]:
    """(train clips, test clips) of a protocol."""
    from jlm_env.data.dataset import load_split

    return list(load_split(protocol, "train")), list(load_split(protocol, "test"))


# ----------------------------------------------------------------------------------------- run state


@dataclass
class RunState:
    """What the loop carries from step to step, checkpointed with the model."""

    step: int = 0
    best: float = math.inf  # best validation MPJPE so far
    elapsed: float = 0.0  # seconds of optimisation so far
    skipped: int = 0  # updates skipped for a non-finite loss or gradient


def rng_states() -> dict[str, Any]:
    st: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_states(st: dict[str, Any]) -> None:
    random.setstate(st["python"])
    np.random.set_state(st["numpy"])
    torch.set_rng_state(st["torch"])
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def save_checkpoint(
    path: Path,
    cfg: TrainConfig,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    state: RunState,
    world: int,
) -> None:
    """Write ``checkpoint.pt`` atomically on rank 0 (every rank's RNG state, gathered)."""
    rngs: Any = rng_states()
    if world > 1:
        gathered: list[Any] = [None] * world
        torch.distributed.all_gather_object(gathered, rngs)
        rngs = gathered
    if _rank() != 0:
        return
    payload = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "step": state.step,
        "best": state.best,
        "elapsed_s": state.elapsed,
        "skipped": state.skipped,
        "rng": rngs,
        "sampler": {"seed": cfg.seed, "step": state.step},
        "train_config": asdict(cfg),
    }
    atomic_write(path, lambda f: torch.save(payload, f))


def load_checkpoint(
    path: Path,
    cfg: TrainConfig,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    device: torch.device,
) -> RunState:
    """Restore a run from ``checkpoint.pt`` (refused when written by another tracker or step count)."""
    ck = torch.load(path, map_location=device, weights_only=False)
    written = ck["train_config"]
    if written["tracker"] != cfg.tracker or written["steps"] != cfg.steps:
        raise ValueError(
            f"{path}: written by a run with tracker/steps {written['tracker']}/{written['steps']}, "
            f"not {cfg.tracker}/{cfg.steps}"
        )
    model.load_state_dict(ck["model"])
    optimizer.load_state_dict(ck["optimizer"])
    scheduler.load_state_dict(ck["scheduler"])
    state = RunState(int(ck["step"]), float(ck["best"]), float(ck["elapsed_s"]), int(ck.get("skipped", 0)))
    set_rng_states(ck["rng"][_rank()] if isinstance(ck["rng"], list) else ck["rng"])
    if ck["sampler"] != {"seed": cfg.seed, "step": state.step}:
        raise ValueError(f"{path}: sampler state {ck['sampler']} does not match seed {cfg.seed}")
    return state


def export_weights_of_run(
    path: Path,
    model: nn.Module,
    spec: str,
    cfg: TrainConfig,
    state: RunState,
    metrics: dict[str, float] | None,
) -> None:
    """A weight file of the model as trained so far, with the run's configuration and validation."""
    save_weights(
        path,
        model,
        spec,
        step=state.step,
        protocol=cfg.protocol,
        train_config=asdict(cfg),
        val_metrics=metrics,
    )


def weights_digest(model: nn.Module) -> str:
    """SHA-256 of every parameter and buffer (to check that DDP ranks or two runs ended identical)."""
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------------------------------- logs


def truncate_csv(path: Path, last_step: int) -> None:
    """Drop rows logged after ``last_step`` (written before a kill, after the last checkpoint)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    kept = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= last_step]
    atomic_write(path, lambda f: f.write("".join(",".join(r) + "\n" for r in kept).encode()))


class CsvLog:
    """Append-only CSV with a header fixed by the first row."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: list[str] | None = None
        if path.exists() and path.stat().st_size:
            with open(path, newline="") as f:
                self.columns = next(csv.reader(f), None)

    def write(self, row: dict[str, Any]) -> None:
        new = self.columns is None
        if new:
            self.columns = list(row)
        with open(self.path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(self.columns)
            w.writerow([_fmt(row.get(c, "")) for c in self.columns])


def _fmt(v: Any) -> str:
    return repr(float(v)) if isinstance(v, (float, np.floating)) else str(v)


class RunLog:
    """train.csv, val.csv and TensorBoard of a run (rank 0 only; other ranks log nothing)."""

    def __init__(self, out: Path, resumed_at: int, enabled: bool) -> None:
        self.enabled = enabled
        self.train = CsvLog(out / "train.csv") if enabled else None
        self.val = CsvLog(out / "val.csv") if enabled else None
        self.tb = _tensorboard(out, purge_step=resumed_at or None) if enabled else None

    def log_train(self, row: dict[str, Any]) -> None:
        if self.train is not None:
            self.train.write(row)
        if self.tb is not None:
            self.tb.add_scalar("train/loss", row["loss"], row["step"])
            self.tb.add_scalar("train/lr", row["lr"], row["step"])

    def log_val(self, step: int, metrics: dict[str, float]) -> None:
        if self.val is not None:
            self.val.write({"step": step, **{k: metrics[k] for k in VAL_METRICS}})
        if self.tb is not None:
            for k in VAL_METRICS:
                self.tb.add_scalar(f"val/{k}", metrics[k], step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def _tensorboard(out: Path, purge_step: int | None) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is an optional dependency
        print("note: tensorboard is not installed; logging to CSV only", file=sys.stderr)
        return None
    return SummaryWriter(str(out / "tb"), purge_step=purge_step)


# ----------------------------------------------------------------------------------------- the loop


def _rank() -> int:
    return torch.distributed.get_rank() if torch.distributed.is_initialized() else 0


def _setup_distributed(device_arg: str) -> tuple[int, int, torch.device]:
    """(rank, world size, device); initialises the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    cuda = torch.cuda.is_available() and device_arg in ("auto", "cuda")
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend="nccl" if cuda else "gloo")
    rank = _rank() if world > 1 else 0
    if cuda:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local)
    return rank, world, torch.device("cpu" if device_arg == "auto" else device_arg)


def _any_rank(flag: bool, world: int, device: torch.device) -> bool:
    """True on every rank when ``flag`` is true on any (so every rank stops at the same step)."""
    if world <= 1:
        return flag
    t = torch.tensor([float(flag)], device=device)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return bool(t.item())


def validation_tracker(
    registration: LearnedTracker, model: nn.Module, spec: str, cfg: TrainConfig
) -> Tracker:
    """The registration's tracker around the model being trained (causal windows unless ``offline_eval``)."""
    return registration.tracker_for(
        model, spec, bf16=cfg.bf16, **({"offline": True} if cfg.offline_eval else {})
    )


def train(
    cfg: TrainConfig,
    train_clips: Sequence[MotionClip] | None = None,
    test_clips: Sequence[MotionClip] | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Train (or resume) one run; returns a summary (steps, minutes, final/best metrics, paths)."""
    registration, config = learned(cfg.spec)
    spec = registration.spec(config)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    rank, world, device = _setup_distributed(cfg.device)
    master = rank == 0
    out = Path(cfg.out)
    ckpt_path = out / "checkpoint.pt"
    if master:
        out.mkdir(parents=True, exist_ok=True)
    if train_clips is None or test_clips is None:
        tr, te = load_protocol(cfg.protocol)
        train_clips = tr if train_clips is None else train_clips
        test_clips = te if test_clips is None else test_clips

    # ---- model, optimiser, schedule (seeded: every rank builds the same initial weights)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    raw_model = registration.build_model(config, **model_overrides(cfg, registration.model.config_class)).to(
        device
    )
    if cfg.masked_training and not hasattr(raw_model, "frame_tokens"):
        raise ValueError(f"--masked-training: {spec} takes no token mask (AvatarJLM's masked training)")
    optimizer = torch.optim.Adam(raw_model.parameters(), lr=cfg.lr)
    milestone = max(1, int(round(cfg.lr_decay_at * cfg.steps)))
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, [milestone], gamma=cfg.lr_gamma)
    state = RunState()
    if resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path, cfg, raw_model, optimizer, scheduler, device)
        if master:
            truncate_csv(out / "train.csv", state.step)
            truncate_csv(out / "val.csv", state.step)
            print(f"resumed {ckpt_path} at step {state.step}", file=sys.stderr)
    elif resume and master:
        print(f"note: --resume given but {ckpt_path} does not exist; starting from step 0", file=sys.stderr)
    model = raw_model
    if world > 1:
        model = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )

    # ---- data: batches are pure functions of (seed, rank, step), so the sampler state is the step
    wcfg = WindowConfig(
        window=int(raw_model.config.window),
        batch_size=cfg.batch_size,
        augment=AugmentConfig(
            cfg.mirror_probability, cfg.max_yaw_degrees, cfg.body_scale_range, cfg.speed_range
        ),
    )
    dataset = WindowBatches(train_clips, wcfg, seed=cfg.seed, rank=rank, num_steps=cfg.steps)
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=None,
        sampler=range(state.step, cfg.steps),
        num_workers=cfg.workers,
        generator=torch.Generator(),
    )
    val_clips = _pick(test_clips, cfg.val_clips)
    log = RunLog(out, state.step, enabled=master)
    mask_gen = torch.Generator()

    loss_fn = registration.loss
    if "config" in inspect.signature(loss_fn).parameters:  # a loss with options in the model's configuration
        loss_fn = functools.partial(loss_fn, config=raw_model.config)
    model.train()
    bar = tqdm(
        total=cfg.steps,
        initial=state.step,
        desc=f"train {spec}",
        disable=not (progress and master),
        dynamic_ncols=True,
    )
    t_start, last_metrics, stopped_early, bad_steps = time.perf_counter() - state.elapsed, None, False, 0
    for batch in loader:
        batch = to_device(batch, device)
        x = batch["signal"]
        kwargs = {}
        if cfg.masked_training:
            mask_gen.manual_seed((cfg.seed * 1_000_003 + rank * 7_919 + state.step) & 0x7FFFFFFF)
            kwargs["token_mask"] = random_token_mask(x.shape[0], x.shape[1], mask_gen).to(device)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            outputs = model(x, **kwargs)
        outputs = {k: v.float() for k, v in outputs.items()}
        loss, terms = loss_fn(outputs, make_targets(batch))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        # The norm is taken after DDP's all-reduce, so every rank takes the same decision.
        grad_norm = nn.utils.clip_grad_norm_(
            model.parameters(), cfg.grad_clip if cfg.grad_clip > 0 else math.inf
        )
        if torch.isfinite(grad_norm):
            optimizer.step()
            bad_steps = 0
        else:  # a non-finite loss or gradient: skip this update rather than poison the weights
            state.skipped, bad_steps = state.skipped + 1, bad_steps + 1
            if bad_steps > MAX_BAD_STEPS:
                raise FloatingPointError(
                    f"{spec}: {bad_steps} consecutive steps with a non-finite loss/gradient "
                    f"(last at step {state.step + 1}); try a lower --lr or no --bf16"
                )
        scheduler.step()
        state.step += 1
        state.elapsed = time.perf_counter() - t_start
        bar.update(1)
        if state.step % cfg.log_every == 0 or state.step == cfg.steps:
            log.log_train(
                {
                    "step": state.step,
                    "loss": loss.item(),
                    "lr": scheduler.get_last_lr()[0],
                    "elapsed_s": state.elapsed,
                    "grad_norm": grad_norm.item(),
                    "skipped": state.skipped,
                    **{k: v.item() for k, v in terms.items()},
                }
            )
            bar.set_postfix(loss=f"{loss.item():.4f}")
        out_of_time = _any_rank(
            cfg.max_minutes > 0 and state.elapsed / 60.0 >= cfg.max_minutes, world, device
        )
        last = state.step == cfg.steps or out_of_time
        if master and ((cfg.val_every and state.step % cfg.val_every == 0) or last):
            raw_model.eval()
            last_metrics = evaluate_tracker(
                validation_tracker(registration, raw_model, spec, cfg), val_clips, cfg.val_frames
            )
            raw_model.train()
            log.log_val(state.step, last_metrics)
            bar.set_postfix(loss=f"{loss.item():.4f}", mpjpe=f"{last_metrics['MPJPE']:.2f}")
            if last_metrics["MPJPE"] < state.best:
                state.best = last_metrics["MPJPE"]
                export_weights_of_run(out / "best.pt", raw_model, spec, cfg, state, last_metrics)
        if state.step % cfg.checkpoint_every == 0 or last or state.step == cfg.stop_after:
            save_checkpoint(ckpt_path, cfg, raw_model, optimizer, scheduler, state, world)
        if state.step == cfg.stop_after and not last:
            stopped_early = True
            break
        if out_of_time:
            print(
                f"note: --max-minutes {cfg.max_minutes} reached at step {state.step} of {cfg.steps}",
                file=sys.stderr,
            )
            break
    bar.close()
    summary: dict[str, Any] = {
        "tracker": spec,
        "steps": state.step,
        "planned_steps": cfg.steps,
        "train_minutes": state.elapsed / 60.0,
        "world_size": world,
        "rank": rank,
        "out": str(out),
        "weights_sha256": weights_digest(raw_model),
    }
    if master and not stopped_early:
        export_weights_of_run(out / "last.pt", raw_model, spec, cfg, state, last_metrics)
        summary.update(last_val=last_metrics, best_val_mpjpe=state.best)
        if cfg.test_eval:
            summary.update(
                evaluate_best_weights(registration, spec, cfg, out / "best.pt", test_clips, device, progress)
            )
        atomic_write_json(out / "summary.json", summary)
    log.close()
    return summary


def evaluate_best_weights(
    registration: LearnedTracker,
    spec: str,
    cfg: TrainConfig,
    weights: Path,
    clips: Sequence[MotionClip],
    device: torch.device,
    progress: bool,
) -> dict[str, Any]:
    """The best weights on the whole test split (``--test-eval``), for the run's summary."""
    model, _ = registration.read_weights(weights, device=device)
    t0 = time.perf_counter()
    test = evaluate_tracker(
        validation_tracker(registration, model, spec, cfg), clips, cfg.test_frames, progress
    )
    return {
        "test": test,
        "test_eval_minutes": (time.perf_counter() - t0) / 60.0,
        "test_protocol": "offline windows" if cfg.offline_eval else "causal sliding window",
        "test_frames_per_clip": cfg.test_frames or "all",
    }
