"""AvatarJLM (Zheng et al., ICCV 2023): joint-relation modelling for full-body tracking, in one file.

Read top to bottom:
1. the input: the 54 sparse numbers laid out as AvatarJLM's 396 (non-tracked joints = 0.01);
2. stage 1, per frame: a static embedding Linear(396 -> E) and a regressor to an initial pose, FK without
   translation -> head-relative joint positions, local 6D -> global 6D along the tree, the tracked head and
   hands replaced by the input's;
3. tokens, per frame: 22 position + 22 rotation tokens and 1 input token (the detached static embedding, the
   "EIF"), 45 in all, plus learned spatial and temporal embeddings;
4. stage 2, per window: alternating post-norm spatial (the 45 tokens of a frame) and temporal (the frames
   of a token) transformer layers, the input token reset to its embedded value after every layer;
5. the head: flatten 45 tokens -> Linear -> GroupNorm -> LeakyReLU -> Linear(132) per frame;
6. streaming (:class:`JLMTracker`): parts 1-3 once per arriving frame, cached for the last ``window``
   frames; each output runs the rest of the encoder on the cached window and the head for the output frame
   only. ``predict`` does the same work batched, with the same numbers as ``act`` frame by frame (a test);
   ``act_batch`` steps several streams sharing the model at once (a live server's sessions). With
   ``temporal_band`` (causal banded attention, :func:`band_bias`) nothing depends on a frame's place in a
   window, so every layer of a frame runs once, when it arrives (:meth:`AvatarJLM.encode_banded`), and the
   cache is each temporal layer's keys and values of the last k - 1 frames;
7. the registration: configurations, loss, tracker and shipped weights, read by training and evaluation.

Configurations (:data:`CONFIGS`, named in the registration): ``paper`` is the released network exactly
(parameter names and shapes of the released checkpoints, ``{"params": state_dict}`` loads with no missing or
unexpected keys; the released 6D conversions); ``small`` is a CPU-real-time size. Parts 1-3 depend on one
frame only, so the streaming tracker computes them once per frame; ``small`` also moves the temporal
embedding after the first spatial layer so that this layer is per-frame work too (cached); ``paper`` adds
both embeddings before the first layer, as released. ``small`` also starts both pose regressors at the rest
pose (:func:`rest_pose_init`); ``paper`` keeps PyTorch's default initialisation.

Under a bf16 autocast only the encoder (step 4) runs in bf16; the per-frame parts and the head stay fp32.

Output of ``forward`` (the contract of ``policies.registration``): ``pose`` (B, W, 132), ``stage1_pose``
(B, W, 132), ``stage1_positions`` (B, W, 22, 3).
"""

from __future__ import annotations

import contextlib
import copy
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from jlm_env.pose import POSE_DIM
from jlm_env.rotations import Y_UP_TO_Z_UP
from jlm_env.signals import SIGNAL_DIM, sparse_signal
from jlm_env.skeleton import HEAD, NUM_JOINTS, PARENTS, TRACKED, Skeleton, forward_kinematics
from jlm_env.trackers import check_observation, check_signals
from policies import geometry
from policies.base import ModelTracker, autocast, bf16_weight_twin, full_precision
from policies.layers import encoder_layer_cached, encoder_layer_forward
from policies.losses import JLMLossWeights, Targets, jlm_loss
from policies.registration import LearnedTracker

NUM_TOKENS = 2 * NUM_JOINTS + 1  # 45: positions, rotations, input token (last)


@dataclass
class AvatarJLMConfig:
    input_dim: int = NUM_JOINTS * 18  # 396, AvatarJLM's per-frame input
    static_dim: int = 1024  # stage-1 static embedding E
    regressor_dim: int = 1024  # stage-1 regressor hidden width
    token_dim: int = 512  # width of the 45 tokens
    nhead: int = 8
    ff_dim: int = 2048
    dropout: float = 0.1
    num_blocks: int = 6  # repetitions of [spatial layer, temporal layer]
    head_dim: int = 1024  # hidden width of the final regressor
    groups: int = 8  # GroupNorm groups of the final regressor
    max_frames: int = 200  # length of the temporal embedding
    window: int = 41  # inference window (frames)
    body: str = "male"  # FK skeleton: the references' male, zero-betas body
    rot6d: str = "raw"  # "raw": the released [c1, c2, c1 x c2] paths; "gram_schmidt": proper rotations
    fill: float = 0.01  # value of the non-tracked joints in the 396 input and of masked tokens
    replace_tracked: bool = True  # stage 1: tracked positions/rotations replaced by the input's
    temporal_after_first_spatial: bool = False  # True: the first spatial layer is per-frame (cacheable)
    rest_pose_init: bool = False  # True: both pose regressors start near the rest pose (see rest_pose_init)
    # 0: the temporal layers attend over the whole window (released). k > 0: causal banded attention, each
    # frame to itself and its k - 1 predecessors, with a learned logit bias per layer, head and offset in
    # place of the temporal embedding (ours; see band_bias): then every layer of a frame is computed once,
    # when it arrives, and ``window`` is only the training crop's length.
    temporal_band: int = 0
    # Training loss options (ours; 0 = off, the released loss): weights of the global-rotation and the
    # rotation-continuity terms (policies.losses.JLMLossWeights.global_rotation / rotation_continuity).
    loss_global_rotation: float = 0.0
    loss_rotation_continuity: float = 0.0


CONFIGS: dict[str, AvatarJLMConfig] = {
    "paper": AvatarJLMConfig(),
    # small: within 5 ms per streamed frame on one CPU core (``python -m bench trackers``): 32-wide tokens,
    # two blocks, a 21-frame (0.35 s at 60 fps) window, the first spatial layer cached per frame.
    "small": AvatarJLMConfig(
        static_dim=256,
        regressor_dim=256,
        token_dim=32,
        nhead=2,
        ff_dim=64,
        num_blocks=2,
        head_dim=256,
        window=21,
        body="neutral",
        rot6d="gram_schmidt",
        temporal_after_first_spatial=True,
        rest_pose_init=True,
    ),
}


