"""Comparison videos: the ground truth beside the prediction, drawn on the MuJoCo humanoid by
:class:`jlm_env.envs.render.BodyRenderer` (the environment's renderer): left, the ground truth alone (green);
right, the prediction coloured by per-joint error with the AvatarJLM paper's code
((1 - e) grey + e red, e = error in metres clipped to [0, 1]) over the ground truth as a translucent ghost.
Written as MP4 (imageio-ffmpeg, H.264) and GIF, each atomically."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import imageio.v2 as imageio
import numpy as np

from jlm_env.metrics.kinematic import CM


def worst_window(per_frame_error: np.ndarray, length: int) -> slice:
    """The ``length``-frame window with the highest mean error (the whole clip if shorter)."""
    err = np.asarray(per_frame_error, dtype=np.float64)
    if len(err) <= length:
        return slice(0, len(err))
    sums = np.convolve(err, np.ones(length), mode="valid")
    start = int(np.argmax(sums))
    return slice(start, start + length)


def _motion_arrays(motion: Any, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(root translation (N, 3), local rotations (N, 22, 3, 3), joint positions (N, 22, 3)) of a motion."""
    if not all(hasattr(motion, a) for a in ("root_translation", "local_rotations", "joint_positions")):
        raise TypeError(
            f"{what} must be a motion with root_translation, local_rotations and joint_positions "
            "(a MotionClip or a harness.PlacedMotion): the humanoid is posed by joint rotations, "
            f"got {type(motion).__name__}"
        )
    trans = np.asarray(motion.root_translation, dtype=np.float64)
    local = np.asarray(motion.local_rotations, dtype=np.float64)
    pos = np.asarray(motion.joint_positions, dtype=np.float64)
    if not (len(trans) == len(local) == len(pos)):
        raise ValueError(f"{what}: frame counts differ ({len(trans)}, {len(local)}, {len(pos)})")
    return trans, local, pos


def _label(img: np.ndarray, lines: list[str], colorbar: bool = False) -> np.ndarray:
    """Text (top left) and, optionally, the error colour scale (bottom) drawn onto a frame."""
    from PIL import Image, ImageDraw

    from jlm_env.envs.render import error_colors

    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    y = 4
    for text in lines:
        d.text((6, y), text, fill=(255, 255, 255), stroke_width=1, stroke_fill=(0, 0, 0))
        y += 12
    if colorbar:
        h, w = img.shape[:2]
        x0, x1, y0 = 30, w - 34, h - 14
        if x1 - x0 > 10:
            colours = (error_colors(np.linspace(0.0, 1.0, x1 - x0))[:, :3] * 255).astype(np.uint8)
            bar = np.asarray(im).copy()
            bar[y0 : y0 + 8, x0:x1] = colours[None]
            im = Image.fromarray(bar)
            d = ImageDraw.Draw(im)
            d.rectangle((x0 - 1, y0 - 1, x1, y0 + 8), outline=(0, 0, 0))
            for x, text in ((6, "0 m"), (x1 + 5, "1 m")):
                d.text((x, y0 - 2), text, fill=(255, 255, 255), stroke_width=1, stroke_fill=(0, 0, 0))
    return np.asarray(im)


