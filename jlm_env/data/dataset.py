"""Folders of motion files -> folders of converted clips, and the protocol splits built on them.

``import_folder`` converts every motion file under a folder (those of the registered importers,
:mod:`jlm_env.data.importers`: .bvh/.amc/.npz built in) to ``out/<clip_id>.npz`` (60 fps, floor and contacts
set), in parallel, resumably, keeping good clips when some files are bad, and indexes them in
``out/index.json``. ``load_split`` does this on first use for the clips of one protocol split, in the cache,
as the protocol's registered data source says (:mod:`jlm_env.data.protocols`).
"""

from __future__ import annotations

import fcntl
import json
import warnings
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from jlm_env.data.contacts import with_floor_and_contacts
from jlm_env.data.importers import DATA_HELP, ImportOptions, find_motion_files, read_motion_file
from jlm_env.data.protocols import Protocol, get_protocol, get_source
from jlm_env.data.resample import resample as resample_clip
from jlm_env.data.retarget import MotionImportError
from jlm_env.io_utils import atomic_write_json
from jlm_env.motion import MotionClip
from jlm_env.paths import cache_dir, shared_data_dir
from jlm_env.recipe import Recipe, recipe_for
from jlm_env.skeleton import HEAD, TRACKED

INDEX_NAME = "index.json"
INDEX_VERSION = 1


@dataclass
class ImportReport:
    """What :func:`import_folder` did: clip ids imported, skipped (already done) and too short (fewer
    frames than ``min_frames``: not imported), and ``failed`` (source path -> error)."""

    out: Path
    imported: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    too_short: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed

    def summary(self) -> str:
        lines = [
            f"{self.out}: {len(self.imported)} imported, {len(self.skipped)} already done, "
            f"{len(self.too_short)} too short (skipped), {len(self.failed)} failed"
        ]
        lines += [f"  FAILED {src}: {err}" for src, err in sorted(self.failed.items())]
        return "\n".join(lines)


