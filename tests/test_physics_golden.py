"""Golden tests of the physical (and kinematic) metrics on motions whose answer is known."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from conftest import make_synthetic_clip
from jlm_env.metrics.kinematic import jitter, kinematic_metrics, mpjve
from jlm_env.metrics.physical import physical_metrics
from jlm_env.physics.replay import Replayer
from jlm_env.physics.residual import ResidualSolver
from jlm_env.rotations import axis_angle_to_matrix

FPS = 60.0


@pytest.fixture(scope="module")
def replayer() -> Replayer:
    return Replayer()


def standing_clip(rep: Replayer, num_frames: int = 120) -> tuple[np.ndarray, np.ndarray]:
    """Rest pose standing on the floor (the model's qpos0), arms swinging up and down: feet in contact."""
    trans0, rot0 = rep.pose_from_qpos(rep.model.qpos0)
    t = np.arange(num_frames) / FPS
    rot = np.repeat(rot0, num_frames, axis=0)
    aa = np.zeros((num_frames, 3))
    aa[:, 2] = 0.6 * np.sin(2 * np.pi * 0.5 * t) - 0.9  # about the forward axis: arms down from the T-pose
    rot[:, 16] = axis_angle_to_matrix(aa)
    rot[:, 17] = axis_angle_to_matrix(-aa)
    return np.repeat(trans0, num_frames, axis=0), rot


def test_ground_truth_against_itself_is_error_free(replayer: Replayer) -> None:
    clip = make_synthetic_clip(90, seed=2)
    kin = kinematic_metrics(
        clip.joint_positions, clip.joint_positions, clip.local_rotations, clip.local_rotations, floor=0.0
    )
    for key in (
        "MPJRE",
        "MPJPE",
        "MPJVE",
        "H-PE",
        "U-PE",
        "L-PE",
        "Root-PE",
    ):  # errors (Skate, Jitter: motion)
        assert kin[key] == pytest.approx(0.0, abs=1e-9), key
    trans, rot = standing_clip(replayer)
    gt = replayer.replay(trans, rot, 0.0, FPS)
    phys = physical_metrics(gt, gt)
    assert phys["ContactF1"] == 1.0 and phys["ContactPrecision"] == 1.0 and phys["ContactRecall"] == 1.0
    assert phys["Penetration"] < 0.01 and phys["Floating"] < 0.01 and phys["SkateRatio"] == 0.0
    assert phys["Residual%BW"] < 0.1  # arms swing over feet flat on the floor: contact explains it all


def test_lifted_clip_floats_and_needs_body_weight(replayer: Replayer) -> None:
    trans, rot = standing_clip(replayer)
    gt = replayer.replay(trans, rot, 0.0, FPS)
    lifted = replayer.replay(trans + [0.0, 0.0, 0.05], rot, 0.0, FPS)
    m = physical_metrics(lifted, gt)
    assert m["Floating"] == pytest.approx(5.0, abs=0.05)
    assert m["Penetration"] == 0.0
    assert m["Residual%BW"] == pytest.approx(100.0, abs=3.0)
    assert m["Residual>10%BW%"] == 100.0
    assert m["ContactRecall"] == 0.0


def test_floor_height_shifts_the_body_not_the_floor(replayer: Replayer) -> None:
    """A clip standing on a floor at z = 0.3 is in contact once told so, and floats 30 cm if not."""
    trans, rot = standing_clip(replayer, 30)
    up = trans + [0.0, 0.0, 0.3]
    on = replayer.replay(up, rot, floor_height=0.3, fps=FPS, residual=False)
    off = replayer.replay(up, rot, floor_height=0.0, fps=FPS, residual=False)
    assert np.abs(on.lowest_height).max() < 1e-3
    np.testing.assert_allclose(off.lowest_height, on.lowest_height + 0.3, atol=1e-9)


def test_sunk_clip_penetrates(replayer: Replayer) -> None:
    trans, rot = standing_clip(replayer)
    gt = replayer.replay(trans, rot, 0.0, FPS)
    sunk = replayer.replay(trans - [0.0, 0.0, 0.03], rot, 0.0, FPS)
    m = physical_metrics(sunk, gt)
    assert m["Penetration"] == pytest.approx(3.0, abs=0.05)
    assert m["Penetration-p95"] == pytest.approx(3.0, abs=0.05)
    assert m["Penetration>5mm%"] == 100.0
    assert m["Floating"] == 0.0
    assert m["ContactF1"] == 1.0
    # Contact lists report the same depth as the analytic bottoms.
    _, dist, _ = sunk.contacts_at(10)
    assert dist.min() == pytest.approx(sunk.lowest_height[10], abs=1e-6)


def test_dragged_feet_skate(replayer: Replayer) -> None:
    trans, rot = standing_clip(replayer)
    gt = replayer.replay(trans, rot, 0.0, FPS)
    dragged = trans.copy()
    dragged[:, 0] += 1.0 * np.arange(len(trans)) / FPS  # 1 m/s along the floor, feet down
    m = physical_metrics(replayer.replay(dragged, rot, 0.0, FPS), gt)
    assert m["SkateRatio"] > 0.95
    assert m["FootSkate"] == pytest.approx(100.0 / FPS, rel=0.05)  # cm per frame
    assert physical_metrics(gt, gt)["FootSkate"] == pytest.approx(0.0, abs=1e-9)


def _simulate(rep: Replayer, substeps: int, frames: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's own motion at FPS: the unactuated humanoid dropped from 10 cm with random joint velocities
    (falling, landing, crumpling under gravity). Returns qpos (frames, nq) and, for one step per frame, the
    floor contact wrench acting at each frame (frames, 6: force, torque about the centre of mass)."""
    m = mujoco.MjModel.from_xml_path(str(rep.model_path))
    m.opt.timestep = 1.0 / FPS / substeps
    m.dof_damping[6:] = 1.0
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[2] += 0.10
    d.qvel[6:] = np.random.default_rng(seed).normal(0.0, 0.5, m.nv - 6)
    d.qvel[0] = 0.3
    qpos, wrench = np.empty((frames, m.nq)), np.zeros((frames, 6))
    local = np.zeros(6)
    for i in range(frames):
        qpos[i] = d.qpos
        for _ in range(substeps):
            mujoco.mj_step(m, d)  # forces of the state before the integration stay in d
        com = d.subtree_com[1]
        for c in range(d.ncon):
            if d.contact.efc_address[c] < 0:
                continue
            mujoco.mj_contactForce(m, d, c, local)
            f = d.contact.frame[c].reshape(3, 3).T @ local[:3]  # floor (geom1) on the body (geom2)
            wrench[i, :3] += f
            wrench[i, 3:] += np.cross(d.contact.pos[c] - com, f)
    return qpos, wrench


def test_motion_simulated_by_mujoco_needs_no_residual(replayer: Replayer) -> None:
    qpos, _ = _simulate(replayer, substeps=4, frames=90)
    trans, rot = replayer.pose_from_qpos(qpos)
    res = replayer.replay(trans, rot, 0.0, FPS)
    bw = res.residual_force / res.body_weight * 100
    assert np.nanmean(bw) < 2.0 and np.nanpercentile(bw, 95) < 2.0
    assert np.nanmax(res.root_force[:, 2]) > 2 * res.body_weight  # it did land (impact) ...
    assert res.lowest_height.min() < 0.0  # ... on the floor (soft contact penetrates a little)


def test_inverse_dynamics_recovers_mujocos_contact_wrench(replayer: Replayer) -> None:
    """With one simulation step per frame the finite differences are MuJoCo's own integrator, so the root
    wrench the motion needs equals the contact wrench MuJoCo applied, frame by frame."""
    qpos, wrench = _simulate(replayer, substeps=1, frames=60, seed=1)
    force, torque, _ = ResidualSolver(replayer.model).root_wrench(qpos, FPS)
    assert np.abs(wrench[1:-1, 2]).max() > replayer.body_weight  # contact happened
    np.testing.assert_allclose(force[1:-1], wrench[1:-1, :3], atol=1e-6 * replayer.body_weight)
    np.testing.assert_allclose(torque[1:-1], wrench[1:-1, 3:], atol=1e-6 * replayer.body_weight)
    res = replayer.replay(*replayer.pose_from_qpos(qpos), floor_height=0.0, fps=FPS)
    airborne = ~np.isnan(res.residual_force) & (np.abs(wrench[:, 2]) == 0)
    assert airborne.sum() > 5 and res.residual_force[airborne].max() < 1e-6 * res.body_weight


def test_free_fall_needs_no_force_and_hovering_needs_weight(replayer: Replayer) -> None:
    trans, rot = standing_clip(replayer, 40)
    t = np.arange(40) / FPS
    falling = trans + np.stack([0 * t, 0 * t, 1.0 - 0.5 * 9.81 * t**2], axis=1)  # starts 1 m up, stays above
    res = replayer.replay(falling, rot, 0.0, FPS)
    assert np.nanmax(np.abs(res.root_force[:, 2])) < 0.02 * res.body_weight
    hover = replayer.replay(trans + [0, 0, 1.0], rot, 0.0, FPS)
    np.testing.assert_allclose(hover.residual_force[1:-1], hover.body_weight, rtol=0.03)


def test_jitter_and_mpjve_of_polynomials_match_closed_form() -> None:
    T, fps = 50, FPS
    t = np.arange(T) / fps
    a = np.random.default_rng(0).normal(size=(22, 3))
    cubic = a * t[:, None, None] ** 3  # third difference = 6 a h^3 exactly
    assert jitter(cubic, fps) == pytest.approx(6 * np.linalg.norm(a, axis=-1).mean() / 100, rel=1e-6)
    c = np.random.default_rng(1).normal(size=(22, 3))
    gt = np.zeros((T, 22, 3))
    pred = c * t[:, None, None] ** 2  # velocity error ((t+h)^2 - t^2) c / h = (2t + h) c
    h = 1 / fps
    expected = (np.linalg.norm(c, axis=-1).mean() * (2 * t[:-1] + h)).mean() * 100
    assert mpjve(pred, gt, fps) == pytest.approx(expected, rel=1e-9)
