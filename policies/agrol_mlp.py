"""AGRoL-MLP (CVPR 2023) as released: the pure-MLP baseline of AGRoL (no diffusion).

Linear(54 -> 512); 12 blocks of [x += SiLU(1x1 Conv1d over the frames of LN(x)); x += SiLU(Linear(LN(x)))];
Linear(512 -> 132) on every frame. The "temporal 1x1 conv" treats the frames as channels, i.e. a learned
dense frame-mixing matrix, so the window length is fixed (196). About 3.7 M parameters; parameter names as
released (``input_fc``, ``motion_mlp.mlps.N.{fc0,fc1,norm0,norm1}``, ``output_fc``).

AGRoL evaluates offline (196-frame windows, every frame kept): ``ModelTracker(..., offline=True)``. The
default tracker is causal: a sliding window of the last 196 frames, its last frame kept, the start padded
with the first frame (``window_start = "pad"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from jlm_env.signals import SIGNAL_DIM
from policies.base import full_precision
from policies.losses import agrol_loss
from policies.registration import LearnedTracker


@dataclass
class AgrolMLPConfig:
    input_dim: int = SIGNAL_DIM
    latent_dim: int = 512
    num_layers: int = 12
    window: int = 196  # fixed: the frame-mixing convolutions have this many channels
    output_dim: int = 132


class MLPBlock(nn.Module):
    """x += SiLU(frame mixing(LN(x))); x += SiLU(Linear(LN(x))), on frame-major (F, B, D) tensors, where the
    frame mixing (the released 1x1 ``Conv1d`` over frames) is one matrix product with no copies."""

    def __init__(self, dim: int, frames: int) -> None:
        super().__init__()
        self.fc0 = nn.Conv1d(frames, frames, 1)  # frames as channels: mixes the frames of the window
        self.fc1 = nn.Linear(dim, dim)
        self.norm0 = nn.LayerNorm(dim)
        self.norm1 = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        """(F, B, D) -> (F, B, D), or (1, B, D) for the last frame only (``last_only``)."""
        x = (x[-1:] if last_only else x) + F.silu(self.mix(self.norm0(x), last_only))
        return x + F.silu(self.fc1(self.norm1(x)))

    def mix(self, h: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        """``fc0`` on frame-major (F, B, D): the same numbers as the Conv1d on (B, F, D), optionally only its
        last output frame."""
        w, b = self.fc0.weight[..., 0], self.fc0.bias
        if last_only:
            w, b = w[-1:], b[-1:]
        F_, B, D = h.shape
        return torch.addmm(b[:, None], w, h.reshape(F_, B * D)).reshape(w.shape[0], B, D)


class BaseMLP(nn.Module):
    def __init__(self, dim: int, frames: int, num_layers: int) -> None:
        super().__init__()
        self.mlps = nn.Sequential(*(MLPBlock(dim, frames) for _ in range(num_layers)))

    def forward(self, x: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        """(B, F, D) -> (B, F, D) (or (B, 1, D) with ``last_only``); frame-major inside."""
        x = x.transpose(0, 1).contiguous()
        for i, block in enumerate(self.mlps):
            x = block(x, last_only=last_only and i == len(self.mlps) - 1)
        return x.transpose(0, 1)


class AgrolMLP(nn.Module):
    """(B, 196, 54) -> {"pose": (B, 196, 132)}: every frame of the window; with ``last_only=True`` (what the
    causal tracker asks for) (B, 1, 132): the last block and the output layer for the last frame only."""

    output_frames = "all"
    supports_last_only = True
    config_class = AgrolMLPConfig
    window_start = "pad"

    def __init__(self, config: AgrolMLPConfig) -> None:
        super().__init__()
        self.config = c = config
        self.input_fc = nn.Linear(c.input_dim, c.latent_dim)
        self.motion_mlp = BaseMLP(c.latent_dim, c.window, c.num_layers)
        self.output_fc = nn.Linear(c.latent_dim, c.output_dim)

    def forward(self, x: torch.Tensor, last_only: bool = False) -> dict[str, torch.Tensor]:
        c = self.config
        if x.dim() != 3 or x.shape[1:] != (c.window, c.input_dim):
            raise ValueError(
                f"AGRoL-MLP: expected input (B, {c.window}, {c.input_dim}) (a fixed window), "
                f"got {tuple(x.shape)}"
            )
        with full_precision(x):
            h = self.input_fc(x.float())
        h = self.motion_mlp(h, last_only=last_only)  # bf16 under an autocast
        with full_precision(h):
            return {"pose": self.output_fc(h.float())}


REGISTRATION = LearnedTracker(
    name="agrol-mlp",
    summary="AGRoL-MLP (CVPR 2023): the MLP baseline, 196-frame windows",
    demo_rank=2,
    model=AgrolMLP,
    loss=agrol_loss,
)