@dataclass
class DatasetIndex:
    """``out/index.json``: the converted clips of a folder.

    ``clips`` maps clip id -> {frames, fps, source, format, skeleton, floor_height, size, mtime_ns};
    ``too_short`` clip id -> {too_short (why), source, size, mtime_ns} of files not imported for having
    fewer frames than ``min_frames`` (kept so that a re-run does not convert them again)."""

    root: Path
    options: dict[str, Any]
    clips: dict[str, dict[str, Any]]
    too_short: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def load(cls, root: str | Path) -> DatasetIndex:
        root = Path(root)
        path = root / INDEX_NAME
        if not path.is_file():
            raise FileNotFoundError(
                f"{path}: no index (import a folder first: jlm-env data import SRC --out {root})"
            )
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            return cls(root, dict(data["options"]), dict(data["clips"]), dict(data.get("too_short", {})))
        except (json.JSONDecodeError, KeyError, TypeError) as err:
            raise ValueError(f"{path}: not a jlm-env dataset index ({err!r})") from None

    def save(self) -> Path:
        return atomic_write_json(
            self.root / INDEX_NAME,
            {
                "version": INDEX_VERSION,
                "options": self.options,
                "clips": dict(sorted(self.clips.items())),
                "too_short": dict(sorted(self.too_short.items())),
            },
        )

    def save_merged(self, updates: dict[str, dict[str, Any]]) -> Path:
        """Add ``updates`` (entries of :attr:`clips`, or of :attr:`too_short` when they have that key) to
        the index on disk (re-read under a lock) and write it: several processes importing into one folder
        (e.g. two splits into the cache) do not drop each other's clips."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".index.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                try:
                    disk = DatasetIndex.load(self.root)
                    same = disk.options == self.options
                    base, base_short = (disk.clips, disk.too_short) if same else ({}, {})
                except (FileNotFoundError, ValueError):
                    base, base_short = {}, {}
                short = {k: v for k, v in updates.items() if "too_short" in v}
                done = {k: v for k, v in updates.items() if "too_short" not in v}
                self.clips = {k: v for k, v in {**base, **self.clips, **done}.items() if k not in short}
                self.too_short = {
                    k: v for k, v in {**base_short, **self.too_short, **short}.items() if k not in done
                }
                return self.save()
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    def clip_path(self, clip_id: str) -> Path:
        return self.root / f"{clip_id}.npz"

    def load_clip(self, clip_id: str) -> MotionClip:
        if clip_id not in self.clips:
            raise KeyError(f"{self.root / INDEX_NAME}: no clip {clip_id!r}")
        return MotionClip.load(self.clip_path(clip_id))

    @property
    def total_frames(self) -> int:
        return sum(int(c["frames"]) for c in self.clips.values())


# ---------------------------------------------------------------------------------------- one file


def clip_id_for(rel_path: str | Path) -> str:
    """Clip id of a file relative to the imported folder: the path without suffix, '/' -> '__'."""
    rel = Path(rel_path)
    return "__".join(rel.with_suffix("").parts)


class ClipTooShort(MotionImportError):
    """A file whose clip has fewer than ``ImportOptions.min_frames`` frames after resampling: skipped, not
    imported (the released preparation skips sequences of <= 10 frames)."""


def convert_file(
    path: str | Path, options: ImportOptions = ImportOptions(), clip_id: str | None = None
) -> MotionClip:
    """Import one file, resample it to ``options.fps`` and set its floor and contacts (by
    ``options.contacts``). Raises :class:`ClipTooShort` below ``options.min_frames`` frames."""
    clip = read_motion_file(path, options, clip_id)
    if clip.num_frames < 2:
        raise MotionImportError(f"{path}: only {clip.num_frames} frame(s) after import (need at least 2)")
    clip = resample_clip(clip, options.fps, options.resample)
    if clip.num_frames < options.min_frames:
        raise ClipTooShort(
            f"{path}: {clip.num_frames} frame(s) after resampling, fewer than {options.min_frames}"
        )
    return with_floor_and_contacts(clip, options.contacts)


def _stat(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_size, st.st_mtime_ns


def _convert_job(src_path: str, out_path: str, clip_id: str, options: ImportOptions) -> dict[str, Any]:
    """Worker: convert and save one file; returns its index entry (runs in a child process)."""
    path = Path(src_path)
    size, mtime = _stat(path)
    with warnings.catch_warnings():  # import_folder says it once for the whole folder
        warnings.filterwarnings("ignore", message=".*no body model given")
        try:
            clip = convert_file(path, options, clip_id)
        except ClipTooShort as err:  # indexed as such, so that a re-run does not try again
            return {"too_short": str(err), "source": str(path), "size": size, "mtime_ns": mtime}
    clip.save(out_path)
    return {
        "frames": clip.num_frames,
        "fps": clip.fps,
        "source": str(path),
        "format": clip.metadata.get("format"),
        "skeleton": clip.metadata.get("skeleton"),
        "floor_height": clip.floor_height,
        "size": size,
        "mtime_ns": mtime,
    }


# -------------------------------------------------------------------------------------- a folder


def import_folder(
    src: str | Path,
    out: str | Path,
    fps: float = 60.0,
    resample: str = "slerp",
    workers: int = 2,
    progress: bool = True,
    only: Iterable[str | Path] | None = None,
    options: ImportOptions | None = None,
    **option_fields: Any,
) -> ImportReport:
    """Convert the motion files under ``src`` to ``out/<clip_id>.npz`` and index them in ``out/index.json``.

    Args:
        fps, resample: target rate and method (see :mod:`jlm_env.data.resample`).
        workers: processes (1 = in this process).
        only: relative paths (under ``src``) to convert instead of every file found.
        options: full :class:`ImportOptions` (``fps``/``resample``/``option_fields`` fill one otherwise).
    Clips whose source size and mtime match the index (with the same options) are skipped; files that fail
    are listed in the report and the rest is kept.
    """
    src, out = Path(src), Path(out)
    options = options or ImportOptions(fps=fps, resample=resample, **option_fields)
    rels = [Path(p) for p in only] if only is not None else find_motion_files(src)
    if only is None and out.resolve().is_relative_to(src.resolve()):  # never re-import our own output
        rels = [r for r in rels if not (src / r).resolve().is_relative_to(out.resolve())]
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no such folder. {DATA_HELP}")
    out.mkdir(parents=True, exist_ok=True)
    opts = asdict(options)
    try:
        index = DatasetIndex.load(out)
        if index.options != opts:
            index = DatasetIndex(out, opts, {})  # other options: everything is redone
    except (FileNotFoundError, ValueError):  # none yet, or unreadable: rebuilt from the files converted now
        index = DatasetIndex(out, opts, {})
    report = ImportReport(out)
    updates: dict[str, dict[str, Any]] = {}
    jobs: list[tuple[str, str, str]] = []
    seen: dict[str, Path] = {}
    for rel in rels:
        path = src / rel
        cid = clip_id_for(rel)
        if cid in seen:
            report.failed[str(path)] = f"clip id {cid!r} already used by {src / seen[cid]}"
            continue
        seen[cid] = rel
        if not path.is_file():
            report.failed[str(path)] = "file not found"
            continue
        entry = index.clips.get(cid) or index.too_short.get(cid)
        if (
            entry
            and ("too_short" in entry or index.clip_path(cid).is_file())
            and (entry.get("size"), entry.get("mtime_ns")) == _stat(path)
        ):
            (report.too_short if "too_short" in entry else report.skipped).append(cid)
            continue
        index.clips.pop(cid, None)
        index.too_short.pop(cid, None)
        jobs.append((str(path), str(index.clip_path(cid)), cid))

    def done(cid: str, source: str, result: dict[str, Any] | BaseException) -> None:
        if isinstance(result, BaseException):
            msg = (
                str(result)
                if isinstance(result, (ValueError, OSError))
                else f"{type(result).__name__}: {result}"
            )
            report.failed[source] = msg if source in msg else f"{source}: {msg}"
        elif "too_short" in result:
            index.too_short[cid] = updates[cid] = result
            report.too_short.append(cid)
        else:
            index.clips[cid] = updates[cid] = result
            report.imported.append(cid)
            if len(report.imported) % 25 == 0:
                index.save_merged(updates)  # progress survives a crash

    if options.body_model is None and any(Path(j[0]).suffix.lower() == ".npz" for j in jobs):
        warnings.warn(
            f"{src}: no body model given: AMASS files use the mean-shape "
            f"{'male' if options.paper_mode else 'per-gender'} SMPL table skeleton (betas ignored); pass "
            "body_model / --body-model for the true shape",
            stacklevel=2,
        )
    bar = tqdm(total=len(jobs), desc=f"import {src.name}", unit="file", disable=not progress or not jobs)
    if workers <= 1 or len(jobs) <= 1:
        for source, target, cid in jobs:
            try:
                done(cid, source, _convert_job(source, target, cid, options))
            except Exception as err:  # noqa: BLE001 - a bad file must not stop the others
                done(cid, source, err)
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_convert_job, s, t, c, options): (c, s) for s, t, c in jobs}
            for fut in as_completed(futures):
                cid, source = futures[fut]
                try:
                    done(cid, source, fut.result())
                except Exception as err:  # noqa: BLE001
                    done(cid, source, err)
                bar.update()
    bar.close()
    index.save_merged(updates)
    return report


# ------------------------------------------------------------------------------------------ splits


def _source_folder(protocol: Protocol, data_dir: str | Path | None) -> Path:
    """``data_dir/<source>`` or ``data_dir`` itself, whichever holds the protocol's data."""
    base = Path(data_dir) if data_dir is not None else shared_data_dir()
    if base is None:
        raise FileNotFoundError(f"protocol {protocol.name}: no motion data found. {DATA_HELP}")
    source = get_source(protocol.source)
    for cand in (base / protocol.source, base):
        if source.holds(cand):
            return cand
    raise FileNotFoundError(
        f"protocol {protocol.name}: {base} holds no {protocol.source} data "
        f"(looked in {base / protocol.source} and {base}). {DATA_HELP}"
    )


