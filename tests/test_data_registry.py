"""One registration per thing: a toy motion format, and a toy protocol drawing on a toy data source, each
registered in this file alone, go through find_motion_files, import_folder and load_split like the built-in
ones; the built-in names are all listed, a name registered twice is refused, an unknown one is a clear
error naming the known ones."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from jlm_env.data.dataset import DatasetIndex, find_motion_files, import_folder, load_split, read_motion_file
from jlm_env.data.importers import ImportOptions, available_importers, register_importer
from jlm_env.data.protocols import (
    NAMES,
    DataSource,
    Protocol,
    available_protocols,
    available_sources,
    get_protocol,
    get_source,
    register_protocol,
    register_source,
)
from jlm_env.data.retarget import MotionImportError
from jlm_env.motion import MotionClip
from jlm_env.paths import CACHE_VERSION
from jlm_env.rotations import Y_UP_TO_Z_UP
from jlm_env.skeleton import NUM_JOINTS, Skeleton

TOY = ".toymo"
BUILTIN_PROTOCOLS = (
    "cmu-sample",
    "cmu-sample-xsub",
    "amass-p1",
    "amass-p2-cmu",
    "amass-p2-bml",
    "amass-p2-hdm05",
    "amass-p3",
)


@register_importer("toy-text", (TOY,), "test only: a line 'fps N', then one pelvis height (m) a line")
def _read_toy(path: Path, options: ImportOptions, clip_id: str) -> MotionClip:
    """A T-pose gliding along x at the file's pelvis heights."""
    header, *lines = path.read_text(encoding="utf-8").splitlines()
    fps, height = float(header.removeprefix("fps ")), np.array([float(v) for v in lines])
    T = len(height)
    local = np.tile(np.eye(3), (T, NUM_JOINTS, 1, 1))
    local[:, 0] = Y_UP_TO_Z_UP
    root = np.stack([np.arange(T) / fps * 0.5, np.zeros(T), height], axis=-1)
    offsets = Skeleton.smpl(options.gender).offsets
    meta = {"format": "toy-text"}
    return MotionClip(fps, root, local, offsets, clip_id=clip_id, source=str(path), metadata=meta)


def _toy_files(protocol: Protocol, split: str, folder: Path) -> list[Path]:
    return [Path(f"{i}{TOY}") for i in protocol.ids(split)]


register_source(DataSource("toy-walks", "test only: <id>.toymo files", _toy_files, marker=f"*{TOY}"))


@register_protocol("toy-protocol")
def _toy_protocol(name: str, splits_dir: str | Path | None) -> Protocol:
    return Protocol(name, "toy-walks", train=("walk_a", "walk_b"), test=("walk_c",))


@pytest.fixture
def toy_data(tmp_path: Path) -> Path:
    """``data/toy-walks/walk_{a,b,c}.toymo``: 45 frames at 30 fps each, and a file no importer reads."""
    folder = tmp_path / "data" / "toy-walks"
    folder.mkdir(parents=True)
    for k, name in enumerate(("walk_a", "walk_b", "walk_c")):
        heights = 0.93 + 0.01 * k + 0.005 * np.sin(np.arange(45) / 5.0)
        (folder / f"{name}{TOY}").write_text("fps 30\n" + "\n".join(f"{h:.4f}" for h in heights) + "\n")
    (folder / "notes.txt").write_text("not a motion\n")
    return tmp_path / "data"


def test_builtin_and_registered_names_are_listed() -> None:
    formats = {i.name: i.suffixes for i in available_importers()}
    assert {k: formats[k] for k in ("bvh", "asf-amc", "amass")} == {
        "bvh": (".bvh",),
        "asf-amc": (".amc",),
        "amass": (".npz",),
    }
    assert formats["toy-text"] == (TOY,)
    assert NAMES == BUILTIN_PROTOCOLS and available_protocols()[: len(NAMES)] == NAMES
    assert "toy-protocol" in available_protocols()
    assert set(available_sources()) >= {"cmu-bvh", "amass", "toy-walks"}


def test_unknown_names_are_clear_errors_listing_the_known_ones(tmp_path: Path) -> None:
    known = ", ".join(available_protocols())
    assert all(n in known for n in (*BUILTIN_PROTOCOLS, "toy-protocol"))
    with pytest.raises(ValueError, match=re.escape(f"unknown protocol 'nope'; expected one of {known}")):
        get_protocol("nope")
    with pytest.raises(ValueError, match=r"unknown data source 'nope'; expected one of cmu-bvh, amass, "):
        get_source("nope")
    bad = tmp_path / "walk.xyz"
    bad.write_text("")
    expected = f"{bad}: unknown motion file type '.xyz' (expected .amc, .bvh, .npz, {TOY})"
    with pytest.raises(MotionImportError, match=re.escape(expected)):
        read_motion_file(bad)


