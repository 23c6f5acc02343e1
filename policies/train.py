"""Training of the learned trackers, the whole loop in one place (nanoGPT style), and ``jlm-env train``.

One run = one folder (``--out runs/NAME``): ``train.csv`` (loss terms per logged step), ``val.csv``
(MPJPE/MPJRE/Jitter... of head-aligned predictions on the protocol's test split, causal windows),
TensorBoard events (``tb/``, when tensorboard is installed), ``checkpoint.pt`` (everything needed to resume
exactly: model, optimizer, scheduler, step, python/numpy/torch RNG states, data sampler state), and at the
end ``last.pt`` / ``best.pt`` in the weight-file format of :func:`policies.base.save_weights`.

Exact resume: each batch is a pure function of (seed, rank, step) (:mod:`policies.data`), dropout draws
from the torch RNG whose state is checkpointed, and the DataLoader gets its own generator so creating it
does not consume the global RNG. A run killed after a checkpoint and resumed logs the same losses, bit for
bit, as a straight run (on the same machine and thread count).

Multi-GPU / multi-node: launch with ``torchrun --nproc_per_node N -m jlm_env.cli train ...``; ranks use
DDP (NCCL on CUDA, gloo on CPU); each rank draws its own batches (rank is part of the batch seed).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import math
import os
import random
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from jlm_env.evaluation.harness import place_poses
from jlm_env.io_utils import atomic_write, atomic_write_json
from jlm_env.metrics.kinematic import kinematic_metrics, mean_over_sequences
from jlm_env.motion import MotionClip
from jlm_env.signals import POS, sparse_signal
from policies.augment import AugmentConfig
from policies.data import WindowBatches, WindowConfig, to_device
from policies.losses import loss_for, make_targets

#: metrics written to val.csv (the first one picks the best checkpoint).
#: consecutive non-finite steps tolerated (skipped) before training stops with an error.
MAX_BAD_STEPS = 10
VAL_METRICS: tuple[str, ...] = ("MPJPE", "MPJRE", "Jitter", "MPJVE", "H-PE", "U-PE", "L-PE")


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in checkpoints and weight files)."""

    tracker: str = "jlm"  # avatarposer | agrol-mlp | jlm
    config: str = "small"  # jlm named configuration (paper | small); ignored by the others
    protocol: str = "cmu-sample"
    out: str = "runs/train"
    steps: int = 1000
    batch_size: int = 32
    lr: float = 1e-4
    lr_decay_at: float = 0.6  # fraction of the steps after which the LR is multiplied by lr_gamma
    lr_gamma: float = 0.1
    window: int = 0  # 0 = the model's own window
    dropout: float = -1.0  # < 0 = the model's own (0.1 for avatarposer and jlm); agrol-mlp has none
    model_options: str = ""  # other model-config fields, "token_dim=32,ff_dim=64" (stored in the weights)
    seed: int = 0
    bf16: bool = False
    grad_clip: float = 0.0  # 0 = off (the released configs do not clip)
    mirror_probability: float = 0.5
    max_yaw_degrees: float = 180.0
    masked_training: bool = False  # AvatarJLM's random token masking (jlm only)
    val_every: int = 500  # 0 = only at the end
    val_clips: int = 6  # test clips used for interval validation (0 = all)
    val_frames: int = 300  # first frames of each of them (0 = all)
    log_every: int = 10
    checkpoint_every: int = 250
    workers: int = 0
    threads: int = 0  # torch intra-op threads (0 = leave torch's default)
    device: str = "auto"
    max_minutes: float = 0.0  # wall-clock budget for the optimisation steps (0 = none)
    stop_after: int = 0  # checkpoint and stop at this step without finishing (tests a kill / resume)
    test_eval: bool = False  # at the end, evaluate the best weights on the whole test split
    test_frames: int = 0  # frames per clip of that final evaluation (0 = all)
    offline_eval: bool = False  # evaluate with non-causal full windows (AGRoL's protocol; agrol-mlp only)

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError(f"steps, batch_size and lr must be positive (got {self.steps}, {self.batch_size}, "
                             f"{self.lr})")  # fmt: skip
        if not 0.0 < self.lr_decay_at <= 1.0:
            raise ValueError(f"lr_decay_at must be in (0, 1], got {self.lr_decay_at}")
        if self.dropout >= 1.0:
            raise ValueError(f"dropout must be < 1 (or < 0 for the model's own), got {self.dropout}")
        if self.log_every < 1 or self.checkpoint_every < 1:
            raise ValueError("log_every and checkpoint_every must be >= 1")

    @property
    def model_spec(self) -> str:
        return f"jlm:{self.config}" if self.tracker == "jlm" else self.tracker


