"""A new trainable tracker is one module and one registration: this file defines a tiny one and trains,
saves, loads and evaluates it through the project's own entry points, with no other file touched."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from jlm_env.evaluation import harness
from jlm_env.evaluation.results import RunFolder
from jlm_env.signals import SIGNAL_DIM
from jlm_env.trackers import make_tracker
from policies.losses import avatarposer_loss
from policies.registration import LearnedTracker, load_tracker
from policies.train import train
from policies.train_config import TrainConfig
from tests.conftest import make_synthetic_clip

torch.set_num_threads(1)


@dataclass
class TinyConfig:
    hidden: int = 16
    window: int = 4


class TinyPoser(nn.Module):
    """(B, W, 54) -> {"pose": (B, 132)}: an MLP on the window's last frame."""

    output_frames = "last"
    config_class = TinyConfig

    def __init__(self, config: TinyConfig) -> None:
        super().__init__()
        self.config = config
        self.net = nn.Sequential(
            nn.Linear(SIGNAL_DIM, config.hidden), nn.ReLU(), nn.Linear(config.hidden, 132)
        )

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"pose": self.net(x[:, -1])}


TINY = LearnedTracker(
    name="tiny",
    summary="a test tracker",
    model=TinyPoser,
    loss=avatarposer_loss,
    config_presets={"narrow": TinyConfig(hidden=8), "wide": TinyConfig(hidden=32)},
)
SPEC = f"{__name__}:TINY"


def test_a_tracker_in_one_file_trains_saves_loads_and_evaluates(tmp_path: Path) -> None:
    clips = [make_synthetic_clip(60, seed=s) for s in range(2)]
    cfg = TrainConfig(
        tracker=SPEC,
        config="wide",
        steps=4,
        batch_size=2,
        out=str(tmp_path / "run"),
        val_every=0,
        val_clips=1,
        val_frames=20,
        log_every=1,
        threads=1,
    )
    summary = train(cfg, clips, clips[:1], progress=False)
    assert summary["tracker"] == f"{SPEC}:wide" and summary["steps"] == 4
    weights = tmp_path / "run" / "best.pt"
    assert torch.load(weights, weights_only=True)["config"]["hidden"] == 32  # the named configuration ran

    by_spec = make_tracker(f"{SPEC}:wide", weights=weights)
    by_file = load_tracker(weights)  # the file names its tracker by import path, so it is found again
    signals = np.random.default_rng(0).normal(size=(9, SIGNAL_DIM)).astype(np.float32)
    assert np.array_equal(by_spec.predict(signals), by_file.predict(signals))
    assert by_spec.fingerprint.startswith(f"{SPEC}:wide@sha256:")

    evs = harness.evaluate_clips(RunFolder(tmp_path / "eval"), {"tiny": by_spec}, clips[1:], progress=False)
    assert np.isfinite(evs["tiny"][0].metrics["MPJPE"]) and evs["tiny"][0].metrics["MPJPE"] > 0
