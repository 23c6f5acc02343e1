"""A run folder: per-clip results (resumable), and the aggregate metrics.json / per_clip.csv / summary.md.

Layout of ``results/NAME``:
    run.json                       what was asked (protocol, split, mode, ...): a resume must match it
    clips/<tracker>/<clip_id>.json one ClipEvaluation each, written atomically as soon as it is done
    clips/_ground_truth/...        the ground truth scored against itself
    metrics.json, per_clip.csv, summary.md, report.html   aggregates, rewritten at the end
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jlm_env.io_utils import atomic_write_json, atomic_write_text
from jlm_env.metrics.kinematic import UNITS as KINEMATIC_UNITS
from jlm_env.metrics.kinematic import mean_over_sequences
from jlm_env.metrics.robustness import OVER_SEQUENCES
from jlm_env.metrics.robustness import UNITS as ROBUSTNESS_UNITS

GROUND_TRUTH = "_ground_truth"
ACKNOWLEDGEMENT = (
    "The data used in this project was obtained from mocap.cs.cmu.edu. "
    "The database was created with funding from NSF EIA-0196217."
)
#: Columns of the summary table, in order: the paper's, then our physical ones.
TABLE_COLUMNS: tuple[str, ...] = (
    "MPJRE",
    "MPJPE",
    "MPJVE",
    "Jitter",
    "H-PE",
    "U-PE",
    "L-PE",
    "Root-PE",
    "Ground",
    "Skate",
    "Flips",
    "MaxTurn",
    "Penetration",
    "Floating",
    "SkateRatio",
    "ContactF1",
    "Residual%BW",
)


def physical_units() -> dict[str, str]:
    """Units of the physical metrics (from jlm_env.metrics.physical when installed)."""
    try:
        from jlm_env.metrics.physical import UNITS
    except ModuleNotFoundError:
        return {}
    return dict(UNITS)


def all_units() -> dict[str, str]:
    return {**KINEMATIC_UNITS, **ROBUSTNESS_UNITS, **physical_units()}


def safe_name(name: str) -> str:
    """A tracker spec as a folder name (``module:Class`` -> ``module_Class``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name) or "tracker"


