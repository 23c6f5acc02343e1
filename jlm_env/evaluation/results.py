"""A run folder: per-clip results (resumable), and the aggregate metrics.json / per_clip.csv / summary.md.

Layout of ``results/NAME``:
    run.json                       what was asked (protocol, split, mode, ...): a resume must match it
    clips/<tracker>/<clip_id>.json one ClipEvaluation each, written atomically as soon as it is done
    clips/_ground_truth/...        the ground truth scored against itself
    metrics.json, per_clip.csv, summary.md, report.html   aggregates, rewritten at the end
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import re
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jlm_env.io_utils import atomic_write_json, atomic_write_text
from jlm_env.metrics.kinematic import UNITS as KINEMATIC_UNITS
from jlm_env.metrics.kinematic import mean_over_sequences
from jlm_env.metrics.robustness import OVER_SEQUENCES
from jlm_env.metrics.robustness import UNITS as ROBUSTNESS_UNITS
from jlm_env.provenance import CMU_ACKNOWLEDGEMENT
from jlm_env.recipe import OURS

GROUND_TRUTH = "_ground_truth"
ACKNOWLEDGEMENT = CMU_ACKNOWLEDGEMENT  # shown only when CMU clips were used (jlm_env.provenance)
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
            metrics={k: math.nan if v is None else float(v) for k, v in d["metrics"].items()},  # null: NaN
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


class RunConfigMismatch(ValueError):
    """The run folder holds results of a different protocol / split / mode / recipe."""


class RunFolderBusy(RuntimeError):
    """Another evaluation is writing the run folder."""


#: run.json keys that must agree for results to be reused, and the meaning of a key missing from an older
#: run.json (written before the recipe and body models were recorded: ours, none).
RUN_KEYS: tuple[str, ...] = (
    "protocol",
    "split",
    "mode",
    "physics",
    "joint_sets",
    "max_frames",
    "recipe",
    "body_model",
)
RUN_KEYS_BEFORE: dict[str, Any] = {"recipe": asdict(OURS), "body_model": None}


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
        """Write run.json, or check that the existing one describes the same evaluation (a run.json written
        before a key existed is read with that key's old meaning, :data:`RUN_KEYS_BEFORE`)."""
        path = self.root / "run.json"
        if path.exists():
            try:
                old = json.loads(path.read_text())
            except json.JSONDecodeError as err:
                raise RunConfigMismatch(
                    f"{path} is not valid JSON ({err}); remove it or use another --out"
                ) from None
            was = {k: old.get(k, RUN_KEYS_BEFORE.get(k)) for k in RUN_KEYS}
            now = {k: config.get(k, RUN_KEYS_BEFORE.get(k)) for k in RUN_KEYS}
            diff = {k: (was[k], now[k]) for k in RUN_KEYS if was[k] != now[k]}
            if diff:
                what = ", ".join(f"{k}: {a!r} there, {b!r} now" for k, (a, b) in diff.items())
                raise RunConfigMismatch(
                    f"{self.root} holds a different evaluation ({what}); use another --out folder"
                )
        atomic_write_json(path, dict(config))

    @contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the folder for one evaluation: a second one writing into it at the same time would mix their
        results (the aggregates of one would drop the other's trackers), so it is refused."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".lock", "a") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RunFolderBusy(
                    f"{self.root} is in use by another evaluation; wait for it to finish or use another --out"
                ) from None
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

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
    data = doc.get("data") or {}
    if data:
        lines.append(
            f"Data: {data['source']}, {data['clips']} clips, {data['frames']} frames, "
            f"content sha256 {data['content_sha256']}."
        )
        lines.append("")
    lines += [*credit_lines(doc), ""]
    return "\n".join(lines)


def credit_lines(doc: Mapping[str, Any]) -> list[str]:
    """The acknowledgements and licences of the data a run used (``doc["data"]["credits"]``), or a line
    saying that its source was not recorded."""
    credits = (doc.get("data") or {}).get("credits")
    return list(credits) if credits else ["The source of the data was not recorded with these results."]