def parse_model_options(text: str, config_class: type) -> dict[str, Any]:
    """``"token_dim=32,ff_dim=64"`` -> ``{"token_dim": 32, "ff_dim": 64}``, each value converted to the type
    of that field of ``config_class`` (a dataclass); an unknown field or a bad value is a clear error."""
    types = {f.name: type(f.default) for f in fields(config_class)}
    out: dict[str, Any] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in types:
            raise ValueError(f"--model-options: expected FIELD=VALUE with FIELD one of {sorted(types)}, "
                             f"got {item!r}")
        kind = types[key]
        try:
            if kind is bool:
                if value.strip().lower() not in ("true", "false", "1", "0"):
                    raise ValueError(value)
                out[key] = value.strip().lower() in ("true", "1")
            else:
                out[key] = kind(value.strip())
        except ValueError:
            raise ValueError(f"--model-options: {key} takes a {kind.__name__}, got {value!r}") from None
    return out


def model_overrides(cfg: TrainConfig) -> dict[str, Any]:
    """The model-config fields a run replaces (``--model-options``, window, dropout), checked against the
    tracker."""
    from policies.registry import model_class

    out = parse_model_options(cfg.model_options, model_class(cfg.model_spec).config_class)
    if cfg.window:
        out["window"] = cfg.window
    if cfg.dropout >= 0:
        if cfg.tracker == "agrol-mlp":
            raise ValueError("--dropout: agrol-mlp has no dropout layers")
        out["dropout"] = cfg.dropout
    return out


# ----------------------------------------------------------------------------------------- evaluation


@dataclass
class EvalSequence:
    """A test clip prepared once: its signal and the ground truth of the frames the signal describes."""

    clip_id: str
    signal: np.ndarray  # (T-1, 54)
    gt_positions: np.ndarray  # (T-1, 22, 3)
    gt_local: np.ndarray  # (T-1, 22, 3, 3)
    offsets: np.ndarray
    floor: float
    fps: float


def eval_sequences(clips: Sequence[MotionClip], max_frames: int = 0) -> list[EvalSequence]:
    """Signals and targets of test clips, each cut to its first ``max_frames`` signal frames (0 = all)."""
    out = []
    for c in clips:
        n = c.num_frames - 1 if max_frames <= 0 else min(c.num_frames - 1, max_frames)
        sig = sparse_signal(c.global_rotations, c.joint_positions)[:n]
        floor = c.floor_height if c.floor_height is not None else float(c.joint_positions[..., 2].min())
        out.append(EvalSequence(c.clip_id, sig, c.joint_positions[1 : n + 1], c.local_rotations[1 : n + 1],
                                c.offsets, floor, c.fps))  # fmt: skip
    return out


def evaluate_poses(seq: EvalSequence, poses: np.ndarray) -> dict[str, float]:
    """Head-align (T, 132) predicted poses on the tracked head and score them against the ground truth."""
    head = seq.signal[:, POS][:, 0:3].astype(np.float64)
    placed = place_poses(poses, head, seq.offsets)
    return kinematic_metrics(placed.joint_positions, seq.gt_positions, placed.local_rotations, seq.gt_local,
                             seq.floor, fps=seq.fps)  # fmt: skip


def evaluate_tracker(tracker: Any, sequences: Sequence[EvalSequence], progress: bool = False) -> dict[str, float]:
    """Unweighted mean over sequences of :func:`evaluate_poses` of ``tracker.predict``."""
    rows = [evaluate_poses(s, tracker.predict(s.signal))
            for s in tqdm(sequences, desc="eval", leave=False, disable=not progress)]  # fmt: skip
    return mean_over_sequences(rows)


def model_tracker(model: nn.Module, spec: str, bf16: bool = False, offline: bool = False) -> Any:
    """The registry's tracker around ``model`` (causal sliding windows unless ``offline``)."""
    from policies.registry import tracker_for_model

    return tracker_for_model(model, spec, bf16=bf16, **({"offline": True} if offline else {}))


# ----------------------------------------------------------------------------------------- checkpoints


