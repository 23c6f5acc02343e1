"""SparseBodyTrack-v0: drive a 22-joint SMPL body from a headset and two controllers, one frame per step.

An episode replays one motion clip (or a segment of it). Each step the agent sees the sparse tracking
signal (docs/conventions.md section 3) and answers with a pose: 132 numbers, the root orientation and 21 local
rotations in 6D (Gram-Schmidt applied, so any finite numbers are accepted). The body is placed by head
alignment (its head joint on the tracked head), compared with the ground truth, and optionally checked in
MuJoCo for floor contact and penetration.

Episode timing: a clip of T frames gives T-1 steps; step k predicts clip frame ``start_frame + k`` from the
signal of that frame (which uses frame ``start_frame + k - 1`` for its velocities). The episode ends with
``truncated=True`` after its last frame, or ``terminated=True`` when the frame's MPJPE exceeds
``terminate_mpjpe`` (off by default).

Reward (default ``"mpjpe"``): minus the frame's MPJPE in metres. ``"exp_mpjpe"``: exp(-10 MPJPE).

Reset ``info``: ``clip_id``, ``start_frame``, ``num_frames``, ``valid_frames``, ``tracker_valid``.
Per-step ``info``: ``clip_id``, ``frame`` (clip frame just predicted), ``mpjpe`` (m), ``joint_errors``
(22,) m, ``contacts`` (4,) bool for joints (7, 8, 10, 11), ``penetration`` (m, >= 0), ``turn`` (deg: the
largest turn of a predicted joint's global rotation since the previous step), ``flip`` (a turn of more than
90 deg where the ground truth turns less than 30: :mod:`jlm_env.metrics.robustness`), ``valid_frames``
(rows of the next window observation that hold signal; the rest are zero padding at the front) and
``tracker_valid`` (3,) of the next observation's frame. ``contacts``/``penetration`` come from MuJoCo when
``physics=True``, else from the joint heights. At the episode's last step ``info`` adds ``metrics`` (the
evaluation harness's functions on the whole episode, in their units: :data:`jlm_env.metrics.kinematic.UNITS`,
:data:`jlm_env.metrics.robustness.UNITS` and, with physics, :data:`jlm_env.metrics.physical.UNITS`),
``ground_truth_metrics`` (the same functions on the ground truth itself: its jitter, ground, skate) and
``record`` (an :class:`EpisodeRecord` with every predicted and ground-truth array).

Vector envs (Sync and Async): both autoreset modes work. NEXT_STEP (Gymnasium's default): the step after
a done step resets that env and returns its first observation (the action is ignored). SAME_STEP: the
done step resets at once; the last step's info (metrics, record) is under ``info["final_info"]``.
"""

from __future__ import annotations

import numbers
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from jlm_env.data.contacts import HEIGHT_LIMITS, still_threshold
from jlm_env.envs.frame_kinematics import FrameKinematics
from jlm_env.envs.ground_truth import ClipTruth, clip_truth, ground_truth_metrics
from jlm_env.envs.noise import TRACKER_NAMES, TrackerNoise, apply_tracker_noise
from jlm_env.metrics.kinematic import kinematic_metrics
from jlm_env.metrics.robustness import CALM_DEGREES, FLIP_DEGREES, robustness_metrics, turn_between
from jlm_env.motion import CONTACT_JOINTS, MotionClip
from jlm_env.pipeline import floor_of, target_frames, tracked_poses
from jlm_env.pose import POSE_DIM, rotations_to_pose
from jlm_env.signals import SIGNAL_DIM, encode_tracker_poses
from jlm_env.skeleton import HEAD, NUM_JOINTS

OBSERVATION_LAYOUTS = ("window", "frame", "dict")
TRANSLATIONS = ("head", "action", "ground_truth")
REWARDS = ("mpjpe", "exp_mpjpe")
#: Observation bounds: metres and metres per frame (a clip beyond them is refused at reset).
POSITION_LIMIT = 1000.0
VELOCITY_LIMIT = 1000.0
#: Feet of the kinematic contact check and their height limits (docs/conventions.md section 5).
_FEET = list(CONTACT_JOINTS)
_FOOT_HEIGHT_LIMITS = np.array(HEIGHT_LIMITS)
#: Ground-truth results kept per env (oldest dropped first).
GT_CACHE_SIZE = 64


