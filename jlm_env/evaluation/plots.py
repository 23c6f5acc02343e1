"""Report figures as PNG bytes: per-joint error bars, error over time, contact timelines, metric bars.

Each function builds its own matplotlib ``Figure`` on the Agg canvas (no pyplot, so no global figure
state and no display needed) and returns the encoded PNG.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jlm_env.skeleton import JOINT_NAMES

_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")


def _png(fig: Figure, dpi: int = 100) -> bytes:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def per_joint_error_png(
    errors: Mapping[str, Sequence[float]], title: str = "Per-joint position error"
) -> bytes:
    """Grouped bars: mean position error (cm) of each of the 22 joints, one colour per tracker."""
    fig = Figure(figsize=(12, 4))
    ax = fig.add_subplot()
    names = list(errors)
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(JOINT_NAMES))
    for k, name in enumerate(names):
        ax.bar(
            x + (k - (len(names) - 1) / 2) * width,
            np.asarray(errors[name]),
            width,
            label=name,
            color=_COLORS[k % len(_COLORS)],
        )
    ax.set_xticks(x, JOINT_NAMES, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("mean position error (cm)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _png(fig)


def error_over_time_png(
    series: Mapping[str, Sequence[float]],
    fps: float,
    title: str,
    flips: Mapping[str, Sequence[int]] | None = None,
) -> bytes:
    """Mean joint position error (cm) of each frame, one line per tracker; a tracker's flip frames
    (``flips[name]``, :mod:`jlm_env.metrics.robustness`) are marked with crosses on its line."""
    fig = Figure(figsize=(12, 3))
    ax = fig.add_subplot()
    for k, (name, err) in enumerate(series.items()):
        err = np.asarray(err)
        color = _COLORS[k % len(_COLORS)]
        ax.plot(np.arange(len(err)) / fps, err, lw=1, label=name, color=color)
        marks = np.asarray((flips or {}).get(name, []), dtype=int)
        if marks.size:
            ax.plot(
                marks / fps, err[marks], "x", color=color, ms=9, mew=2, label=f"{name}: flip ({marks.size})"
            )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("MPJPE (cm)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    return _png(fig)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True in a 1-D bool array."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def contact_timeline_png(
    gt: np.ndarray,
    pred: np.ndarray,
    labels: Sequence[str],
    fps: float,
    title: str,
    pred_name: str = "prediction",
) -> bytes:
    """Foot contacts over time: for each foot joint a ground-truth lane above a predicted lane."""
    gt, pred = np.asarray(gt, dtype=bool), np.asarray(pred, dtype=bool)
    fig = Figure(figsize=(12, 0.5 + 0.55 * len(labels)))
    ax = fig.add_subplot()
    ticks, names = [], []
    for k, label in enumerate(labels):
        base = 2 * (len(labels) - 1 - k)
        for lane, (mask, color, who) in enumerate(
            ((pred[:, k], "#ff7f0e", pred_name), (gt[:, k], "#1f77b4", "ground truth"))
        ):
            y = base + lane
            spans = [(a / fps, n / fps) for a, n in _runs(mask)]
            ax.broken_barh(spans, (y + 0.1, 0.8), color=color)
            ticks.append(y + 0.5)
            names.append(f"{label} {who}")
    ax.set_yticks(ticks, names, fontsize=7)
    ax.set_xlim(0, len(gt) / fps)
    ax.set_ylim(0, 2 * len(labels))
    ax.set_xlabel("time (s)")
    ax.set_title(title)
    ax.grid(axis="x", alpha=0.3)
    return _png(fig)


def metric_bars_png(
    rows: Mapping[str, Mapping[str, float]], metrics: Sequence[str], units: Mapping[str, str]
) -> bytes:
    """One small bar chart per metric, a bar per row (tracker or ground truth)."""
    fig = Figure(figsize=(3 * len(metrics), 3))
    names = list(rows)
    for i, metric in enumerate(metrics):
        ax = fig.add_subplot(1, len(metrics), i + 1)
        vals = [rows[n].get(metric, np.nan) for n in names]
        ax.bar(range(len(names)), vals, color=[_COLORS[k % len(_COLORS)] for k in range(len(names))])
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
        unit = units.get(metric, "")
        ax.set_title(f"{metric} ({unit})" if unit else metric, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _png(fig)
