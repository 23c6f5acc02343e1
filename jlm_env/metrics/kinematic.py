"""The field's kinematic metrics (docs/conventions.md section 6): pure functions, arrays in, numbers out.

P, G: predicted / ground-truth global joint positions (T, 22, 3) in metres. Each metric is computed per
sequence over all frames; a protocol's figure is the unweighted mean over sequences
(:func:`mean_over_sequences`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from jlm_env.rotations import matrix_to_axis_angle
from jlm_env.skeleton import AGROL_LOWER, AGROL_UPPER, HANDS, JLM_LOWER, JLM_UPPER, ROOT

CM = 100.0
#: Joints of the Skate metric, in the reference order (left ankle, left toe, right ankle, right toe).
SKATE_JOINTS: tuple[int, ...] = (7, 10, 8, 11)
JOINT_SETS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "jlm": (JLM_UPPER, JLM_LOWER),
    "agrol": (AGROL_UPPER, AGROL_LOWER),
}
#: Units of every metric this module returns.
UNITS: dict[str, str] = {
    "MPJRE": "deg",
    "MPJPE": "cm",
    "MPJVE": "cm/s",
    "Jitter": "10^2 m/s^3",
    "H-PE": "cm",
    "U-PE": "cm",
    "L-PE": "cm",
    "Root-PE": "cm",
    "Ground": "cm",
    "Skate": "cm/frame",
}


#: scipy orthonormalises a matrix whose R R^T is off the identity by more than this (and refuses det <= 0).
_ORTHONORMAL_ATOL = 1e-12


def joint_axis_angles(local: np.ndarray) -> np.ndarray:
    """(T, 21, 3) axis-angles of joints 1..21 of (T, 22, 3, 3) local rotations: what MPJRE compares.

    :func:`jlm_env.rotations.matrix_to_axis_angle`'s numbers, about twice as fast on proper rotations
    orthonormal to rounding (every pose here: Gram-Schmidt outputs and imported clips): scipy's own checks
    (determinant, then R R^T against the identity, an SVD for the matrices that fail) leave such matrices
    as they are, so after this stricter check they are skipped (``assume_valid``)."""
    joints = np.asarray(local, dtype=np.float64)[:, 1:22]
    R = joints.reshape(-1, 3, 3)
    out_shape = joints.shape[:-2] + (3,)
    if len(R) and _proper_orthonormal(R):
        from scipy.spatial.transform import Rotation

        try:
            return Rotation.from_matrix(R, assume_valid=True).as_rotvec().reshape(out_shape)
        except TypeError:  # a scipy without assume_valid
            pass
    return matrix_to_axis_angle(R).reshape(out_shape)


def _proper_orthonormal(R: np.ndarray) -> bool:
    """Whether every (N, 3, 3) matrix has orthonormal rows to ``_ORTHONORMAL_ATOL`` and determinant +1."""
    rows = [R[:, 0], R[:, 1], R[:, 2]]
    for i in range(3):
        for j in range(i, 3):
            if np.abs(_dot(rows[i], rows[j]) - float(i == j)).max() > _ORTHONORMAL_ATOL:
                return False
    # Orthonormal rows: the determinant r0 . (r1 x r2) is +1 or -1.
    r1, r2 = rows[1], rows[2]
    cross = r1[:, [1, 2, 0]] * r2[:, [2, 0, 1]] - r1[:, [2, 0, 1]] * r2[:, [1, 2, 0]]
    return bool(_dot(rows[0], cross).min() > 0.0)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) row-wise dot products of two (N, 3) arrays."""
    return np.einsum("ni,ni->n", a, b)


def mpjre(
    pred_local: np.ndarray,
    gt_local: np.ndarray,
    wrap: bool = False,
    pred_axis_angle: np.ndarray | None = None,
    gt_axis_angle: np.ndarray | None = None,
) -> float:
    """Mean absolute difference of axis-angle components of joints 1..21, in degrees.

    ``wrap=True`` wraps component differences to [-pi, pi] as some codebases do (not the default).
    ``pred_axis_angle``/``gt_axis_angle``: the (T, 21, 3) axis-angles of joints 1..21 when already known
    (the environment keeps the ground truth's per clip), instead of converting the rotations again."""
    if pred_axis_angle is None:
        pred_axis_angle = joint_axis_angles(pred_local)
    if gt_axis_angle is None:
        gt_axis_angle = joint_axis_angles(gt_local)
    d = pred_axis_angle - gt_axis_angle
    if wrap:
        d = (d + np.pi) % (2 * np.pi) - np.pi
    return float(np.mean(np.abs(d)) * 180.0 / np.pi)


def position_error(pred: np.ndarray, gt: np.ndarray, joints: Iterable[int] | None = None) -> float:
    """Mean L2 joint position error over frames and ``joints`` (all if None), in cm."""
    idx = slice(None) if joints is None else list(joints)
    return float(np.mean(np.linalg.norm(pred[:, idx] - gt[:, idx], axis=-1)) * CM)


