"""Running a tracker over clips and scoring what it predicts (docs/conventions.md sections 4 and 6).

Pipeline of one clip of T frames (the shared steps are :mod:`jlm_env.pipeline`'s):
    signals = clip_signals(clip)            (T-1, 54): signal frame t describes clip frame t+1
    poses   = tracker.predict(signals)      batched, or tracker.act(obs) frame by frame through the
                                            SparseBodyTrack-v0 environment (streaming)
    place_on_clip(poses, clip)              head alignment (the predicted head lands on the tracked head)
    compared with target_frames(clip) (frames 1..T-1): kinematic metrics, plus the physical metrics of a
    MuJoCo replay of the prediction and of the ground truth.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from jlm_env.evaluation.results import GROUND_TRUTH, ClipEvaluation, RunFolder
from jlm_env.metrics.kinematic import per_frame_position_error, per_joint_position_error
from jlm_env.metrics.robustness import flip_frames
from jlm_env.motion import CONTACT_JOINTS, MotionClip
from jlm_env.pipeline import (
    PlacedMotion,
    clip_signals,
    contacts_of,
    floor_of,
    motion_contacts,
    motion_scores,
    place_on_clip,
    target_frames,
)
from jlm_env.trackers import Tracker

MODES: tuple[str, ...] = ("batched", "streaming")


# ----------------------------------------------------------------------------------------- pipeline


class TrackerOutputError(ValueError):
    """A tracker's output cannot be scored (wrong shape, NaN or inf): never scored as if it were a pose."""


class TrackerFailed(RuntimeError):
    """A tracker raised while predicting a clip: its error, named with the tracker and the clip (a run of
    hundreds of clips, in worker processes or not, must say which one failed)."""


def check_poses(
    poses: np.ndarray, expected_frames: int, tracker: str, clip_id: str, first_frame: int = 0
) -> np.ndarray:
    """``poses`` as (N, 132) float32, or a :class:`TrackerOutputError` naming the tracker, the clip and the
    first bad frame (``first_frame`` + its row; a non-finite pose would otherwise be read as some rotation
    and scored)."""
    poses = np.asarray(poses, dtype=np.float32)
    if poses.shape != (expected_frames, 132):
        raise TrackerOutputError(
            f"tracker {tracker!r} on clip {clip_id}: predicted {poses.shape}, "
            f"expected ({expected_frames}, 132)"
        )
    bad = ~np.isfinite(poses).all(axis=1)
    if bad.any():
        frame = first_frame + int(np.argmax(bad))
        raise TrackerOutputError(
            f"tracker {tracker!r} on clip {clip_id}: non-finite pose (NaN/inf) at predicted frame {frame}; "
            "nothing is scored for it"
        )
    return poses


def predict_batched(tracker: Tracker, signals: np.ndarray, clip_id: str = "?") -> np.ndarray:
    """(N, 54) -> (N, 132) with one ``predict`` call on a freshly reset tracker, checked
    (:func:`check_poses`)."""
    tracker.reset()
    poses = tracker.predict(np.asarray(signals, dtype=np.float32))
    return check_poses(poses, len(signals), getattr(tracker, "name", type(tracker).__name__), clip_id)


def predict_streaming(tracker: Tracker, clip: MotionClip) -> np.ndarray:
    """(N, 132): ``tracker.act`` on each observation of the SparseBodyTrack-v0 environment, one frame at
    a time, as a live headset would feed it. The actions taken are the prediction."""
    import gymnasium as gym

    import jlm_env  # noqa: F401  (registers SparseBodyTrack-v0)

    env = gym.make("SparseBodyTrack-v0", clips=[clip], observation="frame", physics=False, progress=False)
    try:
        tracker.reset()
        obs, _ = env.reset(seed=0)
        actions = []
        done = False
        name = getattr(tracker, "name", type(tracker).__name__)
        while not done:
            action = tracker.act(np.asarray(obs, dtype=np.float32))
            action = check_poses(np.asarray(action)[None], 1, name, clip.clip_id, len(actions))[0]
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = bool(terminated or truncated)
    finally:
        env.close()
    return np.stack(actions)


