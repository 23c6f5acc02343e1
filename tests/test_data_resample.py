"""Resampling: slerp of a known rotation sequence, stride mode, frame counts."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_synthetic_clip
from jlm_env.data.resample import resample, resample_times, slerp_quaternions
from jlm_env.motion import MotionClip
from jlm_env.rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quat, quat_to_matrix
from jlm_env.skeleton import Skeleton


def constant_rate_clip(num_frames: int, fps: float, deg_per_frame: float) -> MotionClip:
    """Every joint turns about its own fixed axis at a constant rate; the root moves linearly."""
    rng = np.random.default_rng(1)
    axes = rng.normal(size=(22, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angle = np.radians(deg_per_frame) * np.arange(num_frames)
    local = axis_angle_to_matrix(axes[None] * angle[:, None, None])
    trans = np.stack([np.arange(num_frames) * 0.01, np.zeros(num_frames), np.full(num_frames, 0.9)], -1)
    return MotionClip(fps, trans, local, Skeleton.smpl().offsets, clip_id="turn")


def test_slerp_of_constant_rotation_is_exact() -> None:
    """120 -> 60 -> and 120 -> 50 (non-integer ratio): the in-between rotations of a constant-rate turn are
    the turn at the in-between times."""
    clip = constant_rate_clip(241, 120.0, 1.5)
    for target in (60.0, 50.0, 90.0):
        out = resample(clip, target)
        t = np.arange(out.num_frames) * (120.0 / target)  # source frame positions
        rng = np.random.default_rng(1)
        axes = rng.normal(size=(22, 3))
        axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
        want = axis_angle_to_matrix(axes[None] * np.radians(1.5 * t)[:, None, None])
        np.testing.assert_allclose(out.local_rotations, want, atol=1e-9)
        np.testing.assert_allclose(out.root_translation[:, 0], 0.01 * t, atol=1e-12)
        assert out.fps == target and out.metadata["resample"] == "slerp"
        assert out.num_frames == int(240 * target / 120.0) + 1


def test_slerp_quaternions_takes_the_short_way() -> None:
    q0 = matrix_to_quat(axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(170)])))
    q1 = -matrix_to_quat(axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(-170)])))  # sign-flipped
    mid = matrix_to_axis_angle(quat_to_matrix(slerp_quaternions(q0, q1, np.array(0.5))))
    assert abs(abs(np.degrees(mid[2])) - 180.0) < 1e-6  # through 180 deg (20 deg apart), not through 0
    quarter = matrix_to_axis_angle(quat_to_matrix(slerp_quaternions(q0, q1, np.array(0.25))))
    assert abs(np.degrees(quarter[2]) - 175.0) < 1e-6


@pytest.mark.parametrize("frames, expect", [(2751, 1376), (2750, 1375), (2, 1), (3, 2)])
def test_120_to_60_frame_counts(frames: int, expect: int) -> None:
    assert resample_times(frames, 120.0, 60.0).size == expect
    clip = make_synthetic_clip(frames, fps=120.0)
    out = resample(clip, 60.0)
    assert out.num_frames == expect
    # At a 2:1 ratio every output frame is a source frame.
    np.testing.assert_allclose(out.local_rotations, clip.local_rotations[::2][:expect], atol=1e-9)


def test_stride_mode_follows_the_references() -> None:
    clip = make_synthetic_clip(301, fps=100.0)
    out = resample(clip, 60.0, mode="stride")
    # round(100 / 60) = 2: 100 fps becomes 50 fps labelled 60, as AvatarJLM does; the true rate is kept.
    assert out.metadata["stride"] == 2 and out.num_frames == 151 and out.fps == 60.0
    assert out.metadata["effective_fps"] == 50.0
    clip120 = make_synthetic_clip(301, fps=120.0)
    out = resample(clip120, 60.0, mode="stride")
    assert out.metadata["stride"] == 2 and out.num_frames == 151
    np.testing.assert_array_equal(out.local_rotations, clip120.local_rotations[::2])


def test_same_rate_is_untouched_and_bad_mode() -> None:
    clip = make_synthetic_clip(30, fps=60.0)
    assert resample(clip, 60.0) is clip
    with pytest.raises(ValueError, match="unknown resample mode"):
        resample(clip, 60.0, mode="cubic")
