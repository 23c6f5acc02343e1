"""Folders of motion files -> folders of converted clips, and the protocol splits built on them.

``import_folder`` converts every motion file under a folder (those of the registered importers,
:mod:`jlm_env.data.importers`: .bvh/.amc/.npz built in) to ``out/<clip_id>.npz`` (60 fps, floor and contacts
set), in parallel, resumably, keeping good clips when some files are bad, and indexes them in
``out/index.json``. ``load_split`` does this on first use for the clips of one protocol split, in the cache,
as the protocol's registered data source says (:mod:`jlm_env.data.protocols`).
"""

from __future__ import annotations

import ctypes
import fcntl
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
import warnings
import zipfile
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from jlm_env.data.floor import put_on_floor
from jlm_env.data.importers import DATA_HELP, ImportOptions, find_motion_files, read_motion_file
from jlm_env.data.protocols import Protocol, get_protocol, get_source
from jlm_env.data.resample import resample as resample_clip
from jlm_env.data.retarget import MotionImportError
from jlm_env.io_utils import atomic_write_json, remove_temporaries
from jlm_env.motion import DamagedClipError, MotionClip
from jlm_env.paths import cache_dir, shared_data_dir
from jlm_env.recipe import Recipe, recipe_for
from jlm_env.skeleton import HEAD, TRACKED

INDEX_NAME = "index.json"
INDEX_VERSION = 1
#: One JSON line per clip finished since ``index.json`` was last written (see :class:`DatasetIndex`).
JOURNAL_NAME = ".index.journal"
#: Finished clips between two folds of the journal into ``index.json`` during an import.
FOLD_EVERY = 1000
#: Held shared by every running import of a folder; exclusive (no other import running) to clean up.
IMPORT_LOCK_NAME = ".import.lock"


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
    fewer frames than ``min_frames`` (kept so that a re-run does not convert them again).

    The index is incremental: :func:`import_folder` appends each finished clip's entry to the journal
    ``out/.index.journal`` (one JSON line, O(1) per clip) and folds the journal into ``index.json`` when it
    ends (normally or interrupted) and every :data:`FOLD_EVERY` clips. :meth:`load` reads both, so a killed
    import loses no finished clip and its re-run converts only what is left."""

    root: Path
    options: dict[str, Any]
    clips: dict[str, dict[str, Any]]
    too_short: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def load(cls, root: str | Path) -> DatasetIndex:
        """``index.json`` plus the journal's entries of the same options (the journal alone, with its
        latest options, when there is no ``index.json`` yet)."""
        root = Path(root)
        path = root / INDEX_NAME
        journal = _read_journal(root)
        if not path.is_file():
            if not journal:
                raise FileNotFoundError(
                    f"{path}: no index (import a folder first: jlm-env data import SRC --out {root})"
                )
            index = cls(root, dict(journal[-1][0]), {})
        else:
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
                index = cls(root, dict(data["options"]), dict(data["clips"]), dict(data.get("too_short", {})))
            except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as err:
                raise ValueError(f"{path}: not a jlm-env dataset index ({err!r})") from None
        for options, cid, entry in journal:
            if options == index.options:
                index._put(cid, entry)
        return index

    def _put(self, cid: str, entry: dict[str, Any]) -> None:
        """Enter ``entry`` under ``cid`` in :attr:`clips` or, when it has that key, :attr:`too_short`."""
        self.clips.pop(cid, None)
        self.too_short.pop(cid, None)
        (self.too_short if "too_short" in entry else self.clips)[cid] = entry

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

    def journal(self, cid: str, entry: dict[str, Any]) -> None:
        """Append one finished clip's entry to the journal (under the folder's index lock): it survives a
        kill of this process the moment this returns."""
        line = json.dumps({"options": self.options, "id": cid, "entry": entry}) + "\n"
        with _index_lock(self.root), open(self.root / JOURNAL_NAME, "a", encoding="utf-8") as f:
            f.write(line)

    def save_merged(self, updates: dict[str, dict[str, Any]]) -> Path:
        """Add ``updates`` (entries of :attr:`clips`, or of :attr:`too_short` when they have that key) to
        the index on disk (re-read under a lock, journal included), write it and empty the journal:
        several processes importing into one folder (e.g. two splits into the cache) do not drop each
        other's clips."""
        self.root.mkdir(parents=True, exist_ok=True)
        with _index_lock(self.root):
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
            path = self.save()
            (self.root / JOURNAL_NAME).unlink(missing_ok=True)  # folded into index.json
            return path

    def clip_path(self, clip_id: str) -> Path:
        return self.root / f"{clip_id}.npz"

    def load_clip(self, clip_id: str) -> MotionClip:
        if clip_id not in self.clips:
            raise KeyError(f"{self.root / INDEX_NAME}: no clip {clip_id!r}")
        return MotionClip.load(self.clip_path(clip_id))

    @property
    def total_frames(self) -> int:
        return sum(int(c["frames"]) for c in self.clips.values())


