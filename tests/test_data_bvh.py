"""BVH reader and retargeting: all 98 CMU trials, and every kind of bad file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from jlm_env.data.bvh import import_bvh, read_bvh, trim_cgspeed
from jlm_env.data.retarget import (
    CMU_BVH_MAP,
    JointMap,
    MotionImportError,
    bone_direction_errors,
    mapped_bones,
    retarget,
    sole_errors,
    source_soles,
)
from jlm_env.rotations import Y_UP_TO_Z_UP, euler_to_matrix
from jlm_env.skeleton import Skeleton

#: The bones whose direction ``feet="sole"`` gives up for the sole.
FOOT_BONES = ("L_Ankle->L_Foot", "R_Ankle->R_Foot")

# A small two-branch BVH: custom channel orders, position channels on a non-root joint, an End Site.
TINY = """HIERARCHY
ROOT Base
{
  OFFSET 1 2 3
  CHANNELS 6 Xrotation Xposition Yposition Zposition Yrotation Zrotation
  JOINT Arm
  {
    OFFSET 0 1 0
    CHANNELS 4 Zrotation Xrotation Yposition Yrotation
    End Site
    {
      OFFSET 0 2 0
    }
  }
  JOINT Leg
  {
    OFFSET 1 0 0
    CHANNELS 1 Yrotation
    End Site
    {
      OFFSET 0 -1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.01
10 1 2 3 20 30 40 50 0.5 60 70
0 0 0 0 0 0 0 0 0 0 0
"""


def write(
    tmp_path: Path, text: str, name: str = "t.bvh", encoding: str = "utf-8", newline: str = "\n"
) -> Path:
    path = tmp_path / name
    path.write_bytes(text.replace("\n", newline).encode(encoding))
    return path


# ------------------------------------------------------------------------------------------- parser


def test_tiny_bvh_channels_and_positions(tmp_path: Path) -> None:
    src = read_bvh(write(tmp_path, TINY), scale=1.0)
    assert src.names == ["Base", "Arm", "Arm_End", "Leg", "Leg_End"]
    assert src.parents == (-1, 0, 1, 0, 3)
    assert src.fps == 100.0 and src.num_frames == 2
    np.testing.assert_allclose(src.root_translation[0], [1, 2, 3])  # position channels replace the offset
    np.testing.assert_allclose(src.root_translation[1], [0, 0, 0])
    np.testing.assert_allclose(
        src.local_rotations[0, 0], euler_to_matrix(np.array([10, 20, 30]), "XYZ"), atol=1e-12
    )
    np.testing.assert_allclose(
        src.local_rotations[0, 1], euler_to_matrix(np.array([40, 50, 60]), "ZXY"), atol=1e-12
    )
    np.testing.assert_allclose(src.local_rotations[0, 3], euler_to_matrix(np.array([70]), "Y"), atol=1e-12)
    assert src.translations is not None
    np.testing.assert_allclose(src.translations[0, 1], [0, 0.5, 0])  # Yposition replaced the y offset
    pos, _ = src.forward_kinematics()
    np.testing.assert_allclose(pos[1, 2], [0, 2.0, 0])  # frame 1: zero rotations, Arm y = 0 -> End at y 2


def test_crlf_and_latin1_headers(tmp_path: Path) -> None:
    text = TINY.replace("HIERARCHY", "HIERARCHY\n").replace("ROOT Base", "ROOT Basé")
    src = read_bvh(write(tmp_path, text, encoding="latin-1", newline="\r\n"))
    assert src.names[0] == "Basé" and src.num_frames == 2


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda t: t[: t.index("0 0 0 0 0 0 0 0 0 0 0")], r"line 2[0-9]: truncated"),
        (lambda t: t.replace("10 1 2 3 20", "10 1 2 3"), r"line 28 \(frame 0\): 10 values.*11 channels"),
        (lambda t: t.replace("20 30 40", "20 abc 40"), r"line 28 \(frame 0\): non-numeric value 'abc'"),
        (
            lambda t: t.replace("0 0 0 0 0 0 0 0 0 0 0", "0 0 nan 0 0 0 0 0 0 0 0"),
            r"line 29 \(frame 1\): NaN",
        ),
        (lambda t: t.replace("20 30 40", "20 inf 40"), r"line 28 \(frame 0\): NaN or infinite"),
        (lambda t: t.replace("Frame Time: 0.01\n", ""), r"expected 'Frame Time:'"),
        (
            lambda t: t.replace("Frame Time: 0.01", "Frame Time: "),
            r"line 27: missing or non-numeric frame time",
        ),
        (lambda t: t.replace("Frames: 2", "Frames: 0"), r"line 26: the file has zero frames"),
        (
            lambda t: t.replace("CHANNELS 1 Yrotation", "CHANNELS 2 Yrotation"),
            r"line 1[0-9]: unknown channel",
        ),
        (lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 x 0"), r"line 8: expected a number for OFFSET y"),
        (lambda t: t[: t.index("MOTION")], r"no MOTION section"),
        (lambda t: t.replace("JOINT Leg", "JOINT Arm"), r"line 1[0-9]: joint name 'Arm' appears twice"),
        (lambda t: t + "1 2 3\n", r"line 30: 1 lines after the 2 frames"),
    ],
)
def test_bad_bvh_names_file_and_line(tmp_path: Path, change, message: str) -> None:
    path = write(tmp_path, change(TINY))
    with pytest.raises(MotionImportError, match=message) as info:
        read_bvh(path)
    assert str(path) in str(info.value)


def test_unknown_joint_names_in_map(tmp_path: Path) -> None:
    path = write(tmp_path, TINY)
    src = read_bvh(path)
    with pytest.raises(MotionImportError, match=r"key 'L_Hip' names source joint 'Nope'"):
        retarget(src, JointMap({"Pelvis": "Base", "L_Hip": "Nope"}))
    with pytest.raises(MotionImportError, match=r"unknown SMPL joint name\(s\) \['Lefty'\]"):
        JointMap({"Pelvis": "Base", "Lefty": "Arm"})
    bad = tmp_path / "map.json"
    bad.write_text(json.dumps({"Pelvis": "Base", "Spine1": 3}))
    with pytest.raises(MotionImportError, match=r"map.json: key 'Spine1' must map"):
        JointMap.from_json(bad)


def test_joint_map_file_retargets_a_custom_skeleton(tmp_path: Path) -> None:
    """A non-CMU skeleton through a JSON map: mapped bones copy the source directions exactly."""
    path = write(tmp_path, TINY)
    jm_path = tmp_path / "map.json"
    jm_path.write_text(json.dumps({"Pelvis": "Base", "Spine1": "Arm", "Spine2": "Arm_End", "scale": 0.5}))
    jm = JointMap.from_json(jm_path)
    clip = import_bvh(path, jm, Skeleton.smpl("male"))
    assert clip.num_frames == 2 and clip.metadata["unit_scale"] == 0.5 and clip.metadata["skeleton"] == "male"
    errors = bone_direction_errors(read_bvh(path), clip, jm)
    assert set(errors) == {"Spine1->Spine2"} and errors["Spine1->Spine2"] < 1e-6


# --------------------------------------------------------------------------------------- CMU trials


@pytest.fixture(scope="module")
def cmu_trials(shared_data: Path) -> dict[str, tuple]:
    """Every CMU BVH trial parsed, trimmed and retargeted once (about 20 s on one core)."""
    out = {}
    for path in sorted((shared_data / "cmu-bvh").glob("*.bvh")):
        src = trim_cgspeed(read_bvh(path))
        out[path.stem] = (src, retarget(src, CMU_BVH_MAP, clip_id=path.stem))
    return out


def test_all_98_trials_bone_directions_within_1e_3_deg(cmu_trials) -> None:
    """Every mapped bone copies its source direction, but for the two ankle -> toe bones under the default
    feet="sole", which keep SMPL's pitch above the sole (their soles: the test below); feet="bone" copies
    all 18."""
    assert len(cmu_trials) == 98
    worst = worst_bone = 0.0
    for cid, (src, clip) in cmu_trials.items():
        bones = mapped_bones(src, CMU_BVH_MAP)
        assert len(bones) == 18 and all(b.segments == 1 for b in bones), cid
        errors = bone_direction_errors(src, clip, CMU_BVH_MAP)
        assert len(errors) == 18
        worst = max(worst, max(v for k, v in errors.items() if k not in FOOT_BONES))
        bone = bone_direction_errors(src, retarget(src, CMU_BVH_MAP, feet="bone"), CMU_BVH_MAP)
        worst_bone = max(worst_bone, max(bone.values()))
    assert worst < 1e-3 and worst_bone < 1e-3, (worst, worst_bone)


def test_all_98_trials_soles_align(cmu_trials) -> None:
    """feet="sole": every SMPL heel and toe box lies as its source sole does (normal and heading, every
    frame), and each SMPL ankle -> toe line lies in the plane of the source foot bone and sole normal at
    SMPL's own rest pitch above the sole."""
    rules: dict[str, int] = {}
    for cid, (src, clip) in cmu_trials.items():
        errors = sole_errors(src, clip, CMU_BVH_MAP)
        assert set(errors) == {"L_Ankle", "R_Ankle", "L_Foot", "R_Foot"}, cid
        assert max(max(e) for e in errors.values()) < 1e-3, (cid, errors)
        idx = CMU_BVH_MAP.source_index(src)
        src_pos, src_glob = src.forward_kinematics()
        pos = clip.joint_positions
        for sole in source_soles(src, CMU_BVH_MAP):
            rules[sole.rule] = rules.get(sole.rule, 0) + 1
            if sole.joint not in (7, 8):
                continue
            ankle = sole.joint
            ours = pos[:, sole.toe] - pos[:, ankle]
            ours /= np.linalg.norm(ours, axis=-1, keepdims=True)
            turn = src_glob[:, idx[ankle]]
            normal = (turn @ sole.normal) @ Y_UP_TO_Z_UP.T
            forward = (turn @ sole.forward) @ Y_UP_TO_Z_UP.T
            lateral = np.cross(forward, normal)
            assert np.abs(np.sum(ours * lateral, axis=-1)).max() < 1e-9, cid  # in the foot's plane
            rest = clip.offsets[sole.toe]
            pitch = np.arctan2(rest[1], np.linalg.norm(rest[[0, 2]]))  # SMPL's, below its sole (< 0)
            ours_pitch = np.arctan2(np.sum(ours * normal, axis=-1), np.sum(ours * forward, axis=-1))
            assert np.abs(ours_pitch - pitch).max() < 1e-9, cid
    # 99 ankles and 101 toes are fitted to their planted frames; the rest (too few plants: runs, jumps, the
    # short walks) keep the rest rule (ankles) or their ankle's sole (toes).
    assert rules == {"planted": 200, "shin": 97, "ankle": 95}, rules


def test_cmu_trials_frames_and_scale(cmu_trials) -> None:
    src, clip = cmu_trials["07_12"]
    assert clip.metadata["dropped_leading_frames"] == 2  # the T-pose and one all-zero frame
    assert cmu_trials["09_10"][1].metadata["dropped_leading_frames"] == 5
    assert cmu_trials["01_01"][1].num_frames == 2751
    scales = [c.metadata["retarget_scale"] for _, c in cmu_trials.values()]
    assert 0.89 < min(scales) and max(scales) < 0.99  # 0.897 (subject 06) to 0.988 (08)
    for _, clip in cmu_trials.values():
        assert not np.allclose(clip.local_rotations[0], np.eye(3))  # no T-pose/zero frame left at the start
        z = clip.joint_positions[:, 15, 2]
        assert 1.0 < np.median(z) < 2.1


def test_trim_zero_length_after_tpose(tmp_path: Path) -> None:
    one = TINY.replace("Frames: 2", "Frames: 1").replace("0 0 0 0 0 0 0 0 0 0 0\n", "")
    with pytest.raises(MotionImportError, match=r"t.bvh: only 1 frame\(s\): nothing left after the T-pose"):
        trim_cgspeed(read_bvh(write(tmp_path, one)))
    # Frame 1 of TINY is all zero: nothing but zero frames after the T-pose.
    with pytest.raises(MotionImportError, match="every frame after the T-pose is all zero"):
        trim_cgspeed(read_bvh(write(tmp_path, TINY)))
    three = TINY.replace("Frames: 2", "Frames: 3") + "1 0 0 0 0 0 0 0 0 0 0\n"
    kept = trim_cgspeed(read_bvh(write(tmp_path, three)))
    assert kept.num_frames == 1 and kept.metadata["dropped_leading_frames"] == 2
