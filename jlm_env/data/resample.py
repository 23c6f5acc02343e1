"""Frame-rate conversion of clips: slerp for rotations and linear for translation (default), or the
reference implementations' stride rule (keep every round(fps/target)-th frame; docs/conventions.md
section 1)."""

from __future__ import annotations

import numpy as np

from jlm_env.data.retarget import MAX_FRAMES, MotionImportError
from jlm_env.motion import MotionClip
from jlm_env.recipe import RESAMPLE_MODES as MODES
from jlm_env.rotations import matrix_to_quat, quat_to_matrix


def slerp_quaternions(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Shortest-path slerp of (..., 4) unit quaternions with weights ``w`` broadcastable to (...)."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    w = np.broadcast_to(np.asarray(w, dtype=np.float64), dot.shape)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / safe)
    b = np.where(small, w, np.sin(w * theta) / safe)
    q = a[..., None] * q0 + b[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def resampled_count(num_frames: int, fps: float, target_fps: float) -> int:
    """Frames of a ``num_frames``-frame clip at ``fps`` resampled to ``target_fps`` (slerp)."""
    return int(np.floor((num_frames - 1) * target_fps / fps + 1e-9)) + 1


def resample_times(num_frames: int, fps: float, target_fps: float) -> np.ndarray:
    """Source-frame positions (float indices) of the target frames: k * fps / target while <= T - 1."""
    return np.arange(resampled_count(num_frames, fps, target_fps)) * (fps / target_fps)


def resample_slerp(clip: MotionClip, target_fps: float = 60.0) -> MotionClip:
    """Resample to ``target_fps``: slerp of every local rotation, linear root translation.

    Contacts are dropped (recompute them at the new rate); a clip already at the rate is returned as is."""
    if abs(clip.fps - target_fps) < 1e-9:
        return clip
    if clip.num_frames < 2:
        raise ValueError(f"clip {clip.clip_id}: cannot resample a clip of {clip.num_frames} frame(s)")
    count = resampled_count(clip.num_frames, clip.fps, target_fps)
    if count > MAX_FRAMES:  # refused before anything that size is allocated
        raise MotionImportError(
            f"{clip.source or clip.clip_id}: resampling {clip.num_frames} frames at {clip.fps:g} fps to "
            f"{target_fps:g} fps would give {count} frames, over the limit of {MAX_FRAMES}"
        )
    u = resample_times(clip.num_frames, clip.fps, target_fps)
    i0 = np.minimum(np.floor(u + 1e-9).astype(int), clip.num_frames - 2)
    w = np.clip(u - i0, 0.0, 1.0)
    q = matrix_to_quat(clip.local_rotations)  # (T, 22, 4)
    rot = quat_to_matrix(slerp_quaternions(q[i0], q[i0 + 1], w[:, None]))
    trans = clip.root_translation[i0] * (1 - w[:, None]) + clip.root_translation[i0 + 1] * w[:, None]
    meta = dict(clip.metadata, resample="slerp", resampled_from_fps=clip.fps)
    return clip.with_(
        fps=float(target_fps), root_translation=trans, local_rotations=rot, contacts=None, metadata=meta
    )


def resample_stride(clip: MotionClip, target_fps: float = 60.0) -> MotionClip:
    """The references' rule: keep every ``round(fps / target)``-th frame and label the result ``target_fps``
    (so 100 fps becomes 50 fps labelled 60, as AvatarJLM does; the true rate is in metadata)."""
    stride = max(1, int(round(clip.fps / target_fps)))
    meta = dict(
        clip.metadata,
        resample="stride",
        stride=stride,
        effective_fps=clip.fps / stride,
        resampled_from_fps=clip.fps,
    )
    return clip.with_(
        fps=float(target_fps),
        root_translation=clip.root_translation[::stride],
        local_rotations=clip.local_rotations[::stride],
        contacts=None,
        metadata=meta,
    )


def resample(clip: MotionClip, target_fps: float = 60.0, mode: str = "slerp") -> MotionClip:
    """Resample by ``mode`` ('slerp' or 'stride')."""
    if mode == "slerp":
        return resample_slerp(clip, target_fps)
    if mode == "stride":
        return resample_stride(clip, target_fps)
    raise ValueError(f"unknown resample mode {mode!r}; expected one of {MODES}")