@contextmanager
def _index_lock(root: Path) -> Iterator[None]:
    """The folder's index lock (``.index.lock``, exclusive) held for the block."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".index.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _read_journal(root: Path) -> list[tuple[dict[str, Any], str, dict[str, Any]]]:
    """(options, clip id, entry) of each whole line of the journal; a line cut short by a kill is skipped."""
    try:
        text = (root / JOURNAL_NAME).read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return []
    out = []
    for line in text.splitlines():
        try:
            rec = json.loads(line)
            options, cid, entry = dict(rec["options"]), str(rec["id"]), dict(rec["entry"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        out.append((options, cid, entry))
    return out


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
    """Import one file, resample it to ``options.fps`` and put it on its floor with its contacts (by
    ``options.floor`` and ``options.contacts``: :func:`jlm_env.data.floor.put_on_floor`). Raises
    :class:`ClipTooShort` below ``options.min_frames`` frames."""
    clip = read_motion_file(path, options, clip_id)
    if clip.num_frames < 2:
        raise MotionImportError(f"{path}: only {clip.num_frames} frame(s) after import (need at least 2)")
    clip = resample_clip(clip, options.fps, options.resample)
    if clip.num_frames < options.min_frames:
        raise ClipTooShort(
            f"{path}: {clip.num_frames} frame(s) after resampling, fewer than {options.min_frames}"
        )
    if options.credit:
        clip = clip.with_(metadata={**clip.metadata, "credit": options.credit})
    return put_on_floor(clip, options.floor, options.contacts)


def _looks_whole(clip_path: Path) -> bool:
    """The converted file is there and ends as a zip does (a truncated one is converted again; deeper
    damage is found when it is loaded, :func:`load_split`)."""
    try:
        return clip_path.is_file() and zipfile.is_zipfile(clip_path)
    except OSError:
        return False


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


# ----------------------------------------------------------------------------------- worker processes

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _worker_init(parent_pid: int) -> None:
    """Pool worker start-up: leave Ctrl-C to the parent (which stops the pool at once) and die with the
    parent, even when it is killed (SIGKILL): on Linux by prctl(PR_SET_PDEATHSIG) when the parent forked
    this worker, else by a thread that watches the parent's pid."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if os.getppid() == parent_pid and _kill_me_with_my_parent() and os.getppid() == parent_pid:
        return  # (checked again: the parent may have died before prctl took effect)

    def watch() -> None:
        while _alive(parent_pid):
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _kill_me_with_my_parent() -> bool:
    """prctl(PR_SET_PDEATHSIG, SIGKILL) on Linux; False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL) == 0
    except (OSError, AttributeError):
        return False


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stop_pool(pool: ProcessPoolExecutor, futures: Iterable[Future]) -> None:
    """Stop a pool now: cancel what has not started, kill the workers (what they were converting is left
    unwritten: :func:`jlm_env.io_utils.atomic_write` never leaves half a clip) and wait for them to go."""
    for fut in futures:
        fut.cancel()
    procs = list((getattr(pool, "_processes", None) or {}).values())  # shutdown() forgets them
    for proc in procs:
        proc.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.join(timeout=5)


@contextmanager
def _import_lock(out: Path, started: float) -> Iterator[None]:
    """Hold ``out/.import.lock`` shared for an import; first, when no other import of ``out`` is running
    (the lock can be taken exclusive), remove the temporaries killed imports left (older than this run)."""
    with open(out / IMPORT_LOCK_NAME, "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pass  # another import is writing here: its temporaries are not stale
        else:
            remove_temporaries(out, started)  # our .NAME.XXXXXXXX.tmp only, older than this run
        fcntl.flock(lock, fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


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
    are listed in the report and the rest is kept. Each finished clip is indexed at once (the journal,
    :class:`DatasetIndex`), so an interrupted or killed import loses nothing it finished; on Ctrl-C the
    pool stops at once (pending files cancelled, workers killed), the index is written and
    KeyboardInterrupt propagates. Workers die with this process, however it ends. Temporaries a killed
    import left in ``out`` are removed at the start (when no other import of ``out`` is running).
    """
    started = time.time()
    src, out = Path(src), Path(out)
    options = options or ImportOptions(fps=fps, resample=resample, **option_fields)
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise ValueError(f"workers must be a whole number of processes, got {workers!r}")
    rels = [Path(p) for p in only] if only is not None else find_motion_files(src)
    if only is None and out.resolve().is_relative_to(src.resolve()):  # never re-import our own output
        rels = [r for r in rels if not (src / r).resolve().is_relative_to(out.resolve())]
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no such folder. {DATA_HELP}")
    out.mkdir(parents=True, exist_ok=True)
    with _import_lock(out, started):
        return _import_locked(src, out, rels, options, workers, progress, started)


