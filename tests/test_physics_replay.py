"""Kinematic replay: per-frame and sequence paths agree, analytic heights equal MuJoCo's collision distances,
near-contacts are listed without force, and the residual's finite differences match MuJoCo's."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from conftest import make_synthetic_clip
from jlm_env.physics.replay import FOOT_GEOMS, Replayer
from jlm_env.physics.residual import ResidualSolver, quat_velocity


@pytest.fixture(scope="module")
def replayer() -> Replayer:
    return Replayer()


@pytest.fixture(scope="module")
def clip():
    return make_synthetic_clip(60, seed=4)


def test_frame_and_replay_agree(replayer: Replayer, clip) -> None:
    res = replayer.replay(clip.root_translation, clip.local_rotations, 0.02, clip.fps, residual=False)
    assert res.residual_force is None and res.num_frames == 60
    for t in (0, 17, 59):
        fr = replayer.frame(clip.root_translation[t], clip.local_rotations[t], 0.02)
        assert fr.lowest_height == pytest.approx(res.lowest_height[t], abs=1e-12)
        assert fr.lowest_geom == res.geom_names[res.lowest_geom[t]]
        np.testing.assert_allclose(fr.foot_height, res.foot_height[t], atol=1e-12)
        np.testing.assert_allclose(fr.foot_geom_xy, res.foot_geom_xy[t], atol=1e-12)
        geom, dist, pos = res.contacts_at(t)
        np.testing.assert_array_equal(np.sort(fr.contact_geom), np.sort(geom))
        order, fr_order = np.argsort(dist), np.argsort(fr.contact_dist)
        np.testing.assert_allclose(fr.contact_dist[fr_order], dist[order], atol=1e-12)
        np.testing.assert_allclose(fr.contact_pos[fr_order], pos[order], atol=1e-12)
    assert [res.geom_names[c] for c in replayer.foot_cols] == list(FOOT_GEOMS)


def test_analytic_bottoms_equal_collision_distances(replayer: Replayer, clip) -> None:
    """For every geom with a listed floor contact, its deepest contact distance is its analytic bottom."""
    res = replayer.replay(clip.root_translation, clip.local_rotations, 0.0, clip.fps, residual=False)
    assert len(res.contact_dist) > 0
    checked = 0
    for t in range(0, 60, 7):
        geom, dist, _ = res.contacts_at(t)
        for g in np.unique(geom):
            assert dist[geom == g].min() == pytest.approx(res.geom_bottom[t, g], abs=1e-9)
            checked += 1
        # Listed contacts are all within the 5 cm gap; every geom that low is listed.
        assert (dist < 0.05 + 1e-12).all()
        assert set(np.flatnonzero(res.geom_bottom[t] < 0.049)) <= set(geom.tolist())
    assert checked > 5


def test_near_contacts_are_listed_but_push_nothing(replayer: Replayer) -> None:
    m = replayer.model
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[2] += 0.02  # feet 2 cm above the floor
    mujoco.mj_forward(m, d)
    assert d.ncon > 0 and (d.contact.dist[: d.ncon] > 0.015).all()
    assert (d.contact.efc_address[: d.ncon] == -1).all() and d.nefc == 0
    d.qpos[2] -= 0.03  # 1 cm into the floor
    mujoco.mj_forward(m, d)
    assert d.nefc > 0


def test_vectorised_velocities_match_mj_differentiate_pos(replayer: Replayer, clip) -> None:
    solver = ResidualSolver(replayer.model)
    qpos = replayer.qpos_from_pose(clip.root_translation, clip.local_rotations)
    v = solver.velocities(qpos, clip.fps)
    ref = np.empty(replayer.model.nv)
    for t in (0, 30, 58):
        mujoco.mj_differentiatePos(replayer.model, ref, 1.0 / clip.fps, qpos[t], qpos[t + 1])
        np.testing.assert_allclose(v[t], ref, atol=1e-8)
    q = np.array([[1.0, 0, 0, 0]])
    np.testing.assert_allclose(quat_velocity(q, -q), 0.0, atol=1e-12)  # same rotation, other sign


def test_support_points_lie_on_the_geoms(replayer: Replayer, clip) -> None:
    """The lowest support point of each frame is the analytic lowest height (boxes and capsules)."""
    res = replayer.replay(
        clip.root_translation[:10], clip.local_rotations[:10], 0.0, clip.fps, residual=False
    )
    qpos = replayer.qpos_from_pose(clip.root_translation[:10], clip.local_rotations[:10])
    m, d = replayer.model, replayer.data
    for t in (0, 9):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        pts = replayer.support_points(d.geom_xpos[replayer.geom_ids], d.geom_xmat[replayer.geom_ids])
        assert pts[:, 2].min() == pytest.approx(res.lowest_height[t], abs=1e-9)


def test_replay_rejects_bad_fps(replayer: Replayer, clip) -> None:
    with pytest.raises(ValueError, match="fps"):
        replayer.replay(clip.root_translation, clip.local_rotations, 0.0, fps=0.0)


def test_fast_quaternions_match_scipy() -> None:
    from jlm_env.physics.replay import matrices_to_quats
    from jlm_env.rotations import axis_angle_to_matrix, matrix_to_quat

    rng = np.random.default_rng(0)
    aa = rng.normal(size=(500, 3)) * np.array([[1.0], [2.0], [3.0], [0.0], [1e-9]]).repeat(100, axis=0)
    aa[-100:-90] = np.pi * np.eye(3)[rng.integers(0, 3, 10)]  # half turns: w = 0
    R = axis_angle_to_matrix(aa)
    q = matrices_to_quats(R)
    ref = matrix_to_quat(R)
    same = np.minimum(np.abs(q - ref).max(axis=1), np.abs(q + ref).max(axis=1))  # q and -q are one rotation
    assert same.max() < 1e-12


def test_contact_columns_are_edge_forces_and_their_moments() -> None:
    from jlm_env.physics.residual import contact_columns, explain_wrench, pyramid_edges

    pts = np.array([[0.1, 0.2, 0.0], [-0.3, 0.05, 0.01]])
    com = np.array([0.0, 0.0, 0.9])
    A = contact_columns(pts, com, mu=1.0, torque_length=2.0)
    e = pyramid_edges(1.0)
    np.testing.assert_allclose(A[:3, 5], e[1])  # point 1, edge 1
    np.testing.assert_allclose(A[3:, 5], np.cross(pts[1] - com, e[1]) / 2.0)
    # A wrench made of pyramid forces is explained exactly; a pull (downward force) is not at all.
    lam = np.array([1.0, 0, 2, 0, 0, 3, 0, 0.5]) * 100
    w = A @ lam
    f, t = explain_wrench(w[:3], w[3:] * 2.0, pts, com, mu=1.0, torque_length=2.0)
    np.testing.assert_allclose(np.concatenate([f, t / 2.0]), w, atol=1e-8)
    f, t = explain_wrench(np.array([0, 0, -100.0]), np.zeros(3), pts, com)
    np.testing.assert_allclose(f, 0.0, atol=1e-12)