def test_a_name_or_suffix_registered_twice_is_refused() -> None:
    with pytest.raises(ValueError, match="importer 'bvh' is already registered"):
        register_importer("bvh", (".bvh2",), "again")(_read_toy)
    with pytest.raises(ValueError, match=r"suffix\(es\) already registered: \{'.bvh': 'bvh'\}"):
        register_importer("other-bvh", (".BVH",), "the same suffix")(_read_toy)
    with pytest.raises(ValueError, match="protocol 'cmu-sample' is already registered"):
        register_protocol("cmu-sample")(_toy_protocol)
    with pytest.raises(ValueError, match="data source 'amass' is already registered"):
        register_source(get_source("amass"))


def test_toy_format_imports_a_folder(toy_data: Path, tmp_path: Path) -> None:
    src = toy_data / "toy-walks"
    assert [str(p) for p in find_motion_files(src)] == [f"walk_a{TOY}", f"walk_b{TOY}", f"walk_c{TOY}"]
    assert read_motion_file(src / f"walk_a{TOY}").fps == 30.0  # its own rate
    report = import_folder(src, tmp_path / "out", workers=1, progress=False)
    assert report.ok and sorted(report.imported) == ["walk_a", "walk_b", "walk_c"]
    index = DatasetIndex.load(tmp_path / "out")
    assert {c["format"] for c in index.clips.values()} == {"toy-text"}
    clip = index.load_clip("walk_b")
    assert clip.fps == 60.0 and clip.contacts is not None and clip.floor_height is not None


def test_toy_protocol_loads_its_splits_from_its_source(toy_data: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("JLM_ENV_CACHE", str(tmp_path / "cache"))
    train = load_split("toy-protocol", "train", data_dir=toy_data, workers=1, progress=False)
    assert [c.clip_id for c in train] == ["walk_a", "walk_b"]
    assert all(c.fps == 60.0 and c.metadata["protocol"] == "toy-protocol" for c in train)
    cache = tmp_path / "cache" / CACHE_VERSION
    assert set(DatasetIndex.load(cache / "toy-walks").clips) == {"walk_a", "walk_b"}
    test = load_split("toy-protocol", "test", data_dir=toy_data / "toy-walks", fps=30.0, progress=False)
    assert [c.clip_id for c in test] == ["walk_c"] and test[0].fps == 30.0  # data_dir is the source folder
    assert (cache / "toy-walks-30fps-slerp" / "walk_c.npz").is_file()
    (toy_data / "toy-walks" / f"walk_c{TOY}").unlink()
    with pytest.raises(FileNotFoundError, match=r"toy-protocol \(test\): 1 file\(s\) missing"):
        load_split("toy-protocol", "test", data_dir=toy_data, progress=False)
    with pytest.raises(FileNotFoundError, match=r"holds no toy-walks data"):
        load_split("toy-protocol", "test", data_dir=tmp_path / "cache", progress=False)


@pytest.mark.parametrize(
    ("source", "fps", "resample", "body_model", "paper_mode", "name", "applied"),
    [
        ("cmu-bvh", 60.0, "slerp", "models", True, "cmu-bvh", (None, False)),
        ("cmu-bvh", 30.0, "stride", None, False, "cmu-bvh-30fps-stride", (None, False)),
        ("amass", 60.0, "slerp", None, True, "amass", (None, True)),
        ("amass", 60.0, "slerp", None, False, "amass-true-shape", (None, False)),
        ("amass", 60.0, "slerp", "models", False, "amass-true-shape-bodymodel", ("models", False)),
        ("amass", 30.0, "stride", "models", True, "amass-30fps-stride-bodymodel", ("models", True)),
    ],
)
def test_builtin_sources_keep_their_options_and_cache_names(
    source: str,
    fps: float,
    resample: str,
    body_model: str | None,
    paper_mode: bool,
    name: str,
    applied: tuple[str | None, bool],
) -> None:
    """What load_split passes each source and the cache folder it names (AMASS options only for AMASS)."""
    src = get_source(source)
    options = src.import_options(
        ImportOptions(fps=fps, resample=resample, body_model=body_model, paper_mode=paper_mode)
    )
    assert (options.fps, options.resample) == (fps, resample)
    assert (options.body_model, options.paper_mode) == applied
    assert src.cache_name(options) == name
