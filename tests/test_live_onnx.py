"""``jlm-env export --format onnx``: the streaming step as a graph with explicit state, run by onnxruntime,
gives PyTorch's poses within 1e-4 over a whole clip (growing windows at the start, then sliding)."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest

from jlm_env.cli import main
from jlm_env.pipeline import clip_signals
from jlm_env.trackers import make_tracker
from policies.export_onnx import export_onnx
from policies.onnx_tracker import OnnxTracker
from tests.conftest import make_synthetic_clip

TOLERANCE = 1e-4


@pytest.fixture(scope="module")
def clip():
    return make_synthetic_clip(121, seed=11)


@pytest.fixture(scope="module")
def jlm_export(tmp_path_factory, clip):
    """The command, as a user runs it, with its own check over the clip."""
    folder = tmp_path_factory.mktemp("onnx")
    clip_path = clip.save(folder / "clip.npz")
    out = folder / "jlm.onnx"
    argv = ["export", "--tracker", "jlm", "--format", "onnx", "--out", str(out), "--check", str(clip_path)]
    return out, argv


def test_export_command_and_equality_over_a_clip(jlm_export, clip, capsys):
    out, argv = jlm_export
    assert main(argv) == 0
    text = capsys.readouterr().out
    report = json.loads(text[text.rindex("\n{") :])
    assert report["check_frames"] == 120 and report["max_abs_pose_diff"] < TOLERANCE, report
    assert (report["frame_graph"] is None) == (make_tracker("jlm").model.config.temporal_band > 0)
    # and on its own: onnxruntime frame by frame against PyTorch's predict
    tracker = OnnxTracker(out)
    signals = clip_signals(clip)
    ours = np.stack([tracker.act(f) for f in signals])
    assert np.abs(ours - make_tracker("jlm").predict(signals)).max() < TOLERANCE
    # reset starts a new stream: the same numbers again
    tracker.reset()
    assert np.array_equal(np.stack([tracker.act(f) for f in signals[:30]]), ours[:30])
    # frames pushed through the frame graph (no pose; full steps for a banded model, which has none)
    # leave the stream where act would have
    assert (tracker.frame_session is None) == (make_tracker("jlm").model.config.temporal_band > 0)
    for start, stop in ((0, 10), (0, 60), (30, 90)):
        tracker.reset()
        if start:
            tracker.prime(signals[:start])
        tracker.prime(signals[start:stop])
        assert np.abs(tracker.act(signals[stop]) - ours[stop]).max() < 1e-5, (start, stop)


def test_the_graph_names_its_state(jlm_export):
    out, _ = jlm_export
    if not out.exists():
        pytest.skip("the export test did not run")
    model = onnx.load(str(out))
    ins = {i.name: [d.dim_value for d in i.type.tensor_type.shape.dim] for i in model.graph.input}
    outs = {o.name: [d.dim_value for d in o.type.tensor_type.shape.dim] for o in model.graph.output}
    shipped = make_tracker("jlm")  # the shipped weights' own window and cache (their config says)
    window, c = shipped.window, shipped.model.config
    state = [c.num_blocks, c.temporal_band - 1, 2, 44, 32] if c.temporal_band else [window, 45, 32]
    assert ins == {"observation": [1, 54], "state": state, "count": [1]}
    assert outs == {"pose": [1, 132], "next_state": state, "next_count": [1]}
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["tracker"] == "jlm:small" and meta["window"] == str(window)


def test_a_graph_without_its_frame_graph_still_streams(jlm_export, clip, tmp_path):
    """A step graph whose metadata names no frame graph (one written by another exporter) loads, and
    ``prime`` falls back to full steps: the same stream as with the frame graph."""
    out, _ = jlm_export
    if not out.exists():
        pytest.skip("the export test did not run")
    if OnnxTracker(out).frame_session is None:  # the shipped jlm is banded: a windowed small one instead
        from policies.jlm import REGISTRATION as JLM

        windowed = JLM.tracker_for(JLM.build_model("small").eval(), "jlm:small")
        out = export_onnx(windowed, tmp_path / "windowed.onnx")
    model = onnx.load(str(out))
    keep = [p for p in model.metadata_props if p.key != "frame_graph"]
    del model.metadata_props[:]
    model.metadata_props.extend(keep)
    onnx.save(model, str(tmp_path / "alone.onnx"))
    alone, full = OnnxTracker(tmp_path / "alone.onnx"), OnnxTracker(out)
    assert alone.frame_session is None and full.frame_session is not None
    signals = clip_signals(clip)
    for tracker in (alone, full):
        tracker.prime(signals[:25])
    assert np.abs(alone.act(signals[25]) - full.act(signals[25])).max() < 1e-5


@pytest.mark.slow
def test_avatarposer_exports_too(tmp_path, clip):
    torch_tracker = make_tracker("avatarposer")
    tracker = OnnxTracker(export_onnx(torch_tracker, tmp_path / "avatarposer.onnx"))
    signals = clip_signals(clip)[:60]  # past its 41-frame window
    assert np.abs(tracker.predict(signals) - torch_tracker.predict(signals)).max() < TOLERANCE
    assert tracker.name == "onnx:avatarposer"


def test_unsupported_trackers_are_refused(tmp_path):
    with pytest.raises(ValueError, match="no ONNX streaming step"):
        export_onnx(make_tracker("tpose"), tmp_path / "t.onnx")


def test_a_banded_jlm_exports_its_keys_and_values_as_state(tmp_path, clip):
    """``temporal_band`` models: state (blocks, k - 1, 2, 44, D), no frame graph (a frame's slots need the
    frames before it), the same poses as PyTorch past the receptive field; ``prime`` runs full steps."""
    import torch

    from policies.jlm import REGISTRATION as JLM
    from policies.jlm import JLMTracker

    torch.manual_seed(3)
    model = JLM.build_model("small", temporal_band=6, window=16).eval()
    with torch.no_grad():
        model.motion_net.temporal_bias.normal_()
    torch_tracker = JLMTracker(model, name="jlm:small")
    (tmp_path / "banded.frame.onnx").write_bytes(b"stale")  # an earlier export's frame graph
    out = export_onnx(torch_tracker, tmp_path / "banded.onnx")
    assert not (tmp_path / "banded.frame.onnx").exists()
    ins = {
        i.name: [d.dim_value for d in i.type.tensor_type.shape.dim] for i in onnx.load(str(out)).graph.input
    }
    assert ins["state"] == [2, 5, 2, 44, model.config.token_dim]
    tracker = OnnxTracker(out)
    assert tracker.frame_session is None and tracker.window == 11
    signals = clip_signals(clip)[:40]
    ours = np.stack([tracker.act(f) for f in signals])
    # (the PyTorch tracker still runs after the export traced it: nothing fake left behind)
    assert np.abs(ours - torch_tracker.predict(signals)).max() < TOLERANCE
    tracker.reset()
    tracker.prime(signals[:20])
    assert np.abs(tracker.act(signals[20]) - ours[20]).max() < 1e-5