def _import_locked(
    src: Path,
    out: Path,
    rels: list[Path],
    options: ImportOptions,
    workers: int,
    progress: bool,
    started: float,
) -> ImportReport:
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
        if entry and (entry.get("size"), entry.get("mtime_ns")) == _stat(path):
            target = index.clip_path(cid)
            if "too_short" in entry or _looks_whole(target):
                (report.too_short if "too_short" in entry else report.skipped).append(cid)
                continue
            if target.exists():
                warnings.warn(
                    f"{target}: damaged clip file (not a whole .npz): converting {path} again", stacklevel=3
                )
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
            return
        index._put(cid, result)
        updates[cid] = result
        index.journal(cid, result)  # indexed the moment it is finished: a kill loses nothing
        (report.too_short if "too_short" in result else report.imported).append(cid)
        if len(updates) % FOLD_EVERY == 0:
            index.save_merged(updates)

    if options.body_model is None and any(Path(j[0]).suffix.lower() == ".npz" for j in jobs):
        warnings.warn(
            f"{src}: no body model given: AMASS files use the mean-shape "
            f"{'male' if options.paper_mode else 'per-gender'} SMPL table skeleton (betas ignored); pass "
            "body_model / --body-model for the true shape",
            stacklevel=3,
        )
    bar = tqdm(total=len(jobs), desc=f"import {src.name}", unit="file", disable=not progress or not jobs)
    try:
        if workers <= 1 or len(jobs) <= 1:
            for source, target, cid in jobs:
                try:
                    done(cid, source, _convert_job(source, target, cid, options))
                except Exception as err:  # noqa: BLE001 - a bad file must not stop the others
                    done(cid, source, err)
                bar.update()
        else:
            pool = ProcessPoolExecutor(
                max_workers=min(workers, len(jobs)),
                # forked (registered importers are inherited; PR_SET_PDEATHSIG ties them to this process)
                mp_context=multiprocessing.get_context("fork") if sys.platform.startswith("linux") else None,
                initializer=_worker_init,
                initargs=(os.getpid(),),
            )
            futures: dict[Future, tuple[str, str]] = {}
            try:
                futures = {pool.submit(_convert_job, s, t, c, options): (c, s) for s, t, c in jobs}
                for fut in as_completed(futures):
                    cid, source = futures[fut]
                    try:
                        done(cid, source, fut.result())
                    except Exception as err:  # noqa: BLE001
                        done(cid, source, err)
                    bar.update()
            except BaseException:  # Ctrl-C (or a failure here): stop converting now, not in 15 s
                _stop_pool(pool, futures)
                unfinished = {f"{c}.npz" for c, _ in futures.values()} - {f"{c}.npz" for c in updates}
                remove_temporaries(out, time.time() + 1, unfinished)  # what the killed workers were writing
                raise
            pool.shutdown(wait=True)
    finally:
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
    split_file: str | Path | None = None,
) -> SplitClips:
    """The clips of one split of a protocol, at ``fps`` with floor height and contacts set.

    On first use the split's files are converted into ``cache`` (default ``cache_dir()/<source>``, e.g.
    ``.cache/v3/cmu-bvh``; a suffix names a non-default rate/method/recipe/shape); later calls just load
    them. ``data_dir`` (default ``$JLM_ENV_DATA`` or ``../shared/data``) holds ``cmu-bvh/`` or the AMASS
    subsets. ``recipe`` (default: the protocol's, :func:`jlm_env.recipe.recipe_for`) sets the resampling,
    the shortest clip kept, the contact rule and the AMASS body (paper: male, zero betas). Files with too few
    frames are left out and named in the result's ``skipped_short``.

    Raises:
        FileNotFoundError: no data, or files of the split missing (the message says how to get them).
        MotionImportError: some files of the split could not be converted (each named).
    """
    if protocol.startswith(FOLDER_PREFIX):
        return load_folder_split(protocol.removeprefix(FOLDER_PREFIX), split, split_file, progress)
    if split_file is not None:
        raise ValueError(
            f"--split-file is for folder:DIR protocols; protocol {protocol!r} has its own splits"
        )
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
        _load_or_rebuild(
            folder,
            cache,
            [r for r in rels if clip_id_for(r) not in short],
            options,
            workers,
            progress,
            f"{protocol}/{split}",
        ),
        recipe=recipe,
        skipped_short=sorted(short),
        import_options=asdict(options),
    )
    for c in clips:
        c.metadata.setdefault("protocol", protocol)
    return clips


