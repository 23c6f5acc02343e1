"""Shared fixtures: the default CMU data beside the checkout, and small synthetic clips."""

from __future__ import annotations

import os
from pathlib import Path

# Headless by default: without it dm_control's import probes GLFW and warns that there is no display.
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from jlm_env.motion import MotionClip
from jlm_env.paths import shared_data_dir
from jlm_env.rotations import Y_UP_TO_Z_UP, axis_angle_to_matrix
from jlm_env.skeleton import NUM_JOINTS, Skeleton


@pytest.fixture(scope="session")
def shared_data() -> Path:
    path = shared_data_dir()
    if path is None:
        pytest.skip("the CMU data (../shared/data or $JLM_ENV_DATA) is not present")
    return path


def make_synthetic_clip(num_frames: int = 120, fps: float = 60.0, seed: int = 0) -> MotionClip:
    """A smooth random motion on the neutral skeleton, standing upright in the Z-up world."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / fps
    freqs = rng.uniform(0.3, 1.5, size=(NUM_JOINTS, 3))
    phases = rng.uniform(0, 2 * np.pi, size=(NUM_JOINTS, 3))
    amp = rng.uniform(0.05, 0.3, size=(NUM_JOINTS, 3))
    aa = amp * np.sin(2 * np.pi * freqs * t[:, None, None] + phases)
    local = axis_angle_to_matrix(aa)
    local[:, 0] = Y_UP_TO_Z_UP @ local[:, 0]
    trans = np.stack([0.5 * t, 0.1 * np.sin(t), 0.93 + 0.02 * np.sin(3 * t)], axis=-1)
    return MotionClip(
        fps, trans, local, Skeleton.smpl("neutral").offsets, clip_id=f"synthetic{seed}", source="synthetic"
    )


@pytest.fixture
def synthetic_clip() -> MotionClip:
    return make_synthetic_clip()
