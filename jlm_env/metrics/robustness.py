"""Robustness metrics (ours): single-frame flips that means hide. Pure functions, arrays in, numbers out.

An avatar that spins round for one frame is worse for a VR user than one a few centimetres off, and a mean
over thousands of frames barely sees it. Per frame, each joint's *global* rotation (root included) turns by
some angle from the previous frame; the ground truth of real motion stays far below 90 degrees per frame at
60 fps. A **flip** is a frame where some joint turns more than :data:`FLIP_DEGREES` while the same joint of
the ground truth turns less than :data:`CALM_DEGREES`. **MaxTurn** is the largest turn of any joint in any
frame (deg/frame); the ground-truth row gives the motion's own figure beside it.
"""

from __future__ import annotations

import numpy as np

from jlm_env.skeleton import global_rotations

FLIP_DEGREES = 90.0
CALM_DEGREES = 30.0
UNITS: dict[str, str] = {"Flips": "frames", "MaxTurn": "deg/frame"}
#: How a split's figure is made from its clips': a flip anywhere counts, and the worst turn is the one seen
#: (a mean over clips would hide both, the point of these metrics).
OVER_SEQUENCES: dict[str, str] = {"Flips": "sum", "MaxTurn": "max"}


def turn_angles(glob: np.ndarray) -> np.ndarray:
    """(T, J, 3, 3) global rotations -> (T-1, J) angle (deg) of each joint's turn from the previous frame:
    the angle of R(t-1)^T R(t)."""
    glob = np.asarray(glob, dtype=np.float64)
    return turn_between(glob[:-1], glob[1:])


def turn_between(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(..., J) angle (deg) of each R_before^T R_after from two (..., J, 3, 3) sets of rotations (one
    frame's pair in the environment's steps, every pair of consecutive frames in :func:`turn_angles`)."""
    cos = (np.einsum("...ab,...ab->...", before, after) - 1.0) / 2.0  # trace(A^T B) = sum A * B
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def flip_mask(
    pred_turn: np.ndarray, gt_turn: np.ndarray, flip: float = FLIP_DEGREES, calm: float = CALM_DEGREES
) -> np.ndarray:
    """(T,) bool from (T-1, J) turns: frame t flips when a joint turns by more than ``flip`` from frame t-1
    to t while the same ground-truth joint turns by less than ``calm``; frame 0 never does."""
    flips = ((np.asarray(pred_turn) > flip) & (np.asarray(gt_turn) < calm)).any(axis=-1)
    return np.concatenate([[False], flips])


def robustness_metrics(
    pred_local: np.ndarray,
    gt_local: np.ndarray,
    pred_turn: np.ndarray | None = None,
    gt_turn: np.ndarray | None = None,
) -> dict[str, float]:
    """``Flips`` (frames) and ``MaxTurn`` (deg/frame) of a prediction, from (T, 22, 3, 3) local rotations of
    the prediction and of the ground truth (scoring the ground truth against itself gives its own MaxTurn).
    ``pred_turn``/``gt_turn``: their (T-1, 22) :func:`turn_angles` when already known (the environment
    keeps the ground truth's per clip), instead of computing them from the rotations."""
    if pred_turn is None:
        pred_turn = turn_angles(global_rotations(pred_local))
    if gt_turn is None:
        gt_turn = turn_angles(global_rotations(gt_local))
    if pred_turn.size == 0:
        return {"Flips": 0.0, "MaxTurn": float("nan")}
    return {"Flips": float(flip_mask(pred_turn, gt_turn).sum()), "MaxTurn": float(pred_turn.max())}


def flip_frames(pred_local: np.ndarray, gt_local: np.ndarray) -> list[int]:
    """Indices of the flip frames of a prediction (see :func:`flip_mask`), for plots and reports."""
    mask = flip_mask(turn_angles(global_rotations(pred_local)), turn_angles(global_rotations(gt_local)))
    return np.flatnonzero(mask).tolist()