@dataclass
class EpisodeRecord:
    """Everything an episode predicted and the ground truth it was compared with (N = steps taken; the
    running episode holds one of its full length, filled step by step)."""

    clip_id: str
    fps: float
    start_frame: int  # clip frame of step 0
    floor_height: float
    pred_local_rotations: np.ndarray  # (N, 22, 3, 3)
    pred_root_translation: np.ndarray  # (N, 3)
    pred_positions: np.ndarray  # (N, 22, 3)
    gt_local_rotations: np.ndarray  # (N, 22, 3, 3)
    gt_root_translation: np.ndarray  # (N, 3)
    gt_positions: np.ndarray  # (N, 22, 3)
    tracker_valid: np.ndarray  # (N, 3) bool
    signal: np.ndarray  # (N, 54) float32, what the agent saw (noise included)
    offsets: np.ndarray  # (22, 3) skeleton of the clip
    contacts: np.ndarray  # (N, 4) bool per-step foot contacts (joints 7, 8, 10, 11)
    penetration: np.ndarray  # (N,) m per-step penetration

    @property
    def num_frames(self) -> int:
        return int(self.pred_positions.shape[0])

    @property
    def pred_pose(self) -> np.ndarray:
        """(N, 132) predicted poses (6D of the Gram-Schmidt rotations)."""
        return rotations_to_pose(self.pred_local_rotations)

    def pred_clip(self) -> MotionClip:
        return self._clip(self.pred_root_translation, self.pred_local_rotations, "pred")

    def gt_clip(self) -> MotionClip:
        return self._clip(self.gt_root_translation, self.gt_local_rotations, "gt")

    def _clip(self, trans: np.ndarray, local: np.ndarray, tag: str) -> MotionClip:
        if self.num_frames == 0:
            raise ValueError("the episode has no predicted frames yet")
        return MotionClip(
            self.fps,
            trans,
            local,
            self.offsets,
            floor_height=self.floor_height,
            clip_id=f"{self.clip_id}:{tag}",
            source="SparseBodyTrack-v0",
        )

    def first(self, num_frames: int) -> EpisodeRecord:
        """Copies of the first ``num_frames`` frames (every array is per frame but the skeleton's offsets)."""
        per_frame = {
            f.name: getattr(self, f.name)[:num_frames].copy()
            for f in fields(self)
            if isinstance(getattr(self, f.name), np.ndarray) and f.name != "offsets"
        }
        return replace(self, **per_frame)


@dataclass
class Episode:
    """The episode being played: its record (full length, predictions filled up to ``steps``), the clip it
    plays with that clip's ground-truth figures, and the tracked head positions the body is placed on."""

    record: EpisodeRecord
    clip: MotionClip
    truth: ClipTruth  # the clip's per-frame ground-truth figures (jlm_env.envs.ground_truth)
    head: np.ndarray  # (n, 3) tracked head positions (noise included): where head alignment puts the head
    gt_turn: np.ndarray  # (n, 22) deg each ground-truth joint turns into each frame (from the one before)
    steps: int = 0
    last_global: np.ndarray | None = None  # (22, 3, 3) global rotations of the last step's prediction

    @property
    def over(self) -> bool:
        """All the episode's frames are predicted."""
        return self.steps >= self.record.num_frames

    @property
    def next_frame(self) -> int:
        """Episode frame the next step predicts (the last one once the episode is over)."""
        return min(self.steps, self.record.num_frames - 1)

    def store(
        self, local: np.ndarray, trans: np.ndarray, pos: np.ndarray, contacts: np.ndarray, penetration: float
    ) -> None:
        """Record the step's placed pose and its contacts, and count the step."""
        rec, k = self.record, self.steps
        rec.pred_local_rotations[k] = local
        rec.pred_root_translation[k] = trans
        rec.pred_positions[k] = pos
        rec.contacts[k] = contacts
        rec.penetration[k] = penetration
        self.steps = k + 1


def _is_real(value: Any) -> bool:
    """A finite real number (not a bool)."""
    return (
        isinstance(value, numbers.Real)
        and not isinstance(value, (bool, np.bool_))
        and bool(np.isfinite(value))
    )


