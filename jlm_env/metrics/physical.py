"""Physical plausibility metrics: pure functions on the arrays of a kinematic replay (heights relative to
the floor in metres, negative = below it; see :mod:`jlm_env.physics.replay`).

Every evaluation also scores the ground truth against itself, ``physical_metrics(gt, gt)``: motion capture
is not perfectly physical either (retargeting, floor estimate, simplified shapes), and that is the floor of
what a tracker can reach.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

CM = 100.0
PENETRATION_THRESHOLD = 0.005  # m
CONTACT_HEIGHT = 0.02  # m: a foot whose lowest geom is closer than this to the floor touches it
SKATE_HEIGHT = 0.05  # m
SKATE_SPEED = 0.5  # m/s
RESIDUAL_THRESHOLD = 0.10  # fraction of body weight
#: Foot of each foot geom column (left heel box, left toe box, right heel box, right toe box).
FOOT_OF_GEOM: tuple[int, ...] = (0, 0, 1, 1)

UNITS: dict[str, str] = {
    "Penetration": "cm",
    "Penetration-p95": "cm",
    "Penetration>5mm%": "%",
    "Floating": "cm",
    "FootSkate": "cm/frame",
    "SkateRatio": "fraction",
    "ContactPrecision": "fraction",
    "ContactRecall": "fraction",
    "ContactF1": "fraction",
    "Residual": "N",
    "Residual%BW": "%",
    "Residual%BW-p95": "%",
    "Residual>10%BW%": "%",
}


class ReplayArrays(Protocol):
    """What the metrics read from a replay (:class:`jlm_env.physics.replay.ReplayResult` has it)."""

    fps: float
    body_weight: float
    lowest_height: np.ndarray
    foot_height: np.ndarray
    foot_geom_height: np.ndarray
    foot_geom_xy: np.ndarray
    residual_force: np.ndarray | None


def penetration_depth(lowest_height: np.ndarray) -> np.ndarray:
    """(T,) depth (m, >= 0) of the deepest geom point below the floor."""
    return np.maximum(0.0, -np.asarray(lowest_height, dtype=np.float64))


def penetration(
    lowest_height: np.ndarray, threshold: float = PENETRATION_THRESHOLD
) -> tuple[float, float, float]:
    """(mean cm, 95th percentile cm, % of frames deeper than ``threshold``) of the per-frame depth."""
    depth = penetration_depth(lowest_height)
    if depth.size == 0:
        return float("nan"), float("nan"), float("nan")
    return (
        float(depth.mean() * CM),
        float(np.percentile(depth, 95) * CM),
        float((depth > threshold).mean() * 100),
    )


def floating(lowest_height: np.ndarray, gt_contact: np.ndarray) -> float:
    """Mean height (cm) of the lowest geom above the floor over frames where the ground truth touches the
    floor (``gt_contact`` (T,) or (T, feet): any foot); NaN when the ground truth never does."""
    mask = np.asarray(gt_contact, dtype=bool)
    mask = mask.any(axis=1) if mask.ndim == 2 else mask
    if not mask.any():
        return float("nan")
    return float(np.maximum(0.0, np.asarray(lowest_height)[mask]).mean() * CM)


def foot_contact(foot_height: np.ndarray, height: float = CONTACT_HEIGHT) -> np.ndarray:
    """(T, 2) bool: each foot's lowest geom is below ``height`` (penetration counts as contact)."""
    return np.asarray(foot_height) < height


