"""Feet retargeting: the SMPL soles lie as the source soles do (``feet="sole"``, the default, and
``"shin"``), and ``feet="bone"`` is exactly the retargeting from before soles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jlm_env.data.asf_amc import import_amc, read_asf_amc
from jlm_env.data.bvh import import_bvh, read_bvh, trim_cgspeed
from jlm_env.data.contacts import with_floor_and_contacts
from jlm_env.data.importers import ImportOptions, read_motion_file
from jlm_env.data.resample import resample
from jlm_env.data.retarget import (
    CMU_BVH_MAP,
    FOOT_MODES,
    REST_UP,
    JointMap,
    bone_direction_errors,
    cmu_asf_map,
    retarget,
    sole_errors,
    source_soles,
)

FEET = (7, 8, 10, 11)  # ankles (heel boxes), toes (toe boxes)

# The retargeting before soles (commit 2aca6d9, A_ankle onto the foot bone, A_toe = I): local rotations of
# joints 7, 8, 10, 11 at frame 400 of 02_05.bvh and frame 300 of 11_01.amc, root position, sum of |locals|.
BVH_GOLDEN = [
    [0.934457602133, 0.240361684883, 0.262707537494, -0.321358980464, 0.887040275077, 0.331493523415]
    + [-0.153353824508, -0.394190069422, 0.906143914441],
    [0.935626905498, -0.24061512755, -0.258276313473, 0.322876668953, 0.879073709929, 0.350685142481]
    + [0.142663766784, -0.411501850427, 0.900174025809],
    [0.998312127779, -0.013340404205, 0.056523704266, 0.015401479077, 0.999226363538, -0.036186583891]
    + [-0.055997231812, 0.03699605421, 0.997745259073],
    [0.999098712507, 0.021052397916, -0.03685863819, -0.019282113291, 0.998673528469, 0.047742891022]
    + [0.037814848596, -0.046989148514, 0.998179371229],
]
BVH_ROOT = [0.500451864059, -0.002072609462, 0.91153676587]
BVH_SUM = 164969.53414811488
ASF_GOLDEN = [
    [0.9618202724728, 0.2307082973344, 0.1472258299396, -0.272472613628, 0.7566990701873, 0.5942770330414]
    + [0.02569899381508, -0.6117027045214, 0.7906701986278],
    [0.9444528011516, -0.2997735743488, -0.1347023033175, 0.3286458336699, 0.8626049768862]
    + [0.3845836318182, 0.0009068672935456, -0.4074904391188, 0.9132090229616],
    [0.9962050473376, -0.007579405561471, 0.08670672563565, 0.01767341669749, 0.993062915386]
    + [-0.1162484254835, -0.08522413978068, 0.1173396723043, 0.9894282426241],
    [0.9797798092401, -0.03426504357309, -0.1971228860241, -0.04439653954562, 0.9234321760226]
    + [-0.381184946663, 0.1950909343919, 0.3822288883313, 0.9032389519076],
]
ASF_SUM = 52869.92236615569


@pytest.fixture(scope="module")
def standing(shared_data: Path):
    """02_05 (punching in place): both feet planted for most of the clip."""
    return trim_cgspeed(read_bvh(shared_data / "cmu-bvh" / "02_05.bvh"))


@pytest.fixture(scope="module")
def asf_trials(shared_data: Path):
    return {t: read_asf_amc(shared_data / "cmu-asf-amc" / f"{t}.amc") for t in ("01_01", "11_01")}


def test_bone_mode_is_the_retargeting_before_soles(standing, asf_trials) -> None:
    clip = retarget(standing, CMU_BVH_MAP, feet="bone")
    np.testing.assert_allclose(clip.local_rotations[400, list(FEET)].reshape(4, 9), BVH_GOLDEN, atol=1e-10)
    np.testing.assert_allclose(clip.root_translation[400], BVH_ROOT, atol=1e-10)
    assert abs(np.abs(clip.local_rotations).sum() - BVH_SUM) < 1e-6
    asf = retarget(asf_trials["11_01"], cmu_asf_map(), feet="bone")
    np.testing.assert_allclose(asf.local_rotations[300, list(FEET)].reshape(4, 9), ASF_GOLDEN, atol=1e-10)
    assert abs(np.abs(asf.local_rotations).sum() - ASF_SUM) < 1e-6
    assert clip.metadata["feet"] == "bone" and "sole_rules" not in clip.metadata
    # The soles change the ankles' and toes' rotations and the toe joints' positions, nothing else.
    sole = retarget(standing, CMU_BVH_MAP)
    others = [j for j in range(22) if j not in FEET]
    assert np.abs(sole.global_rotations[:, others] - clip.global_rotations[:, others]).max() < 1e-12
    assert np.abs(sole.local_rotations[:, others] - clip.local_rotations[:, others]).max() < 1e-12
    assert np.array_equal(sole.root_translation, clip.root_translation)
    moved = np.abs(sole.joint_positions - clip.joint_positions).max(axis=(0, 2))
    assert set(np.flatnonzero(moved > 1e-12)) == {10, 11}


@pytest.mark.parametrize("feet", ["sole", "shin"])
def test_soles_align_on_bvh_and_asf(standing, asf_trials, feet: str) -> None:
    """Heel and toe boxes lie as the source soles do on every frame; other bones keep exact directions."""
    cases = [(standing, CMU_BVH_MAP)] + [(src, cmu_asf_map()) for src in asf_trials.values()]
    for src, jm in cases:
        clip = retarget(src, jm, feet=feet)
        errors = sole_errors(src, clip, jm)
        assert set(errors) == {"L_Ankle", "R_Ankle", "L_Foot", "R_Foot"}
        assert max(max(e) for e in errors.values()) < 1e-3, (src.source, errors)
        bones = bone_direction_errors(src, clip, jm)
        assert bones["L_Knee->L_Ankle"] < 1e-3 and bones["R_Hip->R_Knee"] < 1e-3
        rules = set(clip.metadata["sole_rules"].values())
        assert rules == ({"planted"} if feet == "sole" else {"shin", "ankle"}), rules
    # The earlier bone rule leaves the CMU soles 12 to 19 deg off.
    bone = retarget(standing, CMU_BVH_MAP, feet="bone")
    normals = [e[0] for e in sole_errors(standing, bone, CMU_BVH_MAP).values()]
    assert min(normals) > 10.0, normals


def test_planted_heels_and_toes_lie_level(standing) -> None:
    """On the frames labelled in contact, the SMPL heel and toe boxes of a standing clip tilt about 3 to 5
    deg from level (the source's own wobble) instead of 13 to 19."""
    tilt = {}
    for feet in ("bone", "sole"):
        clip = with_floor_and_contacts(resample(retarget(standing, CMU_BVH_MAP, feet=feet), 60.0, "slerp"))
        up = clip.global_rotations[:, list(FEET)] @ REST_UP  # (T, 4, 3) box normals in the world
        angle = np.degrees(np.arccos(np.clip(up[..., 2], -1.0, 1.0)))
        tilt[feet] = [float(np.median(angle[clip.contacts[:, k], k])) for k in range(4)]
        assert (clip.contacts.mean(axis=0) > 0.3).all(), (feet, clip.contacts.mean(axis=0))
    assert min(tilt["bone"]) > 12.0 and max(tilt["sole"]) < 6.0, tilt


def test_sole_rules_and_fallbacks(standing) -> None:
    fitted = source_soles(standing, CMU_BVH_MAP)
    assert [(s.joint, s.rule) for s in fitted] == [(7, "planted"), (10, "planted")] + [
        (8, "planted"),
        (11, "planted"),
    ]
    assert all(s.frames > 1000 for s in fitted)
    rest = source_soles(standing, CMU_BVH_MAP, fit=False)
    assert [s.rule for s in rest] == ["shin", "ankle", "shin", "ankle"]
    shin = rest[0].normal  # minus the rest shin: the CMU rest legs are splayed 20 deg
    assert abs(np.degrees(np.arccos(shin @ REST_UP)) - 20.0) < 0.5 and shin[0] < 0
    for sole in rest + fitted:
        assert abs(np.linalg.norm(sole.normal) - 1) < 1e-12 and abs(sole.normal @ sole.forward) < 1e-12
    # Too few planted frames (a fifth of a second): the rest rule.
    short = standing.drop_frames(slice(0, 24))
    assert [s.rule for s in source_soles(short, CMU_BVH_MAP)] == ["shin", "ankle", "shin", "ankle"]
    # No knee in the map: the sole is level in the rest pose.
    jm = JointMap({"Pelvis": "Hips", "L_Ankle": "LeftFoot", "L_Foot": "LeftToeBase"}, name="foot only")
    level = source_soles(standing, jm, fit=False)
    assert [s.rule for s in level] == ["up", "ankle"] and np.allclose(level[0].normal, REST_UP)
    clip = retarget(standing, jm, feet="shin")
    assert max(max(e) for e in sole_errors(standing, clip, jm).values()) < 1e-3


def test_feet_option(shared_data: Path, tmp_path: Path) -> None:
    assert FOOT_MODES == ("sole", "shin", "bone")
    bvh = shared_data / "cmu-bvh" / "02_05.bvh"
    amc = shared_data / "cmu-asf-amc" / "11_01.amc"
    with pytest.raises(ValueError, match="feet must be one of"):
        retarget(trim_cgspeed(read_bvh(bvh)), CMU_BVH_MAP, feet="toes")
    with pytest.raises(ValueError, match="feet must be one of"):
        ImportOptions(feet="toes")
    assert ImportOptions().feet == "sole"
    for feet in ("bone", "sole"):
        via_options = read_motion_file(bvh, ImportOptions(feet=feet))
        direct = import_bvh(bvh, feet=feet)
        assert via_options.metadata["feet"] == feet
        assert np.array_equal(via_options.local_rotations, direct.local_rotations)
        amc_clip = read_motion_file(amc, ImportOptions(feet=feet))
        assert np.array_equal(amc_clip.local_rotations, import_amc(amc, feet=feet).local_rotations)
    default = import_bvh(bvh)
    assert default.metadata["feet"] == "sole" and set(default.metadata["sole_rules"]) == {
        "L_Ankle",
        "L_Foot",
        "R_Ankle",
        "R_Foot",
    }
