"""One client's stream: device poses at the headset's own rate and clock in, tracker frames at the tracker's
rate out, and the body placed on the newest head (docs/live.md, "Timing" and "Hand loss").

* **Resampling by timestamp.** Tracker frames lie on a grid ``t0 + k / rate`` from the stream's first
  frame. Each arriving frame yields the grid points since the previous one, poses interpolated between the
  two (slerp, linear), so 72/90/120 Hz and irregular timestamps all become the tracker's 60 Hz; a grid
  point that coincides with a frame takes its pose exactly (a 60 Hz client gives the same numbers as
  ``predict`` on the clip). The body of a reply is the pose of the newest grid frame, placed by head
  alignment on the frame's own head position (the freshest one), so a reply never waits for the future.
* **Gaps and clock jumps.** Frames lost in transit or by the client are bridged by the interpolation up to
  ``max_gap`` seconds; a longer gap, or the clock going back by more than that, restarts the stream (the
  tracker is reset, the reply says why). A frame not newer than the last one is stale and ignored.
* **Hand loss.** A lost hand (``tracked: false``) is held where it was last tracked, relative to the head's
  position and heading, so it follows the user walking and turning; a hand never tracked since the stream
  began hangs at a nominal place beside the body. Either way the reply names the hand ``held`` or
  ``nominal``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jlm_env.data.resample import slerp_quaternions
from jlm_env.live.conventions import Convention, matrix_to_quat, quat_to_matrix
from jlm_env.live.protocol import DEVICES, Frame
from jlm_env.pose import pose_to_rotations
from jlm_env.rotations import Y_UP_TO_Z_UP
from jlm_env.signals import encode_tracker_poses
from jlm_env.skeleton import HEAD, joint_positions
from jlm_env.trackers import Tracker, check_observation, check_signals

#: Two times closer than this (s) are the same instant (timestamps on the grid up to rounding).
TIME_EPS = 1e-6
#: A never-tracked hand, in the head's heading frame (x forward, y left, z up), metres: arms hanging down.
NOMINAL_HAND_POSITION = {"left": np.array([0.05, 0.2, -0.65]), "right": np.array([0.05, -0.2, -0.65])}


def rot_z(radians: float) -> np.ndarray:
    """Rotation about the vertical axis."""
    c, s = np.cos(radians), np.sin(radians)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


_FACING_X = rot_z(np.pi / 2) @ Y_UP_TO_Z_UP  # the rest body turned to face +x (it faces -y)
NOMINAL_HAND_ROTATION = {"left": _FACING_X @ rot_z(-np.pi / 2), "right": _FACING_X @ rot_z(np.pi / 2)}


@dataclass(frozen=True)
class StreamSettings:
    """``rate``: the tracker's frame rate (Hz); ``max_gap``: the longest gap (s) bridged by interpolation."""

    rate: float = 60.0
    max_gap: float = 0.25


@dataclass
class _Sample:
    """Head, left and right wrist of one instant, in ours: rotations (3, 3, 3), positions (3, 3)."""

    time: float
    rotations: np.ndarray
    positions: np.ndarray
    _quats: np.ndarray | None = None

    @property
    def quats(self) -> np.ndarray:
        """(3, 4) scalar-first quaternions (for slerp; computed when first needed)."""
        if self._quats is None:
            self._quats = matrix_to_quat(self.rotations)
        return self._quats


@dataclass(frozen=True)
class Reply:
    """What one frame gives back. ``body``: (root position, wire quaternions (22, 4), joint positions
    (22, 3)) in the client's convention, None before the first pose; ``joints``: the joint positions in
    ours (for the live view)."""

    seq: int | None
    time: float
    frame: int | None
    frame_time: float | None
    body: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    joints: np.ndarray | None
    hands: tuple[str, str]
    event: str | None


@dataclass(frozen=True)
class Step:
    """A frame half-handled (:meth:`Session.begin`): the tracker's ``observation`` (54,) of the newest grid
    frame it gives, or None when it gives none (the stream's first frame, a stale one, or a client faster
    than the tracker's rate between two grid points); ``history`` (k, 54): the grid frames before that
    one, to ``prime`` the tracker with first (None: none)."""

    frame: Frame
    sample: _Sample
    hands: tuple[str, str]
    event: str | None
    observation: np.ndarray | None = None
    history: np.ndarray | None = None


def _scatter(rows: np.ndarray, tracked: list[int]) -> np.ndarray:
    """The tracked devices' rows in a (3, ...) array of all three (the others left to be filled)."""
    out = np.empty((3,) + rows.shape[1:])
    out[tracked] = rows
    return out


