"""The residual's fast paths (issue 16 part 2) give the numbers of the computation they replaced, bit for bit:
the compiled nnls routine called directly is scipy.optimize.nnls, the support points worked out for the
geoms near the floor only are support_points masked by height, and the replay's fused Newton-Euler rows
and the env's episode residual are ResidualSolver.solve on all candidate points."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import scipy
from scipy.optimize import nnls

from conftest import make_synthetic_clip
from jlm_env.envs.step_physics import StepPhysics
from jlm_env.physics import residual
from jlm_env.physics.replay import Replayer
from jlm_env.physics.residual import (
    SUPPORT_HEIGHT,
    NewtonEulerRows,
    ResidualSolver,
    contact_columns,
    nnls_solution,
)

FPS = 60.0


def grounded_clip(frames: int = 120, seed: int = 6):
    """A synthetic clip and a floor just under its lowest joint: feet near the floor, contacts in play."""
    clip = make_synthetic_clip(frames, seed=seed)
    return clip, float(clip.joint_positions[..., 2].min()) - 0.01


def geom_frames(replayer: Replayer, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, G, 3) / (T, G, 9) humanoid geom frames of each qpos, one mj_kinematics per frame."""
    m, d = replayer.model, replayer.data
    xpos = np.empty((len(qpos), len(replayer.geom_ids), 3))
    xmat = np.empty((len(qpos), len(replayer.geom_ids), 9))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        xpos[t], xmat[t] = d.geom_xpos[replayer.geom_ids], d.geom_xmat[replayer.geom_ids]
    return xpos, xmat


@pytest.fixture(scope="module")
def setup():
    replayer = Replayer()
    clip, floor = grounded_clip()
    qpos = replayer.qpos_from_pose(clip.root_translation, clip.local_rotations, floor)
    xpos, xmat = geom_frames(replayer, qpos)
    return replayer, clip, floor, qpos, xpos, xmat


def frame_problems(replayer: Replayer, qpos: np.ndarray, xpos: np.ndarray, xmat: np.ndarray) -> list:
    """Each frame's contact fit as ResidualSolver.fit poses it: (A (6, 4n) strided view, b (6,))."""
    force, torque, com = replayer.residual_solver.root_wrench(qpos, FPS)
    points = replayer.support_points(xpos, xmat)
    out = []
    for t in range(1, len(qpos) - 1):
        near = points[t, points[t, :, 2] < SUPPORT_HEIGHT]
        if len(near):
            cols = np.ascontiguousarray(contact_columns(near, com[t]).T).T  # column-major, as a slice is
            out.append((cols, np.concatenate([force[t], torque[t]])))
    return out


def test_the_compiled_routine_is_scipy_nnls_bit_for_bit(setup) -> None:
    replayer, _, _, qpos, xpos, xmat = setup
    problems = frame_problems(replayer, qpos, xpos, xmat)
    rng = np.random.default_rng(0)
    problems += [(rng.normal(size=(6, n)), rng.normal(size=6) * 100) for n in (1, 3, 6, 9, 40)]
    assert len(problems) > 60
    for A, b in problems:
        for view in (A, np.ascontiguousarray(A), A[:, ::-1]):  # the routine reads any strides
            ref = nnls(view, b, maxiter=50 * A.shape[1])[0]
            np.testing.assert_array_equal(nnls_solution(view, b, 50 * A.shape[1]), ref)


def test_the_compiled_routine_is_found_on_scipy_1_15_and_later() -> None:
    if tuple(int(x) for x in scipy.__version__.split(".")[:2]) < (1, 15):
        pytest.skip("scipy < 1.15 has no compiled nnls routine of this form: nnls itself is called")
    assert residual.NNLS_ROUTINE is not None


def test_nnls_stands_in_without_the_routine_and_both_stop_at_maxiter(monkeypatch, setup) -> None:
    replayer, _, _, qpos, xpos, xmat = setup
    A, b = frame_problems(replayer, qpos, xpos, xmat)[0]
    fast = nnls_solution(A, b, 50 * A.shape[1])
    stuck = (np.array([[1.0, 2.0], [2.0, 1.0]]), np.array([1.0, 1.0]), 1)  # needs two iterations
    with pytest.raises(RuntimeError, match="iterations"):
        nnls_solution(*stuck)
    monkeypatch.setattr(residual, "NNLS_ROUTINE", None)
    np.testing.assert_array_equal(nnls_solution(A, b, 50 * A.shape[1]), fast)
    with pytest.raises(RuntimeError, match="iterations"):
        nnls_solution(*stuck)


