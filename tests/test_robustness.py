"""Robustness metrics: a tracker that flips is caught by the metric, the harness, the report and the
environment; one that never flips is not."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_synthetic_clip
from env_helpers import env_clips, make_env
from jlm_env.evaluation import harness, plots
from jlm_env.evaluation.results import (
    GROUND_TRUTH,
    RunFolder,
    metrics_document,
    per_clip_csv,
    summary_markdown,
)
from jlm_env.metrics.robustness import flip_mask, robustness_metrics, turn_angles
from jlm_env.pose import rotations_to_pose
from jlm_env.rotations import rot_z
from jlm_env.skeleton import NUM_JOINTS
from test_evaluation_helpers import OracleTracker


class FlipTracker(OracleTracker):
    """The true poses with the whole body turned 180 degrees about the vertical at ``frames``."""

    def __init__(self, clip, frames) -> None:
        super().__init__(clip)
        local = clip.local_rotations[1:].copy()
        local[list(frames), 0] = rot_z(180.0) @ local[list(frames), 0]
        self._poses = rotations_to_pose(local)


def test_turn_angles_by_hand() -> None:
    glob = np.stack([np.eye(3), rot_z(30.0), rot_z(30.0) @ rot_z(100.0)])[:, None].repeat(NUM_JOINTS, 1)
    np.testing.assert_allclose(turn_angles(glob)[:, 0], [30.0, 100.0], atol=1e-9)
    pred = np.array([[100.0, 5.0], [10.0, 10.0]])
    gt = np.array([[20.0, 0.0], [1.0, 1.0]])
    assert flip_mask(pred, gt).tolist() == [False, True, False]  # frame 0 never flips
    assert not flip_mask(pred, np.array([[40.0, 0.0], [1.0, 1.0]])).any()  # the ground truth turned too


def test_a_spike_flips_twice_a_lasting_turn_once_and_the_truth_never() -> None:
    clip = make_synthetic_clip(60, seed=3)
    gt = clip.local_rotations[1:]
    assert robustness_metrics(gt, gt)["Flips"] == 0.0
    spiked = gt.copy()
    spiked[20, 0] = rot_z(180.0) @ spiked[20, 0]  # out at frame 20, back at 21
    m = robustness_metrics(spiked, gt)
    assert m["Flips"] == 2.0 and m["MaxTurn"] > 170.0
    lasting = gt.copy()
    lasting[20:, 0] = rot_z(150.0) @ lasting[20:, 0]
    assert robustness_metrics(lasting, gt)["Flips"] == 1.0


def test_the_harness_reports_flips_per_clip_in_totals_and_on_the_plot(tmp_path) -> None:
    clips = [make_synthetic_clip(80, seed=s).with_(clip_id=f"c{s}") for s in range(2)]
    trackers = {"steady": OracleTracker(clips[0]), "flipper": FlipTracker(clips[0], [30])}
    # Trackers are per clip here (an oracle knows its clip): run one clip at a time.
    evs = harness.evaluate_clips(RunFolder(tmp_path / "a"), trackers, clips[:1], progress=False)
    trackers = {"steady": OracleTracker(clips[1]), "flipper": FlipTracker(clips[1], [10, 50])}
    more = harness.evaluate_clips(RunFolder(tmp_path / "b"), trackers, clips[1:], progress=False)
    for name in evs:
        evs[name] += more[name]
    assert [ev.flip_frames for ev in evs["flipper"]] == [[30, 31], [10, 11, 50, 51]]
    assert all(ev.metrics["Flips"] == 0 and not ev.flip_frames for ev in evs["steady"])
    doc = metrics_document(evs, protocol="p", split="test", mode="batched", created="now", git_commit="x")
    assert doc["trackers"]["flipper"]["Flips"] == 6.0  # a split's flips are the total, not a mean
    assert doc["trackers"]["flipper"]["MaxTurn"] > 170.0
    assert doc["trackers"]["steady"]["MaxTurn"] == pytest.approx(doc["ground_truth"]["MaxTurn"])
    assert doc["ground_truth"]["MaxTurn"] < 30.0
    assert "Flips (frames)" in summary_markdown(doc) and "MaxTurn (deg/frame)" in summary_markdown(doc)
    assert "Flips" in per_clip_csv(evs).splitlines()[0]
    png = plots.error_over_time_png(
        {"flipper": evs["flipper"][0].per_frame_error}, 60.0, "t", {"flipper": evs["flipper"][0].flip_frames}
    )
    assert png.startswith(b"\x89PNG")
    assert GROUND_TRUTH in evs


def test_the_environment_flags_the_flip_step_and_counts_it() -> None:
    clip = env_clips(1, 60)[0]
    env = make_env(clips=[clip], physics=False)
    env.reset(seed=0)
    flips, turns = [], []
    k = 0
    while True:
        action = env.unwrapped.ground_truth_action(exact=True)
        if k == 25:
            local = action[:132].reshape(22, 6)
            R = np.stack([local[0, :3], local[0, 3:], np.cross(local[0, :3], local[0, 3:])], -1)
            R = rot_z(180.0) @ R
            action = action.copy()
            action[:6] = np.concatenate([R[:, 0], R[:, 1]])
        _, _, terminated, truncated, info = env.step(action)
        flips.append(info["flip"])
        turns.append(info["turn"])
        k += 1
        if terminated or truncated:
            break
    assert [i for i, f in enumerate(flips) if f] == [25, 26]
    assert turns[25] > 170.0 and turns[24] < 30.0
    assert info["metrics"]["Flips"] == 2.0 and info["ground_truth_metrics"]["Flips"] == 0.0
    assert info["ground_truth_metrics"]["MaxTurn"] < 30.0
    env.close()