@dataclass
class ClipEvaluation:
    """The scores of one tracker on one clip (what ``clips/<tracker>/<clip_id>.json`` holds)."""

    tracker: str
    clip_id: str
    num_frames: int  # frames scored (T - 1)
    metrics: dict[str, float]
    per_joint_error: list[float]  # (22,) cm
    per_frame_error: list[float]  # (N,) cm
    contacts_gt: list[str]  # 4 strings of N '0'/'1', joints CONTACT_JOINTS
    contacts_pred: list[str]
    timings: dict[str, float] = field(default_factory=dict)  # seconds: inference, physics
    fingerprint: str = ""  # what produced it (e.g. the weights' hash): a different one means redo
    flip_frames: list[int] = field(default_factory=list)  # scored frames that flip (metrics.robustness)

    def to_json(self) -> dict[str, Any]:
        return {
            "tracker": self.tracker,
            "clip_id": self.clip_id,
            "num_frames": self.num_frames,
            "metrics": self.metrics,
            "timings": self.timings,
            "fingerprint": self.fingerprint,
            "per_joint_error": [round(float(v), 5) for v in self.per_joint_error],
            "per_frame_error": [round(float(v), 4) for v in self.per_frame_error],
            "contacts_gt": self.contacts_gt,
            "contacts_pred": self.contacts_pred,
            "flip_frames": [int(f) for f in self.flip_frames],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ClipEvaluation:
        return cls(
            tracker=str(d["tracker"]),
            clip_id=str(d["clip_id"]),
            num_frames=int(d["num_frames"]),
            metrics={k: float(v) for k, v in d["metrics"].items()},
            per_joint_error=[float(v) for v in d["per_joint_error"]],
            per_frame_error=[float(v) for v in d["per_frame_error"]],
            contacts_gt=list(d["contacts_gt"]),
            contacts_pred=list(d["contacts_pred"]),
            timings={k: float(v) for k, v in d.get("timings", {}).items()},
            fingerprint=str(d.get("fingerprint", "")),
            flip_frames=[int(f) for f in d.get("flip_frames", [])],
        )

    def contact_array(self, which: str = "pred") -> np.ndarray:
        """(N, 4) bool contacts decoded from the stored strings ('pred' or 'gt')."""
        rows = self.contacts_pred if which == "pred" else self.contacts_gt
        return np.array([[c == "1" for c in r] for r in rows], dtype=bool).T


class RunConfigMismatch(RuntimeError):
    """The run folder holds results of a different protocol / split / mode."""


@dataclass(frozen=True)
class RunFolder:
    """Reading and writing one run's files; every write is atomic."""

    root: Path

    def clip_path(self, tracker: str, clip_id: str) -> Path:
        return self.root / "clips" / safe_name(tracker) / f"{clip_id}.json"

    def load_clip(self, tracker: str, clip_id: str, fingerprint: str | None = None) -> ClipEvaluation | None:
        """A finished clip's result, or None (missing, unreadable, or made by another ``fingerprint``, e.g.
        other weights under the same tracker name: it will be redone)."""
        path = self.clip_path(tracker, clip_id)
        try:
            ev = ClipEvaluation.from_json(json.loads(path.read_text()))
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return ev if fingerprint is None or ev.fingerprint == fingerprint else None

    def save_clip(self, ev: ClipEvaluation) -> Path:
        return atomic_write_json(self.clip_path(ev.tracker, ev.clip_id), ev.to_json())

    def check_config(self, config: Mapping[str, Any]) -> None:
        """Write run.json, or check that the existing one describes the same evaluation."""
        path = self.root / "run.json"
        keys = ("protocol", "split", "mode", "physics", "joint_sets", "max_frames")
        if path.exists():
            old = json.loads(path.read_text())
            diff = {k: (old.get(k), config.get(k)) for k in keys if old.get(k) != config.get(k)}
            if diff:
                raise RunConfigMismatch(
                    f"{self.root} holds a different evaluation ({', '.join(f'{k}: {a!r} there, {b!r} now' for k, (a, b) in diff.items())}); "  # noqa: E501
                    "use another --out folder"
                )
        atomic_write_json(path, dict(config))

    # ------------------------------------------------------------------------------------ aggregates
    def write_aggregates(self, doc: dict[str, Any], evaluations: Mapping[str, list[ClipEvaluation]]) -> None:
        """metrics.json, per_clip.csv and summary.md."""
        atomic_write_json(self.root / "metrics.json", doc)
        atomic_write_text(self.root / "per_clip.csv", per_clip_csv(evaluations))
        atomic_write_text(self.root / "summary.md", summary_markdown(doc))


def aggregate(evaluations: Iterable[ClipEvaluation]) -> dict[str, float]:
    """Unweighted mean over clips of every metric; the robustness ones are the total flips and the largest
    turn (:data:`jlm_env.metrics.robustness.OVER_SEQUENCES`)."""
    return mean_over_sequences((ev.metrics for ev in evaluations), OVER_SEQUENCES)


def metrics_document(
    evaluations: Mapping[str, list[ClipEvaluation]],
    *,
    protocol: str,
    split: str,
    mode: str,
    created: str,
    git_commit: str,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The metrics.json content; ``evaluations`` maps tracker name (and GROUND_TRUTH) to its clips."""
    trackers = {name: aggregate(evs) for name, evs in evaluations.items() if name != GROUND_TRUTH}
    doc: dict[str, Any] = {
        "protocol": protocol,
        "split": split,
        "mode": mode,
        "created": created,
        "git_commit": git_commit,
        "units": all_units(),
        "trackers": trackers,
        "ground_truth": aggregate(evaluations.get(GROUND_TRUTH, [])),
        "num_clips": {name: len(evs) for name, evs in evaluations.items()},
    }
    doc.update(extra or {})
    return doc


def best_tracker(doc: Mapping[str, Any], metric: str = "MPJPE") -> str | None:
    """The tracker with the lowest ``metric`` (None when there is none)."""
    scored = {k: v.get(metric, math.nan) for k, v in doc["trackers"].items()}
    scored = {k: v for k, v in scored.items() if math.isfinite(v)}
    return min(scored, key=scored.__getitem__) if scored else None


def per_clip_csv(evaluations: Mapping[str, list[ClipEvaluation]]) -> str:
    """One row per (tracker, clip): every metric, frames and timings."""
    metric_keys: list[str] = []
    timing_keys: list[str] = []
    for evs in evaluations.values():
        for ev in evs:
            metric_keys += [k for k in ev.metrics if k not in metric_keys]
            timing_keys += [k for k in ev.timings if k not in timing_keys]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["tracker", "clip_id", "frames"] + metric_keys + [f"{k}_s" for k in timing_keys])
    for name, evs in evaluations.items():
        for ev in evs:
            w.writerow(
                [name, ev.clip_id, ev.num_frames]
                + [_fmt(ev.metrics.get(k)) for k in metric_keys]
                + [_fmt(ev.timings.get(k)) for k in timing_keys]
            )
    return buf.getvalue()


def _fmt(v: float | None, digits: int = 4) -> str:
    if v is None or not math.isfinite(v):
        return ""
    return f"{v:.{digits}g}" if abs(v) >= 1e4 else f"{v:.{digits}f}".rstrip("0").rstrip(".") or "0"


def _cell(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"


def table_columns(doc: Mapping[str, Any]) -> list[str]:
    """TABLE_COLUMNS that at least one row has (physical ones drop out with --no-physics)."""
    rows = list(doc["trackers"].values()) + [doc.get("ground_truth", {})]
    return [c for c in TABLE_COLUMNS if any(c in r for r in rows)]


def table_rows(doc: Mapping[str, Any]) -> list[tuple[str, dict[str, float]]]:
    """(label, metrics) rows: trackers in the order run, then the ground truth."""
    rows = list(doc["trackers"].items())
    if doc.get("ground_truth"):
        rows.append(("ground truth", doc["ground_truth"]))
    return rows


def header_label(column: str, units: Mapping[str, str]) -> str:
    unit = units.get(column, "")
    return f"{column} ({unit})" if unit else column


def inference_protocol(doc: Mapping[str, Any]) -> str:
    """One sentence on how the numbers were produced (streaming and offline results do not compare)."""
    how = (
        "streaming: `tracker.act` once per frame through the SparseBodyTrack-v0 environment"
        if doc["mode"] == "streaming"
        else "batched: one `tracker.predict` call per clip, with the same causal numbers as streaming"
    )
    return (
        f"Inference: causal, each frame predicted from itself and earlier frames only ({how}). Global "
        "placement by head alignment (the predicted head is put on the tracked head), each clip's own "
        "skeleton; metrics per clip over frames 1..T-1 at 60 fps, then the unweighted mean over clips. "
        "The ground-truth row scores the capture against itself: zero kinematic error, its own jitter "
        "and physics."
    )


def summary_markdown(doc: Mapping[str, Any]) -> str:
    """The paper-style table with our physical columns and the ground-truth row."""
    cols = table_columns(doc)
    units = doc.get("units", {})
    n = max(doc.get("num_clips", {}).values(), default=0)
    lines = [
        f"# Evaluation: protocol `{doc['protocol']}`, split `{doc['split']}`, mode `{doc['mode']}`",
        "",
        f"{n} clips; created {doc.get('created', '?')}, commit `{doc.get('git_commit', '?')}`.",
        "",
        "| tracker | " + " | ".join(header_label(c, units) for c in cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for label, m in table_rows(doc):
        lines.append(f"| {label} | " + " | ".join(_cell(m.get(c)) for c in cols) + " |")
    lines += ["", inference_protocol(doc), ""]
    if doc.get("notes"):
        lines += [f"- {note}" for note in doc["notes"]] + [""]
    lines += [ACKNOWLEDGEMENT, ""]
    return "\n".join(lines)
