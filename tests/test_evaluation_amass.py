"""AMASS end to end: a Protocol 1 split folder and SMPL+H files (synthetic, real keys and shapes) through
`jlm-env evaluate --protocol amass-p1 --splits-dir ... --body-model ...`."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from jlm_env.cli import main
from tests.test_data_amass import write_body_model


def _amass_motion(T: int, seed: int) -> dict[str, np.ndarray]:
    """A smooth upright SMPL+H motion (root orientation carries the Y-up -> Z-up turn, as in AMASS)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 120.0
    poses = 0.15 * np.sin(2 * np.pi * rng.uniform(0.3, 1.0, 156) * t[:, None] + rng.uniform(0, 6, 156))
    poses[:, :3] = [np.pi / 2, 0.0, 0.0]
    trans = np.stack([0.4 * t, 0 * t, 0.9 + 0 * t], axis=-1)
    return {
        "poses": poses,
        "trans": trans,
        "betas": np.zeros(16),
        "gender": np.array("male"),
        "mocap_framerate": np.array(120.0),
    }


@pytest.mark.parametrize("with_model", [True, False])
def test_evaluate_amass_protocol1_split(tmp_path: Path, with_model: bool, monkeypatch) -> None:
    monkeypatch.setenv("JLM_ENV_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "amass"
    rels = {
        "CMU": ["CMU/01/01_01_poses.npz"],
        "BioMotionLab_NTroje": ["BioMotionLab_NTroje/s1/walk_poses.npz"],
        "MPI_HDM05": ["MPI_HDM05/bk/run_poses.npz"],
    }
    splits = tmp_path / "splits"
    for k, (subset, files) in enumerate(rels.items()):
        (splits / subset).mkdir(parents=True)
        (splits / subset / "test_split.txt").write_text("\n".join(files) + "\n")
        (splits / subset / "train_split.txt").write_text("")
        for f in files:
            (root / f).parent.mkdir(parents=True, exist_ok=True)
            np.savez(root / f, **_amass_motion(90 + 10 * k, seed=k))
    args = [
        "evaluate",
        "--tracker",
        "tpose",
        "--protocol",
        "amass-p1",
        "--data-dir",
        str(root),
        "--splits-dir",
        str(splits),
        "--out",
        str(tmp_path / "run"),
        "--no-physics",
        "--videos",
        "0",
        "--quiet",
    ]
    if with_model:
        models = tmp_path / "models"
        for g, seed in (("male", 1), ("female", 2), ("neutral", 3)):
            (models / g).mkdir(parents=True)
            write_body_model(models / g / "model.npz", seed)
        args += ["--body-model", str(models)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(args) == 0
    no_model_warned = any("body model" in str(w.message).lower() for w in caught)
    assert no_model_warned != with_model
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert doc["protocol"] == "amass-p1"
    per_clip = (tmp_path / "run" / "per_clip.csv").read_text()
    assert per_clip.count("tpose") == 3  # one row per test file of the three subsets
    m = doc["trackers"]["tpose"]
    assert 0 < m["MPJPE"] < 100 and np.isfinite(m["Jitter"])
    assert doc["ground_truth"]["MPJPE"] == 0.0
