"""import_folder (mixed formats, bad files, resuming, workers), DatasetIndex, and the `jlm-env data` CLI."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from jlm_env.cli import main
from jlm_env.data.dataset import DatasetIndex, ImportOptions, clip_id_for, find_motion_files, import_folder
from jlm_env.motion import MotionClip

SMALL = ("09_03", "09_08")  # the two shortest trials (129 frames at 120 fps)


@pytest.fixture
def mixed(shared_data: Path, tmp_path: Path) -> Path:
    """BVH (linked), ASF/AMC (linked), AMASS (synthetic), a bad BVH and an AMASS shape.npz."""
    src = tmp_path / "src"
    (src / "bvh").mkdir(parents=True)
    for t in SMALL:
        (src / "bvh" / f"{t}.bvh").symlink_to(shared_data / "cmu-bvh" / f"{t}.bvh")
    (src / "asf").mkdir()
    (src / "asf" / "11.asf").symlink_to(shared_data / "cmu-asf-amc" / "11.asf")
    (src / "asf" / "11_01.amc").symlink_to(shared_data / "cmu-asf-amc" / "11_01.amc")
    text = (shared_data / "cmu-bvh" / "09_03.bvh").read_text()
    (src / "bvh" / "broken.bvh").write_text(text[: len(text) // 2])  # truncated
    (src / "amass" / "s1").mkdir(parents=True)
    rng = np.random.default_rng(0)
    np.savez(
        src / "amass" / "s1" / "walk_poses.npz",
        poses=rng.normal(0, 0.2, (50, 156)),
        trans=np.zeros((50, 3)),
        betas=np.zeros(16),
        gender=np.array("male"),
        mocap_framerate=np.array(120.0),
    )
    np.savez(src / "amass" / "s1" / "shape.npz", betas=np.zeros(16), gender=np.array("male"))
    return src


def test_find_files_and_clip_ids(mixed: Path) -> None:
    files = find_motion_files(mixed)
    assert [str(f) for f in files] == [
        "amass/s1/walk_poses.npz",
        "asf/11_01.amc",
        "bvh/09_03.bvh",
        "bvh/09_08.bvh",
        "bvh/broken.bvh",
    ]
    assert (
        clip_id_for("amass/s1/walk_poses.npz") == "amass__s1__walk_poses"
        and clip_id_for("01_01.bvh") == "01_01"
    )


@pytest.mark.filterwarnings("ignore:.*no body model")
def test_import_folder_keeps_good_reports_bad_and_resumes(mixed: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    report = import_folder(mixed, out, workers=1, progress=False)
    assert sorted(report.imported) == ["amass__s1__walk_poses", "asf__11_01", "bvh__09_03", "bvh__09_08"]
    assert list(report.failed) == [str(mixed / "bvh" / "broken.bvh")]
    assert "truncated" in report.failed[str(mixed / "bvh" / "broken.bvh")] and "FAILED" in report.summary()
    index = DatasetIndex.load(out)
    assert set(index.clips) == set(report.imported)
    e = index.clips["bvh__09_03"]
    assert e["format"] == "bvh" and e["fps"] == 60.0 and e["frames"] == 64 and e["skeleton"] == "neutral"
    assert (
        index.clips["asf__11_01"]["frames"] == 299
        and index.clips["amass__s1__walk_poses"]["format"] == "amass"
    )
    clip = index.load_clip("bvh__09_03")
    assert isinstance(clip, MotionClip) and clip.contacts is not None and clip.floor_height is not None
    assert index.total_frames == sum(c["frames"] for c in index.clips.values())

    again = import_folder(mixed, out, workers=1, progress=False)
    assert again.imported == [] and sorted(again.skipped) == sorted(report.imported)
    os.utime(mixed / "amass" / "s1" / "walk_poses.npz", ns=(1, 1))  # the source changed: redo it alone
    third = import_folder(mixed, out, workers=1, progress=False)
    assert third.imported == ["amass__s1__walk_poses"] and len(third.skipped) == 3
    stride = import_folder(mixed, out, workers=1, progress=False, resample="stride")
    assert len(stride.imported) == 4  # other options: everything redone
    assert DatasetIndex.load(out).options["resample"] == "stride"


def test_process_pool_gives_the_same_clips(mixed: Path, tmp_path: Path) -> None:
    only = ["bvh/09_03.bvh", "bvh/09_08.bvh", "bvh/broken.bvh"]
    r1 = import_folder(mixed, tmp_path / "a", workers=1, progress=False, only=only)
    r2 = import_folder(mixed, tmp_path / "b", workers=2, progress=False, only=only)
    assert sorted(r1.imported) == sorted(r2.imported) and list(r2.failed) == list(r1.failed)
    for cid in r1.imported:
        a, b = MotionClip.load(tmp_path / "a" / f"{cid}.npz"), MotionClip.load(tmp_path / "b" / f"{cid}.npz")
        np.testing.assert_array_equal(a.local_rotations, b.local_rotations)


def test_missing_source_folder(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="JLM_ENV_DATA"):
        import_folder(tmp_path / "none", tmp_path / "out", progress=False)
    with pytest.raises(ValueError, match="resample"):
        ImportOptions(resample="linear")


@pytest.mark.filterwarnings("ignore:.*no body model")
def test_cli_import_and_info(mixed: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli"
    code = main(["data", "import", str(mixed / "bvh"), "--out", str(out), "--workers", "1", "--no-progress"])
    assert code == 1  # broken.bvh failed: non-zero exit, the others kept
    text = capsys.readouterr().out
    assert "2 imported" in text and "FAILED" in text and "broken.bvh" in text
    assert main(["data", "info", str(out), "--json", "--stats"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["clips"] == 2 and info["fps"] == {"60": 2} and info["formats"] == {"bvh": 2}
    assert info["stats"]["frames"] == info["frames"] and 1.0 < info["stats"]["median_head_height_m"] < 2.0
    assert main(["data", "info", str(tmp_path / "nothing")]) == 2
    with pytest.raises(SystemExit):
        main(["data", "import", "--help"])
    assert "--paper-mode" in capsys.readouterr().out


def test_two_imports_into_one_folder_keep_both(mixed: Path, tmp_path: Path) -> None:
    """Two imports that started from the same (empty) index, e.g. two splits loaded at once: the second
    save merges with the first one's index on disk instead of overwriting it."""
    out = tmp_path / "shared"
    first = import_folder(mixed, out, workers=1, progress=False, only=["bvh/09_03.bvh"])
    stale = DatasetIndex(out, DatasetIndex.load(out).options, {})  # what a concurrent importer had read
    stale.save_merged({"x": {"frames": 1, "fps": 60.0, "source": "s"}})
    assert set(DatasetIndex.load(out).clips) == {"x", *first.imported}
    (out / "index.json").write_text("{not json")
    again = import_folder(mixed, out, workers=1, progress=False, only=["bvh/09_08.bvh"])
    assert again.imported == ["bvh__09_08"] and set(DatasetIndex.load(out).clips) == {"bvh__09_08"}


def test_missing_body_model_is_said_once_per_folder(mixed: Path, tmp_path: Path) -> None:
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = import_folder(
            mixed, tmp_path / "w", workers=1, progress=False, only=["amass/s1/walk_poses.npz"]
        )
    assert report.imported == ["amass__s1__walk_poses"]
    said = [w for w in caught if "no body model" in str(w.message)]
    assert len(said) == 1 and str(mixed) in str(said[0].message)


def test_output_inside_source_is_not_reimported(mixed: Path) -> None:
    only_bvh = mixed / "bvh"
    first = import_folder(only_bvh, only_bvh / "converted", workers=1, progress=False)
    second = import_folder(only_bvh, only_bvh / "converted", workers=1, progress=False)
    assert (
        len(first.imported) == 2
        and second.imported == []
        and sorted(second.skipped) == sorted(first.imported)
    )
    assert list(second.failed) == [str(only_bvh / "broken.bvh")]
