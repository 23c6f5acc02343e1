"""report.html in a real headless Chromium: the tables and every image render, offline."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import imageio.v2 as imageio

from browser_helpers import HEADLESS_FLAGS
from browser_helpers import chromium as find_chromium
from conftest import make_synthetic_clip
from jlm_env import pipeline
from jlm_env.evaluation import harness, video
from jlm_env.evaluation.report import ClipVideo, build_report
from jlm_env.evaluation.results import RunFolder, metrics_document
from test_evaluation_helpers import LagTracker

# Written into the DOM after load: the decoded width of every <img> (0 = broken image).
PROBE = (
    "<script>window.addEventListener('load', () => { document.body.setAttribute('data-img-widths', "
    "Array.from(document.images).map(i => i.naturalWidth).join(',')); });</script>"
)


def _run(chromium: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [
        chromium,
        *HEADLESS_FLAGS,
        f"--user-data-dir={profile}",
        "--window-size=1280,2000",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def _report(root: Path) -> Path:
    clips = [make_synthetic_clip(90, seed=s) for s in (6, 7)]
    evs = harness.evaluate_clips(RunFolder(root), {"lag": LagTracker()}, clips, progress=False)
    doc = metrics_document(
        evs, protocol="synthetic", split="test", mode="batched", created="now", git_commit="x"
    )
    clip = clips[0]
    motion, _ = harness.tracker_motion(LagTracker(), clip)
    video.render_comparison(
        pipeline.target_frames(clip),
        motion,
        pipeline.floor_of(clip),
        clip.fps,
        root / "videos/a.mp4",
        root / "videos/a.gif",
        max_seconds=0.5,
        size=160,
    )
    vids = [ClipVideo(clip.clip_id, "lag", "videos/a.mp4", "videos/a.gif", evs["lag"][0].metrics["MPJPE"])]
    page = build_report(doc, evs, vids).replace("</body>", PROBE + "</body>")
    path = root / "report.html"
    path.write_text(page)
    return path


def test_report_renders_in_chromium(tmp_path):
    chromium = find_chromium()
    page = _report(tmp_path / "run")
    shot = tmp_path / "shot.png"
    res = _run(chromium, tmp_path / "profile1", f"--screenshot={shot}", page.as_uri())
    assert shot.exists() and shot.stat().st_size > 10_000, res.stderr[-2000:]
    img = imageio.imread(shot)[..., :3].astype(float)
    assert img.shape[:2] == (2000, 1280)
    assert img.std() > 20 and (img.mean(axis=-1) < 128).mean() > 0.01  # dark ink on the page, not blank

    res = _run(chromium, tmp_path / "profile2", "--dump-dom", page.as_uri())
    dom = res.stdout
    assert "<table" in dom, res.stderr[-2000:]
    for text in (
        "MPJPE (cm)",
        "Jitter (10^2 m/s^3)",
        "ground truth",
        "lag",
        "was not recorded",
        "synthetic7",
    ):
        assert text in dom, text
    srcs = re.findall(r"<img[^>]*\ssrc=\"([^\"]*)\"", dom)
    assert len(srcs) >= 5 and all(srcs)
    widths = re.search(r'data-img-widths="([^"]*)"', dom)
    assert widths is not None, "the page's load event did not run"
    decoded = [int(w) for w in widths.group(1).split(",")]
    assert len(decoded) == len(srcs) and min(decoded) > 0, decoded  # every image decoded, GIF file included
