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
    retime_clip,
    rotate_clip,
    rotate_signal,
    sample_augmentation,
    sample_factor,
    scale_clip,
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


def test_scaled_clip_is_the_same_motion_by_a_bigger_body() -> None:
    clip = _with_contacts(make_synthetic_clip(40, seed=7))
    big = scale_clip(clip, 1.2)
    np.testing.assert_allclose(big.joint_positions, 1.2 * clip.joint_positions, atol=1e-10)
    np.testing.assert_array_equal(big.local_rotations, clip.local_rotations)
    np.testing.assert_array_equal(big.contacts, clip.contacts)
    assert big.floor_height == pytest.approx(0.0) and big.metadata["body_scale"] == pytest.approx(1.2)
    # The signal's positions and velocities scale, its rotations do not.
    sig, ref = _signal(big), _signal(clip)
    np.testing.assert_allclose(sig[:, 36:], 1.2 * ref[:, 36:], atol=1e-5)
    np.testing.assert_allclose(sig[:, :36], ref[:, :36], atol=1e-6)
    with pytest.raises(ValueError, match="scale must be positive"):
        scale_clip(clip, 0.0)


def test_retimed_clip_plays_faster_and_keeps_labels() -> None:
    clip = _with_contacts(make_synthetic_clip(61, seed=8))
    fast = retime_clip(clip, 1.5)
    assert fast.fps == clip.fps and fast.num_frames == 41  # (61 - 1) / 1.5 + 1
    # Every second frame of the fast clip is every third source frame (exact sample times).
    np.testing.assert_allclose(fast.joint_positions[::2], clip.joint_positions[::3], atol=1e-9)
    np.testing.assert_array_equal(fast.contacts[::2], clip.contacts[::3])
    slow = retime_clip(clip, 0.5)
    assert slow.num_frames == 121
    np.testing.assert_allclose(slow.root_translation[1], clip.root_translation[:2].mean(0), atol=1e-12)
    assert retime_clip(clip, 1.0) is clip


def test_window_sampler_with_scale_and_speed_gives_whole_consistent_windows() -> None:
    from policies.data import WindowBatches, WindowConfig

    clips = [_with_contacts(make_synthetic_clip(n, seed=n)) for n in (22, 40, 90)]
    base = WindowConfig(window=21, batch_size=8)
    both = WindowConfig(window=21, batch_size=8, augment=AugmentConfig(body_scale_range=0.2, speed_range=0.3))
    for cfg in (base, both):
        for step in range(6):
            batch = WindowBatches(clips, cfg, seed=1)[step]
            assert batch["signal"].shape == (8, 21, 54) and batch["positions"].shape == (8, 21, 22, 3)
            # FK of the (scaled) offsets reproduces the stored positions: targets and skeleton agree.
            pos, _ = forward_kinematics(
                batch["local"].numpy().astype(np.float64),
                batch["positions"].numpy()[:, :, 0].astype(np.float64),
                batch["offsets"].numpy()[:, None].astype(np.float64),
            )
            np.testing.assert_allclose(pos, batch["positions"].numpy(), atol=1e-4)
    heights = [WindowBatches(clips, both, seed=1)[s]["offsets"][:, 3, 2].abs() for s in range(6)]
    assert float(np.ptp(np.concatenate(heights))) > 0.01  # bodies of several sizes were drawn


def test_augmentation_off_draws_what_it_drew_before() -> None:
    # With both ranges 0 the sampler consumes the random stream as before they existed.
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    assert sample_factor(rng_a, 0.0) == 1.0
    assert rng_a.random() == rng_b.random()
    with pytest.raises(ValueError, match="speed_range"):
        AugmentConfig(speed_range=0.6)