def split_files(protocol: Protocol, split: str, folder: Path) -> list[Path]:
    """Relative paths (under the source folder) of the files of a split, as its data source lists them."""
    return get_source(protocol.source).files(protocol, split, folder)


def load_split(
    protocol: str = "cmu-sample",
    split: str = "test",
    data_dir: str | Path | None = None,
    cache: str | Path | None = None,
    fps: float = 60.0,
    progress: bool = True,
    *,
    recipe: Recipe | None = None,
    workers: int = 2,
    splits_dir: str | Path | None = None,
    body_model: str | None = None,
) -> SplitClips:
    """The clips of one split of a protocol, at ``fps`` with floor height and contacts set.

    On first use the split's files are converted into ``cache`` (default ``cache_dir()/<source>``, e.g.
    ``.cache/v2/cmu-bvh``; a suffix names a non-default rate/method/recipe/shape); later calls just load
    them. ``data_dir`` (default ``$JLM_ENV_DATA`` or ``../shared/data``) holds ``cmu-bvh/`` or the AMASS
    subsets. ``recipe`` (default: the protocol's, :func:`jlm_env.recipe.recipe_for`) sets the resampling,
    the shortest clip kept, the contact rule and the AMASS body (paper: male, zero betas). Files with too few
    frames are left out and named in the result's ``skipped_short``.

    Raises:
        FileNotFoundError: no data, or files of the split missing (the message says how to get them).
        MotionImportError: some files of the split could not be converted (each named).
    """
    proto = get_protocol(protocol, splits_dir)
    folder = _source_folder(proto, data_dir)
    rels = split_files(proto, split, folder)
    missing = [str(folder / r) for r in rels if not (folder / r).is_file()]
    if missing:
        raise FileNotFoundError(
            f"protocol {protocol} ({split}): {len(missing)} file(s) missing, e.g. "
            f"{', '.join(missing[:3])}. {DATA_HELP}"
        )
    source = get_source(proto.source)
    recipe = recipe_for(proto.paper) if recipe is None else recipe
    options = source.import_options(ImportOptions.from_recipe(recipe, fps=fps, body_model=body_model))
    cache = Path(cache) if cache is not None else cache_dir() / source.cache_name(options)
    report = import_folder(folder, cache, workers=workers, progress=progress, only=rels, options=options)
    if report.failed:
        raise MotionImportError(
            f"protocol {protocol} ({split}): {len(report.failed)} file(s) failed to import:\n"
            + "\n".join(f"  {k}: {v}" for k, v in sorted(report.failed.items()))
        )
    short = set(report.too_short)
    clips = SplitClips(
        (
            MotionClip.load(cache / f"{clip_id_for(r)}.npz")
            for r in tqdm(rels, desc=f"load {protocol}/{split}", unit="clip", disable=not progress)
            if clip_id_for(r) not in short
        ),
        recipe=recipe,
        skipped_short=sorted(short),
    )
    for c in clips:
        c.metadata.setdefault("protocol", protocol)
    return clips


