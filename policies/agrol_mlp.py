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


@dataclass
class AgrolMLPConfig:
    input_dim: int = SIGNAL_DIM
    latent_dim: int = 512
    num_layers: int = 12
    window: int = 196  # fixed: the frame-mixing convolutions have this many channels
    output_dim: int = 132


class MLPBlock(nn.Module):
    """x += SiLU(frame mixing(LN(x))); x += SiLU(Linear(LN(x)))."""

    def __init__(self, dim: int, frames: int) -> None:
        super().__init__()
        self.fc0 = nn.Conv1d(frames, frames, 1)  # frames as channels: mixes the frames of the window
        self.fc1 = nn.Linear(dim, dim)
        self.norm0 = nn.LayerNorm(dim)
        self.norm1 = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + F.silu(self.fc0(self.norm0(x)))
        return x + F.silu(self.fc1(self.norm1(x)))


class BaseMLP(nn.Module):
    def __init__(self, dim: int, frames: int, num_layers: int) -> None:
        super().__init__()
        self.mlps = nn.Sequential(*(MLPBlock(dim, frames) for _ in range(num_layers)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlps(x)


class AgrolMLP(nn.Module):
    """(B, 196, 54) -> {"pose": (B, 196, 132)}: every frame of the window."""

    output_frames = "all"
    config_class = AgrolMLPConfig
    tracker_name = "agrol-mlp"
    window_start = "pad"

    def __init__(self, config: AgrolMLPConfig) -> None:
        super().__init__()
        self.config = c = config
        self.input_fc = nn.Linear(c.input_dim, c.latent_dim)
        self.motion_mlp = BaseMLP(c.latent_dim, c.window, c.num_layers)
        self.output_fc = nn.Linear(c.latent_dim, c.output_dim)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        c = self.config
        if x.dim() != 3 or x.shape[1:] != (c.window, c.input_dim):
            raise ValueError(f"AGRoL-MLP: expected input (B, {c.window}, {c.input_dim}) (a fixed window), "
                             f"got {tuple(x.shape)}")  # fmt: skip
        with full_precision(x):
            h = self.input_fc(x.float())
        h = self.motion_mlp(h)  # bf16 under an autocast
        with full_precision(h):
            return {"pose": self.output_fc(h.float())}
