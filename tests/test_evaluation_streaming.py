"""Streaming (tracker.act per frame through SparseBodyTrack-v0) and batched (tracker.predict) evaluation
must give the same numbers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import make_synthetic_clip
from jlm_env.evaluation import harness
from jlm_env.evaluation.results import RunFolder
from jlm_env.trackers import make_tracker
from policies.registration import build_model, tracker_for_model
from test_evaluation_helpers import LagTracker


def _both_modes(tmp_path, tracker, clip):
    out = {}
    for mode in harness.MODES:
        evs = harness.evaluate_clips(
            RunFolder(tmp_path / mode), {"t": tracker}, [clip], mode=mode, progress=False
        )
        out[mode] = evs["t"][0]
    return out["batched"], out["streaming"]


@pytest.mark.parametrize(
    "name",
    [
        "lag",
        "tpose",
        "avatarposer-untrained",
        "jlm-untrained",
        pytest.param("agrol-mlp-untrained", marks=pytest.mark.slow),
    ],
)
def test_streaming_equals_batched(tmp_path, name):
    clip = make_synthetic_clip(48, seed=3)
    if name == "lag":
        tracker = LagTracker()
    elif name == "tpose":
        tracker = make_tracker("tpose")
    else:
        spec = name.removesuffix("-untrained")
        torch.manual_seed(0)
        tracker = tracker_for_model(build_model(spec).eval(), spec)
    batched, streamed = _both_modes(tmp_path, tracker, clip)
    assert batched.num_frames == streamed.num_frames == 47
    for key, value in batched.metrics.items():
        assert streamed.metrics[key] == pytest.approx(value, rel=1e-4, abs=1e-4), key
    np.testing.assert_allclose(streamed.per_frame_error, batched.per_frame_error, atol=1e-3)
    if name != "tpose":
        assert batched.metrics["MPJPE"] > 0.5  # a real, non-trivial prediction was compared
