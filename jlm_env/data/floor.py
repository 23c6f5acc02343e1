"""How a clip is put on its floor (``ImportOptions.floor``): its floor plane levelled, the floor height
under the planted SMPL soles, and toes that would go through it bent onto it.

Every later stage measures heights from one floor height (:func:`jlm_env.pipeline.floor_of`: the contact
labels, the Ground metric, the losses, MuJoCo's flat plane), so a capture whose floor slopes cannot stand on
it: the CMU walks (subjects 07 and 08) climb 1.0 to 1.35 deg along their 3 to 4 m path (their planted toes
rise 6 to 9 cm from one end to the other), one floor height fits only one end, and the feet sink into it or
hover above it. Under ``floor="plane"`` (the default; our contact recipe only) the importer fits the plane the
planted toes stand on (:func:`fit_floor_plane`) and, where its tilt is significant and small
(:data:`LEVEL_TILT`, :data:`LEVEL_SIGNIFICANCE`), turns the whole clip about a horizontal axis through the
plane (:func:`level_clip`) so that the plane becomes level. The clip is moved rigidly: every joint rotation
but the root's, every bone and every relative position is unchanged, and tracker input and ground truth turn
together. ``floor="height"`` leaves the clip as retargeted, with the toe-joint floor of
:mod:`jlm_env.data.contacts` (the behaviour before this module, exactly). A clip records
``metadata["floor"]`` (the mode applied), ``floor_tilt_deg`` (the tilt removed, 0.0 when none) and
``floor_plane`` (the fit, or None where there was nothing to fit).

The fit. Samples are the toe joints (10, 11) on frames where they are still (the contact rule's 5 mm per
60 fps frame) and within :data:`PLANE_BAND` of the lowest still-toe cluster (the floor height estimate,
:func:`jlm_env.data.contacts.floor_median`), which leaves out steps and platforms. They are pooled per
10 cm cell (:data:`PLANE_CELL`: one footprint, one vote, however long the foot rests there; the cell holds
their median). The slope is fitted only along the horizontal axes over which the cells spread
(:data:`PLANE_SPREAD`): a walk along a line fixes the slope along its path and none across it. The plane
is the consensus of the cells (RANSAC over minimal sets, :data:`PLANE_INLIER`), refitted by least squares
on its inliers; the standard error of its tilt comes from the inliers' residuals.

The floor height (:func:`sole_floor`). The toe-joint rule puts the floor 1 cm below the planted toe joints
(AvatarJLM's offset), but the humanoid's toe box reaches 1.45 cm below its joint when it lies flat, and its
heel box as low, so a planted SMPL foot stood 0.5 to 2 cm deep in that floor. Under ``"plane"`` the floor
is measured from the collision shapes instead: per foot, on the frames where its toe is still and its sole
faces down, the lowest point of its heel box and of its toe box laid flat (the toe's captured rotation is
the least reliable part of a planted foot; see below). The floor height is the lower of the two feet's
lowest robust clusters (:data:`FLOOR_MIN_SHARE`, :data:`FLOOR_MIN_SAMPLES`): no planted foot goes through
it, and the other hovers by the difference (the feet of a retargeted capture stand up to a centimetre or
two apart, where the SMPL legs' proportions differ from the subject's). The contact labels keep their rule,
above this floor.

Toes (:func:`toes_onto_floor`). At push-off the CMU toe segment turns down with the foot (its local flexion
stays near zero or bends further down) where a real toe bends up and stays on the floor, so the SMPL toe
box, which follows it, digs 3 to 8 cm into the floor on every step of a walk. On the frames where a toe box
reaches below the floor and its foot's sole faces down (not a kneel on the instep), its toe is turned by
the least rotation towards lying flat (heading where the foot heads) that brings the box up to the floor,
or flat where even that cannot (the toe joint itself is too low). A toe has no child joint: no joint
position, contact label or bone direction changes, only the toe's own rotation on those frames.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from jlm_env.data.contacts import (
    STILL_PER_FRAME,
    _speed_per_frame,
    dbscan_1d,
    floor_median,
    with_floor_and_contacts,
)
from jlm_env.motion import MotionClip
from jlm_env.rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotation_between
from jlm_env.skeleton import JOINT_NAMES, PARENTS, TOES
from jlm_env.skeleton_tables import NEUTRAL_GEOMS, NEUTRAL_OFFSETS

#: ``floor=``: ``"plane"`` levels a tilted floor, measures the floor under the soles and puts the toes on
#: it; ``"height"`` keeps the clip and the toe-joint floor (the module docstring).
FLOOR_MODES: tuple[str, ...] = ("plane", "height")
#: Still toe samples within this range (m) of the lowest still-toe cluster's height take part in the fit.
PLANE_BAND = (-0.10, 0.20)
#: Side (m) of the horizontal cells the samples are pooled in.
PLANE_CELL = 0.10
#: Samples (counted at 60 fps) a cell needs to be a footprint.
PLANE_CELL_SAMPLES = 3
#: Cells a fit needs.
PLANE_MIN_CELLS = 5
#: Standard deviation (m) of the cells along a horizontal axis for the slope along it to be fitted.
PLANE_SPREAD = 0.25
#: A cell within this distance (m) of a candidate plane agrees with it.
PLANE_INLIER = 0.01
#: Candidate planes steeper than this (deg) are not considered.
PLANE_MAX_SLOPE = 5.0
#: Candidate planes tried (minimal sets; all of them when there are fewer).
PLANE_TRIALS = 4000
#: Tilts (deg) that are levelled: below, the floor is level enough; above, it is not a floor.
LEVEL_TILT = (0.2, 3.0)
#: A tilt is levelled only when it exceeds this many standard errors...
LEVEL_SIGNIFICANCE = 3.0
#: ... and at least this share of the cells lies on the plane.
LEVEL_AGREEMENT = 0.5
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class FloorPlane:
    """The plane the planted toes of a clip stand on.

    Attributes:
        normal: unit normal (z > 0).
        point: a point of the plane (above the centre of the cells).
        tilt_deg: angle between the plane and the horizontal.
        tilt_se_deg: standard error of ``tilt_deg``.
        cells: footprint cells fitted; inliers: those within :data:`PLANE_INLIER` of the plane.
        axes: horizontal axes along which a slope was fitted (0: a flat plane, the cells do not spread).
        residual: RMS distance (m) of the inlier cells from the plane.
    """

    normal: np.ndarray
    point: np.ndarray
    tilt_deg: float
    tilt_se_deg: float
    cells: int
    inliers: int
    axes: int
    residual: float

    def levelled(self) -> bool:
        """Whether :func:`level_clip` turns a clip by this plane: its tilt is in :data:`LEVEL_TILT` and
        exceeds :data:`LEVEL_SIGNIFICANCE` standard errors, and :data:`LEVEL_AGREEMENT` of the cells lie
        on it."""
        lo, hi = LEVEL_TILT
        return bool(
            lo <= self.tilt_deg <= hi
            and self.tilt_deg >= LEVEL_SIGNIFICANCE * self.tilt_se_deg
            and self.inliers >= LEVEL_AGREEMENT * self.cells
        )

    def describe(self) -> dict[str, Any]:
        """JSON-ready facts (clip metadata ``floor_plane``)."""
        return {
            "tilt_deg": round(self.tilt_deg, 4),
            "tilt_se_deg": round(self.tilt_se_deg, 4),
            "normal": [round(float(v), 6) for v in self.normal],
            "point": [round(float(v), 4) for v in self.point],
            "cells": self.cells,
            "inliers": self.inliers,
            "axes": self.axes,
            "residual_cm": round(self.residual * 100, 3),
        }


def footprint_cells(positions: np.ndarray, fps: float = 60.0) -> np.ndarray:
    """(k, 3) median positions of the still toe samples per :data:`PLANE_CELL` cell (see the module
    docstring) of (T, 22, 3) Z-up joint positions; (0, 3) when there are none."""
    toes = np.asarray(positions, dtype=np.float64)[:, list(TOES)]
    if toes.shape[0] < 2:
        return np.zeros((0, 3))
    still = _speed_per_frame(toes, fps) < STILL_PER_FRAME
    samples = toes[still]
    if not samples.size:
        return np.zeros((0, 3))
    base = floor_median(positions, fps)
    lo, hi = PLANE_BAND
    samples = samples[(samples[:, 2] >= base + lo) & (samples[:, 2] <= base + hi)]
    if not samples.size:
        return np.zeros((0, 3))
    keys = np.floor(samples[:, :2] / PLANE_CELL).astype(np.int64)
    _, cell, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cell = cell.ravel()
    need = PLANE_CELL_SAMPLES * float(fps) / 60.0
    out = [np.median(samples[cell == k], axis=0) for k in np.flatnonzero(counts >= need)]
    return np.array(out).reshape(-1, 3)


def _candidates(n: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """(m, size) index sets: every combination when there are at most :data:`PLANE_TRIALS`, else
    :data:`PLANE_TRIALS` random ones."""
    if math.comb(n, size) <= PLANE_TRIALS:
        return np.array(list(itertools.combinations(range(n), size)), dtype=np.int64).reshape(-1, size)
    return np.stack([rng.choice(n, size, replace=False) for _ in range(PLANE_TRIALS)])


def fit_floor_plane(positions: np.ndarray, fps: float = 60.0) -> FloorPlane | None:
    """The plane the still toes of (T, 22, 3) Z-up joint positions stand on (the module docstring), or
    None with fewer than :data:`PLANE_MIN_CELLS` footprint cells or no consensus among them."""
    cells = footprint_cells(positions, fps)
    k = len(cells)
    if k < PLANE_MIN_CELLS:
        return None
    centre = cells[:, :2].mean(axis=0)
    xy = cells[:, :2] - centre
    var, axes = np.linalg.eigh(xy.T @ xy / k)
    use = np.sqrt(np.maximum(var, 0.0)) >= PLANE_SPREAD
    basis = axes[:, use]  # (2, q)
    A = np.concatenate([np.ones((k, 1)), xy @ basis], axis=1)  # (k, 1 + q)
    z = cells[:, 2]
    q = int(use.sum())
    # Consensus: minimal sets of 1 + q cells, each an exact plane; the one most cells agree with.
    best: tuple[int, float] | None = None
    inliers = np.zeros(k, dtype=bool)
    max_slope = math.tan(math.radians(PLANE_MAX_SLOPE))
    for subset in _candidates(k, 1 + q, np.random.default_rng(0)):
        sub = A[subset]
        if abs(np.linalg.det(sub)) < 1e-9:
            continue
        coef = np.linalg.solve(sub, z[subset])
        if np.linalg.norm(coef[1:]) > max_slope:
            continue
        err = np.abs(A @ coef - z)
        agree = err < PLANE_INLIER
        score = (int(agree.sum()), -float(err[agree].sum()))
        if best is None or score > best:
            best, inliers = score, agree
    if best is None or inliers.sum() < max(PLANE_MIN_CELLS, 2 + q):
        return None
    for _ in range(2):  # least squares on the consensus, then on what agrees with that fit
        coef, *_ = np.linalg.lstsq(A[inliers], z[inliers], rcond=None)
        again = np.abs(A @ coef - z) < PLANE_INLIER
        if again.sum() < max(PLANE_MIN_CELLS, 2 + q) or np.array_equal(again, inliers):
            break
        inliers = again
    res = z[inliers] - A[inliers] @ coef
    n_in = int(inliers.sum())
    dof = n_in - (1 + q)
    sigma = float(np.sqrt((res**2).sum() / dof)) if dof > 0 else PLANE_INLIER
    grad = basis @ coef[1:] if q else np.zeros(2)
    slope = float(np.linalg.norm(grad))
    se = 0.0
    if q and slope > 0:
        cov = sigma**2 * np.linalg.inv(A[inliers].T @ A[inliers])[1:, 1:]
        u = coef[1:] / slope  # d|g| / d coef
        se = float(np.sqrt(max(u @ cov @ u, 0.0)))
    normal = np.array([-grad[0], -grad[1], 1.0])
    normal /= np.linalg.norm(normal)
    return FloorPlane(
        normal=normal,
        point=np.array([centre[0], centre[1], coef[0]]),
        tilt_deg=math.degrees(math.atan(slope)),
        tilt_se_deg=math.degrees(se / (1 + slope**2)),
        cells=k,
        inliers=n_in,
        axes=q,
        residual=float(np.sqrt(np.mean(res**2))),
    )


def level_clip(clip: MotionClip, mode: str = "plane") -> MotionClip:
    """``clip`` turned so that its floor plane is level (``mode="plane"``, where :meth:`FloorPlane.levelled`),
    about the horizontal axis through the plane's point; ``"height"``, or a plane that is not levelled,
    returns the same arrays. The metadata records ``floor``, ``floor_tilt_deg`` and ``floor_plane``; a turned
    clip loses its stored floor and contact labels (they were the unturned clip's)."""
    if mode not in FLOOR_MODES:
        raise ValueError(f"floor must be one of {FLOOR_MODES}, got {mode!r}")
    if mode == "height":
        return clip.with_(metadata={**clip.metadata, "floor": mode, "floor_tilt_deg": 0.0})
    plane = fit_floor_plane(clip.joint_positions, clip.fps)
    meta = {
        **clip.metadata,
        "floor": mode,
        "floor_tilt_deg": 0.0,
        "floor_plane": None if plane is None else plane.describe(),
    }
    if plane is None or not plane.levelled():
        return clip.with_(metadata=meta)
    turn = rotation_between(plane.normal, UP)
    local = clip.local_rotations.copy()
    local[:, 0] = turn @ local[:, 0]
    root = (clip.root_translation - plane.point) @ turn.T + plane.point
    meta["floor_tilt_deg"] = plane.tilt_deg
    # A stored floor and labels belonged to the unturned clip.
    return clip.with_(
        root_translation=root, local_rotations=local, floor_height=None, contacts=None, metadata=meta
    )


# ------------------------------------------------------------------------------------- soles and toes

#: (ankle, toe) joints of the left and right foot: the heel box hangs from the ankle, the toe box from
#: the toe.
FEET: tuple[tuple[int, int], ...] = ((7, 10), (8, 11))
#: A foot's lowest sole cluster must hold this share of its clustered samples (smaller ones are glitches:
#: 4 frames of a toe 4 cm below the rest of 07_05, say).
FLOOR_MIN_SHARE = 0.05
#: A foot with fewer sole samples (counted at 60 fps) does not set the floor alone (a run plants each foot
#: for a handful of frames); the feet's samples are then pooled.
FLOOR_MIN_SAMPLES = 10
#: A sole sample needs the foot's sole to face down: its up axis within 60 deg of the world's (the foot
#: stands on its sole, not on its side or its instep).
SOLE_FACING = 0.5


def foot_box(offsets: np.ndarray, joint: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rotation (3, 3), centre (3,), half sizes (3,)) of the humanoid's collision box of foot joint
    ``joint`` (ankle: heel box; toe: toe box) in that joint's frame, on a skeleton of rest ``offsets``.
    The packaged humanoid is built on the neutral table; on another skeleton the heel box follows its bone
    (ankle -> toe) by the rotation and scale that map the neutral bone onto it, as
    :meth:`jlm_env.physics.replay.Replayer.set_offsets` moves it; a toe has no child and its box stays."""
    (box,) = (g for g in NEUTRAL_GEOMS[joint] if g["type"] == "box")
    pos, half = np.array(box["pos"], dtype=np.float64), np.array(box["size"], dtype=np.float64)
    turn = np.eye(3)
    children = [c for c in range(len(PARENTS)) if PARENTS[c] == joint]
    if len(children) == 1:
        old = np.array(NEUTRAL_OFFSETS[children[0]], dtype=np.float64)
        new = np.asarray(offsets, dtype=np.float64)[children[0]]
        turn = rotation_between(old, new)
        pos = np.linalg.norm(new) / max(np.linalg.norm(old), 1e-9) * (turn @ pos)
    return turn, pos, half


def box_bottoms(
    rotations: np.ndarray, positions: np.ndarray, box: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> np.ndarray:
    """(T,) lowest z of a box (:func:`foot_box`) on a joint of global ``rotations`` (T, 3, 3) and
    ``positions`` (T, 3)."""
    turn, pos, half = box
    axes = rotations @ turn  # (T, 3, 3): the box axes in the world
    return positions[:, 2] + rotations[:, 2] @ pos - np.abs(axes[:, 2]) @ half


def flat_toe_depth(offsets: np.ndarray, toe: int = TOES[0]) -> float:
    """How far (m) the humanoid's toe box of joint ``toe`` reaches below that joint when it lies flat (the
    box's centre offset along the body's up axis y, less its half height): 1.45 cm on the SMPL tables."""
    _, pos, half = foot_box(offsets, toe)
    return float(half[1] - pos[1])


def sole_heights(clip: MotionClip) -> np.ndarray:
    """(T, 2) per frame, the lowest point of each foot's soles (left, right): its heel box, and its toe box
    laid flat (the toe joint's height less the box's depth below it)."""
    glob, pos = clip.global_rotations, clip.joint_positions
    out = []
    for ankle, toe in FEET:
        heel = box_bottoms(glob[:, ankle], pos[:, ankle], foot_box(clip.offsets, ankle))
        out.append(np.minimum(heel, pos[:, toe, 2] - flat_toe_depth(clip.offsets, toe)))
    return np.stack(out, axis=1)


def _lowest_cluster(heights: np.ndarray) -> float | None:
    """Median of the lowest DBSCAN cluster (eps 5 mm, 3 samples) holding :data:`FLOOR_MIN_SHARE` of the
    clustered samples; None when there is none."""
    if heights.size < 3:
        return None
    labels = dbscan_1d(heights, eps=0.005, min_samples=3)
    clustered = int((labels >= 0).sum())
    for k in range(int(labels.max()) + 1):
        if (labels == k).sum() >= FLOOR_MIN_SHARE * clustered:
            return float(np.median(heights[labels == k]))
    return None


def sole_floor(clip: MotionClip) -> float:
    """The floor height (m) under the planted SMPL soles (module docstring): the lower of the feet's
    lowest robust clusters of :func:`sole_heights` on the frames where that foot's toe is still and its
    sole faces down (:data:`SOLE_FACING`), among the feet with :data:`FLOOR_MIN_SAMPLES` such frames; else
    the lowest robust cluster of both feet's samples together; else the toe-joint rule's median
    (:func:`jlm_env.data.contacts.floor_median`) less the depth of a flat toe box below its joint."""
    soles = sole_heights(clip)
    toes = clip.joint_positions[:, list(TOES)]
    if clip.num_frames > 1:
        still = _speed_per_frame(toes, clip.fps) < STILL_PER_FRAME
    else:
        still = np.ones((1, 2), dtype=bool)
    facing = clip.global_rotations[:, [ankle for ankle, _ in FEET], 2, 1] > SOLE_FACING
    planted = still & facing
    enough = FLOOR_MIN_SAMPLES * float(clip.fps) / 60.0
    samples = [soles[planted[:, f], f] for f in (0, 1)]
    found = [h for s in samples if s.size >= enough and (h := _lowest_cluster(s)) is not None]
    if not found and (pooled := _lowest_cluster(np.concatenate(samples))) is not None:
        found = [pooled]
    if found:
        return min(found)
    return floor_median(clip.joint_positions, clip.fps) - flat_toe_depth(clip.offsets)


def _lying_flat(foot: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations of a box lying flat (body up axis y on the world's) heading where a foot of
    global rotations ``foot`` (T, 3, 3) heads: the horizontal part of its forward (z) plus up (y) axes,
    which is defined and turns smoothly for any pitch of the foot from 45 deg heel-down to 135 deg
    toe-down (a foot pointing straight down heads where its sole faces)."""
    fwd = foot[:, :, 2] + foot[:, :, 1]
    fwd[:, 2] = 0.0
    fwd /= np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-12)
    up = np.broadcast_to(UP, fwd.shape)
    return np.stack([np.cross(up, fwd), up, fwd], axis=2)


