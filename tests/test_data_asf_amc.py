"""ASF/AMC reader: the two CMU trials (CRLF files), agreement with the BVH of 01_01, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jlm_env.data.asf_amc import find_asf, import_amc, read_amc, read_asf, read_asf_amc
from jlm_env.data.bvh import read_bvh, trim_cgspeed
from jlm_env.data.retarget import (
    CMU_BVH_MAP,
    MotionImportError,
    bone_direction_errors,
    cmu_asf_map,
    mapped_bones,
    retarget,
)
from jlm_env.skeleton import JOINT_NAMES

#: The bones whose direction ``feet="sole"`` gives up for the sole.
FOOT_BONES = ("L_Ankle->L_Foot", "R_Ankle->R_Foot")


def _angles_deg(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    R = np.swapaxes(A, -1, -2) @ B
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


@pytest.fixture(scope="module")
def asf_dir(shared_data: Path) -> Path:
    return shared_data / "cmu-asf-amc"


@pytest.fixture(scope="module")
def trial_01_01(asf_dir: Path):
    return read_asf_amc(asf_dir / "01_01.amc")


def test_shared_files_are_crlf_and_parse(asf_dir: Path) -> None:
    assert (
        b"\r\n" in (asf_dir / "01.asf").read_bytes()[:200]
        and b"\r\n" in (asf_dir / "01_01.amc").read_bytes()[:200]
    )
    asf = read_asf(asf_dir / "01.asf")
    assert asf.length_unit == 0.45 and asf.angle_unit == "deg" and asf.root_axis == "XYZ"
    assert asf.root_order == ["tx", "ty", "tz", "rx", "ry", "rz"]
    assert asf.bones["lfemur"].dof == ["rx", "ry", "rz"] and asf.bones["lfemur"].limits[0] == (-160.0, 20.0)
    assert asf.children["thorax"] == ["lowerneck", "lclavicle", "rclavicle"]
    assert abs(asf.metres_per_unit - 0.056444) < 1e-6
    assert find_asf(asf_dir / "11_01.amc").name == "11.asf"


@pytest.mark.parametrize("trial, frames", [("01_01", 2751), ("11_01", 597)])
@pytest.mark.parametrize("spine3", ["lowerneck", "thorax"])
def test_both_trials_import_with_exact_bone_directions(
    asf_dir: Path, trial: str, frames: int, spine3: str
) -> None:
    """Bones driven by one source bone are exact; the ones spanning two ASF bones (thorax + a neighbour)
    are exact only at rest and are reported, not asserted. Under the default feet="sole" the two ankle -> toe
    bones keep SMPL's pitch above the sole instead (tests/test_data_retarget_feet.py); feet="bone" copies
    them too."""
    src = read_asf_amc(asf_dir / f"{trial}.amc")
    jm = cmu_asf_map(spine3)
    clip = retarget(src, jm, clip_id=trial)
    assert clip.num_frames == frames and clip.fps == 120.0
    errors = bone_direction_errors(src, clip, jm)
    segments = {b.name: b.segments for b in mapped_bones(src, jm)}
    single = {k: v for k, v in errors.items() if segments[k] == 1}
    assert len(single) == 15 and max(v for k, v in single.items() if k not in FOOT_BONES) < 1e-3
    assert min(single[k] for k in FOOT_BONES) > 1.0  # the sole, not the bone, sets the ankle
    bone = bone_direction_errors(src, retarget(src, jm, feet="bone"), jm)
    assert max(bone[k] for k in single) < 1e-3
    multi = {k for k, n in segments.items() if n > 1}
    assert multi == {
        "Spine2->Spine3" if spine3 == "lowerneck" else "Spine3->Neck",
        "L_Elbow->L_Wrist",
        "R_Elbow->R_Wrist",
    }
    # The wrist twist bone (lwrist) turns about its own axis: the elbow -> wrist direction stays exact.
    assert errors["L_Elbow->L_Wrist"] < 1e-3 and errors["R_Elbow->R_Wrist"] < 1e-3


def test_01_01_bvh_and_asf_amc_agree(shared_data: Path, trial_01_01) -> None:
    """Same capture, two files: global rotations agree to < 1e-3 deg on every joint but Spine2 (the BVH lost
    the thorax length, so its A differs by a constant 1.29 deg); root positions to < 1e-4 m."""
    bvh_src = trim_cgspeed(read_bvh(shared_data / "cmu-bvh" / "01_01.bvh"))
    a = retarget(trial_01_01, cmu_asf_map("lowerneck"))
    b = retarget(bvh_src, CMU_BVH_MAP)
    assert a.num_frames == b.num_frames == 2751
    glob = _angles_deg(a.global_rotations, b.global_rotations)  # (T, 22)
    spine2 = JOINT_NAMES.index("Spine2")
    others = np.delete(glob, spine2, axis=1)
    assert others.max() < 1e-3, others.max()
    assert 1.0 < glob[:, spine2].min() and glob[:, spine2].max() < 1.5
    local = _angles_deg(a.local_rotations, b.local_rotations)
    unaffected = [j for j in range(22) if JOINT_NAMES[j] not in ("Spine2", "Spine3")]
    assert local[:, unaffected].max() < 1e-3
    assert np.abs(a.root_translation - b.root_translation).max() < 1e-4


def test_import_amc_defaults(asf_dir: Path) -> None:
    clip = import_amc(asf_dir / "11_01.amc", fps=100.0)
    assert clip.fps == 100.0 and clip.clip_id == "11_01" and clip.metadata["format"] == "asf-amc"
    with pytest.raises(MotionImportError, match="AMC files store no frame rate"):
        import_amc(asf_dir / "11_01.amc", fps=0)


# ------------------------------------------------------------------------------------------ bad files


@pytest.fixture
def short_amc(asf_dir: Path, tmp_path: Path) -> tuple[Path, list[str]]:
    """The first 3 frames of 01_01.amc (CRLF kept) and its lines."""
    lines = (asf_dir / "01_01.amc").read_bytes().decode().split("\r\n")
    start = [i for i, ln in enumerate(lines) if ln.strip() == "4"][0]
    return tmp_path / "01_01.amc", lines[:start]


def _write(path: Path, lines: list[str]) -> Path:
    path.write_bytes("\r\n".join(lines).encode())
    return path


def test_short_amc_reads(asf_dir: Path, short_amc) -> None:
    path, lines = short_amc
    amc = read_amc(_write(path, lines), read_asf(asf_dir / "01.asf"))
    assert amc.frame_numbers.tolist() == [1, 2, 3] and amc.values["root"].shape == (3, 6)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda ls: ls[:-3], r"line \d+ \(frame 3\): no values for bone\(s\)"),  # truncated
        (
            lambda ls: [ln.replace("lowerback", "lowback") for ln in ls],
            r"line 6 \(frame 1\): unknown bone 'lowback'",
        ),
        (
            lambda ls: [ln + " 1.0" if ln.startswith("ltibia ") else ln for ln in ls],
            r"frame \d\): bone 'ltibia' has 2 values, its dof \(rx\) needs 1",
        ),
        (
            lambda ls: [ln.replace("root 9.37216", "root x9.3") for ln in ls],
            r"line 5 \(frame 1\): non-numeric",
        ),
        (
            lambda ls: [ln.replace("root 9.37216", "root nan") for ln in ls],
            r"line 5 \(frame 1\): NaN or infinite",
        ),
        (lambda ls: ls[:3], r"no frames"),
        (lambda ls: [("7" if ln.strip() == "2" else ln) for ln in ls], r"frame 7 follows frame 1"),
    ],
)
def test_bad_amc_names_file_line_frame(asf_dir: Path, short_amc, edit, message: str) -> None:
    path, lines = short_amc
    _write(path, edit(lines))
    with pytest.raises(MotionImportError, match=message) as info:
        read_amc(path, read_asf(asf_dir / "01.asf"))
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("name lfemur", "name lfemur\r\n     colour red", r"line 2[0-9]: unknown bone field 'colour'"),
        ("    lfemur ltibia", "    lfemur shin", r"line \d+: hierarchy names unknown bone 'shin'"),
        ("length 7.1578", "length abc", r"line 2[0-9]: non-numeric length"),
        ("angle deg", "angle grad", r"line 8: angle unit must be deg or rad"),
        ("dof rx ry rz", "dof rx ry rq", r"line \d+: unknown dof \['rq'\]"),
    ],
)
def test_bad_asf_names_file_and_line(asf_dir: Path, tmp_path: Path, old: str, new: str, message: str) -> None:
    text = (asf_dir / "01.asf").read_bytes().decode()
    assert old in text
    path = tmp_path / "01.asf"
    path.write_bytes(text.replace(old, new, 1).encode())
    with pytest.raises(MotionImportError, match=message) as info:
        read_asf(path)
    assert str(path) in str(info.value)


def test_truncated_asf_and_missing_asf(asf_dir: Path, tmp_path: Path) -> None:
    text = (asf_dir / "01.asf").read_bytes().decode()
    path = tmp_path / "01.asf"
    path.write_bytes(text[: text.index("name lhumerus")].encode())
    with pytest.raises(MotionImportError, match="ends inside a bone block"):
        read_asf(path)
    lonely = tmp_path / "sub"
    lonely.mkdir()
    (lonely / "a.asf").write_text("x")
    (lonely / "b.asf").write_text("x")
    (lonely / "07_01.amc").write_text("1\n")
    with pytest.raises(MotionImportError, match="cannot tell which ASF"):
        find_asf(lonely / "07_01.amc")


def test_irregular_amc_matches_the_fast_path(asf_dir: Path, short_amc) -> None:
    """Bones listed in another order in one frame (valid, but off the fast path) read the same."""
    path, lines = short_amc
    asf = read_asf(asf_dir / "01.asf")
    regular = read_amc(_write(path, lines), asf)
    frame2 = lines.index("2")
    block = lines[frame2 + 1 : lines.index("3")]
    shuffled = lines[: frame2 + 1] + block[::-1] + lines[lines.index("3") :]
    irregular = read_amc(_write(path, shuffled), asf)
    assert regular.values.keys() == irregular.values.keys()
    for name, v in regular.values.items():
        np.testing.assert_array_equal(v, irregular.values[name])