class SplitClips(list):
    """The clips of a split (a list), with the ``recipe`` they were prepared by and the ids of the files
    left out for having fewer than its ``min_frames`` frames (``skipped_short``)."""

    def __init__(self, clips: Iterable[MotionClip], recipe: Recipe, skipped_short: list[str]) -> None:
        super().__init__(clips)
        self.recipe = recipe
        self.skipped_short = skipped_short


# ------------------------------------------------------------------------------------------- figures


def speed_percentile(clip: MotionClip, joint: int, q: float = 95.0) -> float:
    """``q``-th percentile over frames of a joint's speed |p(t+1) - p(t)| x fps (m/s)."""
    p = clip.joint_positions[:, joint]
    return float(np.percentile(np.linalg.norm(np.diff(p, axis=0), axis=-1) * clip.fps, q))


def sanity_figures(
    index: DatasetIndex, speed_clips: Iterable[str] = ("07_01", "09_01"), progress: bool = False
) -> dict[str, Any]:
    """The checks of shared/data/README.md: total frames, head height (median over all frames, and the
    range of per-clip medians; raw z and above the clip's floor), and 95th-percentile head / left-wrist /
    right-wrist speeds of ``speed_clips`` (those present)."""
    heads, above, per_clip = [], [], []
    speeds: dict[str, list[float]] = {}
    wanted = set(speed_clips)
    for cid in tqdm(sorted(index.clips), desc="stats", unit="clip", disable=not progress):
        clip = index.load_clip(cid)
        z = clip.joint_positions[:, HEAD, 2]
        heads.append(z)
        above.append(z - (clip.floor_height or 0.0))
        per_clip.append(float(np.median(z)))
        if cid in wanted:
            speeds[cid] = [round(speed_percentile(clip, j), 3) for j in TRACKED]
    allz = np.concatenate(heads) if heads else np.zeros(0)
    return {
        "clips": len(index.clips),
        "frames": index.total_frames,
        "minutes": round(sum(c["frames"] / c["fps"] for c in index.clips.values()) / 60.0, 2),
        "median_head_height_m": round(float(np.median(allz)), 3) if allz.size else None,
        "median_head_above_floor_m": round(float(np.median(np.concatenate(above))), 3) if allz.size else None,
        "per_clip_median_head_m": [round(min(per_clip), 3), round(max(per_clip), 3)] if per_clip else None,
        "p95_speed_head_lwrist_rwrist_m_s": speeds,
    }