def rng_states() -> dict[str, Any]:
    st: dict[str, Any] = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_states(st: dict[str, Any]) -> None:
    random.setstate(st["python"])
    np.random.set_state(st["numpy"])
    torch.set_rng_state(st["torch"])
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def _truncate_csv(path: Path, last_step: int) -> None:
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


def _tensorboard(out: Path, purge_step: int | None) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is an optional dependency
        print("note: tensorboard is not installed; logging to CSV only", file=sys.stderr)
        return None
    return SummaryWriter(str(out / "tb"), purge_step=purge_step)


# ----------------------------------------------------------------------------------------- the loop


def _setup_distributed(device_arg: str) -> tuple[int, int, torch.device]:
    """(rank, world size, device); initialises the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    cuda = torch.cuda.is_available() and device_arg in ("auto", "cuda")
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend="nccl" if cuda else "gloo")
    rank = torch.distributed.get_rank() if world > 1 else 0
    if cuda:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local)
    return rank, world, torch.device("cpu" if device_arg == "auto" else device_arg)


def load_protocol(protocol: str) -> tuple[list[MotionClip], list[MotionClip]]:
    """(train clips, test clips) of a protocol."""
    from jlm_env.data.dataset import load_split

    return list(load_split(protocol, "train")), list(load_split(protocol, "test"))


def _pick(clips: Sequence[MotionClip], n: int) -> list[MotionClip]:
    """``n`` clips spread evenly over the list (all if n <= 0)."""
    if n <= 0 or n >= len(clips):
        return list(clips)
    return [clips[i] for i in np.linspace(0, len(clips) - 1, n).round().astype(int)]


def train(cfg: TrainConfig, train_clips: Sequence[MotionClip] | None = None,
          test_clips: Sequence[MotionClip] | None = None, resume: bool = False,
          progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Train (or resume) one run; returns a summary (steps, minutes, final/best metrics, paths)."""
    from policies.base import save_weights
    from policies.registry import build_model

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
    model = build_model(cfg.model_spec, **model_overrides(cfg)).to(device)
    raw_model = model
    window = int(model.config.window)
    loss_fn = loss_for(cfg.tracker)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    milestone = max(1, int(round(cfg.lr_decay_at * cfg.steps)))
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, [milestone], gamma=cfg.lr_gamma)
    step, best, elapsed = 0, math.inf, 0.0
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        if ck["train_config"]["tracker"] != cfg.tracker or ck["train_config"]["steps"] != cfg.steps:
            raise ValueError(f"{ckpt_path}: written by a run with tracker/steps "
                             f"{ck['train_config']['tracker']}/{ck['train_config']['steps']}, "
                             f"not {cfg.tracker}/{cfg.steps}")  # fmt: skip
        raw_model.load_state_dict(ck["model"])
        optimizer.load_state_dict(ck["optimizer"])
        scheduler.load_state_dict(ck["scheduler"])
        step, best, elapsed = int(ck["step"]), float(ck["best"]), float(ck["elapsed_s"])
        set_rng_states(ck["rng"][rank] if isinstance(ck["rng"], list) else ck["rng"])
        if ck["sampler"] != {"seed": cfg.seed, "step": step}:
            raise ValueError(f"{ckpt_path}: sampler state {ck['sampler']} does not match seed {cfg.seed}")
        if master:
            _truncate_csv(out / "train.csv", step)
            _truncate_csv(out / "val.csv", step)
            print(f"resumed {ckpt_path} at step {step}", file=sys.stderr)
    elif resume and master:
        print(f"note: --resume given but {ckpt_path} does not exist; starting from step 0", file=sys.stderr)
    if world > 1:
        model = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    # ---- data: batches are pure functions of (seed, rank, step), so the sampler state is the step
    wcfg = WindowConfig(window=window, batch_size=cfg.batch_size,
                        augment=AugmentConfig(cfg.mirror_probability, cfg.max_yaw_degrees))  # fmt: skip
    dataset = WindowBatches(train_clips, wcfg, seed=cfg.seed, rank=rank, num_steps=cfg.steps)
    loader = torch.utils.data.DataLoader(dataset, batch_size=None, sampler=range(step, cfg.steps),
                                         num_workers=cfg.workers, generator=torch.Generator())  # fmt: skip
    val_seqs = eval_sequences(_pick(test_clips, cfg.val_clips), cfg.val_frames)

    train_log, val_log = (CsvLog(out / "train.csv"), CsvLog(out / "val.csv")) if master else (None, None)
    tb = _tensorboard(out, purge_step=step if step else None) if master else None
    mask_gen = torch.Generator()

    def validate(at: int) -> dict[str, float]:
        raw_model.eval()
        metrics = evaluate_tracker(model_tracker(raw_model, cfg.model_spec, cfg.bf16, cfg.offline_eval), val_seqs)
        raw_model.train()
        row = {"step": at, **{k: metrics[k] for k in VAL_METRICS}}
        val_log.write(row)
        if tb is not None:
            for k in VAL_METRICS:
                tb.add_scalar(f"val/{k}", metrics[k], at)
        return metrics

    def save_checkpoint() -> None:
        rngs = rng_states()
        if world > 1:  # every rank's RNG state, gathered on rank 0
            gathered: list[Any] = [None] * world
            torch.distributed.all_gather_object(gathered, rngs)
            rngs = gathered
        if master:
            payload = {"model": raw_model.state_dict(), "optimizer": optimizer.state_dict(),
                       "scheduler": scheduler.state_dict(), "step": step, "best": best, "elapsed_s": elapsed,
                       "skipped": skipped, "rng": rngs, "sampler": {"seed": cfg.seed, "step": step}, "train_config": asdict(cfg)}  # fmt: skip
            atomic_write(ckpt_path, lambda f: torch.save(payload, f))

    def export(path: Path, metrics: dict[str, float] | None) -> None:
        save_weights(path, raw_model, cfg.model_spec, step=step, protocol=cfg.protocol,
                     train_config=asdict(cfg), val_metrics=metrics)  # fmt: skip

    model.train()
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train {cfg.model_spec}", disable=not (progress and master),
               dynamic_ncols=True)  # fmt: skip
    t_start, last_metrics, stopped_early = time.perf_counter() - elapsed, None, False
    skipped, bad_steps = (int(ck.get("skipped", 0)) if resume and ckpt_path.exists() else 0), 0
    for batch in loader:
        batch = to_device(batch, device)
        x = batch["signal"]
        kwargs = {}
        if cfg.masked_training:
            mask_gen.manual_seed((cfg.seed * 1_000_003 + rank * 7_919 + step) & 0x7FFFFFFF)
            kwargs["token_mask"] = _token_mask(x.shape[0], x.shape[1], mask_gen).to(device)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            outputs = model(x, **kwargs)
        outputs = {k: v.float() for k, v in outputs.items()}
        loss, terms = loss_fn(outputs, make_targets(batch))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        # The norm is taken after DDP's all-reduce, so every rank takes the same decision.
        grad_norm = nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip if cfg.grad_clip > 0 else math.inf)
        if torch.isfinite(grad_norm):
            optimizer.step()
            bad_steps = 0
        else:  # a non-finite loss or gradient: skip this update rather than poison the weights
            skipped, bad_steps = skipped + 1, bad_steps + 1
            if bad_steps > MAX_BAD_STEPS:
                raise FloatingPointError(f"{cfg.model_spec}: {bad_steps} consecutive steps with a non-finite "
                                         f"loss/gradient (last at step {step + 1}); try a lower --lr or no --bf16")  # fmt: skip
        scheduler.step()
        step += 1
        elapsed = time.perf_counter() - t_start
        bar.update(1)
        if master and (step % cfg.log_every == 0 or step == cfg.steps):
            row = {"step": step, "loss": loss.item(), "lr": scheduler.get_last_lr()[0], "elapsed_s": elapsed,
                   "grad_norm": grad_norm.item(), "skipped": skipped,
                   **{k: v.item() for k, v in terms.items()}}  # fmt: skip
            train_log.write(row)
            if tb is not None:
                tb.add_scalar("train/loss", row["loss"], step)
                tb.add_scalar("train/lr", row["lr"], step)
            bar.set_postfix(loss=f"{row['loss']:.4f}")
        out_of_time = cfg.max_minutes > 0 and elapsed / 60.0 >= cfg.max_minutes
        if world > 1:  # every rank stops at the same step
            flag = torch.tensor([float(out_of_time)], device=device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            out_of_time = bool(flag.item())
        last = step == cfg.steps or out_of_time
        if master and ((cfg.val_every and step % cfg.val_every == 0) or last):
            last_metrics = validate(step)
            bar.set_postfix(loss=f"{loss.item():.4f}", mpjpe=f"{last_metrics['MPJPE']:.2f}")
            if last_metrics["MPJPE"] < best:
                best = last_metrics["MPJPE"]
                export(out / "best.pt", last_metrics)
        if step % cfg.checkpoint_every == 0 or last or step == cfg.stop_after:
            save_checkpoint()
        if step == cfg.stop_after and not last:
            stopped_early = True
            break
        if out_of_time:
            print(f"note: --max-minutes {cfg.max_minutes} reached at step {step} of {cfg.steps}", file=sys.stderr)
            break
    bar.close()
    summary: dict[str, Any] = {"tracker": cfg.model_spec, "steps": step, "planned_steps": cfg.steps,
                               "train_minutes": elapsed / 60.0, "world_size": world, "rank": rank, "out": str(out),
                               "weights_sha256": weights_digest(raw_model)}  # fmt: skip
    if master and not stopped_early:
        export(out / "last.pt", last_metrics)
        summary.update(last_val=last_metrics, best_val_mpjpe=best)
        if cfg.test_eval:
            from policies.registry import model_from_checkpoint

            best_model, _ = model_from_checkpoint(out / "best.pt", device=device)
            t0 = time.perf_counter()
            tracker = model_tracker(best_model, cfg.model_spec, cfg.bf16, cfg.offline_eval)
            test = evaluate_tracker(tracker, eval_sequences(test_clips, cfg.test_frames), progress=progress)
            summary.update(test=test, test_eval_minutes=(time.perf_counter() - t0) / 60.0,
                           test_protocol="offline windows" if cfg.offline_eval else "causal sliding window",
                           test_frames_per_clip=cfg.test_frames or "all")  # fmt: skip
        atomic_write_json(out / "summary.json", summary)
    if tb is not None:
        tb.close()
    return summary


def weights_digest(model: nn.Module) -> str:
    """SHA-256 of every parameter and buffer (to check that DDP ranks or two runs ended identical)."""
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _token_mask(batch: int, window: int, gen: torch.Generator) -> torch.Tensor:
    from policies.losses import random_token_mask

    return random_token_mask(batch, window, gen)


# ----------------------------------------------------------------------------------------- CLI


def _add_arguments(p: argparse.ArgumentParser) -> None:
    defaults = TrainConfig()
    helps = {
        "tracker": "avatarposer | agrol-mlp | jlm", "config": "jlm configuration: small | paper",
        "protocol": "data protocol (cmu-sample, cmu-sample-xsub, ...)", "out": "run folder (runs/NAME)",
        "lr_decay_at": "fraction of the steps after which the LR drops by --lr-gamma",
        "window": "window frames (0 = the model's)", "val_every": "validate every N steps (0 = at the end only)",
        "dropout": "dropout of the transformer layers (< 0 = the model's)",
        "model_options": "other fields of the model's configuration, e.g. token_dim=32,ff_dim=64 (jlm) "
                         "(stored in the weight file)",
        "val_clips": "test clips for interval validation (0 = all)",
        "val_frames": "frames per validation clip (0 = all)", "workers": "DataLoader worker processes",
        "threads": "torch threads (0 = default)", "max_minutes": "wall-clock budget for training (0 = none)",
        "stop_after": "checkpoint and stop at this step (to test --resume)",
        "test_eval": "evaluate the best weights on the whole test split at the end",
        "masked_training": "AvatarJLM random token masking (jlm)",
        "test_frames": "frames per clip of the final test evaluation (0 = all)",
        "offline_eval": "evaluate with offline full windows (AGRoL's protocol)",
    }  # fmt: skip
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            p.add_argument(flag, action="store_true", help=helps.get(f.name))
        else:
            p.add_argument(flag, type=type(default), default=default, help=helps.get(f.name, f"default {default}"))
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt if it exists")
    p.add_argument("--export", default="", help="also copy the best weights to this path (policies/weights/x.pt)")
    p.add_argument("--export-dtype", default="float16", choices=EXPORT_DTYPES, help="dtype of the exported tensors")


#: Tensor dtypes a weight file can be exported with (``export_weights``, ``--export-dtype``, ``train-export``).
EXPORT_DTYPES = ("float16", "bfloat16", "float32")


def export_weights(src: str | Path, dst: str | Path, dtype: str = "float16") -> Path:
    """Copy a weight file, its floating-point tensors stored as ``dtype`` (float16 halves the size of the
    shipped files; models load them into float32 parameters). Written atomically."""
    if dtype not in EXPORT_DTYPES:
        raise ValueError(f"export dtype must be one of {', '.join(EXPORT_DTYPES)}, got {dtype!r}")
    ck = torch.load(src, map_location="cpu", weights_only=True)
    if "state_dict" not in ck:
        raise ValueError(f"{src}: not a weight file of policies.base.save_weights")
    to = getattr(torch, dtype)
    ck["state_dict"] = {k: v.to(to) if v.is_floating_point() else v for k, v in ck["state_dict"].items()}
    ck["stored_dtype"] = dtype
    return atomic_write(dst, lambda f: torch.save(ck, f))


def run_export_cli(args: argparse.Namespace) -> int:
    print(export_weights(args.src, args.dst, args.dtype))
    return 0


def run_cli(args: argparse.Namespace) -> int:
    kw = {f.name: getattr(args, f.name) for f in fields(TrainConfig)}
    try:
        cfg = TrainConfig(**kw)
        model_overrides(cfg)  # a bad --model-options / --dropout fails here, before any data is read
    except ValueError as err:
        print(f"jlm-env train: {err}", file=sys.stderr)
        return 2
    summary = train(cfg, resume=args.resume)
    if args.export and summary.get("steps") and int(os.environ.get("RANK", "0")) == 0:
        print(f"exported {export_weights(Path(cfg.out) / 'best.pt', args.export, args.export_dtype)}")
    if int(os.environ.get("RANK", "0")) == 0:
        print({k: v for k, v in summary.items()})
    return 0


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """A run's train.csv / val.csv as columns of floats."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no rows")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def plot_training_curves(runs: dict[str, str | Path], out: str | Path, smooth: int = 10) -> Path:
    """One PNG: train loss (moving average over ``smooth`` logged points, log scale) and validation MPJPE
    against step, one line per run (``label -> run folder``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_loss, ax_val) = plt.subplots(1, 2, figsize=(11, 4))
    for label, folder in runs.items():
        tr = read_csv(Path(folder) / "train.csv")
        k = max(1, min(smooth, len(tr["loss"])))
        avg = np.convolve(tr["loss"], np.ones(k) / k, mode="valid")
        ax_loss.plot(tr["step"][k - 1 :], avg, label=label)
        if (Path(folder) / "val.csv").exists():
            va = read_csv(Path(folder) / "val.csv")
            ax_val.plot(va["step"], va["MPJPE"], marker="o", label=label)
    ax_loss.set(xlabel="step", ylabel="train loss (own loss of each tracker)", yscale="log",
                title="training loss (moving average)")  # fmt: skip
    ax_val.set(xlabel="step", ylabel="MPJPE (cm)", title="validation MPJPE (test-split subset, head-aligned)")
    for ax in (ax_loss, ax_val):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write(out, lambda f: f.write(buf.getvalue()))


def run_curves_cli(args: argparse.Namespace) -> int:
    runs = {}
    for item in args.runs:
        label, sep, folder = item.partition("=")
        if not sep:
            print(f"jlm-env train-curves: expected LABEL=RUN_FOLDER, got {item!r}", file=sys.stderr)
            return 2
        runs[label] = folder
    print(plot_training_curves(runs, args.out))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="train a tracker (AvatarJLM, AvatarPoser, AGRoL-MLP)",
                              description=__doc__.split("\n\n")[0])  # fmt: skip
    _add_arguments(p)
    p.set_defaults(func=run_cli)
    e = subparsers.add_parser("train-export", help="copy a run's weight file for shipping (float16 tensors)")
    e.add_argument("src", help="RUN/best.pt or RUN/last.pt")
    e.add_argument("dst", help="destination, e.g. policies/weights/jlm.pt")
    e.add_argument("--dtype", default="float16", choices=EXPORT_DTYPES, help="dtype of the stored tensors")
    e.set_defaults(func=run_export_cli)
    c = subparsers.add_parser("train-curves", help="plot train loss and validation MPJPE of training runs")
    c.add_argument("runs", nargs="+", help="LABEL=RUN_FOLDER (a folder written by jlm-env train)")
    c.add_argument("--out", default="docs/training_curves.png", help="PNG to write")
    c.set_defaults(func=run_curves_cli)
