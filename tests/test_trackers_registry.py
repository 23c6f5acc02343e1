"""Tracker specs: registered trackers, shipped/explicit weights, module:NAME, entry points; weight files."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import torch

from jlm_env import trackers as catalogue
from jlm_env.signals import sparse_signal
from jlm_env.trackers import Tracker, available_trackers, demo_trackers, make_tracker
from policies import registration
from policies.base import ModelTracker
from policies.jlm import JLMTracker
from policies.registration import build_model, load_tracker, save_weights, tracker_for_model
from policies.tpose import TPoseTracker
from tests.conftest import make_synthetic_clip

torch.set_num_threads(1)


def signals(num_frames: int) -> np.ndarray:
    clip = make_synthetic_clip(num_frames + 1, seed=11)
    return sparse_signal(clip.global_rotations, clip.joint_positions)


@pytest.fixture
def no_shipped_weights(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    folder = tmp_path / "weights"
    monkeypatch.setattr(registration, "WEIGHTS_DIR", folder)
    return folder


def test_available_trackers_lists_builtins() -> None:
    names = available_trackers()
    assert {"tpose", "avatarposer", "agrol-mlp", "jlm", "jlm:paper", "jlm:small"} <= set(names)
    assert demo_trackers() == ["tpose", "avatarposer", "agrol-mlp", "jlm"]  # declaration order


def test_builtin_tpose_and_unknown_specs() -> None:
    assert isinstance(make_tracker("tpose"), TPoseTracker)
    with pytest.raises(ValueError, match="unknown tracker 'nope'"):
        make_tracker("nope")
    with pytest.raises(ValueError, match="unknown tracker 'jlm:huge'"):
        make_tracker("jlm:huge")
    with pytest.raises(ValueError, match="no weights"):
        make_tracker("tpose", weights="x.pt")


def test_missing_weights_say_how_to_get_them(no_shipped_weights: Path) -> None:
    with pytest.raises(FileNotFoundError, match="--weights.*jlm-env train"):
        make_tracker("avatarposer")
    for spec in ("jlm:small", "jlm"):  # the shipped small configuration's file
        with pytest.raises(FileNotFoundError, match="jlm.pt"):
            make_tracker(spec)
    with pytest.raises(FileNotFoundError, match="jlm-paper.pt"):
        make_tracker("jlm:paper")


def test_shipped_weights_are_found_by_name(no_shipped_weights: Path) -> None:
    torch.manual_seed(0)
    model = build_model("jlm:small")
    save_weights(no_shipped_weights / "jlm.pt", model, "jlm", iterations=0)
    for spec in ("jlm:small", "jlm"):
        tracker = make_tracker(spec, bf16=False, batch_size=5)
        assert isinstance(tracker, JLMTracker) and tracker.batch_size == 5 and tracker.name == spec
    with pytest.raises(ValueError, match="holds weights of tracker 'jlm:small', not 'jlm:paper'"):
        save_weights(no_shipped_weights / "other.pt", model, "jlm:small")
        make_tracker("jlm:paper", weights=str(no_shipped_weights / "other.pt"))
    s = signals(6)
    expected = JLMTracker(model.eval()).predict(s)
    assert JLMTracker(model).window == model.config.window == 21  # the model's own window by default
    assert np.allclose(make_tracker("jlm:small").predict(s), expected, atol=1e-6)


def test_weight_file_round_trip_and_errors(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = build_model("avatarposer", num_layers=1)
    path = save_weights(tmp_path / "ap.pt", model, "avatarposer", note="test")
    raw = torch.load(path, weights_only=True)
    assert raw["tracker"] == "avatarposer" and raw["config"]["num_layers"] == 1 and raw["note"] == "test"
    s = signals(8)
    tracker = load_tracker(path, bf16=True)
    assert isinstance(tracker, ModelTracker) and tracker.bf16 and tracker.window == 41
    same = make_tracker("avatarposer", weights=str(path))
    assert np.allclose(same.predict(s), ModelTracker(model.eval(), 41).predict(s), atol=1e-6)
    with pytest.raises(ValueError, match="holds weights of tracker 'avatarposer'"):
        make_tracker("agrol-mlp", weights=str(path))
    torch.save({"state_dict": model.state_dict()}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"bad.pt: missing key\(s\) \['config', 'tracker'\]"):
        load_tracker(tmp_path / "bad.pt")
    raw["state_dict"]["extra.weight"] = torch.zeros(1)
    torch.save(raw, tmp_path / "extra.pt")
    with pytest.raises(ValueError, match="unexpected.*extra.weight"):
        load_tracker(tmp_path / "extra.pt")
    raw["config"]["colour"] = "blue"
    torch.save(raw, tmp_path / "field.pt")
    with pytest.raises(ValueError, match="colour"):
        load_tracker(tmp_path / "field.pt")
    with pytest.raises(FileNotFoundError):
        load_tracker(tmp_path / "absent.pt")


def test_module_class_spec() -> None:
    tracker = make_tracker("policies.tpose:TPoseTracker")
    assert isinstance(tracker, TPoseTracker)
    with pytest.raises(ValueError, match="no attribute"):
        make_tracker("policies.tpose:Nope")
    with pytest.raises(ValueError, match="cannot import"):
        make_tracker("no_such_package.mod:Thing")
    with pytest.raises(ValueError, match="takes no weights"):
        make_tracker("policies.tpose:TPoseTracker", weights="w.pt")
    with pytest.raises(TypeError, match="not a jlm_env.trackers.Tracker"):
        make_tracker("jlm_env.trackers:available_trackers")


class _Plugin(Tracker):
    """A plugin tracker that takes weights and a device, as a third-party package would."""

    name, window, causal = "plugin", 1, True

    def __init__(self, weights: str | None = None, device: str = "cpu", scale: float = 1.0) -> None:
        self.weights, self.device, self.scale = weights, device, scale

    def reset(self) -> None:
        pass

    def act(self, observation: np.ndarray) -> np.ndarray:
        return np.full(132, self.scale, dtype=np.float32)


def test_entry_point_spec(monkeypatch: pytest.MonkeyPatch) -> None:
    group = catalogue.ENTRY_POINT_GROUP
    eps = [
        metadata.EntryPoint(name="my-plugin", value=f"{__name__}:_Plugin", group=group),
        metadata.EntryPoint(name="broken", value="no_such_pkg:X", group=group),
    ]
    real = metadata.entry_points
    monkeypatch.setattr(
        catalogue.metadata,
        "entry_points",
        lambda group=None: eps if group == catalogue.ENTRY_POINT_GROUP else real(group=group),
    )
    assert "my-plugin" in available_trackers()
    tracker = make_tracker("my-plugin", weights="w.pt", device="cpu", scale=2.0)
    assert isinstance(tracker, _Plugin) and tracker.weights == "w.pt" and tracker.scale == 2.0
    assert np.array_equal(tracker.predict(np.zeros((3, 54)))[:, 0], [2.0, 2.0, 2.0])  # the default predict
    with pytest.raises(ValueError, match="plugin 'broken'"):
        make_tracker("broken")


def test_installed_entry_points_load() -> None:
    """Whatever the installed packages register in the group resolves to a registration named after it."""
    for ep in metadata.entry_points(group=catalogue.ENTRY_POINT_GROUP):
        assert catalogue.find_registration(ep.name).name in (ep.name, ep.value), ep


def test_export_dtype_lists_agree() -> None:
    from policies import train_cli

    assert train_cli.EXPORT_DTYPES is registration.EXPORT_DTYPES == ("float16", "bfloat16", "float32")


def test_build_model_checks_overrides() -> None:
    assert build_model("jlm").config.token_dim == 32  # plain "jlm" builds the small configuration
    with pytest.raises(ValueError, match="unknown config fields"):
        build_model("avatarposer", colour=1)
    with pytest.raises(ValueError, match="no named configurations"):
        build_model("avatarposer:big")
    with pytest.raises(ValueError, match="not trainable"):
        build_model("tpose")


def test_model_tracker_validates() -> None:
    model = build_model("avatarposer", num_layers=1)
    with pytest.raises(ValueError, match="start"):
        ModelTracker(model, window=4, start="middle")
    tracker = ModelTracker(model, window=4)
    with pytest.raises(ValueError, match=r"\(54,\)"):
        tracker.act(np.zeros(55))
    obs = np.zeros(54)
    obs[40] = np.inf
    with pytest.raises(ValueError, match="indices \\[40\\]"):
        tracker.act(obs)
    with pytest.raises(ValueError, match="output_frames"):
        ModelTracker(torch.nn.Linear(54, 132), window=4)


@pytest.mark.parametrize("spec", ["avatarposer", "jlm:small", "tpose"])
def test_prime_resumes_a_stream(spec: str) -> None:
    torch.manual_seed(0)
    s = signals(50)
    if spec == "tpose":
        make = TPoseTracker
    else:
        model = build_model(spec).eval()
        make = lambda: tracker_for_model(model, spec)  # noqa: E731
    streamed = make()
    expected = [streamed.act(f) for f in s][-1]
    primed = make()
    primed.prime(s[:-1])
    assert np.allclose(primed.act(s[-1]), expected, atol=1e-5)
