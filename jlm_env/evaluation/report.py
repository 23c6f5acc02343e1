"""report.html: one self-contained page that reads offline (no CDN, no script). Figures are embedded as
base64 PNG; videos are files beside the page (``videos/``), referenced relatively."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jlm_env.evaluation import plots
from jlm_env.evaluation.harness import CONTACT_LABELS
from jlm_env.evaluation.results import (
    GROUND_TRUTH,
    ClipEvaluation,
    best_tracker,
    credit_lines,
    header_label,
    inference_protocol,
    table_columns,
    table_rows,
)
from jlm_env.io_utils import atomic_write_text

#: Lower is better for these; higher for the rest of the table's columns (ContactF1).
HIGHER_IS_BETTER = frozenset({"ContactF1", "ContactPrecision", "ContactRecall"})
#: Ranked by the lowest value even beside a ground-truth figure (the capture's own twist glitches are not a
#: target to come close to).
LOWEST_IS_BEST = frozenset({"Flips", "MaxTurn"})
#: Columns whose ground-truth value is not an error (so the tracker closest to it is not "best").
OVERVIEW_METRICS = ("MPJPE", "MPJVE", "Jitter", "Penetration", "SkateRatio", "ContactF1")

_CSS = """
body { font-family: system-ui, sans-serif; margin: 24px; color: #222; max-width: 1300px; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 32px; border-bottom: 1px solid #ccc; }
h3 { font-size: 15px; margin-bottom: 4px; }
table { border-collapse: collapse; font-size: 12px; margin: 8px 0; }
th, td { border: 1px solid #ccc; padding: 3px 5px; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f0f0f0; }
tr.gt td { color: #555; font-style: italic; background: #fafafa; }
td.best { font-weight: bold; background: #e6f4e6; }
img { max-width: 100%; }
.videos { display: flex; flex-wrap: wrap; gap: 16px; }
.videos figure { margin: 0; width: 600px; }
.meta, .note { color: #555; font-size: 13px; }
footer { margin-top: 40px; font-size: 12px; color: #555; border-top: 1px solid #ccc; padding-top: 8px; }
"""


@dataclass
class ClipVideo:
    """A rendered comparison video of one clip, relative to the report's folder."""

    clip_id: str
    tracker: str
    mp4: str | None
    gif: str | None
    mpjpe: float


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _cell(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"


def metrics_table(doc: Mapping[str, Any]) -> str:
    """The summary table, best tracker value per column in bold: the one closest to the ground truth's own
    figure (zero for errors, but e.g. the capture's own jitter or penetration), else the lowest (highest for
    contact scores). The ground truth row is not ranked."""
    cols = table_columns(doc)
    units = doc.get("units", {})
    trackers = doc["trackers"]
    gt = doc.get("ground_truth") or {}
    best: dict[str, float] = {}
    for c in cols:
        vals = [m[c] for m in trackers.values() if math.isfinite(m.get(c, math.nan))]
        if not vals:
            continue
        target = gt.get(c, math.nan) if c not in LOWEST_IS_BEST else math.nan
        if math.isfinite(
            target
        ):  # closest to what the capture itself scores (its own jitter, penetration...)
            best[c] = min(vals, key=lambda v: abs(v - target))
        else:
            best[c] = max(vals) if c in HIGHER_IS_BETTER else min(vals)
    head = "".join(f"<th>{html.escape(header_label(c, units))}</th>" for c in cols)
    rows = []
    for label, m in table_rows(doc):
        is_gt = label == "ground truth"
        cells = []
        for c in cols:
            v = m.get(c)
            cls = (
                ' class="best"'
                if not is_gt and v is not None and best.get(c) == v and len(trackers) > 1
                else ""
            )
            cells.append(f"<td{cls}>{_cell(v)}</td>")
        rows.append(f"<tr{' class=gt' if is_gt else ''}><td>{html.escape(label)}</td>{''.join(cells)}</tr>")
    return f'<table class="metrics"><tr><th>tracker</th>{head}</tr>{"".join(rows)}</table>'


def runtime_table(doc: Mapping[str, Any]) -> str:
    """Seconds spent per tracker (inference, physics replay) and inference frames per second."""
    timings, frames = doc.get("timings_s", {}), doc.get("frames", 0)
    if not timings:
        return ""
    rows = []
    for name, t in timings.items():
        inf, phys = t.get("inference", 0.0), t.get("physics", 0.0)
        fps = f"{frames / inf:.1f}" if name != GROUND_TRUTH and inf > 0 else "-"
        label = "ground truth" if name == GROUND_TRUTH else name
        rows.append(
            f"<tr><td>{html.escape(label)}</td><td>{inf:.1f}</td><td>{phys:.1f}</td><td>{fps}</td></tr>"
        )
    return (
        "<table><tr><th>tracker</th><th>inference (s)</th><th>physics replay (s)</th>"
        f"<th>inference (frames/s)</th></tr>{''.join(rows)}</table>"
        f"<p class='note'>{frames} scored frames; times of this run (a resumed run counts the clips it "
        "read back with their original times).</p>"
    )


def _per_clip_table(evaluations: Mapping[str, list[ClipEvaluation]], metric: str = "MPJPE") -> str:
    names = [n for n in evaluations if n != GROUND_TRUTH]
    clip_ids = [ev.clip_id for ev in evaluations[names[0]]] if names else []
    by = {n: {ev.clip_id: ev for ev in evaluations[n]} for n in names}
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    rows = []
    for cid in clip_ids:
        frames = by[names[0]][cid].num_frames
        cells = "".join(f"<td>{_cell(by[n][cid].metrics.get(metric))}</td>" for n in names)
        link = f'<a href="#clip-{html.escape(cid)}">{html.escape(cid)}</a>'
        rows.append(f"<tr><td>{link}</td><td>{frames}</td>{cells}</tr>")
    return f"<table><tr><th>clip</th><th>frames</th>{head}</tr>{''.join(rows)}</table>"


def mean_per_joint_error(evaluations: Mapping[str, list[ClipEvaluation]]) -> dict[str, np.ndarray]:
    """Tracker -> (22,) per-joint error (cm), the unweighted mean over clips."""
    return {
        n: np.mean([ev.per_joint_error for ev in evs], axis=0)
        for n, evs in evaluations.items()
        if n != GROUND_TRUTH and evs
    }


def _video_html(videos: Sequence[ClipVideo]) -> str:
    if not videos:
        return '<p class="note">No videos (run with --videos K to render the K worst clips).</p>'
    items = []
    for v in videos:
        media = (
            f'<img alt="{html.escape(v.clip_id)} animation" src="{html.escape(v.gif)}" width="600">'
            if v.gif
            else ""
        )
        link = f' <a href="{html.escape(v.mp4)}">MP4</a>' if v.mp4 else ""
        items.append(
            f"<figure>{media}<figcaption>{html.escape(v.clip_id)}: {html.escape(v.tracker)}, "
            f"MPJPE {v.mpjpe:.2f} cm{link}. Left the ground truth (green); right the prediction coloured "
            "by joint error with the AvatarJLM paper's code (grey at 0 to red at 1 m or more) over a "
            "translucent ghost of the ground truth; the clip's worst seconds.</figcaption></figure>"
        )
    return f'<div class="videos">{"".join(items)}</div>'


def build_report(
    doc: Mapping[str, Any],
    evaluations: Mapping[str, list[ClipEvaluation]],
    videos: Sequence[ClipVideo] = (),
    fps: float = 60.0,
    title: str = "jlm-env evaluation",
) -> str:
    """The report page as a string."""
    esc = html.escape
    best = best_tracker(doc)
    names = [n for n in evaluations if n != GROUND_TRUTH]
    rows = {label: m for label, m in table_rows(doc)}
    overview = [m for m in OVERVIEW_METRICS if any(m in r for r in rows.values())]
    parts = [
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{esc(title)}</title>"
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{esc(title)}: protocol {esc(doc['protocol'])}, split {esc(doc['split'])}, "
        f"mode {esc(doc['mode'])}</h1>",
        f"<p class='meta'>{max(doc.get('num_clips', {}).values(), default=0)} clips; "
        f"created {esc(str(doc.get('created')))}; commit {esc(str(doc.get('git_commit')))}; "
        f"best tracker by MPJPE: <b>{esc(best or '-')}</b>.</p>",
        "<h2>Summary</h2>",
        metrics_table(doc),
        f"<p class='note'>{esc(inference_protocol(doc))}</p>",
    ]
    for note in doc.get("notes", []):
        parts.append(f"<p class='note'>{esc(note)}</p>")
    if overview:
        parts.append(_img(plots.metric_bars_png(rows, overview, doc.get("units", {})), "metric overview"))
    per_joint = mean_per_joint_error(evaluations)
    if per_joint:
        parts += [
            "<h2>Per-joint position error</h2>",
            _img(
                plots.per_joint_error_png(per_joint, "Per-joint position error, mean over clips"),
                "per-joint error",
            ),
        ]
    parts += ["<h2>Worst clips</h2>", _video_html(videos)]
    if doc.get("timings_s"):
        parts += ["<h2>Runtime</h2>", runtime_table(doc)]
    if names:
        parts += ["<h2>MPJPE per clip (cm)</h2>", _per_clip_table(evaluations)]
        parts.append("<h2>Clips</h2>")
        by = {n: {ev.clip_id: ev for ev in evaluations[n]} for n in names}
        contact_of = best if best in by else names[0]
        for ev0 in evaluations[names[0]]:
            cid = ev0.clip_id
            series = {n: by[n][cid].per_frame_error for n in names if cid in by[n]}
            flips = {n: by[n][cid].flip_frames for n in names if cid in by[n]}
            evb = by[contact_of][cid]
            parts += [
                f"<h3 id='clip-{esc(cid)}'>{esc(cid)} ({ev0.num_frames} frames)</h3>",
                _img(
                    plots.error_over_time_png(series, fps, f"{cid}: error over time", flips),
                    f"{cid} error over time",
                ),
                _img(
                    plots.contact_timeline_png(
                        evb.contact_array("gt"),
                        evb.contact_array("pred"),
                        CONTACT_LABELS,
                        fps,
                        f"{cid}: foot contacts ({contact_of} vs ground truth)",
                        pred_name=contact_of,
                    ),
                    f"{cid} contacts",
                ),
            ]
    credits = "".join(f"<p>{esc(line)}</p>" for line in credit_lines(doc))
    parts.append(f"<footer>{credits}</footer></body></html>")
    return "\n".join(parts)


def write_report(
    root: Path,
    doc: Mapping[str, Any],
    evaluations: Mapping[str, list[ClipEvaluation]],
    videos: Sequence[ClipVideo] = (),
    fps: float = 60.0,
) -> Path:
    """Write ``root/report.html`` atomically."""
    return atomic_write_text(Path(root) / "report.html", build_report(doc, evaluations, videos, fps))
