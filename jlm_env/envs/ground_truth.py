"""The ground truth's side of an episode's metrics, worked out once per clip and sliced per episode.

An episode's ``ground_truth_metrics`` (the motion scored against itself) and the contact labels of its
physical metrics depend on the clip and the env's settings only, never on the agent, yet they were most
of an episode's end: a whole replay of the ground truth with the residual solve, plus the kinematic
functions' rotation conversions. Everything they need is per frame (or per pair of frames), so
:class:`ClipTruth` holds it for the whole clip and an episode takes its frames:

- ``axis_angle``: the local rotations of joints 1..21 as axis-angles (MPJRE converts both sides);
- ``turn``: each joint's turn between consecutive frames (the robustness metrics);
- ``replay``: the MuJoCo replay arrays :func:`jlm_env.metrics.physical.physical_metrics` reads (heights,
  foot geoms and the residual per frame), made when an env with physics first needs them.

A segment's figures equal those computed on its frames alone: every array is per frame, and the residual
of a frame uses that frame and its two neighbours, so only the segment's first and last frame differ
(they have no second difference; :meth:`EpisodeReplay.frames` marks them NaN as a replay of the segment
would).

:func:`clip_truth` keeps one per clip object for the whole process (every env of a vector env, every
``gym.make``), keyed by the clip's identity and the frame rate, and forgets it when the clip is garbage
collected. Like the clip's own cached forward kinematics, it assumes the clip is not changed in place.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from jlm_env.metrics.kinematic import joint_axis_angles, kinematic_metrics
from jlm_env.metrics.robustness import robustness_metrics, turn_angles
from jlm_env.motion import MotionClip

if TYPE_CHECKING:
    from jlm_env.envs.step_physics import EpisodeReplay, StepPhysics

#: Clips whose ground truth is kept at most (the least recently used is dropped first).
CACHE_SIZE = 256


@dataclass
class ClipTruth:
    """A clip's per-frame ground-truth figures (T = the clip's frames). The clip itself is not held (the
    cache below must not keep it alive): the methods take it."""

    turn: np.ndarray  # (T-1, 22) deg, each joint's global rotation from frame t to t+1
    axis_angle: np.ndarray | None = None  # (T, 21, 3) rad, joints 1..21, once asked for
    #: Whole-clip replay arrays by ``residual`` setting (a residual replay serves both).
    replays: dict[bool, EpisodeReplay] = field(default_factory=dict)

    @classmethod
    def of(cls, clip: MotionClip) -> ClipTruth:
        return cls(turn_angles(clip.global_rotations))

    def axis_angles(self, clip: MotionClip) -> np.ndarray:
        """(T, 21, 3) rad: the axis-angles of joints 1..21 (what MPJRE compares), made on first use."""
        if self.axis_angle is None:
            self.axis_angle = joint_axis_angles(clip.local_rotations)
        return self.axis_angle

    def replay(self, physics: StepPhysics, clip: MotionClip, fps: float, residual: bool) -> EpisodeReplay:
        """The whole clip's replay arrays, replayed on ``physics`` (its offsets and floor already the
        clip's) the first time they are asked for."""
        if residual in self.replays:
            return self.replays[residual]
        if not residual and True in self.replays:
            return self.replays[True].without_residual()
        rep = physics.ground_truth(clip.root_translation, clip.local_rotations, fps, residual=residual)
        self.replays[residual] = rep
        return rep


_CACHE: dict[tuple[int, float], tuple[weakref.ref, ClipTruth]] = {}


def clip_truth(clip: MotionClip, fps: float) -> ClipTruth:
    """The process-wide :class:`ClipTruth` of ``clip`` at ``fps`` (made on first use)."""
    key = (id(clip), float(fps))
    entry = _CACHE.pop(key, None)  # re-inserted below: the dict's order is the use order
    if entry is None or entry[0]() is not clip:
        entry = (weakref.ref(clip, lambda ref, key=key: _forget(key, ref)), ClipTruth.of(clip))
    _CACHE[key] = entry
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    return entry[1]


def _forget(key: tuple[int, float], ref: weakref.ref) -> None:
    """Drop a collected clip's entry (only its own: the id may have been reused since)."""
    if key in _CACHE and _CACHE[key][0] is ref:
        del _CACHE[key]


def clear_cache() -> None:
    """Forget every clip's ground truth (benchmarks that time the first episode on a clip)."""
    _CACHE.clear()


def ground_truth_metrics(
    clip: MotionClip,
    truth: ClipTruth,
    start: int,
    stop: int,
    floor: float,
    fps: float,
    replay: EpisodeReplay | None,
) -> dict[str, float]:
    """The ground truth of clip frames ``start..stop-1`` scored against itself (kinematic, robustness and,
    given its ``replay``, physical): what the harness's functions give on those frames alone."""
    from jlm_env.metrics.physical import physical_metrics

    pos = clip.joint_positions[start:stop]
    local = clip.local_rotations[start:stop]
    aa = truth.axis_angles(clip)[start:stop]
    out = kinematic_metrics(pos, pos, local, local, floor, fps, pred_axis_angle=aa, gt_axis_angle=aa)
    turn = truth.turn[start : stop - 1]
    out.update(robustness_metrics(local, local, pred_turn=turn, gt_turn=turn))
    if replay is not None:
        out.update(physical_metrics(replay, replay, fps))
    return out