def comparison_frames(
    gt: Any,
    pred: Any,
    floor: float,
    fps: float,
    *,
    out_fps: float = 20.0,
    max_seconds: float = 6.0,
    size: int = 320,
    title: str = "",
    pred_name: str = "prediction",
    offsets: np.ndarray | None = None,
) -> Iterator[np.ndarray]:
    """(H, 2H, 3) frames over the worst ``max_seconds`` of the clip at about ``out_fps``: the ground truth
    (left, alone) and the prediction (right, coloured by per-joint error, the ground truth as a ghost).

    ``gt`` and ``pred`` are motions of the same frames (a :class:`~jlm_env.motion.MotionClip` or a
    :class:`~jlm_env.evaluation.harness.PlacedMotion`); ``offsets`` (22, 3): the skeleton the humanoid
    takes, by default ``gt.offsets``. Both panels use one camera that follows the smoothed ground truth."""
    from jlm_env.envs.render import BodyRenderer

    gt_trans, gt_local, gt_pos = _motion_arrays(gt, "gt")
    pr_trans, pr_local, pr_pos = _motion_arrays(pred, "pred")
    if len(gt_pos) != len(pr_pos):
        raise ValueError(f"gt has {len(gt_pos)} frames, pred {len(pr_pos)}")
    if offsets is None:
        offsets = getattr(gt, "offsets", None)
        if offsets is None:
            raise ValueError("pass offsets= (the ground truth has no .offsets)")
    offsets = np.asarray(offsets, dtype=np.float64)
    err_m = np.linalg.norm(pr_pos - gt_pos, axis=-1)  # (N, 22)
    err = err_m * CM
    window = worst_window(err.mean(axis=1), int(round(max_seconds * fps)))
    stride = max(1, int(round(fps / out_fps)))
    # Camera target: the ground-truth pelvis, smoothed over half a second so the view does not shake
    # (its height too: a climbing body stays in view), never below standing pelvis height.
    pelvis = gt_pos[:, 0].copy()
    pelvis[:, 2] -= floor
    k = max(1, int(fps // 2))
    kernel = np.ones(k) / k
    for axis in range(3):
        padded = np.pad(pelvis[:, axis], (k // 2, k - 1 - k // 2), mode="edge")
        pelvis[:, axis] = np.convolve(padded, kernel, mode="valid")
    pelvis[:, 2] = np.maximum(pelvis[:, 2], 0.9)
    r = BodyRenderer(size, size, azimuth=120.0, elevation=-12.0)
    try:
        for t in range(window.start, window.stop, stride):
            g = (gt_trans[t], gt_local[t])
            left = r.draw_ground_truth(offsets, floor, g, lookat=pelvis[t])
            right = r.draw(offsets, floor, g, (pr_trans[t], pr_local[t], err_m[t]), lookat=pelvis[t])
            left = _label(left, [f"ground truth {title}".strip()])
            right = _label(right, [f"{pred_name}: {err[t].mean():.1f} cm"], colorbar=True)
            yield np.concatenate([left, right], axis=1)
    finally:
        r.close()


class VideoWriteError(OSError):
    """A video could not be written whole (disk full, encoder failure): nothing is put in its place."""


def _frames_in(path: Path) -> int:
    """Frames of a written MP4 or GIF, read back from the file (a truncated file has fewer, or none)."""
    if path.suffix.lower() == ".gif":
        from PIL import Image

        with Image.open(path) as im:
            return int(getattr(im, "n_frames", 1))
    import imageio_ffmpeg

    return int(imageio_ffmpeg.count_frames_and_secs(str(path))[0])


def _atomic_video(path: Path, write: Callable[[Path], int]) -> Path:
    """Write a video to a temporary file beside ``path`` (``write`` returns the frames it wrote), check
    that the file holds them all, then rename it over ``path``: a full disk or a failing encoder leaves the
    previous file (or none), never a truncated one reported as written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        expected = write(Path(tmp))
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())  # a full disk fails here rather than later
        try:
            found = _frames_in(Path(tmp))
        except Exception as err:  # noqa: BLE001 - any unreadable file is a failed write
            raise VideoWriteError(
                f"{path}: the written video is unreadable ({err}); nothing was saved"
            ) from err
        gif_merged = path.suffix.lower() == ".gif" and 1 <= found <= expected  # GIFs merge repeated frames
        if found != expected and not gif_merged:
            raise VideoWriteError(
                f"{path}: {found} of {expected} frames were written (disk full?); nothing was saved"
            )
        os.chmod(tmp, 0o644)  # mkstemp makes files private; a video is meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_mp4(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float) -> Path:
    """H.264 MP4 (yuv420p, plays in browsers) of uint8 RGB frames whose sides are multiples of 16."""

    def write(tmp: Path) -> int:
        count = 0
        with imageio.get_writer(
            tmp,
            format="FFMPEG",
            fps=fps,
            codec="libx264",
            pixelformat="yuv420p",
            quality=7,
            macro_block_size=16,
        ) as w:
            for f in frames:
                w.append_data(f)
                count += 1
        return count

    return _atomic_video(Path(path), write)


def write_gif(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float, scale: int = 1) -> Path:
    """Looping GIF, every frame subsampled by ``scale`` in both directions (GIFs are large)."""
    small = [np.ascontiguousarray(f[::scale, ::scale]) for f in frames]
    if not small:
        raise ValueError(f"{path}: no frames to write")

    def write(tmp: Path) -> int:
        imageio.mimsave(tmp, small, format="GIF", duration=1000.0 / fps, loop=0)
        return len(small)

    return _atomic_video(Path(path), write)


def render_comparison(
    gt: Any,
    pred: Any,
    floor: float,
    fps: float,
    mp4: str | os.PathLike | None,
    gif: str | os.PathLike | None = None,
    out_fps: float = 20.0,
    max_seconds: float = 6.0,
    title: str = "",
    pred_name: str = "prediction",
    size: int = 320,
    offsets: np.ndarray | None = None,
) -> list[Path]:
    """Render once (see :func:`comparison_frames`: ``gt`` and ``pred`` are motions), write the MP4 and/or
    the GIF; returns the paths written."""
    frames = list(
        comparison_frames(
            gt,
            pred,
            floor,
            fps,
            out_fps=out_fps,
            max_seconds=max_seconds,
            size=size,
            title=title,
            pred_name=pred_name,
            offsets=offsets,
        )
    )
    rate = fps / max(1, int(round(fps / out_fps)))
    written = []
    if mp4 is not None:
        written.append(write_mp4(mp4, frames, rate))
    if gif is not None:
        written.append(write_gif(gif, frames[::2], rate / 2))
    return written
