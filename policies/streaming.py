"""Streaming AvatarJLM: per-frame work done once per frame, window work only for the output frame.

Stage 1, the tokens and their spatial embedding (and, for configurations with
``temporal_after_first_spatial``, the first spatial layer) depend on one frame only: :class:`JLMTracker`
computes them when the frame arrives and keeps the last ``window`` of them. Each output then runs the rest of
the encoder on the cached window, the last temporal layer and the regressor for the output frame only.
``predict`` does the same work batched: the per-frame part once over the whole sequence, then batches of
windows gathered from it; its numbers equal ``act`` frame by frame (a test).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from policies.base import ModelTracker, autocast, check_observation, check_signals
from policies.jlm import AvatarJLM


class JLMTracker(ModelTracker):
    """Causal sliding-window AvatarJLM tracker with a per-frame cache (window: the model's own unless given,
    41 for ``paper``, 21 for ``small``; growing windows at the start as the released evaluation does). Keyword
    arguments as :class:`~policies.base.ModelTracker` (``bf16=True`` runs the encoder under bf16 autocast)."""

    def __init__(self, model: AvatarJLM, window: int | None = None, name: str = "jlm", start: str = "grow",
                 bf16: bool = False, batch_size: int = 32, frame_chunk: int = 512) -> None:  # fmt: skip
        if not isinstance(model, AvatarJLM):
            raise TypeError(f"JLMTracker needs an AvatarJLM model, got {type(model).__name__}")
        window = model.config.window if window is None else window
        if start != "grow":
            raise ValueError("JLMTracker: AvatarJLM takes windows of any length; only start='grow' is supported")
        if window > model.config.max_frames:
            raise ValueError(f"JLMTracker: window {window} exceeds the model's {model.config.max_frames} frames")
        super().__init__(model, window, name=name, start=start, bf16=bf16, batch_size=batch_size)
        self.frame_chunk = int(frame_chunk)
        self._cache: deque[torch.Tensor] = deque(maxlen=self.window)

    def reset(self) -> None:
        self._cache.clear()

    def _frame_tokens(self, signals: torch.Tensor) -> torch.Tensor:
        """(T, 54) -> (T, 45, D) per-frame tokens, in chunks of frames."""
        parts = [self.model.frame_tokens(signals[None, a : a + self.frame_chunk].to(self.device))[0][0]
                 for a in range(0, signals.shape[0], self.frame_chunk)]  # fmt: skip
        return torch.cat(parts)

    def _last_pose(self, windows: torch.Tensor) -> torch.Tensor:
        """(B, w, 45, D) cached tokens -> (B, 132) float32 pose of each window's last frame. With ``bf16``
        only the encoder runs under autocast: the per-frame parts (raw world positions in, the pose out)
        stay in fp32, where bf16's 8-bit mantissa would cost millimetres for little time."""
        with autocast(self.device, self.bf16):
            features = self.model.encode(windows, last_only=True)
        return self.model.regress(features.float())[:, -1].float().cpu()

    def prime(self, history: np.ndarray) -> None:
        s = torch.from_numpy(check_signals(history)[-self.window :])
        with torch.inference_mode():
            self._cache.extend(self._frame_tokens(s))

    def act(self, observation: np.ndarray) -> np.ndarray:
        obs = torch.from_numpy(check_observation(observation))
        with torch.inference_mode():
            self._cache.append(self._frame_tokens(obs[None])[0])
            return self._last_pose(torch.stack(tuple(self._cache))[None])[0].numpy()

    def predict(self, signals: np.ndarray) -> np.ndarray:
        s = torch.from_numpy(check_signals(signals))
        T, W = s.shape[0], self.window
        out = np.empty((T, 132), dtype=np.float32)
        with torch.inference_mode():
            tokens = self._frame_tokens(s)
            for t in range(min(W - 1, T)):  # growing windows at the start
                out[t] = self._last_pose(tokens[None, : t + 1])[0].numpy()
            if T >= W:
                full = tokens.unfold(0, W, 1).permute(0, 3, 1, 2)  # (T-W+1, W, 45, D), a view
                for a in range(0, full.shape[0], self.batch_size):
                    chunk = full[a : a + self.batch_size].contiguous()
                    out[a + W - 1 : a + W - 1 + chunk.shape[0]] = self._last_pose(chunk).numpy()
        return out