def heading_frame(head_rotation: np.ndarray) -> np.ndarray:
    """The rotation about z taking x onto the head's forward direction (its joint z axis) in the ground
    plane."""
    forward = head_rotation[:, 2]
    return rot_z(float(np.arctan2(forward[1], forward[0])))


class Session:
    """One client's tracker state. ``handle`` takes its frames in order and returns one :class:`Reply` each.

    Args:
        tracker: this session's own tracker (its stream state is the session's).
        convention: the client's coordinate convention.
        offsets: (22, 3) rest offsets of the body the pose is placed on.
        settings: the tracker's rate and the longest gap bridged.
    """

    def __init__(
        self, tracker: Tracker, convention: Convention, offsets: np.ndarray, settings: StreamSettings
    ) -> None:
        self.tracker, self.convention, self.settings = tracker, convention, settings
        self.offsets = np.asarray(offsets, dtype=np.float64)
        self.last_reply: Reply | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the stream: the next frame starts a new one."""
        self.tracker.reset()
        self._last: _Sample | None = None  # the newest frame received
        self._grid: _Sample | None = None  # the newest grid (tracker) frame
        self._grid_index = 0
        self._start = 0.0
        self._local: np.ndarray | None = None  # (22, 3, 3) pose of the newest grid frame
        # hand -> the rotations (3, 3, 3) and positions (3, 3) of the frame it was last tracked in, and
        # its row there; and, once worked out (_held_pose), that pose in the head's heading frame
        self._tracked_at: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
        self._held: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    # ---------------------------------------------------------------------------------------- input

    def _sample(self, frame: Frame) -> tuple[_Sample, tuple[str, str]]:
        """The frame's head and wrists in ours, a lost hand held (module docstring)."""
        poses = [getattr(frame, name) for name in DEVICES]
        tracked = [k for k, pose in enumerate(poses) if pose.tracked]
        c = self.convention
        rotations = c.device_rotations_in(np.array([poses[k].orientation for k in tracked]))
        positions = c.position_in(np.array([poses[k].position for k in tracked]))
        if len(tracked) < len(poses):
            rotations, positions = _scatter(rotations, tracked), _scatter(positions, tracked)
        status = []
        heading = None
        for k, name in ((1, "left"), (2, "right")):
            if poses[k].tracked:
                self._tracked_at[name] = (rotations, positions, k)
                self._held.pop(name, None)
                status.append("tracked")
                continue
            status.append("held" if name in self._tracked_at else "nominal")
            rel_r, rel_p = self._held_pose(name)
            heading = heading_frame(rotations[0]) if heading is None else heading
            rotations[k], positions[k] = heading @ rel_r, positions[0] + heading @ rel_p
        return _Sample(frame.time, rotations, positions), (status[0], status[1])

    def _held_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Where a lost hand is held: its last tracked (rotation, position) in the head's heading frame of
        that frame, or the nominal pose. Worked out when the hand is first lost, not on every tracked
        frame (a frame with both hands tracked computes no heading)."""
        if name not in self._held:
            if name not in self._tracked_at:
                return NOMINAL_HAND_ROTATION[name], NOMINAL_HAND_POSITION[name]
            rotations, positions, k = self._tracked_at[name]
            heading = heading_frame(rotations[0])
            self._held[name] = (heading.T @ rotations[k], heading.T @ (positions[k] - positions[0]))
        return self._held[name]

    def _grid_samples(self, new: _Sample) -> list[_Sample]:
        """The grid frames in (last, new], interpolated between the two frames."""
        last, dt = self._last, 1.0 / self.settings.rate
        out = []
        while True:
            t = self._start + (self._grid_index + 1 + len(out)) * dt
            if t > new.time + TIME_EPS:
                return out
            if abs(t - new.time) <= TIME_EPS:
                out.append(new)
                return out
            w = (t - last.time) / (new.time - last.time)
            q = slerp_quaternions(last.quats, new.quats, w)
            p = last.positions + w * (new.positions - last.positions)
            out.append(_Sample(t, quat_to_matrix(q), p, q))

    # ---------------------------------------------------------------------------------------- a frame

    def handle(self, frame: Frame) -> Reply:
        """One client frame -> its reply (stream restarts and stale frames are said in ``event``)."""
        step = self.begin(frame)
        if step.history is not None:
            self.tracker.prime(step.history)
        pose = None if step.observation is None else self.tracker.act(step.observation)
        return self.finish(step, pose)

    def begin(self, frame: Frame) -> Step:
        """The first half of :meth:`handle`, up to the tracker: the frame in ours and the grid frames it
        gives, as the newest one's observation and the ones before it (a gap bridged, a client slower than
        the tracker's rate). The caller pushes the history into the tracker (``prime``), runs the
        observation through ``act`` (alone, or both batched with other sessions') and hands the pose to
        :meth:`finish`. ``begin`` and ``finish`` come in pairs, one frame at a time; ``begin`` leaves the
        tracker alone."""
        sample, hands = self._sample(frame)
        event = None
        if self._last is not None:
            dt = sample.time - self._last.time
            if dt > self.settings.max_gap or dt < -self.settings.max_gap:
                what = "a gap of" if dt > 0 else "the clock went back by"
                event = f"restart: {what} {abs(dt):.3f} s (more than max_gap {self.settings.max_gap} s)"
                self.reset()
                sample, hands = self._sample(frame)  # hands held from the old stream are forgotten
            elif dt <= TIME_EPS:
                return Step(frame, sample, hands, f"stale: time {frame.time} is not after the last frame")
        if self._last is None:
            self._last = self._grid = sample
            self._start, self._grid_index = sample.time, 0
            return Step(frame, sample, hands, event or "start")
        grid = self._grid_samples(sample)
        self._last = sample
        if not grid:
            return Step(frame, sample, hands, event)
        samples = [self._grid] + grid
        signals = encode_tracker_poses(
            np.array([s.rotations for s in samples]), np.array([s.positions for s in samples])
        )
        observation, history = signals[-1], signals[:-1] if len(signals) > 1 else None
        if not np.isfinite(signals).all():  # the checks' errors name the bad row (a finite one passes)
            check_observation(observation)
            if history is not None:
                check_signals(history)
        self._grid, self._grid_index = grid[-1], self._grid_index + len(grid)
        return Step(frame, sample, hands, event, observation, history)

    def finish(self, step: Step, pose: np.ndarray | None) -> Reply:
        """The reply to :meth:`begin`'s frame, given the tracker's pose (132,) of its observation (None when
        it had none: the last pose is sent again)."""
        return finish_all([self], [step], [pose])[0]


def place_bodies(
    convention: Convention, local: np.ndarray, offsets: np.ndarray, heads: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bodies (B, 22, 3, 3) local rotations placed by head alignment on ``heads`` (B, 3), in ours, ->
    in ``convention``: root positions (B, 3), wire quaternions (B, 22, 4: the root's global rotation, then
    the local ones) and joint positions (B, 22, 3); and the joint positions in ours (B, 22, 3)."""
    joints = joint_positions(local, np.asarray(offsets, dtype=np.float64))  # pelvis at the origin
    root = heads - joints[:, HEAD]  # head alignment (jlm_env.pose.head_aligned_translation)
    joints = joints + root[:, None]
    c = convention
    return c.position_out(root), c.body_quats_out(local), c.position_out(joints), joints


def finish_all(sessions: list[Session], steps: list[Step], poses: list[np.ndarray | None]) -> list[Reply]:
    """:meth:`Session.finish` of several sessions' frames at once (a server batch): the poses' rotations
    and the bodies' forward kinematics and conversions are one computation for all the sessions that share
    a convention and a body, not one per session."""
    given = [i for i, pose in enumerate(poses) if pose is not None]
    if given:
        local = pose_to_rotations(np.array([poses[i] for i in given], dtype=np.float64))
        for i, rotations in zip(given, local, strict=True):
            sessions[i]._local = rotations
    groups: dict[tuple[str, bytes], list[int]] = {}
    for i, s in enumerate(sessions):
        if s._local is not None:
            groups.setdefault((s.convention.name, s.offsets.tobytes()), []).append(i)
    bodies: dict[int, tuple[tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray]] = {}
    for rows in groups.values():
        first = sessions[rows[0]]
        heads = np.array([steps[i].sample.positions[0] for i in rows])
        placed = place_bodies(
            first.convention, np.array([sessions[i]._local for i in rows]), first.offsets, heads
        )
        for b, i in enumerate(rows):
            bodies[i] = ((placed[0][b], placed[1][b], placed[2][b]), placed[3][b])
    replies = []
    for i, (s, step) in enumerate(zip(sessions, steps, strict=True)):
        f = step.frame
        if i in bodies:
            frame_time = s._start + s._grid_index / s.settings.rate
            body, joints = bodies[i]
            s.last_reply = Reply(
                f.seq, f.time, s._grid_index, frame_time, body, joints, step.hands, step.event
            )
        else:
            s.last_reply = Reply(f.seq, f.time, None, None, None, None, step.hands, step.event)
        replies.append(s.last_reply)
    return replies
