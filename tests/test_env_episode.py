"""The episode's end, made fast: its metrics are the harness's functions on the record and the numbers they
gave before (issue 16), the ground truth's figures are shared per clip, and the residual solver equals
the straightforward per-frame solve it replaced."""

from __future__ import annotations

import gc

import mujoco
import numpy as np
import pytest
from scipy.optimize import nnls

from conftest import make_synthetic_clip
from env_helpers import env_clips, make_env
from jlm_env.envs import ground_truth
from jlm_env.envs.ground_truth import clip_truth
from jlm_env.metrics.kinematic import joint_axis_angles, kinematic_metrics
from jlm_env.metrics.physical import physical_metrics
from jlm_env.metrics.robustness import robustness_metrics
from jlm_env.physics.replay import Replayer
from jlm_env.physics.residual import SUPPORT_HEIGHT, ResidualSolver, contact_columns, root_rows_are_rne
from jlm_env.pose import rotations_to_pose
from jlm_env.rotations import axis_angle_to_matrix, matrix_to_axis_angle

FPS = 60.0


def offset_policy(seed: int = 3, std: float = 0.05):
    """The ground truth with a fixed small error per joint: smooth motion, feet near the floor."""
    turn = axis_angle_to_matrix(np.random.default_rng(seed).normal(0.0, std, (22, 3)))

    def policy(env) -> np.ndarray:
        ep = env.unwrapped._episode
        return rotations_to_pose(ep.record.gt_local_rotations[ep.next_frame] @ turn)

    return policy


def play(env, policy, options: dict) -> dict:
    env.reset(seed=0, options=options)
    while True:
        _, _, terminated, truncated, info = env.step(policy(env))
        if terminated or truncated:
            return info


# The numbers of the code before issue 16 part 2 (same clips, same policy), a subset of the keys.
BEFORE = {
    "whole": {
        "metrics": {
            "MPJRE": 2.22061752484107,
            "MPJPE": 10.67040838480089,
            "Jitter": 0.8986146637988287,
            "Ground": 12.576757568850368,
            "MaxTurn": 6.920797740441988,
            "Penetration": 0.35402327682787466,
            "Floating": 4.292345473704677,
            "FootSkate": 2.9615070390616105,
            "ContactF1": 0.5294117647058824,
            "Residual": 607.3028808661571,
            "Residual%BW-p95": 113.25700158613128,
            "Residual>10%BW%": 95.40229885057471,
        },
        "ground_truth_metrics": {
            "Jitter": 0.8591958557264622,
            "Ground": 8.27132406442958,
            "MaxTurn": 6.880630275728872,
            "Penetration": 0.5632507646750436,
            "FootSkate": 3.826712345112112,
            "SkateRatio": 0.9523809523809523,
            "Residual": 354.31051107690604,
            "Residual%BW-p95": 108.71541965948067,
            "Residual>10%BW%": 83.9080459770115,
        },
    },
    "segment": {
        "metrics": {
            "MPJRE": 2.223651747934527,
            "MPJVE": 18.179384892434218,
            "Skate": 0.022822697233681976,
            "MaxTurn": 5.267547125179018,
            "Penetration-p95": 1.0984896969602702,
            "Floating": 1.2325133326761952,
            "ContactF1": 0.8064516129032258,
            "Residual": 346.5712030612461,
            "Residual%BW": 49.067091800102055,
            "Residual>10%BW%": 70.83333333333334,
        },
        "ground_truth_metrics": {
            "Jitter": 0.515400703412513,
            "Skate": 0.02048442687643664,
            "MaxTurn": 5.297215113463864,
            "Penetration>5mm%": 24.0,
            "Floating": 0.6254398953451982,
            "FootSkate": 3.7880215242629136,
            "Residual": 299.02600504665276,
            "Residual%BW": 42.33570565194648,
            "Residual%BW-p95": 103.78442923545,
        },
    },
}
OPTIONS = {
    "whole": {"clip_id": "synthetic1"},
    "segment": {"clip_id": "synthetic0", "start_frame": 7, "num_frames": 50},
}


