"""The tracker interface: what users, the Gymnasium environment and the evaluation harness call.

Contract between the models, the trainer and the harness
--------------------------------------------------------
Models (``nn.Module``) take the sparse signal ``x: Tensor (B, W, 54)``: the 54-number AvatarPoser layout of
``jlm_env.signals`` with raw world values (Z-up metres, not head-relative, not normalised; conventions.md
section 3). ``forward(x)`` returns a dict:

* ``"pose"``: (B, W, 132) for models that predict every frame of the window (class attribute
  ``output_frames = "all"``: jlm, agrol-mlp) or (B, 132) for last-frame models (``output_frames = "last"``:
  avatarposer). An "all" model with the class attribute ``supports_last_only = True`` also takes
  ``forward(x, last_only=True)`` and may then compute the last frame only (agrol-mlp), which the causal
  trackers ask for. 132 = global root orientation 6D + the 21 local joint rotations 6D (first two columns), the
  layout of ``jlm_env.pose``.
* jlm also returns ``"stage1_pose"`` (B, W, 132) (the stage-1 regressor's pose) and ``"stage1_positions"``
  (B, W, 22, 3) (stage-1 FK joint positions relative to the head, tracked joints replaced by the input's: the
  target of the stage-1 loss); ``forward(x, token_mask=...)`` takes AvatarJLM's masked-training mask, bool
  (B, W, 22) per joint or (B, W, 44) per token. Losses run their own FK on ``"pose"``; see ``policies.jlm``.

Each model class has a ``config`` dataclass (class attribute ``config_class``) and is built with
``Model(config)``; ``state_dict`` is the plain PyTorch one. Weight files are
``torch.save({"config": asdict(cfg), "state_dict": sd, "tracker": name, ...})`` where ``name`` is the
registry name (``"avatarposer"``, ``"agrol-mlp"``, ``"jlm"``); the released AvatarJLM checkpoint
``{"params": state_dict}`` loads as ``jlm:paper``. :func:`save_weights` / :func:`load_tracker` do both.

Trackers (:class:`Tracker`) turn a stream of 54-number observations into 132-number poses. ``act`` is
streaming and causal (the current frame from itself and the previous ``window - 1`` frames, shorter windows
at the start, as the references evaluate); ``predict`` gives the same numbers for a whole sequence, batched
over windows. Offline (non-causal) windows are only an explicit option (``offline=True``). Head alignment
(placing the body so its head meets the tracked head) is not the tracker's job: the harness does it with
``jlm_env.pose.head_aligned_translation``.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
from torch import nn

from jlm_env.pose import POSE_DIM
from jlm_env.signals import SIGNAL_DIM

OUTPUT_FRAMES = ("all", "last")


def check_observation(obs: np.ndarray, what: str = "observation") -> np.ndarray:
    """A (54,) finite float observation, or a clear error."""
    obs = np.asarray(obs, dtype=np.float32)
    if obs.shape != (SIGNAL_DIM,):
        raise ValueError(f"{what}: expected shape ({SIGNAL_DIM},), got {obs.shape}")
    if not np.all(np.isfinite(obs)):
        bad = np.flatnonzero(~np.isfinite(obs)).tolist()
        raise ValueError(f"{what}: non-finite values at indices {bad}")
    return obs


def check_signals(signals: np.ndarray) -> np.ndarray:
    """A (T, 54) finite float sequence with T >= 1, or an error naming the first bad frame."""
    s = np.asarray(signals, dtype=np.float32)
    if s.ndim != 2 or s.shape[1] != SIGNAL_DIM or s.shape[0] < 1:
        raise ValueError(f"signals: expected shape (T, {SIGNAL_DIM}) with T >= 1, got {s.shape}")
    finite = np.isfinite(s).all(axis=1)
    if not finite.all():
        raise ValueError(f"signals: non-finite values in frame {int(np.flatnonzero(~finite)[0])}")
    return s


class Tracker(ABC):
    """Sparse signals -> body poses.

    Attributes:
        name: registry name (``"jlm:small"``, ``"avatarposer"``, ...).
        window: frames the tracker looks at for one output frame.
        causal: True when an output frame depends only on that frame and earlier ones.
    """

    name: str = "tracker"
    window: int = 1
    causal: bool = True

    @abstractmethod
    def reset(self) -> None:
        """Forget the stream (start of a new sequence)."""

    @abstractmethod
    def act(self, observation: np.ndarray) -> np.ndarray:
        """One streamed frame: (54,) observation -> (132,) float32 pose of that frame."""

    def prime(self, history: np.ndarray) -> None:
        """Feed past frames (k, 54) into the stream without asking for their poses (resuming a stream,
        benchmarks). The next ``act`` then returns what it would after ``act`` on each of them."""
        for frame in check_signals(history):
            self.act(frame)

    def predict(self, signals: np.ndarray) -> np.ndarray:
        """A whole sequence: (T, 54) -> (T, 132) float32, the same numbers as ``reset()`` then ``act()`` on
        every frame. Subclasses batch this; the default streams (and leaves the stream reset)."""
        s = check_signals(signals)
        self.reset()
        out = np.stack([self.act(frame) for frame in s])
        self.reset()
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, window={self.window}, causal={self.causal})"


def full_precision(x: torch.Tensor) -> contextlib.AbstractContextManager:
    """Autocast off on ``x``'s device: models keep their small input and output layers in fp32 under a
    bf16 autocast, because raw world positions (metres) and 6D outputs lose millimetres in bf16's 8-bit
    mantissa while those layers cost little."""
    return torch.autocast(device_type=x.device.type, enabled=False)


def autocast(device: torch.device, bf16: bool) -> contextlib.AbstractContextManager:
    """bf16 autocast on the model's device when asked, else nothing."""
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