def _lowest_geom_motion(
    foot_geom_height: np.ndarray, foot_geom_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per foot and frame step t -> t+1: the foot's height at t and the horizontal displacement (m) of the
    geom that is lowest at t (the part that touches, which should not slide). Shapes (T-1, 2)."""
    h = np.asarray(foot_geom_height, dtype=np.float64)
    xy = np.asarray(foot_geom_xy, dtype=np.float64)
    foot = np.asarray(FOOT_OF_GEOM)
    heights, disps = [], []
    for f in (0, 1):
        cols = np.flatnonzero(foot == f)
        low = cols[np.argmin(h[:-1, cols], axis=1)]
        t = np.arange(len(h) - 1)
        heights.append(h[t, low])
        disps.append(np.linalg.norm(xy[t + 1, low] - xy[t, low], axis=-1))
    return np.stack(heights, axis=1), np.stack(disps, axis=1)


def _per_foot_min(foot_geom_height: np.ndarray) -> np.ndarray:
    """(T, 2) lowest foot-geom bottom of each foot."""
    h = np.asarray(foot_geom_height, dtype=np.float64)
    foot = np.asarray(FOOT_OF_GEOM)
    return np.stack([h[:, foot == f].min(axis=1) for f in (0, 1)], axis=1)


def foot_skate(
    foot_geom_height: np.ndarray, foot_geom_xy: np.ndarray, height: float = CONTACT_HEIGHT
) -> float:
    """Mean horizontal slip (cm/frame) of the touching foot geom over steps where the foot is in floor contact
    (below ``height``) at both ends; NaN without such steps."""
    _, disp = _lowest_geom_motion(foot_geom_height, foot_geom_xy)
    low = _per_foot_min(foot_geom_height) < height
    mask = low[:-1] & low[1:]
    return float(disp[mask].mean() * CM) if mask.any() else float("nan")


def skate_ratio(
    foot_geom_height: np.ndarray,
    foot_geom_xy: np.ndarray,
    fps: float,
    height: float = SKATE_HEIGHT,
    speed: float = SKATE_SPEED,
) -> float:
    """Fraction of foot-frames below ``height`` whose touching geom moves horizontally faster than ``speed``
    (m/s), over the foot-frames below ``height``; NaN when no foot comes that low."""
    h, disp = _lowest_geom_motion(foot_geom_height, foot_geom_xy)
    low = h < height
    if not low.any():
        return float("nan")
    return float((disp[low] * fps > speed).sum() / low.sum())


def contact_scores(pred_contact: np.ndarray, gt_contact: np.ndarray) -> tuple[float, float, float]:
    """(precision, recall, F1) of per-foot contact labels pooled over feet and frames; NaN where undefined."""
    p = np.asarray(pred_contact, dtype=bool)
    g = np.asarray(gt_contact, dtype=bool)
    if p.shape != g.shape:
        raise ValueError(f"contact labels differ in shape: prediction {p.shape}, ground truth {g.shape}")
    tp = float((p & g).sum())
    precision = tp / p.sum() if p.any() else float("nan")
    recall = tp / g.sum() if g.any() else float("nan")
    f1 = 2 * tp / (p.sum() + g.sum()) if (p.any() or g.any()) else float("nan")
    return float(precision), float(recall), float(f1)


def residual_summary(
    residual_force: np.ndarray, body_weight: float, threshold: float = RESIDUAL_THRESHOLD
) -> tuple[float, float, float, float]:
    """(mean N, mean % body weight, 95th percentile % BW, % of frames above ``threshold`` BW) over the frames
    where the residual is defined (NaN frames skipped)."""
    r = np.asarray(residual_force, dtype=np.float64)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return (float("nan"),) * 4
    pct = r / body_weight * 100
    return (
        float(r.mean()),
        float(pct.mean()),
        float(np.percentile(pct, 95)),
        float((pct > threshold * 100).mean() * 100),
    )


def physical_metrics(
    pred: ReplayArrays,
    gt: ReplayArrays,
    fps: float | None = None,
    contact_height: float = CONTACT_HEIGHT,
    penetration_threshold: float = PENETRATION_THRESHOLD,
    skate_height: float = SKATE_HEIGHT,
    skate_speed: float = SKATE_SPEED,
    residual_threshold: float = RESIDUAL_THRESHOLD,
) -> dict[str, float]:
    """All physical metrics of one sequence (keys of :data:`UNITS`). ``gt`` supplies the contact labels;
    ``physical_metrics(gt, gt)`` gives the ground truth's own figures. ``fps`` defaults to ``pred.fps``.
    Residual keys are NaN when ``pred`` was replayed without the residual."""
    if pred.lowest_height.shape != gt.lowest_height.shape:
        raise ValueError(
            f"prediction has {pred.lowest_height.shape[0]} frames, ground truth "
            f"{gt.lowest_height.shape[0]}: replay the same frames"
        )
    fps = float(pred.fps if fps is None else fps)
    pen_mean, pen_p95, pen_pct = penetration(pred.lowest_height, penetration_threshold)
    gt_contact = foot_contact(gt.foot_height, contact_height)
    precision, recall, f1 = contact_scores(foot_contact(pred.foot_height, contact_height), gt_contact)
    if pred.residual_force is None:
        res = (float("nan"),) * 4
    else:
        res = residual_summary(pred.residual_force, pred.body_weight, residual_threshold)
    return {
        "Penetration": pen_mean,
        "Penetration-p95": pen_p95,
        "Penetration>5mm%": pen_pct,
        "Floating": floating(pred.lowest_height, gt_contact),
        "FootSkate": foot_skate(pred.foot_geom_height, pred.foot_geom_xy, contact_height),
        "SkateRatio": skate_ratio(pred.foot_geom_height, pred.foot_geom_xy, fps, skate_height, skate_speed),
        "ContactPrecision": precision,
        "ContactRecall": recall,
        "ContactF1": f1,
        "Residual": res[0],
        "Residual%BW": res[1],
        "Residual%BW-p95": res[2],
        "Residual>10%BW%": res[3],
    }
