"""The training loop: exact resume, DDP ranks agree, weight export loads as a tracker, CLI."""

from __future__ import annotations

import csv
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from jlm_env.cli import build_parser
from jlm_env.trackers import make_tracker
from policies.jlm import AvatarJLMConfig
from policies.train import train
from policies.train_config import TrainConfig, parse_model_options
from tests.conftest import make_synthetic_clip

torch.set_num_threads(1)


def _clips() -> list:
    return [make_synthetic_clip(120, seed=s) for s in range(3)]


def _cfg(out: Path, **kw) -> TrainConfig:
    base = dict(
        tracker="avatarposer",
        steps=6,
        batch_size=3,
        out=str(out),
        val_every=0,
        val_clips=1,
        val_frames=45,
        log_every=1,
        checkpoint_every=100,
        window=8,
        threads=1,
    )
    base.update(kw)
    return TrainConfig(**base)


def _losses(out: Path) -> list[str]:
    with open(out / "train.csv", newline="") as f:
        return [row["loss"] for row in csv.DictReader(f)]


def test_kill_and_resume_gives_the_same_loss_curve_exactly(tmp_path: Path) -> None:
    clips = _clips()
    straight = train(_cfg(tmp_path / "a"), clips, clips[:1], progress=False)
    half = train(_cfg(tmp_path / "b", stop_after=3), clips, clips[:1], progress=False)
    assert half["steps"] == 3 and not (tmp_path / "b" / "last.pt").exists()
    # A kill after the checkpoint leaves extra log rows behind; resume must drop them.
    with open(tmp_path / "b" / "train.csv", "a") as f:
        f.write("4,999.0,0.0,0.0,0,0,0\n")
    resumed = train(_cfg(tmp_path / "b"), clips, clips[:1], resume=True, progress=False)
    assert resumed["steps"] == 6
    a, b = _losses(tmp_path / "a"), _losses(tmp_path / "b")
    assert len(a) == 6 and a == b  # exact string equality of every logged loss
    assert len(set(a)) > 1  # the loss changes (training happened)
    assert straight["weights_sha256"] == resumed["weights_sha256"]
    # A different seed gives a different curve (the check above can fail).
    other = train(_cfg(tmp_path / "c", seed=1), clips, clips[:1], progress=False)
    assert _losses(tmp_path / "c") != a and other["weights_sha256"] != straight["weights_sha256"]


def test_exported_weights_load_as_a_tracker_and_validation_is_logged(tmp_path: Path) -> None:
    clips = _clips()
    summary = train(_cfg(tmp_path / "r", steps=4, val_every=2), clips, clips[:1], progress=False)
    with open(tmp_path / "r" / "val.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [2, 4]
    assert all(np.isfinite(float(r["MPJPE"])) and float(r["MPJPE"]) > 0 for r in rows)
    assert summary["best_val_mpjpe"] == min(float(r["MPJPE"]) for r in rows)
    ck = torch.load(tmp_path / "r" / "last.pt", weights_only=True)
    assert ck["tracker"] == "avatarposer" and ck["step"] == 4 and ck["config"]["window"] == 8
    tracker = make_tracker("avatarposer", weights=tmp_path / "r" / "best.pt")
    sig = np.random.default_rng(0).normal(size=(10, 54)).astype(np.float32)
    assert tracker.predict(sig).shape == (10, 132)
    assert (tmp_path / "r" / "tb").is_dir()


def test_dropout_option_reaches_the_model_and_is_checked(tmp_path: Path) -> None:
    clips = _clips()
    train(_cfg(tmp_path / "r", steps=2, dropout=0.0), clips, clips[:1], progress=False)
    ck = torch.load(tmp_path / "r" / "last.pt", weights_only=True)
    assert ck["config"]["dropout"] == 0.0 and ck["train_config"]["dropout"] == 0.0
    with pytest.raises(ValueError, match="dropout"):
        TrainConfig(dropout=1.0)
    with pytest.raises(ValueError, match="agrol-mlp has no dropout"):
        train(_cfg(tmp_path / "a", tracker="agrol-mlp", dropout=0.2), clips, clips[:1], progress=False)


def test_model_options_reach_the_weight_file_and_bad_ones_are_named(tmp_path: Path) -> None:
    clips = _clips()
    cfg = _cfg(tmp_path / "j", tracker="jlm", steps=1, model_options="token_dim=16, ff_dim=32,nhead=2")
    train(cfg, clips, clips[:1], progress=False)
    ck = torch.load(tmp_path / "j" / "last.pt", weights_only=True)
    assert (ck["config"]["token_dim"], ck["config"]["ff_dim"], ck["config"]["nhead"]) == (16, 32, 2)
    assert ck["config"]["window"] == 8  # --window still applies
    tracker = make_tracker("jlm", weights=tmp_path / "j" / "last.pt")
    assert tracker.model.motion_net.joint_position_embed.shape[-1] == 16
    assert parse_model_options("rest_pose_init=false,fill=0.5", AvatarJLMConfig) == {
        "rest_pose_init": False,
        "fill": 0.5,
    }
    for bad, match in [
        ("token_dim", "FIELD=VALUE"),
        ("widths=3", "FIELD=VALUE"),
        ("token_dim=wide", "takes a int"),
        ("rest_pose_init=maybe", "takes a bool"),
    ]:
        with pytest.raises(ValueError, match=match):
            parse_model_options(bad, AvatarJLMConfig)
    args = build_parser().parse_args(["train", "--tracker", "avatarposer", "--model-options", "token_dim=3"])
    assert args.func(args) == 2  # avatarposer's config has no token_dim: refused before any data is read


def test_lr_schedule_drops_tenfold_at_sixty_percent(tmp_path: Path) -> None:
    train(_cfg(tmp_path / "s", steps=10), _clips(), _clips()[:1], progress=False)
    with open(tmp_path / "s" / "train.csv", newline="") as f:
        lr = {int(r["step"]): float(r["lr"]) for r in csv.DictReader(f)}
    assert lr[5] == pytest.approx(1e-4) and lr[6] == pytest.approx(1e-5) and lr[10] == pytest.approx(1e-5)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, out: str, results: dict) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE=str(world),
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)
    clips = _clips()
    summary = train(_cfg(Path(out), steps=3, device="cpu"), clips, clips[:1], progress=False)
    results[rank] = (summary["weights_sha256"], summary["world_size"])
    torch.distributed.destroy_process_group()


