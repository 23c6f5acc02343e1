"""Figures, videos and the report page built from a real (small, synthetic) evaluation run."""

from __future__ import annotations

import base64
import re

import imageio.v2 as imageio
import numpy as np
import pytest

from conftest import make_synthetic_clip
from jlm_env import pipeline
from jlm_env.envs.render import GT_RGBA, BodyRenderer, error_colors
from jlm_env.evaluation import harness, plots, video
from jlm_env.evaluation.report import ClipVideo, build_report, write_report
from jlm_env.evaluation.results import ACKNOWLEDGEMENT, RunFolder, metrics_document
from test_evaluation_helpers import LagTracker

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    clips = [make_synthetic_clip(90, seed=s) for s in (4, 5)]
    evs = harness.evaluate_clips(RunFolder(root), {"lag": LagTracker()}, clips, progress=False)
    doc = metrics_document(
        evs, protocol="synthetic", split="test", mode="batched", created="now", git_commit="x"
    )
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
        plots.contact_timeline_png(
            ev.contact_array("gt"), ev.contact_array("pred"), harness.CONTACT_LABELS, 60.0, "c"
        ),
        plots.metric_bars_png({"lag": ev.metrics}, ["MPJPE", "Jitter"], {"MPJPE": "cm"}),
    ]
    for png in images:
        img = _decode(png)
        assert img.shape[0] > 100 and img.shape[1] > 300
        assert img[..., :3].std() > 10  # drawn content, not a flat image


def test_runs_of_true():
    assert plots._runs(np.array([0, 1, 1, 0, 1], dtype=bool)) == [(1, 2), (4, 1)]
    assert plots._runs(np.zeros(3, dtype=bool)) == []


def _red(img: np.ndarray) -> np.ndarray:
    """Pixels of the error colour at large error: strong red, weak green and blue."""
    img = img.astype(int)
    return (img[..., 0] > 150) & (img[..., 1] < 90) & (img[..., 2] < 90)


def _green(img: np.ndarray) -> np.ndarray:
    """Pixels of the ground-truth body (GT_RGBA, shaded): green above red and blue."""
    img = img.astype(int)
    return (img[..., 1] > img[..., 0] + 30) & (img[..., 1] > img[..., 2] + 30)


def test_error_colours_are_the_papers_grey_to_red():
    c = error_colors(np.array([0.0, 0.5, 1.0, 3.0]))  # metres
    assert np.allclose(c[0, :3], np.array([204, 204, 204]) / 255)  # grey at no error
    assert np.allclose(c[1, :3], (0.5 * np.array([204, 204, 204]) + 0.5 * np.array([255, 0, 0])) / 255)
    assert np.allclose(c[2, :3], [1, 0, 0]) and np.allclose(c[3], c[2])  # red from 1 m on (clipped)
    assert (c[:, 3] == 1).all()


def test_body_renderer_draws_the_ground_truth_alone_and_the_prediction_red():
    clip = make_synthetic_clip(2)
    gt = (clip.root_translation[0], clip.local_rotations[0])
    far = np.full(22, 1.0)  # 1 m everywhere: fully red
    r = BodyRenderer(160, 160)
    try:
        alone = r.draw_ground_truth(clip.offsets, 0.0, gt)
        lifted = (clip.root_translation[0] + [0, 0, 0.7], clip.local_rotations[0], far)
        both = r.draw(clip.offsets, 0.0, gt, lifted, lookat=clip.root_translation[0])
        again = r.draw_ground_truth(clip.offsets, 0.0, gt)
    finally:
        r.close()
    assert alone.shape == (160, 160, 3) and alone.dtype == np.uint8
    assert _green(alone).sum() > 300 and _red(alone).sum() == 0  # the body, in the ground truth's colour
    assert _red(both).sum() > 300 and _green(both).sum() > 100  # red prediction over the (green) ghost
    assert np.array_equal(alone, again)  # drawing the prediction left no colours behind
    assert GT_RGBA[3] == 1.0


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
    gt = pipeline.target_frames(clip)
    mp4, gif = tmp_path / "v.mp4", tmp_path / "v.gif"
    video.render_comparison(
        gt,
        motion,
        pipeline.floor_of(clip),
        clip.fps,
        mp4,
        gif,
        max_seconds=0.5,
        size=160,
        title=clip.clip_id,
        pred_name="lag",
    )
    frames = imageio.mimread(mp4, format="FFMPEG")
    assert len(frames) == 10 and frames[0].shape == (160, 320, 3)  # 0.5 s at 20 fps, two panels
    for f in frames:
        assert f[:, :160].std() > 10 and f[:, 160:].std() > 10  # drawn content in both panels
        assert _green(f[:, :160]).sum() > 200  # the ground-truth body on the left
    gif_frames = imageio.mimread(gif)
    assert len(gif_frames) == 5 and gif_frames[0].shape[:2] == (160, 320)
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_comparison_video_colours_a_large_error_red(tmp_path):
    clip = make_synthetic_clip(40, seed=3)
    gt = pipeline.target_frames(clip)
    lifted = gt.with_(root_translation=gt.root_translation + [0.0, 0.0, 0.7])  # 70 cm error at every joint
    floor = pipeline.floor_of(clip)
    mp4 = tmp_path / "lifted.mp4"
    video.render_comparison(gt, lifted, floor, clip.fps, mp4, max_seconds=0.5, size=160, pred_name="lifted")
    frames = imageio.mimread(mp4, format="FFMPEG")
    assert len(frames) == 10
    for f in frames:
        left, right = f[:, :160], f[:-18, 160:]  # (the error colour scale is drawn in the bottom rows)
        assert _red(left).sum() < 20 and _green(left).sum() > 200  # ground truth alone: no error colour
        assert _red(right).sum() > 200  # the prediction, 0.7 m off: red (paper's code)
    same = tmp_path / "same.mp4"
    video.render_comparison(gt, gt, floor, clip.fps, same, max_seconds=0.5, size=160)
    same_frames = imageio.mimread(same, format="FFMPEG")
    assert all(_red(f[:-18, 160:]).sum() < 20 for f in same_frames)  # no error: grey
    with pytest.raises(TypeError, match="rotations"):
        video.render_comparison(gt.joint_positions, gt.joint_positions, floor, clip.fps, tmp_path / "x.mp4")


def test_report_page(tmp_path, small_run):
    root, _, evs, doc = small_run
    (tmp_path / "videos").mkdir()
    vids = [ClipVideo("synthetic4", "lag", "videos/a.mp4", "videos/a.gif", 12.0)]
    page = build_report(doc, evs, vids)
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert (
        "was not recorded" in page
        and ACKNOWLEDGEMENT not in page
        and "MPJPE (cm)" in page
        and "ground truth" in page
    )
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
    assert "id='clip-synthetic5'" in page and f"{doc['trackers']['lag']['MPJPE']:.2f}" in page
    path = write_report(tmp_path, doc, evs, vids)
    assert path.read_text() == page


def test_best_cell_is_the_value_closest_to_the_ground_truth() -> None:
    from jlm_env.evaluation.report import metrics_table

    doc = {
        "trackers": {"a": {"MPJPE": 5.0, "Jitter": 2.0}, "b": {"MPJPE": 7.0, "Jitter": 11.0}},
        "ground_truth": {"MPJPE": 0.0, "Jitter": 12.0},
        "units": {},
    }
    table = metrics_table(doc)
    assert '<td class="best">5.00</td>' in table  # lowest error
    assert '<td class="best">11.00</td>' in table  # jitter closest to the capture's own, not the lowest
    assert '<td class="best">2.00</td>' not in table