class ModelTracker(Tracker):
    """Any model of the contract above as a tracker.

    Args:
        model: an ``nn.Module`` with ``output_frames`` ``"all"`` or ``"last"``; put in eval mode.
        window: frames per window (41 for avatarposer and jlm:paper, 21 for jlm:small, 196 for agrol-mlp).
        name: registry name, for reports.
        start: how windows begin before ``window`` frames exist: ``"grow"`` (shorter windows, the
            references' protocol; needs a model that takes any length) or ``"pad"`` (repeat the first frame;
            for fixed-length models such as agrol-mlp).
        offline: non-causal mode for ``output_frames == "all"`` models: ``predict`` cuts the sequence into
            windows and keeps every frame of each (AGRoL's evaluation). ``act`` is then unavailable.
        bf16: run the model under bf16 autocast (outputs are returned as float32).
        batch_size: windows per forward pass in ``predict``.
    """

    def __init__(self, model: nn.Module, window: int, name: str = "model", start: str = "grow",
                 offline: bool = False, bf16: bool = False, batch_size: int = 64) -> None:  # fmt: skip
        frames = getattr(model, "output_frames", None)
        if frames not in OUTPUT_FRAMES:
            raise ValueError(f"tracker {name!r}: model.output_frames must be one of {OUTPUT_FRAMES}, got {frames!r}")
        if start not in ("grow", "pad"):
            raise ValueError(f"tracker {name!r}: start must be 'grow' or 'pad', got {start!r}")
        if window < 1 or batch_size < 1:
            raise ValueError(f"tracker {name!r}: window and batch_size must be >= 1, got {window}, {batch_size}")
        if offline and frames != "all":
            raise ValueError(f"tracker {name!r}: offline mode needs a model that predicts every frame")
        self.model = model.eval()
        self.window, self.name, self.start = int(window), name, start
        self.offline, self.bf16, self.batch_size = offline, bf16, int(batch_size)
        self.causal = not offline
        self._frames: deque[np.ndarray] = deque(maxlen=self.window)

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def reset(self) -> None:
        self._frames.clear()

    # ------------------------------------------------------------------------------------ model calls

    def _run(self, windows: torch.Tensor) -> torch.Tensor:
        """(B, w, 54) windows -> (B, 132) float32 pose of each window's last frame."""
        kwargs = {"last_only": True} if getattr(self.model, "supports_last_only", False) else {}
        with torch.inference_mode(), autocast(self.device, self.bf16):
            pose = self.model(windows.to(self.device), **kwargs)["pose"]
        pose = pose[:, -1] if pose.dim() == 3 else pose
        return pose.float().cpu()

    def _run_all(self, windows: torch.Tensor) -> torch.Tensor:
        """(B, w, 54) -> (B, w, 132) float32 poses of every frame (``output_frames == "all"`` only)."""
        with torch.inference_mode(), autocast(self.device, self.bf16):
            return self.model(windows.to(self.device))["pose"].float().cpu()

    def _window(self) -> np.ndarray:
        w = np.stack(self._frames)
        if self.start == "pad" and len(w) < self.window:
            w = np.concatenate([np.repeat(w[:1], self.window - len(w), axis=0), w])
        return w

    # ------------------------------------------------------------------------------------ interface

    def act(self, observation: np.ndarray) -> np.ndarray:
        if self.offline:
            raise RuntimeError(f"tracker {self.name!r} is in offline mode: use predict(), not act()")
        self._frames.append(check_observation(observation))
        return self._run(torch.from_numpy(self._window())[None])[0].numpy()

    def prime(self, history: np.ndarray) -> None:
        self._frames.extend(check_signals(history)[-self.window :])

    def windows(self, signals: np.ndarray) -> Iterator[tuple[np.ndarray, torch.Tensor]]:
        """The causal windows of a sequence, batched: yields (output frame indices, (B, w, 54) windows),
        the same windows ``act`` would see."""
        s = torch.from_numpy(check_signals(signals))
        T, W = s.shape[0], self.window
        if self.start == "pad":
            s = torch.cat([s[:1].expand(W - 1, -1), s])
            first_full = 0
        else:
            first_full = W - 1
            for t in range(min(first_full, T)):  # growing windows: one length each
                yield np.array([t]), s[None, : t + 1]
        full = s.unfold(0, W, 1).permute(0, 2, 1) if s.shape[0] >= W else s[:0, None].expand(0, W, -1)
        for a in range(0, full.shape[0], self.batch_size):
            chunk = full[a : a + self.batch_size]
            yield np.arange(a, a + chunk.shape[0]) + first_full, chunk

    def predict(self, signals: np.ndarray) -> np.ndarray:
        s = check_signals(signals)
        if self.offline:
            return self._predict_offline(s)
        out = np.empty((s.shape[0], POSE_DIM), dtype=np.float32)
        for idx, win in self.windows(s):
            out[idx] = self._run(win).numpy()
        return out

    def _predict_offline(self, s: np.ndarray) -> np.ndarray:
        """Non-overlapping windows of ``window`` frames, every frame kept; the last window is aligned to the
        end of the sequence; a sequence shorter than a window is padded at the start with its first frame."""
        T, W = s.shape[0], self.window
        if T < W:
            padded = np.concatenate([np.repeat(s[:1], W - T, axis=0), s])
            return self._run_all(torch.from_numpy(padded)[None])[0, W - T :].numpy()
        starts = list(range(0, T - W + 1, W))
        if starts[-1] + W < T:
            starts.append(T - W)
        out = np.empty((T, POSE_DIM), dtype=np.float32)
        for a in range(0, len(starts), self.batch_size):
            group = starts[a : a + self.batch_size]
            poses = self._run_all(torch.stack([torch.from_numpy(s[b : b + W]) for b in group])).numpy()
            for b, p in zip(group, poses):
                out[b : b + W] = p  # a later (end-aligned) window overwrites the overlap
        return out


# ---------------------------------------------------------------------------------------- weight files


def save_weights(path: str | Path, model: nn.Module, tracker: str, **extra: Any) -> Path:
    """Atomically write a weight file of the contract: config, state_dict, tracker name, extras."""
    from jlm_env.io_utils import atomic_write

    payload = {"config": asdict(model.config), "state_dict": model.state_dict(), "tracker": tracker, **extra}
    return atomic_write(path, lambda f: torch.save(payload, f))


def load_tracker(path: str | Path, device: str | torch.device = "cpu", **kwargs: Any) -> Tracker:
    """A tracker from a weight file (ours, or the released AvatarJLM ``{"params": ...}`` checkpoint).
    ``kwargs`` go to the tracker (``bf16``, ``batch_size``, ``offline``, ...)."""
    from policies.registry import model_from_checkpoint, tracker_for_model

    model, name = model_from_checkpoint(path, device=device)
    return tracker_for_model(model, name, **kwargs)