def test_ddp_two_cpu_ranks_end_with_the_same_weights(tmp_path: Path) -> None:
    with mp.Manager() as manager:
        results = manager.dict()
        mp.spawn(_ddp_worker, args=(2, _free_port(), str(tmp_path / "ddp"), results), nprocs=2, join=True)
        res = dict(results)
    assert res[0][1] == 2 and res[1][1] == 2
    assert res[0][0] == res[1][0]
    # The two ranks saw different batches, so DDP's gradient averaging is what made them equal: a
    # single-process run on rank 0's batches alone ends elsewhere.
    single = train(_cfg(tmp_path / "single", steps=3), _clips(), _clips()[:1], progress=False)
    assert single["weights_sha256"] != res[0][0]


def test_cli_parses_train_options_and_rejects_bad_ones(capsys: pytest.CaptureFixture) -> None:
    args = build_parser().parse_args(
        [
            "train",
            "--tracker",
            "jlm",
            "--config",
            "small",
            "--steps",
            "7",
            "--batch-size",
            "5",
            "--bf16",
            "--resume",
            "--val-every",
            "3",
            "--workers",
            "1",
            "--out",
            "runs/x",
            "--seed",
            "4",
            "--lr",
            "2e-4",
        ]
    )
    assert (args.tracker, args.steps, args.batch_size, args.bf16, args.resume) == ("jlm", 7, 5, True, True)
    assert (args.val_every, args.workers, args.seed, args.lr) == (3, 1, 4, 2e-4)
    args.steps = 0
    assert args.func(args) == 2
    assert "steps" in capsys.readouterr().err


def test_jlm_trains_with_masked_tokens_and_bf16(tmp_path: Path) -> None:
    clips = _clips()
    summary = train(
        _cfg(
            tmp_path / "j",
            tracker="jlm",
            config="small",
            steps=2,
            masked_training=True,
            bf16=True,
            val_frames=12,
        ),
        clips,
        clips[:1],
        progress=False,
    )
    with open(tmp_path / "j" / "train.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(np.isfinite(float(r["loss"])) for r in rows)
    assert "stage1_positions" in rows[0] and "velocity5" in rows[0]
    assert np.isfinite(summary["last_val"]["MPJPE"])
    ck = torch.load(tmp_path / "j" / "last.pt", weights_only=True)
    assert ck["tracker"] == "jlm:small" and ck["train_config"]["masked_training"] is True


def test_half_precision_export_loads_and_predicts_almost_the_same(tmp_path: Path) -> None:
    from policies.registration import export_weights

    clips = _clips()
    train(_cfg(tmp_path / "h", steps=2), clips, clips[:1], progress=False)
    dst = export_weights(tmp_path / "h" / "best.pt", tmp_path / "half.pt")
    assert dst.stat().st_size < 0.6 * (tmp_path / "h" / "best.pt").stat().st_size
    sig = np.random.default_rng(1).normal(size=(12, 54)).astype(np.float32) * 0.3
    full = make_tracker("avatarposer", weights=tmp_path / "h" / "best.pt").predict(sig)
    half = make_tracker("avatarposer", weights=dst).predict(sig)
    assert np.abs(full - half).max() < 2e-2 and not np.array_equal(full, half)
    with pytest.raises(ValueError):
        export_weights(tmp_path / "h" / "best.pt", tmp_path / "x.pt", dtype="int8")


def test_dataloader_workers_draw_the_same_batches(tmp_path: Path) -> None:
    clips = _clips()
    train(_cfg(tmp_path / "w0", steps=3), clips, clips[:1], progress=False)
    train(_cfg(tmp_path / "w1", steps=3, workers=1), clips, clips[:1], progress=False)
    assert _losses(tmp_path / "w0") == _losses(tmp_path / "w1")
