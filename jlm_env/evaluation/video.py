"""Comparison videos: the ground truth beside the prediction (error-coloured, with the ground truth as a
ghost), written as MP4 (imageio-ffmpeg, H.264) and GIF, each atomically."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable, Iterable, Iterator

import imageio.v2 as imageio
import numpy as np

from jlm_env.evaluation.render import GHOST_COLOR, GT_COLOR, SkeletonRenderer, error_colors
from jlm_env.metrics.kinematic import CM


def worst_window(per_frame_error: np.ndarray, length: int) -> slice:
    """The ``length``-frame window with the highest mean error (the whole clip if shorter)."""
    err = np.asarray(per_frame_error, dtype=np.float64)
    if len(err) <= length:
        return slice(0, len(err))
    sums = np.convolve(err, np.ones(length), mode="valid")
    start = int(np.argmax(sums))
    return slice(start, start + length)


def comparison_frames(gt: np.ndarray, pred: np.ndarray, floor: float, fps: float, *, out_fps: float = 20.0,
                      max_seconds: float = 6.0, size: int = 320, title: str = "",
                      pred_name: str = "prediction") -> Iterator[np.ndarray]:  # fmt: skip
    """(H, 2H, 3) frames: ground truth (left) and prediction (right, coloured by per-joint error, the ground
    truth as a grey ghost), over the worst ``max_seconds`` of the clip at about ``out_fps``."""
    gt = np.asarray(gt, dtype=np.float64).copy()
    pred = np.asarray(pred, dtype=np.float64).copy()
    gt[..., 2] -= floor
    pred[..., 2] -= floor
    err = np.linalg.norm(pred - gt, axis=-1) * CM  # (N, 22)
    window = worst_window(err.mean(axis=1), int(round(max_seconds * fps)))
    stride = max(1, int(round(fps / out_fps)))
    # Camera target: the ground-truth pelvis, smoothed over half a second so the view does not shake
    # (its height too: a climbing body stays in view), never below standing pelvis height.
    pelvis = gt[:, 0].copy()
    k = max(1, int(fps // 2))
    kernel = np.ones(k) / k
    for axis in range(3):
        padded = np.pad(pelvis[:, axis], (k // 2, k - 1 - k // 2), mode="edge")
        pelvis[:, axis] = np.convolve(padded, kernel, mode="valid")
    pelvis[:, 2] = np.maximum(pelvis[:, 2], 0.9)
    with SkeletonRenderer(width=size, height=size) as r:
        for t in range(window.start, window.stop, stride):
            left = r.panel([(gt[t], GT_COLOR)], pelvis[t], label=f"ground truth {title}")
            right = r.panel([(gt[t], GHOST_COLOR), (pred[t], error_colors(err[t]))], pelvis[t],
                            label=f"{pred_name}: {err[t].mean():.1f} cm")  # fmt: skip
            yield np.concatenate([left, right], axis=1)


def _atomic_video(path: Path, write: Callable[[Path], None]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o644)  # mkstemp makes files private; a video is meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_mp4(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float) -> Path:
    """H.264 MP4 (yuv420p, plays in browsers) of uint8 RGB frames whose sides are multiples of 16."""

    def write(tmp: Path) -> None:
        with imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", pixelformat="yuv420p",
                                quality=7, macro_block_size=16) as w:  # fmt: skip
            for f in frames:
                w.append_data(f)

    return _atomic_video(Path(path), write)


def write_gif(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float, scale: int = 1) -> Path:
    """Looping GIF, every frame subsampled by ``scale`` in both directions (GIFs are large)."""
    small = [np.ascontiguousarray(f[::scale, ::scale]) for f in frames]
    if not small:
        raise ValueError(f"{path}: no frames to write")
    return _atomic_video(Path(path), lambda tmp: imageio.mimsave(tmp, small, format="GIF",
                                                                 duration=1000.0 / fps, loop=0))  # fmt: skip


def render_comparison(gt: np.ndarray, pred: np.ndarray, floor: float, fps: float, mp4: str | os.PathLike | None,
                      gif: str | os.PathLike | None = None, out_fps: float = 20.0, max_seconds: float = 6.0,
                      title: str = "", pred_name: str = "prediction", size: int = 320) -> list[Path]:  # fmt: skip
    """Render once, write the MP4 and/or the GIF; returns the paths written."""
    frames = list(comparison_frames(gt, pred, floor, fps, out_fps=out_fps, max_seconds=max_seconds, size=size,
                                    title=title, pred_name=pred_name))  # fmt: skip
    rate = fps / max(1, int(round(fps / out_fps)))
    written = []
    if mp4 is not None:
        written.append(write_mp4(mp4, frames, rate))
    if gif is not None:
        written.append(write_gif(gif, frames[::2], rate / 2))
    return written
