"""The evaluation harness and the run folder: the pipeline's numbers, the ground-truth row, resuming."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from conftest import make_synthetic_clip
from jlm_env import pipeline
from jlm_env.evaluation import harness
from jlm_env.evaluation.results import (
    ACKNOWLEDGEMENT,
    GROUND_TRUTH,
    RunConfigMismatch,
    RunFolder,
    metrics_document,
    per_clip_csv,
    summary_markdown,
)
from jlm_env.skeleton import HEAD
from test_evaluation_helpers import LagTracker, OracleTracker


def test_oracle_poses_score_zero_error(synthetic_clip):
    motion, _ = harness.tracker_motion(OracleTracker(synthetic_clip), synthetic_clip)
    ev = harness.score("oracle", synthetic_clip, motion)
    assert ev.num_frames == synthetic_clip.num_frames - 1
    for key in ("MPJPE", "MPJRE", "MPJVE", "H-PE", "U-PE", "L-PE", "Root-PE"):
        assert ev.metrics[key] == pytest.approx(0.0, abs=1e-3), key  # float32 poses
    assert ev.metrics["Jitter"] > 0  # the motion's own jitter, not an error
    assert max(ev.per_frame_error) < 1e-4 and len(ev.per_joint_error) == 22


def test_head_alignment_puts_the_head_on_the_tracker(synthetic_clip):
    motion, _ = harness.tracker_motion(LagTracker(), synthetic_clip)
    np.testing.assert_allclose(
        motion.joint_positions[:, HEAD], synthetic_clip.joint_positions[1:, HEAD], atol=1e-9
    )
    ev = harness.score("lag", synthetic_clip, motion)
    assert ev.metrics["MPJPE"] > 1.0  # a rest-pose body is centimetres off
    assert ev.per_joint_error[HEAD] < 1e-6  # ... except the aligned head


def test_lag_tracker_act_matches_predict(synthetic_clip):
    signals = pipeline.clip_signals(synthetic_clip)
    tracker = LagTracker()
    batched = harness.predict_batched(tracker, signals)
    tracker.reset()
    streamed = np.stack([tracker.act(s) for s in signals])
    np.testing.assert_array_equal(batched, streamed)


def test_wrong_pose_shape_is_refused(synthetic_clip):
    class Bad(LagTracker):
        def predict(self, signals):
            return np.zeros((len(signals), 131), dtype=np.float32)

    with pytest.raises(ValueError, match="132"):
        harness.predict_batched(Bad(), pipeline.clip_signals(synthetic_clip))


def _run(tmp_path, trackers, clips):
    run = RunFolder(tmp_path / "run")
    return run, harness.evaluate_clips(run, trackers, clips, progress=False)


def test_evaluate_clips_ground_truth_row_and_resume(tmp_path):
    clips = [make_synthetic_clip(60, seed=1), make_synthetic_clip(50, seed=2)]
    tracker = LagTracker()
    run, evs = _run(tmp_path, {"lag": tracker}, clips)
    assert [e.clip_id for e in evs["lag"]] == ["synthetic1", "synthetic2"]
    gt = evs[GROUND_TRUTH]
    assert all(e.metrics["MPJPE"] == 0.0 and e.metrics["Jitter"] > 0 for e in gt)
    assert tracker.calls == 2

    # A second run reads the finished clips back and does not run the tracker again.
    _, again = _run(tmp_path, {"lag": tracker}, clips)
    assert tracker.calls == 2
    assert again["lag"][1].metrics == evs["lag"][1].metrics
    # A lost (or half-written, unreadable) result is redone, alone.
    run.clip_path("lag", "synthetic2").write_text("{")
    _, third = _run(tmp_path, {"lag": tracker}, clips)
    assert tracker.calls == 3
    assert third["lag"][1].metrics["MPJPE"] == pytest.approx(evs["lag"][1].metrics["MPJPE"])

    # The ground truth has its own folder, which no tracker spec can map to.
    assert (run.root / "clips" / "_ground_truth" / "synthetic1.json").exists()
    assert run.clip_path("ground_truth", "x") != run.clip_path(GROUND_TRUTH, "x")
    assert run.clip_path("mod.sub:Cls", "x").parent.name == "mod.sub_Cls"
    # Another fingerprint under the same name (other weights) is redone, not reused.
    harness.evaluate_clips(run, {"lag": tracker}, clips, progress=False, fingerprints={"lag": "lag@other"})
    assert tracker.calls == 5
    saved = json.loads(run.clip_path("lag", "synthetic1").read_text())
    assert saved["fingerprint"] == "lag@other"
    assert saved["num_frames"] == 59 and len(saved["per_frame_error"]) == 59
    assert harness.ClipEvaluation.from_json(saved).contact_array("gt").shape == (59, 4)


def test_aggregates_tables_and_acknowledgement(tmp_path):
    clips = [make_synthetic_clip(60, seed=1), make_synthetic_clip(50, seed=2)]
    run, evs = _run(tmp_path, {"lag": LagTracker()}, clips)
    doc = metrics_document(
        evs, protocol="synthetic", split="test", mode="batched", created="now", git_commit="abc"
    )
    mean = np.mean([e.metrics["MPJPE"] for e in evs["lag"]])
    assert doc["trackers"]["lag"]["MPJPE"] == pytest.approx(mean)
    assert doc["ground_truth"]["MPJPE"] == 0.0 and doc["ground_truth"]["Jitter"] > 0
    assert doc["units"]["MPJPE"] == "cm"

    md = summary_markdown(doc)
    assert "MPJPE (cm)" in md and "Jitter (10^2 m/s^3)" in md
    assert "| ground truth |" in md and "| lag |" in md
    assert "source of the data was not recorded" in md and ACKNOWLEDGEMENT not in md and "causal" in md

    rows = list(csv.DictReader(io.StringIO(per_clip_csv(evs))))
    assert len(rows) == 4 and {r["tracker"] for r in rows} == {"lag", GROUND_TRUTH}
    run.write_aggregates(doc, evs)
    assert json.loads((run.root / "metrics.json").read_text())["trackers"]["lag"]["MPJPE"] == pytest.approx(
        mean
    )


def test_resume_refuses_a_different_evaluation(tmp_path):
    run = RunFolder(tmp_path)
    run.check_config({"protocol": "cmu-sample", "split": "test", "mode": "batched"})
    run.check_config({"protocol": "cmu-sample", "split": "test", "mode": "batched"})
    with pytest.raises(RunConfigMismatch, match="mode"):
        run.check_config({"protocol": "cmu-sample", "split": "test", "mode": "streaming"})