def predict(tracker: Tracker, clip: MotionClip, mode: str = "batched") -> tuple[np.ndarray, float]:
    """(N, 132) poses of a clip and the inference wall time in seconds."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    t0 = time.perf_counter()
    poses = (
        predict_batched(tracker, clip_signals(clip), clip.clip_id)
        if mode == "batched"
        else predict_streaming(tracker, clip)
    )
    return poses, time.perf_counter() - t0


# ------------------------------------------------------------------------------------------ scoring


def _contact_strings(contacts: np.ndarray) -> list[str]:
    return ["".join("1" if c else "0" for c in contacts[:, k]) for k in range(contacts.shape[1])]


def score(
    tracker_name: str,
    clip: MotionClip,
    motion: PlacedMotion,
    physical: dict[str, float] | None = None,
    joint_sets: str = "jlm",
    timings: dict[str, float] | None = None,
) -> ClipEvaluation:
    """Kinematic and robustness metrics of ``motion`` against frames 1..T-1 of ``clip``
    (:func:`jlm_env.pipeline.motion_scores`), plus the given physical metrics."""
    gt = target_frames(clip)
    try:
        metrics = motion_scores(motion, clip, joint_sets)
    except ValueError as err:
        raise ValueError(f"{tracker_name} on {err}") from None
    metrics.update(physical or {})
    gt_contacts = contacts_of(clip)[1:]
    return ClipEvaluation(
        tracker=tracker_name,
        clip_id=clip.clip_id,
        num_frames=len(gt),
        metrics=metrics,
        per_joint_error=per_joint_position_error(motion.joint_positions, gt.joint_positions).tolist(),
        per_frame_error=per_frame_position_error(motion.joint_positions, gt.joint_positions).tolist(),
        contacts_gt=_contact_strings(gt_contacts),
        contacts_pred=_contact_strings(motion_contacts(motion.joint_positions, clip)),
        timings=dict(timings or {}),
        flip_frames=flip_frames(motion.local_rotations, gt.local_rotations),
    )


def ground_truth_motion(clip: MotionClip) -> PlacedMotion:
    """Frames 1..T-1 of the clip itself, for the ground-truth row (zero kinematic error)."""
    gt = target_frames(clip)
    return PlacedMotion(gt.local_rotations, gt.root_translation, gt.joint_positions)


def tracker_motion(
    tracker: Tracker, clip: MotionClip, mode: str = "batched", reading: str = "gram-schmidt"
) -> tuple[PlacedMotion, float]:
    """Predict a clip and place it by head alignment; returns the motion and the inference seconds."""
    poses, seconds = predict(tracker, clip, mode)
    return place_on_clip(poses, clip, reading=reading), seconds


#: Joints drawn in contact plots, named (for labels).
CONTACT_LABELS: tuple[str, ...] = tuple(
    {7: "L ankle", 8: "R ankle", 10: "L toe", 11: "R toe"}[j] for j in CONTACT_JOINTS
)


# ------------------------------------------------------------------------------------------ physics


class PhysicsJudge:
    """MuJoCo replay of a motion (prediction or ground truth) and the physical metrics of a prediction's
    replay against the ground truth's. One replayer is built per run (on first use, so that a run whose
    clips are scored by worker processes builds none here) and re-sized per clip."""

    def __init__(self) -> None:
        self._replayer: Any = None

    def replay(self, clip: MotionClip, motion: PlacedMotion) -> Any:
        if self._replayer is None:
            from jlm_env.physics.replay import Replayer

            self._replayer = Replayer()
        self._replayer.set_offsets(clip.offsets)
        return self._replayer.replay(
            motion.root_translation, motion.local_rotations, floor_of(clip), fps=clip.fps
        )

    def metrics(self, pred_replay: Any, gt_replay: Any, fps: float) -> dict[str, float]:
        from jlm_env.metrics.physical import physical_metrics

        return {k: float(v) for k, v in physical_metrics(pred_replay, gt_replay, fps).items()}


# -------------------------------------------------------------------------------------------- a run


def fk_skeletons(trackers: Mapping[str, Tracker], clip_skeletons: bool) -> dict[str, bool]:
    """name -> whether :func:`evaluate_clips` gives the tracker each clip's skeleton for its own FK
    (``clip_skeletons`` and the tracker :attr:`~jlm_env.trackers.Tracker.runs_fk`)."""
    return {name: clip_skeletons and tracker.runs_fk for name, tracker in trackers.items()}


@dataclass(frozen=True)
class ClipScoring:
    """How every clip of a run is scored, beside the trackers and the physics judge: what a worker process
    needs to score a clip exactly as this process would (:mod:`jlm_env.evaluation.parallel`).
    ``fingerprints``: name -> what produced its results (:attr:`jlm_env.trackers.Tracker.fingerprint`)."""

    mode: str = "batched"
    joint_sets: str = "jlm"
    fingerprints: Mapping[str, str] = field(default_factory=dict)
    reading: str = "gram-schmidt"
    clip_skeletons: bool = False


def score_clip(
    trackers: Mapping[str, Tracker],
    clip: MotionClip,
    names: Sequence[str],
    scoring: ClipScoring,
    physics: PhysicsJudge | None = None,
) -> Iterator[ClipEvaluation]:
    """The evaluation of each of ``names`` (trackers and/or GROUND_TRUTH) on one clip, in that order, each
    as soon as it is scored: the unit of work of a run, serial or in a worker. ``scoring.reading``: how
    predicted 6D poses are read (:func:`jlm_env.pose.pose_to_rotations`); ``scoring.clip_skeletons``:
    trackers that run FK of their own run it on the clip's skeleton (:func:`fk_skeletons`). A tracker that
    raises is a :class:`TrackerFailed` naming it and the clip."""
    gt_motion = ground_truth_motion(clip)
    gt_replay = None
    gt_physics_s = 0.0
    if physics is not None and names:
        t0 = time.perf_counter()
        gt_replay = physics.replay(clip, gt_motion)
        gt_physics_s = time.perf_counter() - t0
    for name in names:
        if name == GROUND_TRUTH:
            motion, timings = gt_motion, {"physics": gt_physics_s}
        else:
            tracker = trackers[name]
            if scoring.clip_skeletons and tracker.runs_fk:
                tracker.set_fk_skeleton(clip.offsets)
            try:
                motion, seconds = tracker_motion(tracker, clip, scoring.mode, scoring.reading)
            except TrackerOutputError:
                raise  # names tracker, clip and frame already
            except Exception as err:
                raise TrackerFailed(
                    f"tracker {name!r} on clip {clip.clip_id}: {type(err).__name__}: {err}"
                ) from err
            timings = {"inference": seconds}
        phys = None
        if physics is not None:
            t0 = time.perf_counter()
            replay = gt_replay if name == GROUND_TRUTH else physics.replay(clip, motion)
            phys = physics.metrics(replay, gt_replay, clip.fps)
            if name != GROUND_TRUTH:
                timings["physics"] = time.perf_counter() - t0
        ev = score(name, clip, motion, phys, scoring.joint_sets, timings)
        ev.fingerprint = scoring.fingerprints.get(name, name)
        yield ev


#: Scores pending clips elsewhere (:mod:`jlm_env.evaluation.parallel`): called with the jobs (a clip and the
#: names still to score on it), the scoring and whether to replay physics; a generator of each
#: ClipEvaluation as it is done, in any order (closed early, it stops its workers).
ClipPool = Callable[
    [Sequence[tuple[MotionClip, list[str]]], ClipScoring, bool], Generator[ClipEvaluation, None, None]
]


def evaluate_clips(
    run: RunFolder,
    trackers: Mapping[str, Tracker],
    clips: Sequence[MotionClip],
    mode: str = "batched",
    physics: PhysicsJudge | None = None,
    joint_sets: str = "jlm",
    progress: bool = True,
    fingerprints: Mapping[str, str] | None = None,
    reading: str = "gram-schmidt",
    clip_skeletons: bool = False,
    pool: ClipPool | None = None,
) -> dict[str, list[ClipEvaluation]]:
    """Every tracker (and the ground truth, as GROUND_TRUTH) on every clip, in the clips' order. A (tracker,
    clip) pair whose result file exists, with the same fingerprint (``fingerprints[name]``, default the
    name), is read back, not redone; each new result is saved as soon as it is scored, so an interrupted run
    resumes where it stopped. The pending clips are scored here by :func:`score_clip`, or by ``pool``
    (worker processes, :mod:`jlm_env.evaluation.parallel`, which score them with the same function): this
    process alone writes the run folder, and the result is the same either way."""
    names = [GROUND_TRUTH, *trackers]
    prints = {n: (fingerprints or {}).get(n, n) for n in names}
    scoring = ClipScoring(mode, joint_sets, prints, reading, clip_skeletons)
    done = {(n, c.clip_id): run.load_clip(n, c.clip_id, prints[n]) for c in clips for n in names}
    jobs = [(c, [n for n in names if done[n, c.clip_id] is None]) for c in clips]
    jobs = [(clip, missing) for clip, missing in jobs if missing]
    bar = tqdm(
        total=len(done),
        initial=sum(ev is not None for ev in done.values()),
        desc=f"evaluate ({mode})",
        unit="run",
        disable=not progress,
    )
    if pool is None:
        results = (ev for clip, todo in jobs for ev in score_clip(trackers, clip, todo, scoring, physics))
    else:
        results = pool(jobs, scoring, physics is not None)
    with closing(results):  # a pool stops its workers when this ends early (an error, Ctrl-C)
        for ev in results:
            run.save_clip(ev)
            done[ev.tracker, ev.clip_id] = ev
            bar.set_postfix_str(f"{ev.tracker} {ev.clip_id}")
            bar.update(1)
    bar.close()
    return {n: [done[n, c.clip_id] for c in clips] for n in names}