@pytest.mark.parametrize("height", [SUPPORT_HEIGHT, 0.1, -0.01])
def test_near_support_points_are_support_points_below_the_height(setup, height: float) -> None:
    replayer, _, _, _, xpos, xmat = setup
    points = replayer.support_points(xpos, xmat)
    frame_of, point_of = np.nonzero(points[..., 2] < height)
    got_frames, got = replayer.support_points_near(xpos, xmat, height)
    np.testing.assert_array_equal(got_frames, frame_of)
    np.testing.assert_array_equal(got, points[frame_of, point_of])
    bottom = replayer.geom_bottoms(xpos, xmat)
    np.testing.assert_array_equal(replayer.support_points_near(xpos, xmat, height, bottom)[1], got)


def test_replay_residual_is_the_solve_on_every_candidate_point(setup) -> None:
    """The replay's fused loop (Newton-Euler rows on its own kinematics, points near the floor only) gives
    what root_wrench + all support points + solve give, bit for bit, and the per-frame reference to 1e-9."""
    from test_env_episode import reference_residual

    replayer, clip, floor, qpos, xpos, xmat = setup
    res = replayer.replay(clip.root_translation, clip.local_rotations, floor, FPS, contacts=False)
    ref = replayer.residual_solver.solve(qpos, replayer.support_points(xpos, xmat), FPS)
    np.testing.assert_array_equal(res.residual_force, ref.force)
    np.testing.assert_array_equal(res.residual_torque, ref.torque)
    np.testing.assert_array_equal(res.root_force, ref.root_force)
    assert (ref.contact_force[:, 2] > 0).mean() > 0.5  # contacts explain part of most frames' wrench
    force, torque = reference_residual(replayer.model, qpos, replayer.support_points(xpos, xmat), FPS)
    bw = replayer.body_weight
    np.testing.assert_allclose(res.residual_force, force, rtol=1e-9, atol=1e-9 * bw)
    np.testing.assert_allclose(res.residual_torque, torque, rtol=1e-9, atol=1e-9 * bw)


def test_replay_without_the_newton_euler_shortcut_gives_the_same_residual(monkeypatch, setup) -> None:
    replayer, clip, floor, *_ = setup
    fused = replayer.replay(clip.root_translation, clip.local_rotations, floor, FPS, contacts=False)
    monkeypatch.setattr(replayer.residual_solver, "rne_only", False)  # mj_inverse in the solver's own loop
    whole = replayer.replay(clip.root_translation, clip.local_rotations, floor, FPS, contacts=False)
    bw = replayer.body_weight
    np.testing.assert_allclose(whole.residual_force, fused.residual_force, rtol=1e-9, atol=1e-9 * bw)
    with pytest.raises(ValueError, match="Newton-Euler"):
        NewtonEulerRows(replayer.residual_solver, replayer.data, np.zeros((1, 1)), np.zeros((1, 1)))


def test_short_replays_have_no_residual_rows() -> None:
    replayer = Replayer()
    clip, floor = grounded_clip(2)
    res = replayer.replay(clip.root_translation, clip.local_rotations, floor, FPS, contacts=False)
    assert res.residual_force.shape == (2,) and np.isnan(res.residual_force).all()


def test_episode_residual_is_the_solve_on_the_stepped_frames(setup) -> None:
    replayer, clip, floor, qpos, xpos, xmat = setup
    phys = StepPhysics()
    phys.set_offsets(clip.offsets)
    phys.begin(clip.num_frames, floor)
    for k in range(clip.num_frames):
        phys.step(k, clip.root_translation[k], clip.local_rotations[k])
    ep = phys.episode(FPS)
    solver = ResidualSolver(phys.replayer.model)
    points = phys.replayer.support_points(phys._xpos, phys._xmat)
    np.testing.assert_array_equal(ep.residual_force, solver.solve(phys._qpos, points, FPS).force)
