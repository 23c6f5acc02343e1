"""``jlm-env train``, ``jlm-env train-export`` and ``jlm-env train-curves``.

Registered as the ``train`` entry point of group ``jlm_env.commands``. Building these parsers imports no
torch (``jlm-env --help`` stays fast); the commands import the loop when they run.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import fields
from pathlib import Path

from policies.train_config import EXPORT_DTYPES, TrainConfig

HELPS = {
    "tracker": "a learned tracker: avatarposer | agrol-mlp | jlm | a plugin's name",
    "config": "named configuration of the tracker (jlm: small | paper; default: the tracker's first)",
    "protocol": "data protocol (cmu-sample, cmu-sample-xsub, ...)",
    "out": "run folder (runs/NAME)",
    "lr_decay_at": "fraction of the steps after which the LR drops by --lr-gamma",
    "window": "window frames (0 = the model's)",
    "val_every": "validate every N steps (0 = at the end only)",
    "dropout": "dropout of the transformer layers (< 0 = the model's)",
    "model_options": "other fields of the model's configuration, e.g. token_dim=32,ff_dim=64 (jlm) "
    "(stored in the weight file)",
    "val_clips": "test clips for interval validation (0 = all)",
    "val_frames": "frames per validation clip (0 = all)",
    "workers": "DataLoader worker processes",
    "threads": "torch threads (0 = default)",
    "max_minutes": "wall-clock budget for training (0 = none)",
    "stop_after": "checkpoint and stop at this step (to test --resume)",
    "test_eval": "evaluate the best weights on the whole test split at the end",
    "masked_training": "AvatarJLM random token masking (jlm)",
    "test_frames": "frames per clip of the final test evaluation (0 = all)",
    "offline_eval": "evaluate with offline full windows (AGRoL's protocol)",
    "body_scale_range": "body-size augmentation: each window's body scaled by a factor drawn from "
    "[1 - R, 1 + R] (0 = off)",
    "speed_range": "playback-speed augmentation: each window played at a speed drawn from [1 - R, 1 + R] "
    "(0 = off)",
}


def _add_arguments(p: argparse.ArgumentParser) -> None:
    defaults = TrainConfig()
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            p.add_argument(flag, action="store_true", help=HELPS.get(f.name))
        else:
            p.add_argument(
                flag, type=type(default), default=default, help=HELPS.get(f.name, f"default {default}")
            )
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt if it exists")
    p.add_argument(
        "--export", default="", help="also copy the best weights to this path (policies/weights/x.pt)"
    )
    p.add_argument(
        "--export-dtype", default="float16", choices=EXPORT_DTYPES, help="dtype of the exported tensors"
    )


def run_train(args: argparse.Namespace) -> int:
    from policies.registration import export_weights, learned
    from policies.train import train
    from policies.train_config import model_overrides

    try:
        cfg = TrainConfig(**{f.name: getattr(args, f.name) for f in fields(TrainConfig)})
        registration, _ = learned(cfg.spec)
        model_overrides(
            cfg, registration.model.config_class
        )  # bad options fail here, before any data is read
    except ValueError as err:
        print(f"jlm-env train: {err}", file=sys.stderr)
        return 2
    summary = train(cfg, resume=args.resume)
    master = int(os.environ.get("RANK", "0")) == 0
    if args.export and summary.get("steps") and master:
        print(f"exported {export_weights(Path(cfg.out) / 'best.pt', args.export, args.export_dtype)}")
    if master:
        print(dict(summary))
    return 0


def run_export(args: argparse.Namespace) -> int:
    from policies.registration import export_weights

    print(export_weights(args.src, args.dst, args.dtype))
    return 0


def run_curves(args: argparse.Namespace) -> int:
    from policies.curves import plot_training_curves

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
    """Add ``train``, ``train-export`` and ``train-curves`` to the ``jlm-env`` command."""
    p = subparsers.add_parser(
        "train",
        help="train a learned tracker (AvatarJLM, AvatarPoser, AGRoL-MLP, plugins)",
        description="Train a tracker on a protocol's train split, validating on its test "
        "split; resumable (--resume), exact across a kill. Writes OUT/train.csv, val.csv, "
        "checkpoint.pt, best.pt and last.pt.",
    )
    _add_arguments(p)
    p.set_defaults(func=run_train)
    e = subparsers.add_parser("train-export", help="copy a run's weight file for shipping (float16 tensors)")
    e.add_argument("src", help="RUN/best.pt or RUN/last.pt")
    e.add_argument("dst", help="destination, e.g. policies/weights/jlm.pt")
    e.add_argument("--dtype", default="float16", choices=EXPORT_DTYPES, help="dtype of the stored tensors")
    e.set_defaults(func=run_export)
    c = subparsers.add_parser("train-curves", help="plot train loss and validation MPJPE of training runs")
    c.add_argument("runs", nargs="+", help="LABEL=RUN_FOLDER (a folder written by jlm-env train)")
    c.add_argument("--out", default="docs/training_curves.png", help="PNG to write")
    c.set_defaults(func=run_curves)
