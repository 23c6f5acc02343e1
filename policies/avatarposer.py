"""AvatarPoser (ECCV 2022) as released: a transformer encoder over the window, decoded at its last frame.

Linear(54 -> 256); 3 post-norm encoder layers (d 256, 8 heads, feed-forward 2048, dropout 0.1, no positional
encoding); the last frame's feature feeds ``stabilizer`` (root orientation 6D) and
``joint_rotation_decoder`` (21 local 6D). About 4.1 M parameters, parameter names as released
(docs/conventions.md section 9). Under a bf16 autocast only the encoder runs in bf16. The paper's IK
refinement is not in the released code and not here.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from jlm_env.signals import SIGNAL_DIM
from policies.base import full_precision
from policies.layers import encoder_layer_forward
from policies.losses import avatarposer_loss
from policies.registration import LearnedTracker


@dataclass
class AvatarPoserConfig:
    input_dim: int = SIGNAL_DIM
    embed_dim: int = 256
    num_layers: int = 3
    nhead: int = 8
    ff_dim: int = 2048
    dropout: float = 0.1
    head_hidden: int = 256
    window: int = 41  # the AvatarJLM protocol's causal window (the released AvatarPoser trained on 40)


class AvatarPoser(nn.Module):
    """(B, W, 54) -> {"pose": (B, 132)} for the last frame of each window."""

    output_frames = "last"
    config_class = AvatarPoserConfig

    def __init__(self, config: AvatarPoserConfig) -> None:
        super().__init__()
        self.config = c = config
        self.linear_embedding = nn.Linear(c.input_dim, c.embed_dim)
        layer = nn.TransformerEncoderLayer(c.embed_dim, c.nhead, c.ff_dim, c.dropout, batch_first=True)
        self.transformer_encoder = nn.TransformerEncoder(layer, c.num_layers, enable_nested_tensor=False)
        self.stabilizer = nn.Sequential(
            nn.Linear(c.embed_dim, c.head_hidden), nn.ReLU(), nn.Linear(c.head_hidden, 6)
        )
        self.joint_rotation_decoder = nn.Sequential(
            nn.Linear(c.embed_dim, c.head_hidden), nn.ReLU(), nn.Linear(c.head_hidden, 126)
        )

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        if x.dim() != 3 or x.shape[-1] != self.config.input_dim:
            raise ValueError(
                f"AvatarPoser: expected input (B, W, {self.config.input_dim}), got {tuple(x.shape)}"
            )
        with full_precision(x):
            h = self.linear_embedding(x.float())
        h = self.encode_last(h)  # bf16 under an autocast
        with full_precision(h):
            h = h.float()
            return {"pose": torch.cat([self.stabilizer(h), self.joint_rotation_decoder(h)], dim=-1)}

    def encode_last(self, h: torch.Tensor) -> torch.Tensor:
        """(B, W, D) embedded window -> (B, D) encoder output at its last frame. Outside training the last
        layer computes that one position only (the same numbers, about a fifth less work); training runs the
        stock layers so that dropout draws stay those of ``nn.TransformerEncoder``."""
        if self.training:
            return self.transformer_encoder(h)[:, -1]
        layers = self.transformer_encoder.layers
        for layer in layers[:-1]:
            h = layer(h)
        return encoder_layer_forward(layers[-1], h, last_only=True)[:, 0]


REGISTRATION = LearnedTracker(
    name="avatarposer",
    summary="AvatarPoser (ECCV 2022): transformer over the window",
    demo_rank=1,
    model=AvatarPoser,
    loss=avatarposer_loss,
)
