"""load_split and protocols on the CMU data beside the checkout."""

from __future__ import annotations

import numpy as np
import pytest

from jlm_env.data import get_protocol, load_split
from jlm_env.data.dataset import DatasetIndex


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