def toes_onto_floor(clip: MotionClip, floor: float | None = None) -> MotionClip:
    """``clip`` with each toe box that reaches below ``floor`` (default: the clip's stored floor) turned
    up onto it (module docstring); other frames and every joint position are unchanged. The metadata
    records ``toes_onto_floor``: frames changed per toe joint."""
    floor = clip.floor_height if floor is None else floor
    if floor is None:
        raise ValueError(f"clip {clip.clip_id!r}: no floor height to put the toes on")
    glob, pos = clip.global_rotations, clip.joint_positions
    local = clip.local_rotations
    changed = {}
    for ankle, toe in FEET:
        box = foot_box(clip.offsets, toe)
        below = box_bottoms(glob[:, toe], pos[:, toe], box) < floor
        frames = np.flatnonzero(below & (glob[:, ankle, 2, 1] > 0.0))  # the foot's sole faces down
        changed[JOINT_NAMES[toe]] = int(frames.size)
        if not frames.size:
            continue
        G, at = glob[frames, toe], pos[frames, toe]
        flat = _lying_flat(glob[frames, ankle])
        turn = matrix_to_axis_angle(flat @ np.transpose(G, (0, 2, 1)))  # world-frame turn G -> flat
        target = np.minimum(floor, box_bottoms(flat, at, box))  # flat is as high as the box gets

        def turned(s: np.ndarray, turn: np.ndarray = turn, G: np.ndarray = G) -> np.ndarray:
            return axis_angle_to_matrix(turn * s[:, None]) @ G

        lo, hi = np.zeros(frames.size), np.ones(frames.size)
        for _ in range(40):  # the least turn that reaches the target (bisection; hi always reaches it)
            mid = 0.5 * (lo + hi)
            up = box_bottoms(turned(mid), at, box) >= target
            hi, lo = np.where(up, mid, hi), np.where(up, lo, mid)
        if local is clip.local_rotations:
            local = local.copy()
        local[frames, toe] = np.transpose(glob[frames, ankle], (0, 2, 1)) @ turned(hi)
    meta = {**clip.metadata, "toes_onto_floor": changed}
    return clip.with_(local_rotations=local, metadata=meta)