@pytest.mark.parametrize("episode", ["whole", "segment"])
def test_episode_metrics_are_the_numbers_from_before(episode: str) -> None:
    info = play(make_env(clips=env_clips(2, 90)), offset_policy(), OPTIONS[episode])
    for part, expected in BEFORE[episode].items():
        for key, value in expected.items():
            assert info[part][key] == pytest.approx(value, rel=1e-9, abs=1e-12), (part, key)


def harness_figures(rec, fps: float = FPS, residual: bool = True, physics: bool = True) -> tuple[dict, dict]:
    """The episode's metrics and the ground truth's, the harness's way: its functions on the record, with
    both motions replayed whole by Replayer.replay."""
    metrics = kinematic_metrics(
        rec.pred_positions,
        rec.gt_positions,
        rec.pred_local_rotations,
        rec.gt_local_rotations,
        rec.floor_height,
        fps,
    )
    metrics.update(robustness_metrics(rec.pred_local_rotations, rec.gt_local_rotations))
    gt = kinematic_metrics(
        rec.gt_positions,
        rec.gt_positions,
        rec.gt_local_rotations,
        rec.gt_local_rotations,
        rec.floor_height,
        fps,
    )
    gt.update(robustness_metrics(rec.gt_local_rotations, rec.gt_local_rotations))
    if not physics:
        return metrics, gt
    replayer = Replayer()
    replayer.set_offsets(rec.offsets)
    pred_replay = replayer.replay(
        rec.pred_root_translation, rec.pred_local_rotations, rec.floor_height, fps, residual=residual
    )
    gt_replay = replayer.replay(
        rec.gt_root_translation, rec.gt_local_rotations, rec.floor_height, fps, residual=residual
    )
    metrics.update(physical_metrics(pred_replay, gt_replay, fps))
    gt.update(physical_metrics(gt_replay, gt_replay, fps))
    return metrics, gt


def assert_same_figures(info: dict, metrics: dict, gt: dict) -> None:
    for part, expected in (("metrics", metrics), ("ground_truth_metrics", gt)):
        assert set(info[part]) == set(expected), part
        for key, value in expected.items():
            assert info[part][key] == pytest.approx(value, rel=1e-9, abs=1e-9, nan_ok=True), (part, key)


@pytest.mark.parametrize("physics, residual", [(True, True), (True, False), (False, False)])
def test_episode_metrics_are_the_harness_functions_on_the_record(physics: bool, residual: bool) -> None:
    env = make_env(clips=env_clips(2, 90), physics=physics, physics_residual=residual)
    segments = (
        OPTIONS["whole"],
        OPTIONS["segment"],
        {"clip_id": "synthetic0", "start_frame": 40, "num_frames": 1},
        {"clip_id": "synthetic1", "start_frame": 30},
    )
    for options in segments:
        info = play(env, offset_policy(), options)
        assert_same_figures(info, *harness_figures(info["record"], residual=residual, physics=physics))
    # Episodes on a clip whose ground truth is already known (this env's, then a new env's) are the same.
    kwargs = {"physics": physics, "physics_residual": residual}
    again = play(make_env(clips=env.unwrapped.clips, **kwargs), offset_policy(), options)
    for part in ("metrics", "ground_truth_metrics"):
        np.testing.assert_equal(again[part], info[part])  # (NaN equals NaN here)


def test_an_episode_cut_short_scores_the_frames_it_played() -> None:
    axes = np.random.default_rng(5).normal(0.0, 0.01, (22, 3))

    def drifting(env) -> np.ndarray:  # an error that grows step by step
        ep = env.unwrapped._episode
        turn = axis_angle_to_matrix(axes * ep.steps)
        return rotations_to_pose(ep.record.gt_local_rotations[ep.next_frame] @ turn)

    env = make_env(clips=env_clips(2, 90), terminate_mpjpe=0.1)
    info = play(env, drifting, {"clip_id": "synthetic1", "start_frame": 10})
    assert 5 < info["record"].num_frames < 70  # terminated, not truncated
    assert_same_figures(info, *harness_figures(info["record"]))


def test_real_clip_segment_metrics_are_the_harness_functions(shared_data) -> None:
    from jlm_env.data.dataset import load_split

    clip = load_split("cmu-sample", "test", progress=False)[0][:260]
    env = make_env(clips=[clip])
    info = play(env, offset_policy(std=0.03), {"clip_id": clip.clip_id, "start_frame": 20, "num_frames": 200})
    assert_same_figures(info, *harness_figures(info["record"]))
    assert info["metrics"]["ContactF1"] > 0 and info["ground_truth_metrics"]["Residual%BW"] > 0


