"""Helpers shared by the environment tests: small synthetic clips with a floor and contacts, and rollouts."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import jlm_env  # noqa: F401  (registers SparseBodyTrack-v0)
from conftest import make_synthetic_clip
from jlm_env.motion import MotionClip


def env_clips(num: int = 2, frames: int = 90) -> list[MotionClip]:
    """Synthetic clips (distinct ids) with a floor under the lowest joint, as load_split would set one."""
    out = []
    for seed in range(num):
        clip = make_synthetic_clip(frames, seed=seed)
        out.append(clip.with_(floor_height=float(clip.joint_positions[..., 2].min()) - 0.01))
    return out


def make_env(**kwargs: Any) -> gym.Env:
    kwargs.setdefault("clips", env_clips())
    return gym.make("SparseBodyTrack-v0", **kwargs)


def rollout(
    env: gym.Env, policy: Callable[[gym.Env], np.ndarray], seed: int | None = 0, options: dict | None = None
) -> tuple[list, list, dict]:
    """Run one episode; returns (observations, rewards, last info)."""
    obs, info = env.reset(seed=seed, options=options)
    observations, rewards = [obs], []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(env))
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            return observations, rewards, info


def gt_policy(env: gym.Env) -> np.ndarray:
    return env.unwrapped.ground_truth_action()