def toe_joint_floor(clip: MotionClip, floor: float) -> float:
    """The height (m) a planted toe *joint* stands at over ``floor``: on a floor under the soles
    (``metadata["floor"] == "plane"``), a flat toe box's depth below its joint higher; on the toe-joint
    floors (``"height"``, the released recipe, clips without the key) ``floor`` itself, as they are
    defined at the toe joints."""
    if clip.metadata.get("floor") != "plane":
        return float(floor)
    return float(floor) + flat_toe_depth(clip.offsets)


def put_on_floor(clip: MotionClip, mode: str = "plane", recipe: str = "ours") -> MotionClip:
    """``clip`` with its floor height and contact labels set
    (:func:`jlm_env.data.contacts.with_floor_and_contacts`), under ``mode="plane"`` and our contact recipe
    first levelled (:func:`level_clip`), its floor at the planted soles (:func:`sole_floor`) and its toes
    on that floor (:func:`toes_onto_floor`). ``"height"``, and the released recipe (AvatarJLM's floor,
    exactly), only set the toe-joint floor and the labels."""
    if mode not in FLOOR_MODES:
        raise ValueError(f"floor must be one of {FLOOR_MODES}, got {mode!r}")
    if mode == "height" or recipe != "ours":
        out = with_floor_and_contacts(clip, recipe)
        return out.with_(metadata={**out.metadata, "floor": "height", "floor_tilt_deg": 0.0})
    clip = level_clip(clip, mode)
    clip = with_floor_and_contacts(clip, recipe, floor=sole_floor(clip))
    return toes_onto_floor(clip)
