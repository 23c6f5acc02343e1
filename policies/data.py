"""Training windows cut from motion clips: signal in, pose/positions/contacts/floor out.

A window of W signal frames needs W + 1 clip frames (the alignment of :mod:`jlm_env.pipeline`). Each
batch is a pure function of (seed, rank, step): the sampler draws clips (weighted by their number of
windows), random crops and augmentations from ``np.random.default_rng([seed, rank, step])``. The data
"sampler state" is therefore just the step, which is what makes a resumed run draw exactly the batches
a straight run would have drawn, with any number of DataLoader workers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from jlm_env.motion import MotionClip
from jlm_env.pipeline import clip_signals, contacts_of, target_frames, toe_joint_floor_of
from jlm_env.pose import rotations_to_pose
from policies.augment import AugmentConfig, augment_clip, sample_augmentation, sample_factor

#: Keys of a batch and their shapes (B = batch, W = window).
BATCH_KEYS: dict[str, str] = {
    "signal": "(B, W, 54) sparse input",
    "pose": "(B, W, 132) target pose (root global 6D + 21 local 6D)",
    "local": "(B, W, 22, 3, 3) target local rotations",
    "positions": "(B, W, 22, 3) target global joint positions (m)",
    "contacts": "(B, W, 4) float GT floor contacts of joints 7, 8, 10, 11",
    "floor": "(B,) height of a planted toe joint (m): the floor the losses compare joints with",
    "offsets": "(B, 22, 3) rest offsets of the (augmented) skeleton",
}


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut and batched."""

    window: int = 41
    batch_size: int = 32
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        if self.window < 2:
            raise ValueError(f"window must be >= 2 frames, got {self.window}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")


def window_arrays(clip: MotionClip) -> dict[str, np.ndarray]:
    """A whole clip (or clip slice) as training arrays, T - 1 frames (``BATCH_KEYS`` without the batch)."""
    if clip.num_frames < 2:
        raise ValueError(f"clip {clip.clip_id!r}: needs at least 2 frames, got {clip.num_frames}")
    gt = target_frames(clip)
    return {
        "signal": clip_signals(clip),
        "pose": rotations_to_pose(gt.local_rotations),
        "local": gt.local_rotations.astype(np.float32),
        "positions": gt.joint_positions.astype(np.float32),
        "contacts": contacts_of(clip)[1:].astype(np.float32),
        "floor": np.float32(toe_joint_floor_of(clip)),
        "offsets": clip.offsets.astype(np.float32),
    }


class WindowBatches(torch.utils.data.Dataset):
    """Map-style dataset whose item ``step`` is the whole training batch of that step (see module doc).

    Use with ``DataLoader(ds, batch_size=None, sampler=range(start_step, total_steps))``.
    """

    def __init__(
        self,
        clips: Sequence[MotionClip],
        config: WindowConfig,
        seed: int = 0,
        rank: int = 0,
        num_steps: int | None = None,
    ) -> None:
        self.config = config
        self.clips = [c for c in clips if c.num_frames >= config.window + 1]
        if not self.clips:
            raise ValueError(
                f"no clip has the {config.window + 1} frames a {config.window}-frame window needs "
                f"({len(clips)} clips given)"
            )
        counts = np.array([c.num_frames - config.window for c in self.clips], dtype=np.float64)
        self.weights = counts / counts.sum()
        self.seed, self.rank, self.num_steps = int(seed), int(rank), num_steps

    def __len__(self) -> int:
        if self.num_steps is None:
            raise TypeError("WindowBatches has no length unless num_steps is given")
        return self.num_steps

    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """One augmented window drawn with ``rng``."""
        W, augment = self.config.window, self.config.augment
        clip = self.clips[int(rng.choice(len(self.clips), p=self.weights))]
        # A window played ``speed`` times as fast spans about W * speed source frames (capped by the clip).
        speed = sample_factor(rng, augment.speed_range)
        if speed > 1.0:
            speed = min(speed, (clip.num_frames - 1) / (W + 1e-6))
        span = W + 1 if speed == 1.0 else min(clip.num_frames, int(np.ceil(W * speed)) + 2)
        start = int(rng.integers(0, clip.num_frames - span + 1))
        mirror, yaw = sample_augmentation(rng, augment)
        scale = sample_factor(rng, augment.body_scale_range)
        part = augment_clip(clip[start : start + span], mirror, yaw, scale, speed)
        return window_arrays(part[: W + 1])

    def __getitem__(self, step: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, self.rank, int(step)])
        samples = [self.sample(rng) for _ in range(self.config.batch_size)]
        return {k: torch.from_numpy(np.stack([s[k] for s in samples])) for k in samples[0]}


def to_device(batch: dict[str, torch.Tensor], device: torch.device | str) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}
