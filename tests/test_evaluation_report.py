"""Figures, videos and the report page built from a real (small, synthetic) evaluation run."""

from __future__ import annotations

import base64
import re

import imageio.v2 as imageio
import numpy as np
import pytest
from conftest import make_synthetic_clip
from test_evaluation_helpers import LagTracker

from jlm_env.evaluation import harness, plots, video
from jlm_env.evaluation.render import SkeletonRenderer, error_colors
from jlm_env.evaluation.report import ClipVideo, build_report, write_report
from jlm_env.evaluation.results import ACKNOWLEDGEMENT, RunFolder, metrics_document

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    clips = [make_synthetic_clip(90, seed=s) for s in (4, 5)]
    evs = harness.evaluate_clips(RunFolder(root), {"lag": LagTracker()}, clips, progress=False)
    doc = metrics_document(evs, protocol="synthetic", split="test", mode="batched", created="now", git_commit="x")
    return root, clips, evs, doc


def _decode(png: bytes) -> np.ndarray:
    assert png.startswith(PNG_MAGIC)
    return imageio.imread(png)


def test_plots_are_non_blank_pngs(small_run):
    _, _, evs, _ = small_run
    ev = evs["lag"][0]
    images = [
        plots.per_joint_error_png({"lag": ev.per_joint_error, "other": np.ones(22)}),
        plots.error_over_time_png({"lag": ev.per_frame_error}, 60.0, "t"),
        plots.contact_timeline_png(ev.contact_array("gt"), ev.contact_array("pred"), harness.CONTACT_LABELS, 60.0, "c"),
        plots.metric_bars_png({"lag": ev.metrics}, ["MPJPE", "Jitter"], {"MPJPE": "cm"}),
    ]
    for png in images:
        img = _decode(png)
        assert img.shape[0] > 100 and img.shape[1] > 300
        assert img[..., :3].std() > 10  # drawn content, not a flat image


def test_runs_of_true():
    assert plots._runs(np.array([0, 1, 1, 0, 1], dtype=bool)) == [(1, 2), (4, 1)]
    assert plots._runs(np.zeros(3, dtype=bool)) == []


def test_error_colours_go_green_to_red():
    c = error_colors(np.array([0.0, 7.5, 100.0]))
    assert c[0, 1] == 1.0 and c[0, 0] == 0.0  # green
    assert c[2, 0] == 1.0 and c[2, 1] == 0.0  # red
    assert c[1, 0] == pytest.approx(1.0) and c[1, 1] == pytest.approx(1.0)  # yellow


def test_renderer_draws_the_body():
    clip = make_synthetic_clip(2)
    pos = clip.joint_positions[0]
    with SkeletonRenderer(160, 160) as r:
        empty = r.panel([], pos[0])
        body = r.panel([(pos, (1.0, 0.0, 0.0, 1.0))], pos[0])
    assert body.shape == (160, 160, 3) and body.dtype == np.uint8
    red = (body[..., 0] > 150) & (body[..., 1] < 80) & (body[..., 2] < 80)
    assert red.sum() > 100 and ((empty[..., 0] > 150) & (empty[..., 1] < 80)).sum() == 0


def test_worst_window():
    err = np.zeros(100)
    err[60:70] = 5.0
    w = video.worst_window(err, 10)
    assert (w.start, w.stop) == (60, 70)
    assert video.worst_window(err[:5], 10) == slice(0, 5)


def test_comparison_video_files(tmp_path, small_run):
    _, clips, _, _ = small_run
    clip = clips[0]
    motion, _ = harness.tracker_motion(LagTracker(), clip)
    gt = harness.target_frames(clip).joint_positions
    mp4, gif = tmp_path / "v.mp4", tmp_path / "v.gif"
    video.render_comparison(gt, motion.joint_positions, harness.floor_of(clip), clip.fps, mp4, gif,
                            max_seconds=0.5, size=160, title=clip.clip_id, pred_name="lag")
    frames = imageio.mimread(mp4, format="FFMPEG")
    assert len(frames) == 10 and frames[0].shape == (160, 320, 3)  # 0.5 s at 20 fps, two panels
    gif_frames = imageio.mimread(gif)
    assert len(gif_frames) == 5 and gif_frames[0].shape[:2] == (160, 320)
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_report_page(tmp_path, small_run):
    root, _, evs, doc = small_run
    (tmp_path / "videos").mkdir()
    vids = [ClipVideo("synthetic4", "lag", "videos/a.mp4", "videos/a.gif", 12.0)]
    page = build_report(doc, evs, vids)
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert ACKNOWLEDGEMENT in page and "MPJPE (cm)" in page and "ground truth" in page
    assert "http://" not in page and "https://" not in page  # readable offline
    srcs = re.findall(r'<img[^>]*src="([^"]*)"', page)
    assert len(srcs) == 1 + 1 + 1 + 2 * 2  # overview, per-joint, one GIF, two plots per clip
    for s in srcs:
        if s.startswith("data:image/png;base64,"):
            _decode(base64.b64decode(s.split(",", 1)[1]))
        else:
            assert s == "videos/a.gif"
    assert "Runtime" not in page  # no timings in this doc
    timed = dict(doc, frames=178, timings_s={"lag": {"inference": 2.0, "physics": 1.0}})
    assert "89.0" in build_report(timed, evs, vids)  # 178 frames / 2 s
    assert 'id=\'clip-synthetic5\'' in page and f"{doc['trackers']['lag']['MPJPE']:.2f}" in page
    path = write_report(tmp_path, doc, evs, vids)
    assert path.read_text() == page