def test_ground_truth_figures_are_kept_per_clip_and_fps_and_forgotten_with_the_clip(monkeypatch) -> None:
    from jlm_env.envs.step_physics import StepPhysics

    replays = []
    original = StepPhysics.ground_truth
    monkeypatch.setattr(
        StepPhysics, "ground_truth", lambda self, *a, **k: replays.append(1) or original(self, *a, **k)
    )
    ground_truth.clear_cache()
    clips = env_clips(1, 60)
    first = play(make_env(clips=clips), offset_policy(), {"clip_id": "synthetic0"})
    second = play(make_env(clips=clips), offset_policy(), {"clip_id": "synthetic0", "num_frames": 30})
    assert len(replays) == 1  # one replay of the clip's ground truth for both envs and both segments
    assert first["ground_truth_metrics"] != second["ground_truth_metrics"]  # each for its own frames
    truth = clip_truth(clips[0], FPS)
    assert clip_truth(clips[0], 30.0) is not truth  # another frame rate: other differences, other residual
    assert clip_truth(clips[0].with_(), FPS) is not truth  # another clip object, even an equal one
    whole = truth.replays[True]
    seg = whole.frames(5, 20)
    assert np.isnan(seg.residual_force[[0, -1]]).all() and np.isfinite(seg.residual_force[1:-1]).all()
    np.testing.assert_array_equal(seg.residual_force[1:-1], whole.residual_force[6:19])
    assert whole.without_residual().residual_force is None
    key = (id(clips[0]), FPS)
    assert key in ground_truth._CACHE
    del clips, truth, whole, seg, first, second
    gc.collect()
    assert key not in ground_truth._CACHE  # the clip is gone, and so are its figures


def test_joint_axis_angles_are_matrix_to_axis_angle() -> None:
    local = make_synthetic_clip(50, seed=1).local_rotations
    np.testing.assert_array_equal(joint_axis_angles(local), matrix_to_axis_angle(local[:, 1:22]))
    bent = local + 1e-7  # not orthonormal: scipy's own path (it orthonormalises)
    np.testing.assert_array_equal(joint_axis_angles(bent), matrix_to_axis_angle(bent[:, 1:22]))
    mirrored = local.copy()
    mirrored[:, 3, :, 0] *= -1
    with pytest.raises(ValueError, match="determinant"):
        joint_axis_angles(mirrored)
    assert joint_axis_angles(local[:0]).shape == (0, 21, 3)


# ------------------------------------------------------------------------------------------ residual
def reference_residual(model: mujoco.MjModel, qpos: np.ndarray, points: np.ndarray, fps: float):
    """The residual as first written: mj_inverse frame by frame, then one nnls per frame over the columns
    of every candidate point near the floor. Returns (force, torque) residuals (T,)."""
    solver = ResidualSolver(model)
    d = mujoco.MjData(model)
    T = len(qpos)
    force, torque, com = (np.full((T, 3), np.nan) for _ in range(3))
    v = solver.velocities(qpos, fps)
    qvel, qacc = v[:-1], (v[1:] - v[:-1]) * fps
    saved = model.opt.disableflags
    model.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONTACT
    b = solver.root_body
    for i in range(T - 2):
        d.qpos[:], d.qvel[:], d.qacc[:] = qpos[i + 1], qvel[i], qacc[i]
        mujoco.mj_inverse(model, d)
        f = d.qfrc_inverse[0:3].copy()
        c = d.subtree_com[b].copy()
        force[i + 1] = f
        torque[i + 1] = d.xmat[b].reshape(3, 3) @ d.qfrc_inverse[3:6] + np.cross(d.xpos[b] - c, f)
        com[i + 1] = c
    model.opt.disableflags = saved
    explained = np.zeros((T, 6))
    near = points[..., 2] < SUPPORT_HEIGHT
    for t in np.flatnonzero(near.any(axis=1) & np.isfinite(force[:, 0])):
        A = contact_columns(points[t], com[t])[:, np.repeat(near[t], 4)]
        lam, _ = nnls(A, np.concatenate([force[t], torque[t]]), maxiter=50 * A.shape[1])
        explained[t] = A @ lam
    return np.linalg.norm(force - explained[:, :3], axis=1), np.linalg.norm(torque - explained[:, 3:], axis=1)


