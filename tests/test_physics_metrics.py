"""Physical metric functions on hand-made arrays (pure numpy: no MuJoCo)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from jlm_env.metrics.physical import (
    UNITS,
    contact_scores,
    floating,
    foot_skate,
    penetration,
    physical_metrics,
    residual_summary,
    skate_ratio,
)


@dataclass
class Arrays:
    fps: float
    body_weight: float
    lowest_height: np.ndarray
    foot_height: np.ndarray
    foot_geom_height: np.ndarray
    foot_geom_xy: np.ndarray
    residual_force: np.ndarray | None


def test_penetration_stats() -> None:
    low = np.array([0.01, -0.002, -0.01, -0.02])
    mean, p95, pct = penetration(low)
    assert mean == pytest.approx((0 + 0.2 + 1.0 + 2.0) / 4)
    assert p95 == pytest.approx(np.percentile([0, 0.2, 1.0, 2.0], 95))
    assert pct == 50.0


def test_floating_only_where_ground_truth_touches() -> None:
    low = np.array([0.05, 0.10, 0.20, -0.01])
    gt = np.array([[True, False], [False, False], [False, True], [True, True]])
    assert floating(low, gt) == pytest.approx((5 + 20 + 0) / 3)
    assert np.isnan(floating(low, np.zeros(4, dtype=bool)))


def test_contact_scores() -> None:
    pred = np.array([[1, 1], [0, 1], [0, 0]], dtype=bool)
    gt = np.array([[1, 0], [1, 1], [0, 0]], dtype=bool)
    p, r, f1 = contact_scores(pred, gt)
    assert (p, r) == (pytest.approx(2 / 3), pytest.approx(2 / 3)) and f1 == pytest.approx(2 / 3)
    p, r, f1 = contact_scores(np.zeros((3, 2), bool), gt)
    assert np.isnan(p) and r == 0.0 and f1 == 0.0
    with pytest.raises(ValueError, match="shape"):
        contact_scores(pred, gt[:2])


def test_skate_uses_the_touching_geom() -> None:
    """Left heel down and still while its toe box swings; right foot slides 1 cm/frame with its toe down."""
    T, fps = 11, 60.0
    h = np.zeros((T, 4))
    h[:, 1] = 0.08  # left toe box up
    h[:, 2] = 0.10  # right heel box up
    xy = np.zeros((T, 4, 2))
    xy[:, 1, 0] = np.arange(T) * 0.05  # the raised left toe moves fast: not skating
    xy[:, 3, 1] = np.arange(T) * 0.01  # right toe, on the floor, slides 1 cm/frame = 0.6 m/s
    assert skate_ratio(h, xy, fps) == pytest.approx(0.5)
    assert foot_skate(h, xy) == pytest.approx(0.5)  # mean of 0 (left) and 1 cm/frame (right)
    assert skate_ratio(h, xy, fps, speed=0.7) == 0.0
    assert np.isnan(skate_ratio(h + 1.0, xy, fps))


def test_residual_summary() -> None:
    r = np.array([np.nan, 0.0, 50.0, 100.0, 700.0, np.nan])
    mean, pct, p95, over = residual_summary(r, body_weight=1000.0)
    assert mean == pytest.approx(212.5) and pct == pytest.approx(21.25)
    assert p95 == pytest.approx(np.percentile([0, 5, 10, 70], 95)) and over == 25.0  # only 70 % > 10 %


def test_physical_metrics_keys_and_frame_check() -> None:
    T = 8
    a = Arrays(60.0, 700.0, np.zeros(T), np.zeros((T, 2)), np.zeros((T, 4)), np.zeros((T, 4, 2)), np.zeros(T))
    m = physical_metrics(a, a)
    assert set(m) == set(UNITS)
    assert m["ContactF1"] == 1.0 and m["Residual"] == 0.0 and m["SkateRatio"] == 0.0
    b = Arrays(
        60.0,
        700.0,
        np.zeros(T - 1),
        np.zeros((T - 1, 2)),
        np.zeros((T - 1, 4)),
        np.zeros((T - 1, 4, 2)),
        None,
    )
    with pytest.raises(ValueError, match="frames"):
        physical_metrics(b, a)
    assert np.isnan(physical_metrics(b, b)["Residual"])
