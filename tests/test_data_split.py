"""load_split and protocols on the CMU data beside the checkout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jlm_env.data.dataset import DatasetIndex, load_split
from jlm_env.data.protocols import get_protocol
from jlm_env.recipe import RELEASED
from jlm_env.skeleton import Skeleton


def test_cmu_sample_protocol_lists() -> None:
    p = get_protocol("cmu-sample")
    assert len(p.train) == 80 and len(p.test) == 18
    assert "03_04" in p.test and "01_05" in p.test and "01_04" in p.train
    x = get_protocol("cmu-sample-xsub")
    assert {i[:2] for i in x.test} == {"08", "09"} and len(x.train) + len(x.test) == 98
    with pytest.raises(ValueError, match="unknown protocol"):
        get_protocol("nope")
    with pytest.raises(ValueError, match="split"):
        p.ids("val")


def test_load_split_imports_once_into_cache(shared_data, tmp_path) -> None:
    clips = load_split("cmu-sample", "test", data_dir=shared_data, cache=tmp_path, progress=False)
    assert [c.clip_id for c in clips] == list(get_protocol("cmu-sample").test)
    for c in clips:
        assert c.fps == 60.0 and c.floor_height is not None and c.contacts.shape == (c.num_frames, 4)
        assert np.isfinite(c.joint_positions).all()
    index = DatasetIndex.load(tmp_path)
    assert set(index.clips) == set(get_protocol("cmu-sample").test)
    mtimes = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.npz")}
    again = load_split("cmu-sample", "test", data_dir=shared_data, cache=tmp_path, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.npz")} == mtimes  # not redone
    np.testing.assert_array_equal(again[3].local_rotations, clips[3].local_rotations)


def test_load_split_without_data_says_how_to_get_it(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("JLM_ENV_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match=r"JLM_ENV_DATA"):
        load_split("cmu-sample", "test", cache=tmp_path / "c", progress=False)


def _fake_amass(root: Path, files: list[str]) -> None:
    rng = np.random.default_rng(0)
    for rel in files:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        np.savez(
            root / rel,
            poses=rng.normal(0, 0.2, (40, 156)),
            trans=rng.normal(0, 0.1, (40, 3)),
            betas=np.zeros(16),
            gender=np.array("female"),
            mocap_framerate=np.array(120.0),
        )


@pytest.mark.filterwarnings("ignore:.*no body model")
def test_amass_protocols_on_a_fake_amass_tree(tmp_path: Path) -> None:
    subsets = {
        "CMU": ["CMU/01/01_01_poses.npz", "CMU/01/01_02_poses.npz"],
        "BioMotionLab_NTroje": ["BioMotionLab_NTroje/rub001/0001_poses.npz"],
        "MPI_HDM05": ["MPI_HDM05/bk/HDM_bk_01_poses.npz", "MPI_HDM05/bk/HDM_bk_02_poses.npz"],
    }
    root, splits = tmp_path / "amass", tmp_path / "splits"
    _fake_amass(root, [f for fs in subsets.values() for f in fs])
    for s, fs in subsets.items():
        (splits / s).mkdir(parents=True)
        (splits / s / "test_split.txt").write_text(fs[0] + "\n")
        (splits / s / "train_split.txt").write_text("\n".join(fs[1:]) + "\n")
    p1 = get_protocol("amass-p1", splits)
    assert p1.test == tuple(fs[0] for fs in subsets.values()) and len(p1.train) == 2
    test = load_split(
        "amass-p1", "test", data_dir=root, splits_dir=splits, cache=tmp_path / "c1", progress=False
    )
    assert [c.clip_id for c in test] == [
        "CMU__01__01_01_poses",
        "BioMotionLab_NTroje__rub001__0001_poses",
        "MPI_HDM05__bk__HDM_bk_01_poses",
    ]
    assert all(c.fps == 60.0 and c.num_frames == 20 and c.metadata["paper_mode"] for c in test)
    np.testing.assert_allclose(test[0].offsets, Skeleton.smpl("male").offsets)  # paper mode: male, zero betas
    held = load_split("amass-p2-hdm05", "test", data_dir=root, cache=tmp_path / "c2", progress=False)
    assert sorted(c.clip_id for c in held) == [
        "MPI_HDM05__bk__HDM_bk_01_poses",
        "MPI_HDM05__bk__HDM_bk_02_poses",
    ]
    train = load_split(
        "amass-p2-hdm05",
        "train",
        data_dir=root,
        cache=tmp_path / "c2",
        progress=False,
        recipe=RELEASED.with_(body="true-shape"),
    )
    assert len(train) == 3 and not train[0].metadata["paper_mode"]
    np.testing.assert_allclose(train[0].offsets, Skeleton.smpl("female").offsets)
    with pytest.raises(FileNotFoundError, match=r"subset folder\(s\) \['HumanEva', 'Transitions_mocap'\]"):
        load_split("amass-p3", "test", data_dir=root, cache=tmp_path / "c3", progress=False)
    (splits / "CMU" / "test_split.txt").write_text("CMU/99/missing_poses.npz\n")
    with pytest.raises(FileNotFoundError, match=r"1 file\(s\) missing, e.g. .*missing_poses.npz"):
        load_split(
            "amass-p1", "test", data_dir=root, splits_dir=splits, cache=tmp_path / "c4", progress=False
        )


def test_amass_p1_default_split_files(shared_data) -> None:
    p = get_protocol("amass-p1")
    assert len(p.test) == 537 and len(p.train) == 4819  # 307 + 208 + 22 test lines in the published lists
    assert p.test[0].startswith("BioMotionLab_NTroje/") or p.test[0].startswith("CMU/")
    assert get_protocol("amass-p3").test == ("HumanEva", "Transitions_mocap")
    assert get_protocol("amass-p2-bml").test == ("BioMotionLab_NTroje",)
