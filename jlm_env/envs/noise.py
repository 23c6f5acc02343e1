"""Tracker noise and dropout: what a real headset does to the three tracked poses.

All randomness comes from the generator passed in (the env's ``np_random``), so a seed fixes the noise.
Dropout models lost hand tracking the way headsets report it: the pose is frozen at the last valid one
(so velocities drop to zero) and the validity flag is cleared until tracking comes back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jlm_env.rotations import axis_angle_to_matrix

#: Tracker order of the 54-number layout.
TRACKER_NAMES: tuple[str, ...] = ("head", "left_wrist", "right_wrist")


@dataclass(frozen=True)
class TrackerNoise:
    """Noise model of the three trackers (all zero = off, the default).

    Attributes:
        position_std: white Gaussian position noise per axis (m).
        rotation_std: white Gaussian noise per axis-angle component of a right-multiplied rotation (rad).
        dropout_rate: probability, per frame and tracker, that a tracked tracker loses tracking.
        dropout_mean_frames: mean length of a dropout (frames; geometric distribution).
        dropout_trackers: which trackers can drop out (indices into head, left wrist, right wrist).
    """

    position_std: float = 0.0
    rotation_std: float = 0.0
    dropout_rate: float = 0.0
    dropout_mean_frames: float = 30.0
    dropout_trackers: tuple[int, ...] = (1, 2)

    def __post_init__(self) -> None:
        for name in ("position_std", "rotation_std", "dropout_rate"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"TrackerNoise.{name} must be a finite number >= 0, got {value!r}")
        if self.dropout_rate > 1:
            raise ValueError(f"TrackerNoise.dropout_rate is a probability in [0, 1], got {self.dropout_rate}")
        if not (np.isfinite(self.dropout_mean_frames) and self.dropout_mean_frames >= 1):
            raise ValueError(f"TrackerNoise.dropout_mean_frames must be >= 1, got {self.dropout_mean_frames}")
        object.__setattr__(self, "dropout_trackers", tuple(int(t) for t in self.dropout_trackers))
        if any(t not in (0, 1, 2) for t in self.dropout_trackers):
            raise ValueError(
                f"TrackerNoise.dropout_trackers are indices in 0..2 {TRACKER_NAMES}, "
                f"got {self.dropout_trackers}"
            )

    @property
    def enabled(self) -> bool:
        return self.position_std > 0 or self.rotation_std > 0 or self.dropout_rate > 0

    @classmethod
    def coerce(cls, value: TrackerNoise | dict | None) -> TrackerNoise:
        """Accept a TrackerNoise, a dict of its fields (handy in ``gym.make`` kwargs) or None (off)."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = set(value) - set(cls.__dataclass_fields__)
            if unknown:
                raise ValueError(
                    f"unknown tracker noise fields {sorted(unknown)}; "
                    f"expected some of {sorted(cls.__dataclass_fields__)}"
                )
            return cls(**value)
        raise TypeError(f"noise must be a TrackerNoise, a dict or None, got {type(value).__name__}")


def dropout_mask(num_frames: int, noise: TrackerNoise, rng: np.random.Generator) -> np.ndarray:
    """(T, 3) bool validity. Frame 0 is always valid (it is the reference for the first velocity)."""
    valid = np.ones((num_frames, len(TRACKER_NAMES)), dtype=bool)
    if noise.dropout_rate <= 0 or num_frames < 2:
        return valid
    end_prob = 1.0 / noise.dropout_mean_frames
    for k in noise.dropout_trackers:
        starts = np.flatnonzero(rng.random(num_frames - 1) < noise.dropout_rate) + 1
        lengths = rng.geometric(end_prob, size=starts.size)
        for s, n in zip(starts, lengths, strict=True):
            valid[s : s + n, k] = False
    return valid


def apply_tracker_noise(
    rotations: np.ndarray,
    positions: np.ndarray,
    noise: TrackerNoise,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noisy copies of (T, 3, 3, 3) tracker rotations and (T, 3, 3) positions, and the (T, 3) validity.

    Noise is drawn for every frame (so the draws do not depend on the dropout pattern), then dropped
    frames hold the last valid noisy pose."""
    T = rotations.shape[0]
    rot = np.array(rotations, dtype=np.float64)
    pos = np.array(positions, dtype=np.float64)
    if noise.rotation_std > 0:
        rot = rot @ axis_angle_to_matrix(rng.normal(0.0, noise.rotation_std, size=(T, 3, 3)))
    if noise.position_std > 0:
        pos = pos + rng.normal(0.0, noise.position_std, size=pos.shape)
    valid = dropout_mask(T, noise, rng)
    if not valid.all():
        # Index of the last valid frame at or before each frame, per tracker (frame 0 is always valid).
        idx = np.where(valid, np.arange(T)[:, None], 0)
        last = np.maximum.accumulate(idx, axis=0)
        cols = np.arange(len(TRACKER_NAMES))[None, :]
        rot = rot[last, cols]
        pos = pos[last, cols]
    return rot, pos, valid