def _load_or_rebuild(
    folder: Path,
    cache: Path,
    rels: list[Path],
    options: ImportOptions,
    workers: int,
    progress: bool,
    what: str,
) -> list[MotionClip]:
    """The cached clips of ``rels`` (in order). A damaged cache file (truncated, corrupted) is rebuilt from
    its source with a warning naming it; a clip that still cannot be read raises MotionImportError."""
    loaded: dict[Path, MotionClip] = {}
    damaged: dict[Path, str] = {}
    for r in tqdm(rels, desc=f"load {what}", unit="clip", disable=not progress):
        try:
            loaded[r] = MotionClip.load(cache / f"{clip_id_for(r)}.npz")
        except DamagedClipError as err:
            damaged[r] = str(err)
    if damaged:
        for r, err in damaged.items():
            warnings.warn(f"{err}: rebuilding it from {folder / r}", stacklevel=3)
            (cache / f"{clip_id_for(r)}.npz").unlink(missing_ok=True)
        report = import_folder(folder, cache, workers=workers, progress=False, only=damaged, options=options)
        if report.failed:
            raise MotionImportError(
                f"{what}: {len(report.failed)} damaged cached clip(s) could not be rebuilt:\n"
                + "\n".join(f"  {k}: {v}" for k, v in sorted(report.failed.items()))
            )
        for r in damaged:
            loaded[r] = MotionClip.load(cache / f"{clip_id_for(r)}.npz")
    return [loaded[r] for r in rels]


#: ``folder:DIR``: the clips of a folder written by ``jlm-env data import`` (see :func:`load_folder_split`).
FOLDER_PREFIX = "folder:"
#: Without a split file, every TEST_EVERY-th clip of a folder (sorted by id, from the first) is test.
TEST_EVERY = 5
SPLITS = ("train", "test", "all")


def folder_split_ids(ids: Sequence[str], split: str, split_file: str | Path | None = None) -> list[str]:
    """The ids of ``split`` of a folder's clips: those listed in ``split_file`` (one id a line, ``#``
    comments) are test and the rest train; without one, every :data:`TEST_EVERY`-th id (sorted) is test;
    ``"all"`` is every clip."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    ids = sorted(ids)
    if split_file is not None:
        path = Path(split_file)
        if not path.is_file():
            raise FileNotFoundError(f"--split-file {path}: no such file (one test clip id a line)")
        listed = [ln.split("#")[0].strip() for ln in path.read_text(encoding="utf-8-sig").splitlines()]
        test = [i for i in listed if i]
        unknown = sorted(set(test) - set(ids))
        if unknown:
            raise ValueError(
                f"--split-file {path}: clip id(s) {unknown[:5]} are not in the folder ({len(ids)} clips)"
            )
    else:
        test = ids[::TEST_EVERY]
    chosen = {"test": set(test), "train": set(ids) - set(test), "all": set(ids)}[split]
    return [i for i in ids if i in chosen]


def load_folder_split(
    root: str | Path, split: str = "test", split_file: str | Path | None = None, progress: bool = True
) -> SplitClips:
    """The clips of one split of a folder written by ``jlm-env data import`` (:func:`folder_split_ids`),
    as they were imported (their recipe is read from the folder's index.json)."""
    index = DatasetIndex.load(root)
    ids = folder_split_ids(index.clips, split, split_file)
    if not ids:
        raise ValueError(f"{root}: the {split} split of its {len(index.clips)} clip(s) is empty")
    opts = index.options
    recipe = Recipe(
        resample=opts.get("resample", "slerp"),
        min_frames=int(opts.get("min_frames", 2)),
        contacts=opts.get("contacts", "ours"),
        body="paper" if opts.get("paper_mode") else "true-shape",
    )
    clips = [
        index.load_clip(i) for i in tqdm(ids, desc=f"load {Path(root).name}/{split}", disable=not progress)
    ]
    for c in clips:
        c.metadata.setdefault("protocol", f"{FOLDER_PREFIX}{root}")
    return SplitClips(clips, recipe=recipe, skipped_short=sorted(index.too_short), import_options=opts)


class SplitClips(list):
    """The clips of a split (a list), with the ``recipe`` they were prepared by, the ids of the files left
    out for having fewer than its ``min_frames`` frames (``skipped_short``) and the import options."""

    def __init__(
        self,
        clips: Iterable[MotionClip],
        recipe: Recipe,
        skipped_short: list[str],
        import_options: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(clips)
        self.recipe = recipe
        self.skipped_short = skipped_short
        self.import_options = dict(import_options or {})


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
