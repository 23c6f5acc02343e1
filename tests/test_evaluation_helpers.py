"""Small trackers for the evaluation tests: real, causal, and fast (no network)."""

from __future__ import annotations

import numpy as np

from jlm_env.motion import MotionClip
from jlm_env.pose import rotations_to_pose

IDENTITY_6D = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=np.float32)


class LagTracker:
    """Causal and stateful: the root orientation is the head orientation of the *previous* frame (the
    current one at the start), every other joint stays at rest. ``predict`` gives what ``act`` gives."""

    def __init__(self) -> None:
        self.calls = 0
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        self._prev = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        head6 = np.asarray(obs[0:6], dtype=np.float32)
        root = head6 if self._prev is None else self._prev
        self._prev = head6
        return np.concatenate([root, np.tile(IDENTITY_6D, 21)]).astype(np.float32)

    def predict(self, signals: np.ndarray) -> np.ndarray:
        self.calls += 1
        head6 = np.asarray(signals[:, 0:6], dtype=np.float32)
        root = np.concatenate([head6[:1], head6[:-1]], axis=0)
        return np.concatenate([root, np.tile(IDENTITY_6D, (len(signals), 21))], axis=1).astype(np.float32)


class OracleTracker:
    """Returns a clip's true poses (frames 1..T-1): the pipeline must then score zero error."""

    def __init__(self, clip: MotionClip) -> None:
        self._poses = rotations_to_pose(clip.local_rotations[1:])
        self._t = 0

    def reset(self) -> None:
        self._t = 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        pose = self._poses[self._t]
        self._t += 1
        return pose

    def predict(self, signals: np.ndarray) -> np.ndarray:
        return self._poses[: len(signals)]