def per_joint_position_error(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(J,) mean L2 error of each joint over the frames, in cm."""
    return np.mean(np.linalg.norm(pred - gt, axis=-1), axis=0) * CM


def per_frame_position_error(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(T,) mean L2 error over the joints of each frame, in cm."""
    return np.mean(np.linalg.norm(pred - gt, axis=-1), axis=-1) * CM


def mpjve(pred: np.ndarray, gt: np.ndarray, fps: float = 60.0) -> float:
    """Mean L2 of the velocity error, velocity = (X(t+1) - X(t)) x fps, in cm/s."""
    if len(pred) < 2:
        return float("nan")
    dv = (np.diff(pred, axis=0) - np.diff(gt, axis=0)) * fps
    return float(np.mean(np.linalg.norm(dv, axis=-1)) * CM)


def jitter(pos: np.ndarray, fps: float = 60.0) -> float:
    """Mean L2 of the third difference x fps^3 of one motion, in 10^2 m/s^3."""
    if len(pos) < 4:
        return float("nan")
    jerk = (pos[3:] - 3 * pos[2:-1] + 3 * pos[1:-2] - pos[:-3]) * fps**3
    return float(np.mean(np.linalg.norm(jerk, axis=-1)) / 100.0)


def ground_error(pred: np.ndarray, floor: float) -> float:
    """Mean over frames of |lowest predicted joint height - floor| (penetration + floating), in cm."""
    z_min = pred[..., 2].min(axis=-1)
    return float(np.mean(np.maximum(0.0, floor - z_min) + np.maximum(0.0, z_min - floor)) * CM)


def skate(pred: np.ndarray, gt: np.ndarray, threshold: float = 0.01) -> float:
    """AvatarJLM's Skate: predicted per-frame foot displacements where the ground truth's foot moves at
    most ``threshold`` m/frame, zeroed elsewhere; mean of absolute components over (T-1) x 4 x 3, in cm."""
    if len(pred) < 2:
        return float("nan")
    j = list(SKATE_JOINTS)
    gt_disp = np.linalg.norm(np.diff(gt[:, j], axis=0), axis=-1)
    mask = gt_disp <= threshold
    disp = np.diff(pred[:, j], axis=0) * mask[..., None]
    return float(np.mean(np.abs(disp)) * CM)


def kinematic_metrics(
    pred_pos: np.ndarray,
    gt_pos: np.ndarray,
    pred_local: np.ndarray,
    gt_local: np.ndarray,
    floor: float,
    fps: float = 60.0,
    joint_sets: str = "jlm",
    wrap_mpjre: bool = False,
    pred_axis_angle: np.ndarray | None = None,
    gt_axis_angle: np.ndarray | None = None,
) -> dict[str, float]:
    """All section-6 metrics of one sequence. ``joint_sets`` picks the upper/lower split: 'jlm' (the
    AvatarJLM sets, default) or 'agrol' (root in the lower body). ``pred_axis_angle``/``gt_axis_angle``:
    see :func:`mpjre`."""
    if pred_pos.shape != gt_pos.shape:
        raise ValueError(f"prediction {pred_pos.shape} and ground truth {gt_pos.shape} differ in shape")
    if joint_sets not in JOINT_SETS:
        raise ValueError(f"joint_sets must be one of {sorted(JOINT_SETS)}, got {joint_sets!r}")
    upper, lower = JOINT_SETS[joint_sets]
    return {
        "MPJRE": mpjre(pred_local, gt_local, wrap_mpjre, pred_axis_angle, gt_axis_angle),
        "MPJPE": position_error(pred_pos, gt_pos),
        "MPJVE": mpjve(pred_pos, gt_pos, fps),
        "Jitter": jitter(pred_pos, fps),
        "H-PE": position_error(pred_pos, gt_pos, HANDS),
        "U-PE": position_error(pred_pos, gt_pos, upper),
        "L-PE": position_error(pred_pos, gt_pos, lower),
        "Root-PE": position_error(pred_pos, gt_pos, ROOT),
        "Ground": ground_error(pred_pos, floor),
        "Skate": skate(pred_pos, gt_pos),
    }


def mean_over_sequences(
    per_sequence: Iterable[Mapping[str, float]], reducers: Mapping[str, str] | None = None
) -> dict[str, float]:
    """Unweighted mean over sequences of each metric (NaNs, e.g. jitter of a 3-frame clip, skipped), or
    the ``"sum"`` / ``"max"`` named for a metric in ``reducers``."""
    rows = list(per_sequence)
    if not rows:
        return {}
    reduce = {"mean": np.nanmean, "sum": np.nansum, "max": np.nanmax}
    out = {}
    for k in rows[0]:
        vals = np.array([r[k] for r in rows if k in r], dtype=np.float64)
        how = reduce[(reducers or {}).get(k, "mean")]
        out[k] = float(how(vals)) if np.isfinite(vals).any() else float("nan")
    return out