# ----------------------------------------------------------------------------------------- the input


def expand_signal(x: torch.Tensor, fill: float = 0.01) -> torch.Tensor:
    """(..., 54) -> (..., 22, 18): per joint [rot6, rotvel6, pos3, vel3], tracked joints (15, 20, 21) from the
    input and every other joint ``fill`` (``jlm_env.signals.expand_to_full`` in torch)."""
    lead = x.shape[:-1]
    rot, rot_vel = x[..., 0:18].reshape(lead + (3, 6)), x[..., 18:36].reshape(lead + (3, 6))
    pos, vel = x[..., 36:45].reshape(lead + (3, 3)), x[..., 45:54].reshape(lead + (3, 3))
    full = x.new_full(lead + (NUM_JOINTS, 18), fill)
    full[..., list(TRACKED), :] = torch.cat([rot, rot_vel, pos, vel], dim=-1)
    return full


# ------------------------------------------------------------------------------------ 6D conversions


def released_fk_rotation(d6: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """The rotation the released FK applies for a raw 6D: ``[c1, c2, c1 x c2]`` -> quaternion by
    torchgeometry's four-case rule -> axis-angle -> SMPL Rodrigues, i.e. the matrix of the normalised
    quaternion. (The square root is clamped where the released code would give NaN.)"""
    R = geometry.rot6d_to_matrix_raw(d6)
    r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    t0 = 1 + r[0][0] - r[1][1] - r[2][2]
    t1 = 1 - r[0][0] + r[1][1] - r[2][2]
    t2 = 1 - r[0][0] - r[1][1] + r[2][2]
    t3 = 1 + r[0][0] + r[1][1] + r[2][2]
    q0 = torch.stack([r[2][1] - r[1][2], t0, r[1][0] + r[0][1], r[0][2] + r[2][0]], -1)
    q1 = torch.stack([r[0][2] - r[2][0], r[1][0] + r[0][1], t1, r[2][1] + r[1][2]], -1)
    q2 = torch.stack([r[1][0] - r[0][1], r[0][2] + r[2][0], r[2][1] + r[1][2], t2], -1)
    q3 = torch.stack([t3, r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]], -1)
    low_z = (r[2][2] < eps)[..., None]
    x_gt_y = (r[0][0] > r[1][1])[..., None]
    x_lt_neg_y = (r[0][0] < -r[1][1])[..., None]
    q = torch.where(low_z, torch.where(x_gt_y, q0, q1), torch.where(x_lt_neg_y, q2, q3))
    t = torch.where(
        low_z,
        torch.where(x_gt_y, t0[..., None], t1[..., None]),
        torch.where(x_lt_neg_y, t2[..., None], t3[..., None]),
    )
    q = 0.5 * q / t.clamp_min(1e-12).sqrt()
    return geometry.quat_to_matrix(F.normalize(q, dim=-1))


def global_rotations(local: torch.Tensor) -> torch.Tensor:
    """(..., 22, 3, 3) local -> global matrices along the kinematic tree."""
    glob = [local[..., 0, :, :]]
    for j in range(1, NUM_JOINTS):
        glob.append(glob[PARENTS[j]] @ local[..., j, :, :])
    return torch.stack(glob, dim=-3)


# ------------------------------------------------------------------------------------------ stage 1


class JointRegressor(nn.Module):
    """Stage-1 regressor: static embedding -> initial pose (132). (Released name: ``joint_regressor``.)"""

    def __init__(self, c: AvatarJLMConfig) -> None:
        super().__init__()
        self.regressor = nn.Sequential(
            nn.Linear(c.static_dim, c.regressor_dim), nn.LeakyReLU(0.1), nn.Linear(c.regressor_dim, POSE_DIM)
        )

    def forward(self, static: torch.Tensor) -> torch.Tensor:
        return self.regressor(static)


# ------------------------------------------------------------------------------------------ stage 2


def encoder_layer(c: AvatarJLMConfig) -> nn.TransformerEncoder:
    """One post-norm transformer layer (wrapped as the released ``TransformerEncoder(num_layers=1)``)."""
    layer = nn.TransformerEncoderLayer(c.token_dim, c.nhead, c.ff_dim, c.dropout, batch_first=True)
    return nn.TransformerEncoder(layer, 1, enable_nested_tensor=False)


def layer_forward(block: nn.TransformerEncoder, x: torch.Tensor, last_only: bool = False) -> torch.Tensor:
    """The single post-norm layer of ``block`` on (N, L, D) (``policies.layers.encoder_layer_forward``)."""
    return encoder_layer_forward(block.layers[0], x, last_only)


#: Logit bias of a key outside a frame's band: exp(-1e9) is exactly 0 in float32 (and in bf16).
OUTSIDE_BAND = -1e9


def band_bias(bias: torch.Tensor, queries: int, keys: int) -> torch.Tensor:
    """Causal banded attention logits' bias: (H, k) learned per offset -> (1, H, queries, keys), the queries
    being the last ``queries`` of ``keys`` consecutive frames. Query frame t sees key frames t - k + 1 .. t,
    key t - j with ``bias[:, j]``; any other key gets :data:`OUTSIDE_BAND`."""
    k = bias.shape[-1]
    if queries == 1 and keys <= k:  # a streamed frame: key j is keys - 1 - j frames back, all in the band
        return bias[:, :keys].flip(-1)[None, :, None]
    offset = torch.arange(keys - queries, keys, device=bias.device)[:, None] - torch.arange(
        keys, device=bias.device
    )
    inside = (offset >= 0) & (offset < k)
    return torch.where(inside, bias[:, offset.clamp(0, k - 1)], OUTSIDE_BAND)[None]


