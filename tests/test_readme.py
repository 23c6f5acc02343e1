"""The README's example tracker runs and agrees with the built-in tpose it imitates."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from jlm_env.signals import sparse_signal
from jlm_env.trackers import make_tracker
from tests.conftest import make_synthetic_clip

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_example_tracker_matches_tpose() -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    example = next(b for b in blocks if "class StandStill" in b)
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)
    clip = make_synthetic_clip(60)
    signals = sparse_signal(clip.global_rotations, clip.joint_positions)
    ours = namespace["StandStill"]().predict(signals)
    builtin = make_tracker("tpose").predict(signals)
    assert ours.shape == builtin.shape == (59, 132)
    np.testing.assert_allclose(ours, builtin, atol=1e-5)


def test_readme_example_trainable_tracker_trains_and_loads(tmp_path: Path, monkeypatch) -> None:
    import sys
    import types

    import torch

    from policies.train import train
    from policies.train_config import TrainConfig

    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    example = next(b for b in blocks if "class MyPoser" in b)
    module = types.ModuleType("my_poser")
    monkeypatch.setitem(sys.modules, "my_poser", module)  # as if my_poser.py were on the path
    exec(compile(example, "README.md", "exec"), module.__dict__)
    torch.set_num_threads(1)
    clips = [make_synthetic_clip(40, seed=s) for s in range(2)]
    cfg = TrainConfig(
        tracker="my_poser:REGISTRATION",
        config="narrow",
        steps=2,
        batch_size=2,
        val_every=0,
        val_clips=1,
        val_frames=10,
        out=str(tmp_path / "run"),
        threads=1,
    )
    assert train(cfg, clips, clips[:1], progress=False)["steps"] == 2
    tracker = make_tracker("my_poser:REGISTRATION:narrow", weights=tmp_path / "run" / "best.pt")
    assert tracker.predict(np.zeros((5, 54), np.float32)).shape == (5, 132)