def _whole_number(name: str, value: Any, least: int | None = None, alternative: str = "") -> int:
    """``value`` as an int when it is a whole number (41 or 41.0, not 2.5, True or '41') of at least
    ``least`` (None: any), else a ValueError naming ``name`` and the value."""
    whole = (isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))) or (
        _is_real(value) and float(value).is_integer()
    )
    if not whole or (least is not None and int(value) < least):
        bound = "" if least is None else f" >= {least}"
        also = f" {alternative}" if alternative else ""
        raise ValueError(f"{name} must be a whole number{bound}{also}, got {value!r}")
    return int(value)


def _box(low: float, high: float, shape: tuple[int, ...]) -> spaces.Box:
    return spaces.Box(low=np.float32(low), high=np.float32(high), shape=shape, dtype=np.float32)


def signal_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(54,) low/high of the sparse signal: 6D parts in [-1, 1], positions and velocities wide but finite."""
    high = np.concatenate([np.ones(36), np.full(9, POSITION_LIMIT), np.full(9, VELOCITY_LIMIT)])
    return (-high).astype(np.float32), high.astype(np.float32)


def joint_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(J,) distances between two (J, 3) joint sets (m): einsum, cheaper than a norm for one frame."""
    diff = a - b
    return np.sqrt(np.einsum("ij,ij->i", diff, diff))


def available_render_modes() -> list[str]:
    """``rgb_array`` always (offscreen, MUJOCO_GL=egl/osmesa when headless), ``human`` with a display."""
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return ["rgb_array", "human"] if has_display else ["rgb_array"]