def support_points_of(replayer: Replayer, qpos: np.ndarray) -> np.ndarray:
    m, d = replayer.model, replayer.data
    xpos, xmat = (
        np.empty((len(qpos), len(replayer.geom_ids), 3)),
        np.empty((len(qpos), len(replayer.geom_ids), 9)),
    )
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        xpos[t], xmat[t] = d.geom_xpos[replayer.geom_ids], d.geom_xmat[replayer.geom_ids]
    return replayer.support_points(xpos, xmat)


@pytest.mark.parametrize("rne_only", [True, False])
def test_residual_equals_the_per_frame_solve(rne_only: bool) -> None:
    replayer = Replayer()
    clip = make_synthetic_clip(80, seed=6)
    floor = float(clip.joint_positions[..., 2].min()) - 0.01  # feet at the floor: contact columns in play
    qpos = replayer.qpos_from_pose(clip.root_translation, clip.local_rotations, floor)
    points = support_points_of(replayer, qpos)
    assert (points[..., 2] < SUPPORT_HEIGHT).any(axis=1).mean() > 0.5
    solver = ResidualSolver(replayer.model)
    assert solver.rne_only  # the SMPL humanoid: nothing passive or constrained on the root
    solver.rne_only = rne_only  # False: the whole mj_inverse, as any model would get
    res = solver.solve(qpos, points, FPS)
    force, torque = reference_residual(replayer.model, qpos, points, FPS)
    bw = replayer.body_weight
    np.testing.assert_allclose(res.force, force, rtol=1e-9, atol=1e-9 * bw)
    np.testing.assert_allclose(res.torque, torque, rtol=1e-9, atol=1e-9 * bw)
    assert np.isnan(res.force[[0, -1]]).all() and (res.contact_force[:, 2] > 0).any()


def test_root_rows_are_newton_euler_only_without_forces_on_the_whole_body() -> None:
    model = Replayer().model
    assert root_rows_are_rne(model)
    model.opt.density = 1.2  # fluid drag acts on every body, so on the root's rows too
    assert not root_rows_are_rne(model)
    model.opt.density = 0.0
    model.dof_damping[0] = 1.0  # the free joint's own damping
    assert not root_rows_are_rne(model)


def test_replay_without_contact_lists_keeps_every_height_and_the_residual() -> None:
    replayer = Replayer()
    clip = make_synthetic_clip(40, seed=2)
    full = replayer.replay(clip.root_translation, clip.local_rotations, 0.02, FPS)
    lean = replayer.replay(clip.root_translation, clip.local_rotations, 0.02, FPS, contacts=False)
    assert len(lean.contact_frame) == 0 and len(full.contact_frame) > 0
    for name in (
        "lowest_height",
        "geom_bottom",
        "foot_geom_height",
        "foot_geom_xy",
        "qpos",
        "residual_force",
    ):
        np.testing.assert_array_equal(getattr(lean, name), getattr(full, name), err_msg=name)


def test_scipy_quaternions_are_the_numpy_shepperd_ones() -> None:
    from jlm_env.physics.replay import matrices_to_quats, shepperd_quats

    rng = np.random.default_rng(0)
    aa = rng.normal(size=(400, 3)) * np.array([[1.0], [3.0], [0.0], [1e-9]]).repeat(100, axis=0)
    aa[-50:-40] = np.pi * np.eye(3)[rng.integers(0, 3, 10)]  # half turns: w = 0
    R = axis_angle_to_matrix(aa).reshape(20, 20, 3, 3)
    for M in (R, R + 1e-6 * rng.normal(size=R.shape)):  # rotations, and matrices a little off them
        q, ref = matrices_to_quats(M), shepperd_quats(M)
        assert q.shape == (20, 20, 4)
        same = np.minimum(np.abs(q - ref).max(axis=-1), np.abs(q + ref).max(axis=-1))  # q, -q: one turn
        assert same.max() < 1e-15
