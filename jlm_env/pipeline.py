"""The one home of the facts every stage shares: how a clip becomes tracker input and ground truth, where
its floor is, which frames are in contact, and how a predicted pose is placed in the world.

The environment, the evaluation harness, training and the data importers all call these functions, so
that they cannot disagree (docs/conventions.md sections 3 to 5):

* a clip of T frames gives T-1 signal frames; signal frame t describes clip frame t+1 (frame t feeds the
  velocities), so the ground truth of a prediction is clip frames 1..T-1 (:func:`target_frames`);
* the floor is the clip's stored floor, else the importer's DBSCAN estimate (:func:`floor_of`);
* contacts are the clip's stored labels, else the importer's rule on its joints (:func:`contacts_of`);
* a predicted pose is placed by head alignment: FK without translation, then the body is moved so its
  head joint lies on the tracked head (:func:`place_poses`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jlm_env.data.contacts import contact_labels, estimate_floor
from jlm_env.data.floor import toe_joint_floor
from jlm_env.metrics.kinematic import kinematic_metrics
from jlm_env.metrics.robustness import robustness_metrics
from jlm_env.motion import MotionClip
from jlm_env.pose import head_aligned_translation, pose_to_rotations
from jlm_env.signals import encode_tracker_poses
from jlm_env.skeleton import HEAD, TRACKED, forward_kinematics

#: Clip frames a signal frame lags behind: signal frame t describes clip frame t + SIGNAL_LAG.
SIGNAL_LAG = 1


@dataclass
class PlacedMotion:
    """A pose sequence placed in the world: what is compared with the ground truth."""

    local_rotations: np.ndarray  # (N, 22, 3, 3)
    root_translation: np.ndarray  # (N, 3)
    joint_positions: np.ndarray  # (N, 22, 3)


def _frames(clip: MotionClip, start: int, stop: int | None) -> tuple[int, int]:
    """Checked target-frame range ``start..stop-1`` of a clip (frame 0 has no signal of its own)."""
    stop = clip.num_frames if stop is None else int(stop)
    if not SIGNAL_LAG <= start < stop <= clip.num_frames:
        raise ValueError(
            f"clip {clip.clip_id!r}: target frames {start}..{stop - 1} must lie in "
            f"{SIGNAL_LAG}..{clip.num_frames - 1} (frame 0 only feeds velocities)"
        )
    return start, stop


def tracked_poses(
    clip: MotionClip, start: int = SIGNAL_LAG, stop: int | None = None
) -> tuple[np.ndarray, ...]:
    """Global rotations (n+1, 3, 3, 3) and positions (n+1, 3, 3) of the head and wrists over target frames
    ``start..stop-1`` plus the frame before them (velocities need it): what the headset and controllers
    report. :func:`jlm_env.signals.encode_tracker_poses` turns them into n signal frames."""
    start, stop = _frames(clip, start, stop)
    frames = slice(start - SIGNAL_LAG, stop)
    return clip.global_rotations[frames][:, list(TRACKED)], clip.joint_positions[frames][:, list(TRACKED)]


def clip_signals(clip: MotionClip, start: int = SIGNAL_LAG, stop: int | None = None) -> np.ndarray:
    """(n, 54) tracker input describing target frames ``start..stop-1`` (the whole clip: T-1 frames)."""
    return encode_tracker_poses(*tracked_poses(clip, start, stop))


def target_frames(clip: MotionClip, start: int = SIGNAL_LAG, stop: int | None = None) -> MotionClip:
    """The ground truth the signal of :func:`clip_signals` describes (the whole clip: frames 1..T-1)."""
    start, stop = _frames(clip, start, stop)
    return clip[start:stop]


def tracked_head(clip: MotionClip, start: int = SIGNAL_LAG, stop: int | None = None) -> np.ndarray:
    """(n, 3) tracked head positions of target frames ``start..stop-1`` (where head alignment puts the
    head)."""
    start, stop = _frames(clip, start, stop)
    return clip.joint_positions[start:stop, HEAD]


def contact_recipe_of(clip: MotionClip) -> str:
    """The contact recipe the clip's floor and labels were made with (``"ours"`` when not recorded)."""
    return str(clip.metadata.get("contact_recipe", "ours"))


def floor_of(clip: MotionClip) -> float:
    """The clip's floor height (m): the stored one (imports under our recipe store the floor under the
    planted soles, :func:`jlm_env.data.floor.sole_floor`); without one (synthetic clips), the importer's
    toe-joint estimate."""
    if clip.floor_height is not None:
        return float(clip.floor_height)
    return estimate_floor(clip.joint_positions, clip.fps, recipe=contact_recipe_of(clip))


def toe_joint_floor_of(clip: MotionClip) -> float:
    """Where the floor is for *joints* (m): the height of a planted toe joint above :func:`floor_of`
    (:func:`jlm_env.data.floor.toe_joint_floor`), what the training losses' floor terms compare predicted
    joints with (a floor under the soles would pull the toe joints 1.45 cm into it)."""
    return toe_joint_floor(clip, floor_of(clip))


def contacts_of(clip: MotionClip) -> np.ndarray:
    """(T, 4) foot-contact labels of the clip: stored ones, else the importer's rule above
    :func:`floor_of`."""
    if clip.contacts is not None:
        return clip.contacts
    return motion_contacts(clip.joint_positions, clip)


def motion_contacts(positions: np.ndarray, clip: MotionClip) -> np.ndarray:
    """(N, 4) contact labels of any motion over ``clip``'s floor (a prediction of it), by the clip's rule."""
    return contact_labels(positions, floor_of(clip), clip.fps, recipe=contact_recipe_of(clip))


def motion_scores(motion: PlacedMotion, clip: MotionClip, joint_sets: str = "jlm") -> dict[str, float]:
    """The kinematic (docs/conventions.md section 6) and robustness metrics of a placed prediction against
    :func:`target_frames` of ``clip``: what the harness and training's validation both report."""
    gt = target_frames(clip)
    if motion.joint_positions.shape != gt.joint_positions.shape:
        raise ValueError(
            f"{clip.clip_id}: prediction {motion.joint_positions.shape} vs ground truth "
            f"{gt.joint_positions.shape}"
        )
    scores = kinematic_metrics(
        motion.joint_positions,
        gt.joint_positions,
        motion.local_rotations,
        gt.local_rotations,
        floor_of(clip),
        fps=clip.fps,
        joint_sets=joint_sets,
    )
    return {**scores, **robustness_metrics(motion.local_rotations, gt.local_rotations)}


def place_poses(
    poses: np.ndarray, head_positions: np.ndarray, offsets: np.ndarray, reading: str = "gram-schmidt"
) -> PlacedMotion:
    """(N, 132) tracker output -> a world motion whose head joint lies on ``head_positions`` (N, 3); the 6D
    is read by ``reading`` (:func:`jlm_env.pose.pose_to_rotations`)."""
    local = pose_to_rotations(np.asarray(poses, dtype=np.float64), reading=reading)
    trans = head_aligned_translation(local, offsets, head_positions)
    pos, _ = forward_kinematics(local, trans, offsets)
    return PlacedMotion(local, trans, np.ascontiguousarray(pos))


def place_on_clip(
    poses: np.ndarray, clip: MotionClip, start: int = SIGNAL_LAG, reading: str = "gram-schmidt"
) -> PlacedMotion:
    """Place poses predicted from :func:`clip_signals` of ``clip`` (from target frame ``start`` on)."""
    return place_poses(poses, tracked_head(clip, start, start + len(poses)), clip.offsets, reading)