class SparseBodyTrackEnv(gym.Env):
    """Full-body tracking from three 6-DoF trackers; see the module docstring for the protocol."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 60}

    def __init__(
        self,
        clips: Sequence[MotionClip] | None = None,
        protocol: str = "cmu-sample",
        split: str = "test",
        data_dir: str | os.PathLike | None = None,
        fps: float = 60.0,
        window: int = 41,
        observation: str = "window",
        translation: str = "head",
        noise: TrackerNoise | dict | None = None,
        reward: str = "mpjpe",
        terminate_mpjpe: float | None = None,
        physics: bool = True,
        physics_residual: bool = True,
        segment_frames: int | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        render_quality: str = "fast",
        progress: bool = True,
    ) -> None:
        """
        Args:
            clips: motion clips to play (all at ``fps``); None loads ``protocol``/``split`` from ``data_dir``.
            protocol, split, data_dir: the data when ``clips`` is None (``data_dir`` None: ../shared/data or
                $JLM_ENV_DATA; converted clips are cached on first use).
            fps: frame rate of the episodes (60, the field's).
            window: frames of the ``"window"`` observation (41, AvatarJLM's).
            observation: ``"window"`` (W, 54), ``"frame"`` (54,) or ``"dict"`` (per tracker parts + mask).
            translation: ``"head"`` (head alignment, default), ``"action"`` (135 numbers: the last 3 are
                the pelvis position relative to the tracked head, metres) or ``"ground_truth"`` (pelvis on
                the true pelvis: an oracle for studying rotations alone).
            noise: tracker noise and dropout (:class:`TrackerNoise` or a dict of its fields; off by default).
            reward: ``"mpjpe"`` (minus MPJPE in metres) or ``"exp_mpjpe"`` (exp(-10 MPJPE)).
            terminate_mpjpe: end the episode (terminated) when a frame's MPJPE exceeds this (m).
            physics: replay each frame in MuJoCo for contacts/penetration and add the physical metrics.
            physics_residual: include the root-residual metrics (one solve over the episode at its end, the
                costliest part; off: those keys are NaN, as in the harness without residual).
            segment_frames: if set, each reset without options plays a random segment of this many frames.
            render_mode: None, ``"rgb_array"`` or ``"human"``; width/height: size of rendered frames;
                render_quality: ``"fast"`` (no shadows/multisampling/reflections) or ``"full"``.
        """
        if observation not in OBSERVATION_LAYOUTS:
            raise ValueError(f"observation must be one of {OBSERVATION_LAYOUTS}, got {observation!r}")
        if translation not in TRANSLATIONS:
            raise ValueError(f"translation must be one of {TRANSLATIONS}, got {translation!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        if not (_is_real(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        window = _whole_number("window", window, 1)
        for name, flag in (
            ("physics", physics),
            ("physics_residual", physics_residual),
            ("progress", progress),
        ):
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {flag!r}")
        if terminate_mpjpe is not None and not (_is_real(terminate_mpjpe) and terminate_mpjpe > 0):
            raise ValueError(
                f"terminate_mpjpe must be a positive number of metres or None, got {terminate_mpjpe}"
            )
        if segment_frames is not None:
            segment_frames = _whole_number("segment_frames", segment_frames, 1, "or None")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if render_quality not in ("fast", "full"):
            raise ValueError(f"render_quality must be 'fast' or 'full', got {render_quality!r}")
        width, height = _whole_number("width", width, 1), _whole_number("height", height, 1)

        # Instance metadata: "human" only where a display exists (check_env renders every listed mode).
        self.metadata = {**type(self).metadata, "render_modes": available_render_modes()}
        self.fps = float(fps)
        self.window = int(window)
        self.observation_layout = observation
        self.translation = translation
        self.noise = TrackerNoise.coerce(noise)
        self.reward_kind = reward
        self.terminate_mpjpe = None if terminate_mpjpe is None else float(terminate_mpjpe)
        self.physics = bool(physics)
        self.physics_residual = bool(physics_residual)
        self.segment_frames = None if segment_frames is None else int(segment_frames)
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.render_quality = render_quality
        self.clips = self._load_clips(clips, protocol, split, data_dir, progress)
        self._by_id = {c.clip_id: i for i, c in enumerate(self.clips)}
        if self.segment_frames is not None:
            self._check_segment_frames(self.segment_frames)

        self.action_dim = POSE_DIM + (3 if translation == "action" else 0)
        self.action_space = _box(-1.0, 1.0, (self.action_dim,))
        self.observation_space = self._make_observation_space()

        self._still_speed = still_threshold(self.fps)
        self._kin = FrameKinematics(self.clips[0].offsets)
        self._phys: Any = None  # per-step MuJoCo checks (jlm_env.envs.step_physics), created on first reset
        self._renderer: Any = None
        self._episode: Episode | None = None
        self._gt_cache: dict[tuple, tuple[dict[str, float], Any]] = {}

    # ------------------------------------------------------------------------------------ setup
    def _load_clips(
        self,
        clips: Sequence[MotionClip] | None,
        protocol: str,
        split: str,
        data_dir: str | os.PathLike | None,
        progress: bool,
    ) -> list[MotionClip]:
        if clips is None:
            from jlm_env.data.dataset import load_split  # heavy: only when the default data is wanted

            try:
                clips = load_split(
                    protocol=protocol, split=split, data_dir=data_dir, fps=self.fps, progress=progress
                )
            except FileNotFoundError as err:
                raise FileNotFoundError(
                    f"SparseBodyTrack-v0 found no motion data for protocol {protocol!r} "
                    f"split {split!r}: {err}\n"
                    "Point the env at the data with gym.make('SparseBodyTrack-v0', data_dir='/path/to/data') "
                    "(or set $JLM_ENV_DATA), or pass your own clips=[MotionClip, ...]."
                ) from err
        clips = list(clips)
        if not clips:
            raise ValueError("SparseBodyTrack-v0 needs at least one clip, got an empty list")
        for c in clips:
            if not isinstance(c, MotionClip):
                raise TypeError(f"clips must be MotionClip objects, got {type(c).__name__}")
            if abs(c.fps - self.fps) > 1e-6:
                raise ValueError(
                    f"clip {c.clip_id!r} is at {c.fps} fps but the env runs at {self.fps} fps; "
                    "resample it first (jlm_env.data) or pass fps="
                )
            if c.num_frames < 2:
                raise ValueError(f"clip {c.clip_id!r} has {c.num_frames} frame(s); an episode needs >= 2")
        ids = [c.clip_id for c in clips]
        if len(set(ids)) != len(ids):
            raise ValueError("clip ids must be unique (reset(options={'clip_id': ...}) picks by id)")
        return clips

    def _check_segment_frames(self, n: int) -> None:
        """Refuse a segment length no clip holds (a clip of T frames gives at most T - 1 steps); warn about
        the clips too short for it (a random reset landing on one raises)."""
        longest = max(self.clips, key=lambda c: c.num_frames)
        if n > longest.num_frames - 1:
            raise ValueError(
                f"segment_frames={n} is longer than every clip: the longest, {longest.clip_id!r}, has "
                f"{longest.num_frames} frames, so segments of at most {longest.num_frames - 1} "
                "(frame 0 only feeds velocities)"
            )
        short = [c.clip_id for c in self.clips if c.num_frames - 1 < n]
        if short:
            warnings.warn(
                f"segment_frames={n}: {len(short)} of {len(self.clips)} clips are too short for it "
                f"(e.g. {short[:3]}); a random reset that picks one raises",
                stacklevel=3,
            )

    def _make_observation_space(self) -> spaces.Space:
        low, high = signal_bounds()
        if self.observation_layout == "window":
            return spaces.Box(
                np.tile(low, (self.window, 1)), np.tile(high, (self.window, 1)), dtype=np.float32
            )
        if self.observation_layout == "frame":
            return spaces.Box(low, high, dtype=np.float32)
        part = spaces.Dict(
            {
                "rotation": _box(-1, 1, (6,)),
                "rotation_velocity": _box(-1, 1, (6,)),
                "position": _box(-POSITION_LIMIT, POSITION_LIMIT, (3,)),
                "velocity": _box(-VELOCITY_LIMIT, VELOCITY_LIMIT, (3,)),
            }
        )
        return spaces.Dict({**{name: part for name in TRACKER_NAMES}, "valid": spaces.MultiBinary(3)})

    # ------------------------------------------------------------------------------------ reset
    def _choose_segment(self, options: dict[str, Any]) -> tuple[int, int, int]:
        unknown = set(options) - {"clip_id", "start_frame", "num_frames"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; use clip_id, start_frame, num_frames")
        if "clip_id" in options:
            cid = options["clip_id"]
            if cid not in self._by_id:
                raise ValueError(
                    f"unknown clip_id {cid!r}; this env has {len(self.clips)} clips, e.g. "
                    f"{list(self._by_id)[:5]}"
                )
            index = self._by_id[cid]
        else:
            index = int(self.np_random.integers(len(self.clips)))
        T = self.clips[index].num_frames
        num = options.get("num_frames", None if "start_frame" in options else self.segment_frames)
        if num is not None:
            num = _whole_number("reset option num_frames", num)
            if not 1 <= num <= T - 1:
                raise ValueError(
                    f"num_frames must be in 1..{T - 1} for clip {self.clips[index].clip_id!r}, got {num}"
                )
        if "start_frame" in options:
            start = _whole_number("reset option start_frame", options["start_frame"])
        elif num is not None:
            start = int(self.np_random.integers(1, T - num + 1))
        else:
            start = 1
        if num is None:
            num = T - start
        if not (1 <= start and num >= 1 and start + num <= T):
            raise ValueError(
                f"start_frame {start} + num_frames {num} must lie in 1..{T} (clip "
                f"{self.clips[index].clip_id!r} has {T} frames; frame 0 only feeds velocities)"
            )
        return index, start, num

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode on a clip segment (options: ``clip_id``, ``start_frame``, ``num_frames``)."""
        super().reset(seed=seed)
        index, start, n = self._choose_segment(dict(options or {}))
        clip = self.clips[index]
        self._episode = self._new_episode(clip, start, start + n)
        self._kin.set_offsets(clip.offsets)
        if self.physics:
            self._begin_physics(self._episode.record)
        if self.render_mode == "human":
            self.render()
        return self._observation(0), {**self._base_info(0), "start_frame": start, "num_frames": n}

    def _new_episode(self, clip: MotionClip, start: int, stop: int) -> Episode:
        """An episode over target frames ``start..stop-1``: what the trackers report of them, their ground
        truth and zeroed prediction buffers."""
        signal, valid, head = self._tracking(clip, start, stop)
        target = target_frames(clip, start, stop)
        n = stop - start
        gt_positions = clip.joint_positions[start:stop]  # the clip's cached FK: target's would run it again
        record = EpisodeRecord(
            clip_id=clip.clip_id,
            fps=self.fps,
            start_frame=start,
            floor_height=floor_of(clip),
            pred_local_rotations=np.zeros((n, NUM_JOINTS, 3, 3)),
            pred_root_translation=np.zeros((n, 3)),
            pred_positions=np.zeros((n, NUM_JOINTS, 3)),
            gt_local_rotations=target.local_rotations,
            gt_root_translation=target.root_translation,
            gt_positions=gt_positions,
            tracker_valid=valid,
            signal=signal,
            offsets=clip.offsets,
            contacts=np.zeros((n, len(CONTACT_JOINTS)), dtype=bool),
            penetration=np.zeros(n),
        )
        truth = clip_truth(clip, self.fps)
        return Episode(record, clip, truth, head, gt_turn=truth.turn[start - 1 : stop - 1])

    def _tracking(self, clip: MotionClip, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the trackers report of target frames ``start..stop-1``, noise included: the (n, 54) signal,
        the (n, 3) validity and the (n, 3) head positions."""
        rot, pos = tracked_poses(clip, start, stop)
        valid = np.ones(pos.shape[:2], dtype=bool)
        if self.noise.enabled:
            rot, pos, valid = apply_tracker_noise(rot, pos, self.noise, self.np_random)
        signal = encode_tracker_poses(rot, pos)
        low, high = signal_bounds()
        if not (np.all(signal >= low) and np.all(signal <= high)):
            raise ValueError(
                f"clip {clip.clip_id!r} leaves the observation bounds (|position| <= {POSITION_LIMIT} m, "
                f"|velocity| <= {VELOCITY_LIMIT} m/frame)"
            )
        return signal, valid[1:], pos[1:, 0].astype(np.float64)  # row 0 is the frame before (velocities)

    def _begin_physics(self, record: EpisodeRecord) -> None:
        """Ready the per-step MuJoCo checks for the episode (built on first use: MuJoCo only when needed)."""
        if self._phys is None:
            from jlm_env.envs.step_physics import StepPhysics

            self._phys = StepPhysics()
        self._phys.set_offsets(record.offsets)
        self._phys.begin(record.num_frames, record.floor_height)

    def _require_episode(self, message: str) -> Episode:
        """The running episode; before the first reset, a RuntimeError saying ``message``."""
        if self._episode is None:
            raise RuntimeError(message)
        return self._episode

    # ------------------------------------------------------------------------------------- step
    def _check_action(self, action: Any) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.action_dim,):
            raise ValueError(
                f"action must have shape ({self.action_dim},) "
                f"({'root + 21 joints in 6D' + (' + pelvis offset' if self.action_dim > POSE_DIM else '')}), "
                f"got {a.shape}"
            )
        if not np.isfinite(a).all():
            bad = "NaN" if np.isnan(a).any() else "inf"
            raise ValueError(f"action contains {bad} at index {int(np.argmax(~np.isfinite(a)))}")
        return a

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Predict one frame: place the action's pose, score it against the ground truth and report."""
        ep = self._require_episode("call reset() before step()")
        if ep.over:
            raise RuntimeError("the episode is over (truncated/terminated); call reset()")
        k = ep.steps
        local, trans, pos = self._place(self._check_action(action), ep)
        turn = self._turn(ep)
        contacts, penetration = self._contacts(ep, local, trans, pos)
        ep.store(local, trans, pos, contacts, penetration)
        errors = joint_distances(pos, ep.record.gt_positions[k])
        mpjpe = float(errors.sum() / NUM_JOINTS)  # errors.mean() without its per-call overhead
        terminated = self.terminate_mpjpe is not None and mpjpe > self.terminate_mpjpe
        truncated = not terminated and ep.over
        nxt = ep.next_frame
        info = self._step_info(ep, k, nxt, errors, mpjpe, turn, contacts, penetration)
        if terminated or truncated:
            info.update(self.episode_summary())
        if self.render_mode == "human":
            self.render()
        return self._observation(nxt), self._reward(mpjpe), bool(terminated), bool(truncated), info

    def _place(self, action: np.ndarray, ep: Episode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The action's pose placed in the world by ``translation``: local rotations (22, 3, 3), root
        translation (3,) and joint positions (22, 3), views of the kinematics buffers."""
        kin, k = self._kin, ep.steps
        local = kin.set_pose(action[:POSE_DIM])
        if self.translation == "head":  # head alignment (docs/conventions.md section 4)
            pos, _ = kin.forward(None)
            trans = ep.head[k] - pos[HEAD]
            return local, trans, kin.translate(trans)
        if self.translation == "action":
            trans = ep.head[k] + action[POSE_DIM:]
        else:
            trans = ep.record.gt_root_translation[k]
        return local, trans, kin.forward(trans)[0]

    def _contacts(
        self, ep: Episode, local: np.ndarray, trans: np.ndarray, pos: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """Foot contacts (4,) and penetration (m) of the frame: MuJoCo's, or from the joint heights."""
        if self.physics:
            return self._phys.step(ep.steps, trans, local)
        return self._kinematic_contacts(ep, pos)

    def _kinematic_contacts(self, ep: Episode, pos: np.ndarray) -> tuple[np.ndarray, float]:
        """The importer's contact rule on the placed joints (docs/conventions.md section 5), with the speed
        from the previous step (a foot counts as still on the first one); penetration of the lowest joint."""
        k, rec = ep.steps, ep.record
        feet = pos[_FEET]
        still = k == 0 or joint_distances(feet, rec.pred_positions[k - 1, _FEET]) < self._still_speed
        low = feet[:, 2] - rec.floor_height < _FOOT_HEIGHT_LIMITS
        return low & still, float(max(0.0, rec.floor_height - pos[:, 2].min()))

    def _turn(self, ep: Episode) -> np.ndarray:
        """(22,) deg each predicted joint's global rotation turns from the previous step (0 at the first)."""
        glob = self._kin.global_rotations
        if ep.last_global is None:
            ep.last_global = glob.copy()
            return np.zeros(NUM_JOINTS)
        turn = turn_between(ep.last_global, glob)
        ep.last_global[:] = glob  # the buffer is the episode's: no copy per step
        return turn

    def _reward(self, mpjpe: float) -> float:
        """The frame's reward from its MPJPE (m), by ``reward``."""
        return -mpjpe if self.reward_kind == "mpjpe" else float(np.exp(-10.0 * mpjpe))

    def _step_info(
        self,
        ep: Episode,
        k: int,
        nxt: int,
        errors: np.ndarray,
        mpjpe: float,
        turn: np.ndarray,
        contacts: np.ndarray,
        penetration: float,
    ) -> dict[str, Any]:
        """The info of step ``k`` (module docstring); its tracker fields describe frame ``nxt``, the next
        observation's. ``contacts`` is the step's own array (the record holds a copy)."""
        return {
            **self._base_info(nxt),
            "frame": ep.record.start_frame + k,
            "mpjpe": mpjpe,
            "joint_errors": errors,
            "contacts": contacts,
            "penetration": float(penetration),
            "turn": float(turn.max()),
            "flip": bool(k > 0 and ((turn > FLIP_DEGREES) & (ep.gt_turn[k] < CALM_DEGREES)).any()),
        }

    # ------------------------------------------------------------------------------ observations
    def _observation(self, k: int) -> Any:
        rec = self._episode.record
        s = rec.signal
        if self.observation_layout == "window":
            obs = np.zeros((self.window, SIGNAL_DIM), dtype=np.float32)
            m = min(self.window, k + 1)
            obs[self.window - m :] = s[k - m + 1 : k + 1]
            return obs
        if self.observation_layout == "frame":
            return s[k].copy()
        row = s[k]
        out: dict[str, Any] = {}
        for t, name in enumerate(TRACKER_NAMES):
            out[name] = {
                "rotation": row[6 * t : 6 * t + 6].copy(),
                "rotation_velocity": row[18 + 6 * t : 24 + 6 * t].copy(),
                "position": row[36 + 3 * t : 39 + 3 * t].copy(),
                "velocity": row[45 + 3 * t : 48 + 3 * t].copy(),
            }
        out["valid"] = rec.tracker_valid[k].astype(np.int8)
        return out

    def _base_info(self, k: int) -> dict[str, Any]:
        rec = self._episode.record
        return {
            "clip_id": rec.clip_id,
            "valid_frames": min(self.window, k + 1),
            "tracker_valid": rec.tracker_valid[k].copy(),
        }

    # ---------------------------------------------------------------------------- episode results
    def episode_record(self) -> EpisodeRecord:
        """The frames predicted so far in this episode and their ground truth (copies)."""
        ep = self._require_episode("no episode yet: call reset()")
        return ep.record.first(ep.steps)

    def episode_summary(self) -> dict[str, Any]:
        """``metrics``, ``ground_truth_metrics`` and ``record`` of the episode so far (what the last
        step's info carries)."""
        ep = self._require_episode("no episode yet: call reset()")
        rec = self.episode_record()
        if rec.num_frames == 0:
            raise RuntimeError("no frame predicted yet in this episode")
        start, stop = rec.start_frame, rec.start_frame + rec.num_frames
        metrics = kinematic_metrics(
            rec.pred_positions,
            rec.gt_positions,
            rec.pred_local_rotations,
            rec.gt_local_rotations,
            rec.floor_height,
            self.fps,
            gt_axis_angle=ep.truth.axis_angles(ep.clip)[start:stop],
        )
        metrics.update(
            robustness_metrics(
                rec.pred_local_rotations, rec.gt_local_rotations, gt_turn=ep.truth.turn[start : stop - 1]
            )
        )
        gt_metrics, gt_replay = self._ground_truth_results(ep, rec)
        if self.physics:
            from jlm_env.metrics.physical import physical_metrics

            pred = self._phys.episode(self.fps, residual=self.physics_residual)
            metrics.update(physical_metrics(pred, gt_replay, self.fps))
        return {"metrics": metrics, "ground_truth_metrics": dict(gt_metrics), "record": rec}

    def _ground_truth_results(self, ep: Episode, rec: EpisodeRecord) -> tuple[dict[str, float], Any]:
        """The ground truth's own metrics and (with physics) its replay arrays for these frames, from the
        clip's per-frame figures (:mod:`jlm_env.envs.ground_truth`: replayed once per clip, shared by every
        env in the process), kept per segment: they do not depend on the agent."""
        key = (rec.clip_id, rec.start_frame, rec.num_frames, self.physics, self.physics_residual)
        if key not in self._gt_cache:
            start, stop = rec.start_frame, rec.start_frame + rec.num_frames
            gt_replay = None
            if self.physics:
                whole = ep.truth.replay(self._phys, ep.clip, self.fps, self.physics_residual)
                gt_replay = whole.frames(start, stop)
            gt_metrics = ground_truth_metrics(
                ep.clip, ep.truth, start, stop, rec.floor_height, self.fps, gt_replay
            )
            if len(self._gt_cache) >= GT_CACHE_SIZE:
                self._gt_cache.pop(next(iter(self._gt_cache)))
            self._gt_cache[key] = (gt_metrics, gt_replay)
        return self._gt_cache[key]

    def ground_truth_action(self, exact: bool = False) -> np.ndarray:
        """The action that reproduces the ground truth of the frame the next step predicts.

        float32 (in the action space; errors ~1e-8 m from rounding), or float64 with ``exact=True``
        (errors ~1e-15 m)."""
        ep = self._require_episode("call reset() before ground_truth_action()")
        rec, k = ep.record, ep.next_frame
        local = rec.gt_local_rotations[k]
        pose = np.concatenate([local[:, :, 0], local[:, :, 1]], axis=-1).reshape(POSE_DIM)
        if self.translation == "action":
            pose = np.concatenate([pose, rec.gt_root_translation[k] - rec.gt_positions[k, HEAD]])
        return pose if exact else pose.astype(np.float32)

    # ------------------------------------------------------------------------------------ render
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        ep = self._require_episode("call reset() before render()")
        rec = ep.record
        if self._renderer is None:
            from jlm_env.envs.render import BodyRenderer

            self._renderer = BodyRenderer(
                self.width, self.height, human=self.render_mode == "human", quality=self.render_quality
            )
        last = ep.steps - 1
        gt = max(last, 0)
        pred = None
        if last >= 0:
            pred = (
                rec.pred_root_translation[last],
                rec.pred_local_rotations[last],
                np.linalg.norm(rec.pred_positions[last] - rec.gt_positions[last], axis=-1),
            )
        return self._renderer.draw(
            rec.offsets, rec.floor_height, (rec.gt_root_translation[gt], rec.gt_local_rotations[gt]), pred
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for AsyncVectorEnv and checkpoints): the renderer is dropped and rebuilt on use; the
        physics helper pickles its buffers and rebuilds its MuJoCo model."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state
