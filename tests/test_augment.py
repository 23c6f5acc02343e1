"""Mirroring and vertical-axis rotation of clips: signal and targets stay consistent."""

from __future__ import annotations

import numpy as np
import pytest

from jlm_env.motion import MotionClip
from jlm_env.signals import sparse_signal
from jlm_env.skeleton import MIRROR, forward_kinematics
from policies.augment import (
    S_WORLD,
    AugmentConfig,
    augment_clip,
    mirror_clip,
    mirror_signal,
    rotate_clip,
    rotate_signal,
    sample_augmentation,
)
from tests.conftest import make_synthetic_clip


def _with_contacts(clip: MotionClip) -> MotionClip:
    rng = np.random.default_rng(3)
    return clip.with_(contacts=rng.random((clip.num_frames, 4)) < 0.5, floor_height=0.0)


def _signal(clip: MotionClip) -> np.ndarray:
    return sparse_signal(clip.global_rotations, clip.joint_positions)


def test_mirror_positions_are_mirror_image_with_left_right_swapped() -> None:
    clip = make_synthetic_clip(60, seed=1)
    m = mirror_clip(clip)
    expected = clip.joint_positions[:, list(MIRROR)] @ S_WORLD.T
    np.testing.assert_allclose(m.joint_positions, expected, atol=1e-10)
    # The rotations stay proper rotations.
    det = np.linalg.det(m.local_rotations)
    np.testing.assert_allclose(det, 1.0, atol=1e-10)


def test_mirror_is_an_involution_and_swaps_contacts() -> None:
    clip = _with_contacts(make_synthetic_clip(40, seed=2))
    m = mirror_clip(clip)
    np.testing.assert_array_equal(m.contacts[:, [0, 1, 2, 3]], clip.contacts[:, [1, 0, 3, 2]])
    mm = mirror_clip(m)
    np.testing.assert_allclose(mm.local_rotations, clip.local_rotations, atol=1e-12)
    np.testing.assert_allclose(mm.offsets, clip.offsets, atol=1e-12)
    np.testing.assert_allclose(mm.root_translation, clip.root_translation, atol=1e-12)
    np.testing.assert_array_equal(mm.contacts, clip.contacts)


def test_signal_of_mirrored_clip_equals_mirrored_signal() -> None:
    clip = make_synthetic_clip(50, seed=4)
    a = _signal(mirror_clip(clip))
    b = mirror_signal(_signal(clip))
    np.testing.assert_allclose(a, b, atol=1e-5)
    assert not np.allclose(a, _signal(clip), atol=1e-3)  # the mirror changes the signal


@pytest.mark.parametrize("yaw", [37.0, -120.0])
def test_signal_of_rotated_clip_equals_rotated_signal(yaw: float) -> None:
    clip = make_synthetic_clip(50, seed=5)
    r = rotate_clip(clip, yaw)
    np.testing.assert_allclose(_signal(r), rotate_signal(_signal(clip), yaw), atol=1e-5)
    # Heights and bone lengths are unchanged, horizontal positions turn.
    np.testing.assert_allclose(r.joint_positions[..., 2], clip.joint_positions[..., 2], atol=1e-10)
    assert not np.allclose(r.joint_positions[..., :2], clip.joint_positions[..., :2], atol=1e-3)


def test_fk_of_augmented_target_matches_augmented_positions() -> None:
    clip = make_synthetic_clip(30, seed=6)
    aug = augment_clip(clip, mirror=True, yaw_degrees=75.0)
    # FK of the stored target rotations/offsets (what the losses use) reproduces the positions.
    pos, _ = forward_kinematics(aug.local_rotations, aug.root_translation, aug.offsets)
    expected = rotate_clip(clip.with_(root_translation=clip.root_translation), 0.0)  # unchanged copy
    ref = (
        mirror_clip(expected).joint_positions
        @ np.array(
            [
                [np.cos(np.radians(75)), -np.sin(np.radians(75)), 0],
                [np.sin(np.radians(75)), np.cos(np.radians(75)), 0],
                [0, 0, 1],
            ]
        ).T
    )
    np.testing.assert_allclose(pos, ref, atol=1e-10)


def test_sample_augmentation_respects_config_and_rejects_bad_config() -> None:
    rng = np.random.default_rng(0)
    draws = [
        sample_augmentation(rng, AugmentConfig(mirror_probability=0.0, max_yaw_degrees=10.0))
        for _ in range(50)
    ]
    assert not any(m for m, _ in draws)
    assert all(abs(y) <= 10.0 for _, y in draws) and len({y for _, y in draws}) > 1
    with pytest.raises(ValueError):
        AugmentConfig(mirror_probability=1.5)
    with pytest.raises(ValueError):
        AugmentConfig(max_yaw_degrees=-1.0)
