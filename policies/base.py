"""The torch side of the tracker interface: :class:`ModelTracker` runs any model of the contract in
:mod:`policies.registration` as a :class:`jlm_env.trackers.Tracker`, causal sliding windows by default.

``act`` is streaming and causal (the current frame from itself and the previous ``window - 1`` frames,
shorter windows at the start, as the references evaluate); ``predict`` gives the same numbers for a whole
sequence, batched over windows. Offline (non-causal) windows are only an explicit option (``offline=True``).
"""

from __future__ import annotations

import contextlib
import copy
from collections import deque
from collections.abc import Iterator

import numpy as np
import torch
from torch import nn

from jlm_env.pose import POSE_DIM
from jlm_env.trackers import Tracker, check_observation, check_signals

OUTPUT_FRAMES = ("all", "last")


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


def bf16_weight_twin(model: nn.Module, part: str) -> nn.Module:
    """A twin of ``model`` whose submodule ``part`` (a dotted name) holds its matrix weights in bf16: every
    ``nn.Linear`` weight and bias and ``nn.MultiheadAttention``'s input projection; everything outside
    ``part`` (and the rest of it: norms, embeddings) is shared with ``model``, not copied.

    Run ``part`` under a bf16 autocast: the numbers are the same, bit for bit, as ``model``'s under that
    autocast (autocast rounds each fp32 weight to bf16 the same way), but the weights are rounded once
    instead of on every call (a fifth of a jlm:paper bf16 frame in a profile on a loaded AMX CPU, a few per
    cent on an idle one: docs/speed.md)."""
    tensors = [*model.parameters(), *model.buffers()]
    cast = {id(getattr(m, name)) for m, name in _matrix_weights(model.get_submodule(part))}
    twin = copy.deepcopy(model, memo={id(t): t for t in tensors if id(t) not in cast})
    for m, name in _matrix_weights(twin.get_submodule(part)):
        getattr(m, name).data = getattr(m, name).data.to(torch.bfloat16)
    return twin


def _matrix_weights(module: nn.Module) -> Iterator[tuple[nn.Module, str]]:
    """(submodule, attribute) of each matrix-product tensor in ``module``: every ``nn.Linear``'s weight and
    bias, ``nn.MultiheadAttention``'s input projection (its output projection is an ``nn.Linear``)."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            names: tuple[str, ...] = ("weight", "bias")
        elif isinstance(m, nn.MultiheadAttention):
            names = ("in_proj_weight", "in_proj_bias")
        else:
            continue
        yield from ((m, name) for name in names if getattr(m, name, None) is not None)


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

    def __init__(
        self,
        model: nn.Module,
        window: int,
        name: str = "model",
        start: str = "grow",
        offline: bool = False,
        bf16: bool = False,
        batch_size: int = 64,
    ) -> None:
        frames = getattr(model, "output_frames", None)
        if frames not in OUTPUT_FRAMES:
            raise ValueError(
                f"tracker {name!r}: model.output_frames must be one of {OUTPUT_FRAMES}, got {frames!r}"
            )
        if start not in ("grow", "pad"):
            raise ValueError(f"tracker {name!r}: start must be 'grow' or 'pad', got {start!r}")
        if window < 1 or batch_size < 1:
            raise ValueError(
                f"tracker {name!r}: window and batch_size must be >= 1, got {window}, {batch_size}"
            )
        if offline and frames != "all":
            raise ValueError(f"tracker {name!r}: offline mode needs a model that predicts every frame")
        self.model = model.eval()
        self.window, self.name, self.start = int(window), name, start
        self.offline, self.bf16, self.batch_size = offline, bf16, int(batch_size)
        self.causal = not offline
        self.weights_digest = ""  # set by the registration that loaded the weights
        self._frames: deque[np.ndarray] = deque(maxlen=self.window)

    @property
    def fingerprint(self) -> str:
        """Name, weight-file hash and precision: a result of other weights or another precision under the
        same name is not reused."""
        digest = f"@sha256:{self.weights_digest}" if self.weights_digest else ""
        return f"{self.name}{digest}{'+bf16' if self.bf16 else ''}"

    @property
    def runs_fk(self) -> bool:
        return hasattr(self.model, "set_fk_offsets")

    def set_fk_skeleton(self, offsets: np.ndarray) -> None:
        if not self.runs_fk:
            super().set_fk_skeleton(offsets)
        self.model.set_fk_offsets(offsets)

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
            for b, p in zip(group, poses, strict=True):
                out[b : b + W] = p  # a later (end-aligned) window overwrites the overlap
        return out