class AlternatingEncoder(nn.Module):
    """``num_blocks`` x [spatial layer over the 45 tokens of a frame, temporal layer over the frames of a
    token]; the input token (last) is reset to its embedded value after every layer. Since the temporal
    layer's output for the input token is discarded by that reset, only the 44 joint tokens go through it.
    (Released name: ``motion_net.transformer`` with ``STB`` / ``TTB``.)"""

    def __init__(self, c: AvatarJLMConfig) -> None:
        super().__init__()
        self.STB = nn.ModuleList(encoder_layer(c) for _ in range(c.num_blocks))
        self.TTB = nn.ModuleList(encoder_layer(c) for _ in range(c.num_blocks))

    def spatial(self, i: int, x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """(B, W, 45, D) -> same, spatial layer i, then the input-token reset to ``ref`` (B, W, D)."""
        B, W, N, D = x.shape
        y = layer_forward(self.STB[i], x.reshape(B * W, N, D)).reshape(B, W, N, D)
        return torch.cat([y[:, :, :-1], ref[:, :, None]], dim=2)

    def temporal(
        self,
        i: int,
        x: torch.Tensor,
        ref: torch.Tensor,
        last_only: bool = False,
        key_bias: torch.Tensor | None = None,
        queries: int = 0,
    ) -> torch.Tensor:
        """(B, W, 45, D) -> (B, W, 45, D), or (B, q, 45, D) for the last ``queries`` frames only (1 with
        ``last_only``); ``key_bias`` (1, 1 or H, 1 or q, W) is added to the attention logits: it hides frames
        or biases them (``policies.layers.encoder_layer_forward``)."""
        B, W, N, D = x.shape
        seq = x[:, :, :-1].permute(0, 2, 1, 3).reshape(B * (N - 1), W, D)
        y = encoder_layer_forward(self.TTB[i].layers[0], seq, last_only, key_bias, queries)
        y = y.reshape(B, N - 1, -1, D).permute(0, 2, 1, 3)
        return torch.cat([y, ref[:, -y.shape[1] :, None]], dim=2)

    def temporal_cached(
        self, i: int, x: torch.Tensor, past: torch.Tensor | None, key_bias: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Temporal layer i for the newest n frames, the keys and values of the frames before them cached
        (``policies.layers.encoder_layer_cached``): (B, n, 45, D) and ``past`` (m, 2, B * 44, D) or None
        -> (B, n, 45, D), the input token reset to x's, and the keys and values (m + n, 2, B * 44, D)."""
        B, n, N, D = x.shape
        seq = x[:, :, :-1].permute(1, 0, 2, 3).reshape(n, B * (N - 1), D)  # time-major
        y, kv = encoder_layer_cached(self.TTB[i].layers[0], seq, past, key_bias)
        y = y.reshape(n, B, N - 1, D).permute(1, 0, 2, 3)
        return torch.cat([y, x[:, :, -1:]], dim=2), kv


class MotionNet(nn.Module):
    """Token embeddings, the alternating encoder and the per-frame pose head. (Released: ``motion_net``.)"""

    def __init__(self, c: AvatarJLMConfig) -> None:
        super().__init__()
        if c.temporal_band > 0:  # relative positions (band_bias), nothing tied to a place in the window
            self.temporal_bias = nn.Parameter(torch.zeros(c.num_blocks, c.nhead, c.temporal_band))
        else:
            self.temp_embed = nn.Parameter(torch.zeros(1, c.max_frames, 1, c.token_dim))
            nn.init.trunc_normal_(self.temp_embed, std=0.02, a=-2.0, b=2.0)
        self.joint_position_embed = nn.Parameter(torch.zeros(1, 1, NUM_TOKENS, c.token_dim))
        nn.init.trunc_normal_(self.joint_position_embed, std=0.02, a=-2.0, b=2.0)
        self.transformer = AlternatingEncoder(c)
        self.param_regressor = nn.Sequential(
            nn.Linear(NUM_TOKENS * c.token_dim, c.head_dim),
            nn.GroupNorm(c.groups, c.head_dim),
            nn.LeakyReLU(0.1),
            nn.Linear(c.head_dim, POSE_DIM),
        )


def rest_pose_init(layer: nn.Linear, weight_scale: float = 0.1) -> None:
    """Make a pose regressor's last layer start near the rest pose: bias = every local rotation at identity
    and the root upright (``Y_UP_TO_Z_UP``), weights scaled down. Not in the released code (``paper`` keeps
    PyTorch's default initialisation): with AvatarJLM's loss weights, positions and velocities outweigh
    rotations about 25:1, and a small model trained from random 6D outputs settles in 180-degree twists of
    Spine2/Spine3 and the collars that forward kinematics cannot see (positions fine, rotations wrong)."""
    rest = torch.eye(3).expand(NUM_JOINTS, 3, 3).clone()
    rest[0] = torch.as_tensor(Y_UP_TO_Z_UP, dtype=torch.float32)
    with torch.no_grad():
        layer.weight.mul_(weight_scale)
        layer.bias.copy_(geometry.matrix_to_rot6d(rest).reshape(-1))


# ---------------------------------------------------------------------------------------- the model


class AvatarJLM(nn.Module):
    """(B, W, 54) sparse signals -> poses of every frame of the window (``output_frames = "all"``)."""

    output_frames = "all"
    config_class = AvatarJLMConfig

    def __init__(self, config: AvatarJLMConfig) -> None:
        super().__init__()
        if config.rot6d not in ("raw", "gram_schmidt"):
            raise ValueError(f"AvatarJLMConfig.rot6d must be 'raw' or 'gram_schmidt', got {config.rot6d!r}")
        self.config = c = config
        # stage 1 (per frame)
        self.linear_embedding_static = nn.Linear(c.input_dim, c.static_dim)
        self.joint_regressor = JointRegressor(c)
        # tokens (per frame)
        self.position_embedding = nn.Linear(3, c.token_dim)
        self.rotation_embedding = nn.Linear(6, c.token_dim)
        self.input_token_embedding = nn.Linear(c.static_dim, c.token_dim)
        # stage 2 (per window) and the head
        self.motion_net = MotionNet(c)
        offsets = torch.tensor(Skeleton.smpl(c.body).offsets, dtype=torch.float32)
        self.register_buffer("offsets", offsets, persistent=False)  # not in the released state dict
        if c.rest_pose_init:
            rest_pose_init(self.joint_regressor.regressor[-1])
            rest_pose_init(self.motion_net.param_regressor[-1])

    @property
    def context_frames(self) -> int:
        """How many frames a streamed output sees: the window, or with ``temporal_band`` the banded layers'
        receptive field (num_blocks x (k - 1) + 1; ``window`` is then only the training crop)."""
        c = self.config
        return c.num_blocks * (c.temporal_band - 1) + 1 if c.temporal_band > 0 else c.window

    def set_fk_offsets(self, offsets: np.ndarray) -> None:
        """Run stage 1's FK on these (22, 3) rest offsets (a body model's skeleton, as the released model
        uses the body model it is given) instead of the configured table body."""
        offsets = torch.as_tensor(np.asarray(offsets, dtype=np.float32))
        if offsets.shape != (NUM_JOINTS, 3) or not torch.isfinite(offsets).all():
            raise ValueError(f"AvatarJLM: FK offsets must be finite (22, 3), got {tuple(offsets.shape)}")
        self.offsets.copy_(offsets.to(self.offsets.device))

    # ---- stage 1 and tokens: one frame at a time

    def stage1(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, T, 54) -> static embedding (B, T, E), initial pose (B, T, 132), head-relative joint positions
        (B, T, 22, 3) and global 6D rotations (B, T, 22, 6), tracked joints replaced by the input's."""
        c = self.config
        B, T, _ = x.shape
        static = self.linear_embedding_static(expand_signal(x, c.fill).reshape(B, T, -1))
        pose = self.joint_regressor(static)
        d6 = pose.reshape(B, T, NUM_JOINTS, 6)
        if c.rot6d == "raw":  # as released: FK through axis-angle, global rotations from raw matrices
            positions, _ = geometry.forward_kinematics(released_fk_rotation(d6), None, self.offsets)
            glob = global_rotations(geometry.rot6d_to_matrix_raw(d6))
        else:
            positions, glob = geometry.forward_kinematics(geometry.rot6d_to_matrix(d6), None, self.offsets)
        positions = positions - positions[:, :, HEAD : HEAD + 1]
        rotations = geometry.matrix_to_rot6d(glob)
        if c.replace_tracked:
            tracked_pos = x[..., 36:45].reshape(B, T, 3, 3)
            positions = positions.clone()
            rotations = rotations.clone()
            positions[:, :, list(TRACKED)] = (tracked_pos - tracked_pos[:, :, :1]).to(positions.dtype)
            rotations[:, :, list(TRACKED)] = x[..., 0:18].reshape(B, T, 3, 6).to(rotations.dtype)
        return {"static": static, "pose": pose, "positions": positions, "rotations": rotations}

    def frame_tokens(
        self, x: torch.Tensor, token_mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Everything that depends on one frame only: (B, T, 54) -> tokens (B, T, 45, D) with the spatial
        embedding added (and, for ``temporal_after_first_spatial``, the first spatial layer applied), and
        the stage-1 outputs.

        ``token_mask``: masked training, bool (B, T, 44) over the position and rotation tokens or (B, T, 22)
        over joints (both tokens of a joint); masked tokens are set to ``fill`` before the embeddings."""
        s1 = self.stage1(x)
        tokens = torch.cat(
            [
                self.position_embedding(s1["positions"]),
                self.rotation_embedding(s1["rotations"]),
                self.input_token_embedding(s1["static"].detach())[:, :, None],
            ],
            dim=2,
        )
        if token_mask is not None:
            mask = (
                torch.cat([token_mask, token_mask], -1) if token_mask.shape[-1] == NUM_JOINTS else token_mask
            )
            if mask.shape != tokens.shape[:2] + (NUM_TOKENS - 1,):
                raise ValueError(
                    f"token_mask: expected (B, T, 22) or (B, T, 44), got {tuple(token_mask.shape)}"
                )
            mask = torch.cat([mask, mask.new_zeros(mask.shape[:2] + (1,))], -1)[..., None]
            tokens = torch.where(mask, torch.full_like(tokens, self.config.fill), tokens)
        tokens = tokens + self.motion_net.joint_position_embed
        if self.config.temporal_after_first_spatial:
            tokens = self.motion_net.transformer.spatial(0, tokens, tokens[:, :, -1].detach())
        return tokens, s1

    # ---- stage 2: one window at a time

    def encode(self, tokens: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        """(B, W, 45, D) frame tokens of a window -> (B, W, 45, D) features, or (B, 1, 45, D) of the last
        frame (the streaming case: the last temporal layer is then evaluated for the last frame only)."""
        c, enc = self.config, self.motion_net.transformer
        W = tokens.shape[1]
        if c.temporal_band > 0:
            features = self.encode_banded(tokens)[0]
            return features[:, -1:] if last_only else features
        if W > c.max_frames:
            raise ValueError(
                f"AvatarJLM: window of {W} frames exceeds the temporal embedding ({c.max_frames})"
            )
        x = tokens + self.motion_net.temp_embed[:, :W]
        ref = x[:, :, -1].detach()  # the input token's embedded value (reset after every layer)
        for i in range(c.num_blocks):
            if i > 0 or not c.temporal_after_first_spatial:
                x = enc.spatial(i, x, ref)
            x = enc.temporal(i, x, ref, last_only=last_only and i == c.num_blocks - 1)
        return x

    def encode_banded(
        self,
        tokens: torch.Tensor,
        past: Sequence[torch.Tensor] | None = None,
        filled: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """``temporal_band`` configurations: (B, n, 45, D) tokens of n consecutive frames -> their features
        (B, n, 45, D), and each temporal layer's keys and values (``num_blocks`` x (m + n, 2, B * 44, D),
        time-major): those of the last m <= k - 1 frames of ``past``, then these frames'. ``past``: the
        frames before them, as that output of an earlier call (any number of frames; the last k - 1 are
        used), or None at a sequence's start. Training (the whole window, no past), streaming (one frame and
        its past: nothing of the past is computed again) and ``predict`` (chunks of a clip) are this one
        computation. ``filled`` (B,) int64: how many of the last k - 1 frames of ``past`` are each stream's
        own; the frames before them are padding, hidden from the attention, so that streams whose pasts
        differ in length run as one batch of one shape (a live server's sessions: ``JLMTracker``)."""
        c, enc = self.config, self.motion_net.transformer
        n, k = tokens.shape[1], c.temporal_band
        x, cache, padding = tokens, [], None
        for i in range(c.num_blocks):
            if i > 0 or not c.temporal_after_first_spatial:
                x = enc.spatial(i, x, x[:, :, -1])
            before = past[i][-(k - 1) :] if past is not None and k > 1 else None
            m = 0 if before is None else before.shape[0]
            bias = band_bias(self.motion_net.temporal_bias[i], n, m + n)
            if filled is not None and m:
                if padding is None:  # (B * 44, 1, 1, m + n): a stream's key is its own, or padding
                    own = torch.arange(m + n, device=x.device) >= m - filled.to(x.device)[:, None]
                    padding = own.repeat_interleave(NUM_TOKENS - 1, 0)[:, None, None]
                bias = torch.where(padding, bias, OUTSIDE_BAND)
            x, kv = enc.temporal_cached(i, x, before, bias)
            cache.append(kv)
        return x, cache

    def regress(self, features: torch.Tensor) -> torch.Tensor:
        """(..., 45, D) -> (..., 132) pose of each frame."""
        lead = features.shape[:-2]
        return self.motion_net.param_regressor(
            features.reshape(-1, features.shape[-2] * features.shape[-1])
        ).reshape(lead + (POSE_DIM,))

    def forward(self, x: torch.Tensor, token_mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        if x.dim() != 3 or x.shape[-1] != SIGNAL_DIM:
            raise ValueError(f"AvatarJLM: expected input (B, W, {SIGNAL_DIM}), got {tuple(x.shape)}")
        with full_precision(x):  # per-frame parts in fp32 even under a bf16 autocast (see policies.base)
            tokens, s1 = self.frame_tokens(x.float(), token_mask)
        features = self.encode(tokens)
        with full_precision(x):
            pose = self.regress(features.float())
        return {"pose": pose, "stage1_pose": s1["pose"], "stage1_positions": s1["positions"]}


# ----------------------------------------------------------------------------------------- streaming


def rest_observation(offsets: np.ndarray) -> np.ndarray:
    """The 54-number observation of a body standing still in the rest pose, upright (a warm-up input)."""
    local = np.broadcast_to(np.eye(3), (2, NUM_JOINTS, 3, 3)).copy()
    local[:, 0] = Y_UP_TO_Z_UP
    positions, glob = forward_kinematics(local, np.zeros((2, 3)), offsets)
    return sparse_signal(glob, positions)[-1]


class _Compiled(dict):
    """A tracker's compiled steps, keyed by step and intra-op threads (and model). Copies in this process
    (a server's sessions, ``copy.deepcopy``) share it, so a step compiled once (``jlm-env serve
    --compile`` compiles it at startup) serves every session; a pickled copy (a worker process) starts
    empty, since compiled code does not cross processes."""

    def __deepcopy__(self, memo: dict) -> _Compiled:
        return self

    def __reduce__(self) -> tuple:
        return (_Compiled, ())


#: How a compiled step runs after its compilation: an input its graph does not fit runs eagerly instead
#: of compiling again, mid-stream, for seconds (a server would stall: docs/live.md, "Sessions and load").
#: The tests set "fail_on_recompile", to learn of any such input.
STEADY_STANCE = "eager_on_recompile"


class _SharedStance:
    """Dynamo's stance held while any thread runs a compiled step. The stance is one setting for the whole
    process, and ``torch.compiler.set_stance`` as a context manager restores on exit what it found on
    entry: two threads whose calls overlap (a server's ``--workers``: the compiled graph releases the GIL)
    each entering and leaving it would leave the steady stance set for good whenever the first in is the
    first out. Here the first thread in sets it and the last one out restores what was there before. A
    step's first call, the one that compiles, runs :meth:`apart`: under the steady stance it would not
    compile (another graph of the same function exists, so it counts as a recompile) and would run
    eagerly, marking the step done uncompiled."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._inside = 0
        self._held = contextlib.ExitStack()

    @contextlib.contextmanager
    def __call__(self, stance: str) -> Iterator[None]:
        with self._cond:
            if self._inside == 0:
                self._held.enter_context(torch.compiler.set_stance(stance))
            self._inside += 1
        try:
            yield
        finally:
            with self._cond:
                self._inside -= 1
                if self._inside == 0:
                    self._held.close()
                    self._cond.notify_all()

    @contextlib.contextmanager
    def apart(self) -> Iterator[None]:
        """Wait until no thread holds the stance, and keep every thread out until the block ends."""
        with self._cond:
            self._cond.wait_for(lambda: self._inside == 0)
            yield


_STANCE = _SharedStance()  # process-wide, as the stance it guards


def _frozen_compile(
    fn: Callable, threads: int, cpp_wrapper: bool = False, dynamic: Callable[..., None] | None = None
) -> Callable:
    """``torch.compile(fn)`` with the weights frozen as constants, compiled for ``threads`` intra-op
    threads. Freezing is set as inductor's global setting, not as a ``torch.compile`` option: dynamo reads
    that setting while tracing to keep the parameters as constants, and given as an option it reaches
    inductor only, which then finds none to freeze (the matrix products stay unpacked ``addmm``; jlm:paper
    bf16 ran 4-17 % slower so: docs/speed.md). It is set around the first call only, the one that
    compiles, under a lock: a patch of the global setting from several threads at once (a server's
    workers) could leave it changed for the whole process. Later calls run under :data:`STEADY_STANCE`,
    held by :class:`_SharedStance` for the same reason. ``cpp_wrapper``: the compiled graph is called from
    C++, not Python (a streamed frame of the small model: 0.74 against 0.88 ms). Shapes are static, but
    for what ``dynamic`` marks (``torch._dynamo.mark_dynamic``) on the first call's arguments: one graph
    for any batch size. Steps compiled from one function share dynamo's cache of its code, each graph told
    apart by its guards (sizes, and whether a tensor was made in inference mode), so every caller makes
    its inputs alike."""
    from torch._inductor import config

    compiled = torch.compile(fn, dynamic=False if dynamic is None else None)
    options = {"freezing": True, "cpp.threads": threads, "cpp_wrapper": cpp_wrapper}
    lock, done = threading.Lock(), threading.Event()

    def call(*args: Any, **kwargs: Any) -> Any:
        if done.is_set():
            with _STANCE(STEADY_STANCE):
                return compiled(*args, **kwargs)
        with lock, _STANCE.apart(), config.patch(options):
            if dynamic is not None:
                dynamic(*args, **kwargs)
            out = compiled(*args, **kwargs)
        done.set()
        return out

    return call


def _batch_dims(obs: torch.Tensor, past: list[torch.Tensor], filled: torch.Tensor) -> None:
    """The batched banded step's dynamic sizes: the streams (observations' and ``filled``'s first dimension,
    the pasts' third: 44 tokens per stream)."""
    torch._dynamo.mark_dynamic(obs, 0)
    torch._dynamo.mark_dynamic(filled, 0)
    for kv in past:
        torch._dynamo.mark_dynamic(kv, 2)


class JLMTracker(ModelTracker):
    """Causal sliding-window AvatarJLM tracker with a per-frame cache (window: the model's own unless given,
    41 for ``paper``, 21 for ``small``; growing windows at the start as the released evaluation does; a
    banded model's is its receptive field, ``AvatarJLM.context_frames``, and its cache each temporal
    layer's keys and values). Keyword arguments as :class:`~policies.base.ModelTracker` (``bf16=True``: the
    encoder under bf16 autocast). ``compile=True``: the streaming step runs through ``torch.compile``
    (inductor, the weights frozen as constants). For a banded model that is its whole step (tokens,
    encoder, pose) at every frame, the growing start's pasts padded to the steady length
    (:meth:`_padded_pasts`), for one stream (``act``) and for several (``act_batch``, one graph for any
    number of streams); for a windowed model, the encoder of one stream's full window, its growing start
    eager. Each is compiled on its first call (10 to 50 s; :meth:`warm_up` does them ahead), and copies of
    the tracker share them. ``predict`` stays eager. It needs a C++ compiler; docs/speed.md and
    docs/live.md have what it gains."""

    def __init__(
        self,
        model: AvatarJLM,
        window: int | None = None,
        name: str = "jlm",
        start: str = "grow",
        bf16: bool = False,
        batch_size: int = 32,
        frame_chunk: int = 512,
        compile: bool = False,  # noqa: A002 - torch.compile's own name for it
    ) -> None:
        if not isinstance(model, AvatarJLM):
            raise TypeError(f"JLMTracker needs an AvatarJLM model, got {type(model).__name__}")
        c = model.config
        if c.temporal_band > 0 and window not in (None, model.context_frames):
            raise ValueError(
                f"JLMTracker: a banded model (temporal_band={c.temporal_band}) sees the last "
                f"{model.context_frames} frames; its window cannot be set (got {window})"
            )
        window = model.context_frames if window is None else window
        if start != "grow":
            raise ValueError(
                "JLMTracker: AvatarJLM takes windows of any length; only start='grow' is supported"
            )
        if window > model.config.max_frames:
            raise ValueError(
                f"JLMTracker: window {window} exceeds the model's {model.config.max_frames} frames"
            )
        super().__init__(model, window, name=name, start=start, bf16=bf16, batch_size=batch_size)
        self.frame_chunk = int(frame_chunk)
        self._cache: deque[torch.Tensor] = deque(maxlen=self.window)
        # banded: each temporal layer's keys and values of the last k - 1 frames, (m, 2, 44, D) time-major
        self._past: list[torch.Tensor] | None = None
        # The encoder's weights rounded to bf16 once, not by autocast on every frame (same numbers).
        self._encoder = bf16_weight_twin(self.model, "motion_net.transformer") if bf16 else self.model
        self.compile = bool(compile)
        # (step, intra-op threads, model) -> its torch.compile, made on first use, shared by copies
        self._compiled: _Compiled = _Compiled()

    def _encoder_call(self, steady: bool) -> Callable:
        """A windowed model's ``encode``, compiled for a steady step (one full window) when ``compile`` is
        set (class docstring). The compiled kernels split their loops for the intra-op thread count they
        were compiled at, so each count gets its own (inductor's ``cpp.threads``, part of its cache key:
        code compiled for one thread is not reused on two)."""
        if not (self.compile and steady):
            return self._encoder.encode
        key = ("encode", torch.get_num_threads(), id(self.model))  # by model: see _compiled_step
        if key not in self._compiled:
            self._compiled[key] = _frozen_compile(self._encoder.encode, key[1])
        return self._compiled[key]

    def reset(self) -> None:
        self._cache.clear()
        self._past = None

    @property
    def banded(self) -> bool:
        return self.model.config.temporal_band > 0

    def _frame_tokens(self, signals: torch.Tensor) -> torch.Tensor:
        """(T, 54) -> (T, 45, D) per-frame tokens, in chunks of frames."""
        parts = [
            self.model.frame_tokens(signals[None, a : a + self.frame_chunk].to(self.device))[0][0]
            for a in range(0, signals.shape[0], self.frame_chunk)
        ]
        return torch.cat(parts)

    def _last_pose(self, windows: torch.Tensor) -> torch.Tensor:
        """(B, w, 45, D) cached tokens -> (B, 132) float32 pose of each window's last frame. With ``bf16``
        only the encoder runs under autocast: the per-frame parts (raw world positions in, the pose out)
        stay in fp32, where bf16's 8-bit mantissa would cost millimetres for little time."""
        encode = self._encoder_call(tuple(windows.shape[:2]) == (1, self.window))
        with autocast(self.device, self.bf16):
            features = encode(windows, last_only=True)
        return self.model.regress(features.float())[:, -1].float().cpu()

    def _padded_pasts(self, streams: Sequence[JLMTracker]) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Banded streams' pasts side by side at the steady step's shapes: each temporal layer's (k - 1, 2,
        B * 44, D), contiguous, a stream with fewer than k - 1 frames (its growing start) padded with zeros
        before them; and (B,) int64, how many frames of each are its own (``AvatarJLM.encode_banded``'s
        ``filled``). One shape for every stream at every frame: one compiled graph, one batch."""
        c = self.model.config
        keep = c.temporal_band - 1
        filled = [0 if s._past is None else s._past[0].shape[0] for s in streams]
        most = keep - min(filled)  # the longest padding: none once every stream is steady
        dtype = torch.bfloat16 if self.bf16 else torch.float32  # the keys' and values' under autocast
        levels = []
        for i in range(c.num_blocks):  # zeros of each layer's own: graphs guard on which inputs alias
            zeros = torch.zeros(most, 2, NUM_TOKENS - 1, c.token_dim, dtype=dtype, device=self.device)
            parts = [
                zeros if f == 0 else s._past[i] if f == keep else torch.cat([zeros[: keep - f], s._past[i]])
                for s, f in zip(streams, filled, strict=True)
            ]
            # contiguous: a past a batch left is a view into the batch's cache, whose strides would not
            # match the lone graph's guards (a recompile, seconds, mid-stream)
            levels.append(torch.cat(parts, 2) if len(parts) > 1 else parts[0].contiguous())
        return levels, torch.tensor(filled, dtype=torch.int64)

    def _banded_step(
        self, obs: torch.Tensor, past: list[torch.Tensor], filled: torch.Tensor
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """A banded model's streaming step as one function, for ``torch.compile``: observations (B, 54) of B
        streams and their pasts as :meth:`_padded_pasts` gives them -> the poses (B, 132) float32 and the
        new pasts (the same shapes)."""
        tokens = self.model.frame_tokens(obs[:, None])[0]
        pose, new_past = self._banded_poses(tokens, past, filled)
        return pose[:, -1], new_past

    def _padded_step(self, streams: Sequence[JLMTracker], obs: torch.Tensor) -> np.ndarray:
        """One step of banded streams, whatever their pasts' lengths, as one batch: (B, 54) -> (B, 132)
        poses; each stream keeps the frames of its new past that are its own (at most k - 1). With
        ``compile``, the compiled step (batched for two streams or more): the growing start too."""
        step = self._compiled_step(batched=len(streams) > 1) if self.compile else self._banded_step
        with torch.inference_mode():  # obs is made outside it, the rest inside: as the graphs' guards saw
            past, filled = self._padded_pasts(streams)
            pose, new_past = step(obs.to(self.device), past, filled)
        keep, n = self.model.config.temporal_band - 1, NUM_TOKENS - 1
        for b, (s, f) in enumerate(zip(streams, filled.tolist(), strict=True)):
            s._past = [kv[max(0, keep - f - 1) :, :, b * n : (b + 1) * n] for kv in new_past]
        return pose.cpu().numpy()

    def _compiled_step(self, batched: bool = False) -> Callable:
        """:meth:`_banded_step` compiled for this thread count (:meth:`_encoder_call` says why) and this
        model (copies that share it share the step; a copy with a model of its own compiles its own, since
        the weights are frozen into the step), its graph called from C++: for one stream (``act``, every
        size static), or ``batched``, for any number of streams from two (``act_batch``; dynamo
        specialises a size of 1, so one stream keeps its own graph). Every frame of a stream, its first
        included, has the same shapes (:meth:`_padded_pasts`), so these two graphs are all it runs."""
        key = ("banded_step", torch.get_num_threads(), id(self.model)) + (("batch",) if batched else ())
        if key not in self._compiled:
            self._compiled[key] = _frozen_compile(
                self._banded_step, key[1], cpp_wrapper=True, dynamic=_batch_dims if batched else None
            )
        return self._compiled[key]

    def warm_up(self, observation: np.ndarray | None = None, max_batch: int = 2) -> None:
        """Compile the streaming steps now rather than on a stream's first frame (``compile=True``; else
        nothing): streams ``window + 1`` copies of ``observation`` (default: a T-pose's signal), and for a
        banded model also ``act_batch`` (its own step) of every number of streams from 2 to ``max_batch``
        (a server's largest batch; below 2, none), then resets. The graph takes any number of streams, but
        its first call at each new number costs about 15 ms more than the second (docs/live.md,
        "Sessions and load"), a stall a live batch should not take. ``jlm-env serve --compile`` calls it
        before it listens."""
        if not self.compile:
            return
        if observation is None:
            observation = rest_observation(Skeleton.smpl(self.model.config.body).offsets)
        for _ in range(self.window + 1):
            self.act(observation)
        if self.banded and max_batch >= 2:
            streams = [self] + [
                copy.deepcopy(self, {id(self.model): self.model})  # sharing the model and the steps
                for _ in range(max_batch - 1)
            ]
            for n in range(2, max_batch + 1):
                for _ in range(3):  # the second and third calls at a new size still cost a little more
                    self.act_batch(streams[:n], np.stack([observation] * n))
        self.reset()

    def _banded_poses(
        self, tokens: torch.Tensor, past: list[torch.Tensor] | None, filled: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Banded models: (B, n, 45, D) tokens of the next n frames of B streams and their past (padded, with
        ``filled``: :meth:`_padded_pasts`) -> (B, n, 132) float32 poses and the new past (the last k - 1
        frames' keys and values of each temporal layer, (m, 2, B * 44, D); ``AvatarJLM.encode_banded``)."""
        keep = self.model.config.temporal_band - 1
        with autocast(self.device, self.bf16):
            features, cache = self._encoder.encode_banded(tokens, past, filled)  # past's tail, these
        new_past = [kv[max(0, kv.shape[0] - keep) :] for kv in cache]
        return self.model.regress(features.float()).float().cpu(), new_past

    def prime(self, history: np.ndarray) -> None:
        s = torch.from_numpy(check_signals(history)[-self.window :])
        with torch.inference_mode():
            tokens = self._frame_tokens(s)
            if self.banded:
                self._past = self._banded_poses(tokens[None], self._past)[1]
            else:
                self._cache.extend(tokens)

    def act(self, observation: np.ndarray) -> np.ndarray:
        obs = torch.from_numpy(check_observation(observation))
        if self.banded and self.compile:  # made outside inference mode: the compiled graph's guards say so
            return self._padded_step([self], obs[None])[0]
        with torch.inference_mode():
            tokens = self._frame_tokens(obs[None])
            if self.banded:
                pose, self._past = self._banded_poses(tokens[None], self._past)
                return pose[0, -1].numpy()
            self._cache.append(tokens[0])
            return self._last_pose(torch.stack(tuple(self._cache))[None])[0].numpy()

    def act_batch(
        self,
        streams: Sequence[JLMTracker],
        observations: np.ndarray,
        histories: Sequence[np.ndarray | None] | None = None,
    ) -> np.ndarray:
        """``s.prime(h)`` (when ``h`` is not None) then ``s.act(o)`` for each stream, its history and
        observation, in one batched step: (B, 54) -> (B, 132). ``streams`` are trackers sharing this one's
        model (a live server's sessions). The per-frame parts run once for all the frames (histories
        included), the encoder once per window length (all streams past their first ``window`` frames
        share one). Same numbers as ``prime`` and ``act`` up to float rounding (a test: 1e-6)."""
        obs = [check_observation(o)[None] for o in observations]
        histories = [None] * len(obs) if histories is None else list(histories)
        if not len(streams) == len(obs) == len(histories) or len({id(s) for s in streams}) != len(streams):
            raise ValueError("act_batch: one observation (and history) for each of distinct streams")
        if any(s.model is not self.model or s.window != self.window for s in streams):
            raise ValueError("act_batch: the streams must share this tracker's model and window")
        out = np.empty((len(obs), POSE_DIM), dtype=np.float32)
        if self.banded:
            return self._act_batch_banded(streams, obs, histories, out)
        frames = [
            o if h is None else np.concatenate([check_signals(h)[-self.window :], o])
            for h, o in zip(histories, obs, strict=True)
        ]
        with torch.inference_mode():
            tokens = self._frame_tokens(torch.from_numpy(np.concatenate(frames)))
            by_length: dict[int, list[int]] = {}
            start = 0
            for i, (s, f) in enumerate(zip(streams, frames, strict=True)):
                s._cache.extend(tokens[start : start + len(f)])
                start += len(f)
                by_length.setdefault(len(s._cache), []).append(i)
            for rows in by_length.values():
                windows = torch.stack([torch.stack(tuple(streams[i]._cache)) for i in rows])
                out[rows] = self._last_pose(windows).numpy()
        return out

    def _act_batch_banded(
        self,
        streams: Sequence[JLMTracker],
        obs: list[np.ndarray],
        histories: list[np.ndarray | None],
        out: np.ndarray,
    ) -> np.ndarray:
        """``act_batch`` of banded models: histories primed stream by stream, then one step of all the streams
        at once, whatever their pasts' lengths (:meth:`_padded_step`)."""
        for s, h in zip(streams, histories, strict=True):
            if h is not None:
                s.prime(h)
        out[:] = self._padded_step(streams, torch.from_numpy(np.concatenate(obs)))
        return out

    def predict(self, signals: np.ndarray) -> np.ndarray:
        s = torch.from_numpy(check_signals(signals))
        T, W = s.shape[0], self.window
        out = np.empty((T, 132), dtype=np.float32)
        with torch.inference_mode():
            tokens = self._frame_tokens(s)
            if self.banded:  # the whole clip, chunk after chunk, each with its predecessors' past
                past = None
                for a in range(0, T, self.frame_chunk):
                    pose, past = self._banded_poses(tokens[None, a : a + self.frame_chunk], past)
                    out[a : a + pose.shape[1]] = pose[0].numpy()
                return out
            for t in range(min(W - 1, T)):  # growing windows at the start
                out[t] = self._last_pose(tokens[None, : t + 1])[0].numpy()
            if T >= W:
                full = tokens.unfold(0, W, 1).permute(0, 3, 1, 2)  # (T-W+1, W, 45, D), a view
                for a in range(0, full.shape[0], self.batch_size):
                    chunk = full[a : a + self.batch_size].contiguous()
                    out[a + W - 1 : a + W - 1 + chunk.shape[0]] = self._last_pose(chunk).numpy()
        return out


# ----------------------------------------------------------------------------------------- registration


def released_checkpoint(ckpt: dict[str, Any]) -> tuple[str, dict[str, torch.Tensor]] | None:
    """A checkpoint of the released training -> ("paper", its state dict): ``{"params": state_dict}`` as
    its saved checkpoints hold it, or the bare state dict itself (a dict of tensors whose keys include the
    released network's input embedding). Loading is strict, so any other dict fails with the key lists."""
    if "params" in ckpt and "state_dict" not in ckpt:
        return "paper", ckpt["params"]
    bare = ckpt and all(isinstance(v, torch.Tensor) for v in ckpt.values())
    if bare and "linear_embedding_static.weight" in ckpt:
        return "paper", ckpt
    return None


def config_loss(
    outputs: dict[str, torch.Tensor], t: Targets, config: AvatarJLMConfig | None = None
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """AvatarJLM's loss with the loss options of the model's configuration (the released loss when they
    are 0, as in ``paper``); the trainer passes the model's configuration."""
    w = JLMLossWeights(
        global_rotation=getattr(config, "loss_global_rotation", 0.0),
        rotation_continuity=getattr(config, "loss_rotation_continuity", 0.0),
    )
    return jlm_loss(outputs, t, w)


REGISTRATION = LearnedTracker(
    name="jlm",
    summary="AvatarJLM (ICCV 2023): joint-level tokens, spatial/temporal transformer",
    demo_rank=3,
    model=AvatarJLM,
    configs=("small", "paper"),
    config_presets=CONFIGS,
    loss=config_loss,
    tracker=JLMTracker,
    weights_files={"small": "jlm.pt"},
    foreign_checkpoint=released_checkpoint,
)
