"""The generated MuJoCo SMPL humanoid: committed file == generator output, structure, mass, per-clip
skeletons."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from conftest import make_synthetic_clip
from jlm_env.metrics.physical import FOOT_OF_GEOM as METRIC_FOOT_OF_GEOM
from jlm_env.physics import mjcf
from jlm_env.physics.replay import FOOT_OF_GEOM, Replayer, default_model_path
from jlm_env.skeleton import JOINT_NAMES, Skeleton, forward_kinematics


@pytest.fixture(scope="module")
def replayer() -> Replayer:
    return Replayer()


def test_committed_xml_is_the_generator_output() -> None:
    assert default_model_path().read_text() == mjcf.generate(), "run: python -m jlm_env.physics.mjcf"


def test_model_structure(replayer: Replayer) -> None:
    m = replayer.model
    assert m.nbody == 23 and m.njnt == 22 and m.nq == 91 and m.nv == 69
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert all(m.jnt_type[1:] == mujoco.mjtJoint.mjJNT_BALL)
    assert abs(m.body_mass.sum() - mjcf.TOTAL_MASS) < 0.05
    assert m.vis.global_.offwidth >= 1280 and m.vis.global_.offheight >= 720
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "track") >= 0
    for site in ("head", "left_wrist", "right_wrist", "left_heel", "right_heel", "left_toe", "right_toe"):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site) >= 0, site
    assert {"L_Hand", "R_Hand"} <= set(replayer.geom_names)
    # Identity rest orientation of every joint body, offsets = the neutral table.
    np.testing.assert_allclose(m.body_quat[replayer.body_ids[1:]], np.tile([1.0, 0, 0, 0], (21, 1)))
    np.testing.assert_allclose(replayer.offsets[1:], Skeleton.smpl("neutral").offsets[1:], atol=1e-9)
    assert FOOT_OF_GEOM == METRIC_FOOT_OF_GEOM


def test_standing_default_pose_touches_the_floor(replayer: Replayer) -> None:
    """qpos0 is the rest pose standing on the floor: lowest geom at z = 0."""
    trans, rot = replayer.pose_from_qpos(replayer.model.qpos0)
    fr = replayer.frame(trans[0], rot[0], 0.0)
    assert abs(fr.lowest_height) < 1e-3
    assert fr.foot_height.max() < 0.01


def test_qpos_places_bodies_at_fk_joint_positions(replayer: Replayer) -> None:
    clip = make_synthetic_clip(20, seed=3)
    floor = 0.07
    qpos = replayer.qpos_from_pose(clip.root_translation, clip.local_rotations, floor)
    m, d = replayer.model, mujoco.MjData(replayer.model)
    for t in (0, 11, 19):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(
            d.xpos[replayer.body_ids] + [0, 0, floor], clip.joint_positions[t], atol=1e-9
        )
        np.testing.assert_allclose(
            d.xmat[replayer.body_ids].reshape(22, 3, 3), clip.global_rotations[t], atol=1e-9
        )
    trans, rot = replayer.pose_from_qpos(qpos, floor)
    np.testing.assert_allclose(trans, clip.root_translation, atol=1e-12)
    np.testing.assert_allclose(rot, clip.local_rotations, atol=1e-9)


def test_set_offsets_uses_the_clip_skeleton_and_moves_shapes() -> None:
    rep = Replayer()
    male = Skeleton.smpl("male").offsets
    clip = make_synthetic_clip(5, seed=1).with_(offsets=male)
    rep.set_offsets(male)
    fr = rep.frame(clip.root_translation[2], clip.local_rotations[2], 0.0)
    pos = clip.joint_positions[2]
    for site, joint in (("head", 15), ("left_wrist", 20), ("right_wrist", 21)):
        np.testing.assert_allclose(fr.site_xpos[site], pos[joint], atol=1e-9)
    # The thigh capsule still points from the hip to the (moved) knee.
    m, d = rep.model, rep.data
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "L_Hip")
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    bone = pos[JOINT_NAMES.index("L_Knee")] - pos[JOINT_NAMES.index("L_Hip")]
    rest_rep = Replayer()
    rest_axis = rest_rep.model.geom_quat[g]  # only to show it changed
    assert abs(abs(axis @ bone) / np.linalg.norm(bone) - 1.0) < 0.01
    assert not np.allclose(m.geom_quat[g], rest_axis)
    # Analytic bottoms and MuJoCo's collision distances agree on the moved (scaled) shapes too.
    res = rep.replay(
        clip.root_translation - [0, 0, 0.03], clip.local_rotations, 0.0, clip.fps, residual=False
    )
    for t in range(5):
        geom, dist, _ = res.contacts_at(t)
        for k in np.unique(geom):
            assert dist[geom == k].min() == pytest.approx(res.geom_bottom[t, k], abs=1e-9)
    # Back to the neutral skeleton restores the packaged geometry exactly.
    rep.set_offsets(Skeleton.smpl("neutral").offsets)
    np.testing.assert_allclose(rep.model.geom_pos, rest_rep.model.geom_pos, atol=1e-12)
    np.testing.assert_allclose(rep.model.geom_size, rest_rep.model.geom_size, atol=1e-12)


def test_bad_input_is_named() -> None:
    rep = Replayer()
    clip = make_synthetic_clip(4)
    rot = clip.local_rotations.copy()
    rot[2, 5, 0, 0] = np.nan
    with pytest.raises(ValueError, match="frame 2"):
        rep.qpos_from_pose(clip.root_translation, rot)
    with pytest.raises(ValueError, match=r"\(22, 3\)"):
        rep.set_offsets(np.zeros((21, 3)))
    with pytest.raises(ValueError, match="nope.xml"):
        Replayer("nope.xml")


def test_forward_kinematics_agrees_with_model_rest(replayer: Replayer) -> None:
    """The model's rest body positions are the skeleton's FK rest positions."""
    m, d = replayer.model, mujoco.MjData(replayer.model)
    d.qpos[:] = m.qpos0
    mujoco.mj_kinematics(m, d)
    trans, rot = replayer.pose_from_qpos(m.qpos0)
    pos, _ = forward_kinematics(rot, trans, Skeleton.smpl("neutral").offsets)
    np.testing.assert_allclose(d.xpos[replayer.body_ids], pos[0], atol=1e-9)
