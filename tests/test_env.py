"""SparseBodyTrack-v0: registration, data, episodes, observations, actions, metrics, determinism,
robustness."""

from __future__ import annotations

import importlib
import pickle
import tracemalloc

import gymnasium as gym
import numpy as np
import pytest

import jlm_env
from env_helpers import env_clips, gt_policy, make_env, rollout
from jlm_env.data.contacts import contact_labels
from jlm_env.envs.frame_kinematics import FrameKinematics
from jlm_env.envs.noise import TrackerNoise, apply_tracker_noise, dropout_mask
from jlm_env.metrics.kinematic import kinematic_metrics
from jlm_env.metrics.physical import UNITS as PHYSICAL_UNITS
from jlm_env.metrics.physical import physical_metrics
from jlm_env.motion import MotionClip
from jlm_env.physics.replay import Replayer
from jlm_env.pipeline import floor_of
from jlm_env.pose import head_aligned_translation, pose_to_rotations
from jlm_env.rotations import Y_UP_TO_Z_UP, rot6d_to_matrix
from jlm_env.signals import sparse_signal
from jlm_env.skeleton import HEAD, TRACKED, Skeleton, forward_kinematics


def random_policy(env: gym.Env) -> np.ndarray:
    return env.action_space.sample()


def test_registration_is_idempotent() -> None:
    importlib.reload(jlm_env)
    importlib.reload(jlm_env)
    assert "SparseBodyTrack-v0" in gym.registry
    assert (
        gym.registry["SparseBodyTrack-v0"].entry_point == "jlm_env.envs.sparse_body_track:SparseBodyTrackEnv"
    )


def test_default_data_no_arguments(shared_data) -> None:
    env = gym.make("SparseBodyTrack-v0")
    u = env.unwrapped
    assert len(u.clips) == 18 and all(c.floor_height is not None for c in u.clips)
    obs, info = env.reset(seed=0, options={"clip_id": "09_10"})
    assert obs.shape == (41, 54) and obs.dtype == np.float32 and info["valid_frames"] == 1
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(u.ground_truth_action())
        assert abs(reward) < 1e-6 and info["mpjpe"] < 1e-6
    env.close()


def test_missing_data_says_how_to_get_it(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="data_dir="):
        gym.make("SparseBodyTrack-v0", data_dir=tmp_path)


def test_ground_truth_action_gives_zero_error_through_the_whole_loop() -> None:
    env = make_env()
    _, rewards, info = rollout(env, gt_policy, options={"clip_id": "synthetic1"})
    assert len(rewards) == 89  # T-1 steps
    assert max(-r for r in rewards) < 1e-7
    m = info["metrics"]
    assert m["MPJPE"] < 1e-5 and m["MPJRE"] < 1e-4 and m["MPJVE"] < 1e-2 and m["H-PE"] < 1e-5
    gt = info["ground_truth_metrics"]
    for key in ("Jitter", "Ground", "Skate"):  # the prediction is the ground truth: same motion statistics
        assert m[key] == pytest.approx(gt[key], rel=1e-4, abs=1e-6)
    assert set(PHYSICAL_UNITS) <= set(m) and set(PHYSICAL_UNITS) <= set(gt)
    for key in PHYSICAL_UNITS:
        assert m[key] == pytest.approx(gt[key], rel=1e-4, abs=1e-5, nan_ok=True), key
    # float64 action: exact to rounding
    env2 = make_env(physics=False)
    _, rewards, _ = rollout(env2, lambda e: e.unwrapped.ground_truth_action(exact=True))
    assert max(-r for r in rewards) < 1e-12


def test_random_action_gives_large_error_and_physics_metrics() -> None:
    env = make_env()
    env.action_space.seed(0)
    _, rewards, info = rollout(env, random_policy)
    assert np.mean(rewards) < -0.2  # metres: random joint rotations put the body far off
    m = info["metrics"]
    assert m["MPJPE"] > 20 and m["MPJRE"] > 30
    assert all(np.isfinite(v) or np.isnan(v) for v in m.values())
    assert info["record"].num_frames == len(rewards)


def test_streaming_arrays_match_the_batched_path() -> None:
    env = make_env(physics=False)
    env.action_space.seed(1)
    actions = []

    def policy(e):
        a = e.action_space.sample()
        actions.append(a)
        return a

    _, _, info = rollout(env, policy, options={"clip_id": "synthetic0"})
    rec = info["record"]
    clip = env.unwrapped.clips[0]
    local = pose_to_rotations(np.array(actions))
    np.testing.assert_allclose(rec.pred_local_rotations, local, atol=1e-12)
    head = clip.joint_positions[1:, HEAD]
    trans = head_aligned_translation(local, clip.offsets, head)
    np.testing.assert_allclose(rec.pred_root_translation, trans, atol=1e-12)
    pos, _ = forward_kinematics(local, trans, clip.offsets)
    np.testing.assert_allclose(rec.pred_positions, pos, atol=1e-12)
    np.testing.assert_allclose(rec.pred_positions[:, HEAD], head, atol=1e-12)  # head alignment: exact head
    batched = kinematic_metrics(
        pos, clip.joint_positions[1:], local, clip.local_rotations[1:], rec.floor_height, 60.0
    )
    for key, value in batched.items():
        assert info["metrics"][key] == pytest.approx(value, rel=1e-9), key


def test_streamed_physics_matches_the_batched_replay() -> None:
    env = make_env()
    env.action_space.seed(2)
    _, _, info = rollout(env, lambda e: 0.3 * e.action_space.sample() + e.unwrapped.ground_truth_action())
    rec = info["record"]
    replayer = Replayer()
    replayer.set_offsets(rec.offsets)
    pred = replayer.replay(rec.pred_root_translation, rec.pred_local_rotations, rec.floor_height, 60.0)
    gt = replayer.replay(rec.gt_root_translation, rec.gt_local_rotations, rec.floor_height, 60.0)
    batched = physical_metrics(pred, gt, 60.0)
    np.testing.assert_allclose(rec.penetration, np.maximum(0.0, -pred.lowest_height), atol=1e-12)
    np.testing.assert_array_equal(rec.contacts, pred.foot_geom_height[:, [0, 2, 1, 3]] < 0.02)
    for key, value in batched.items():
        assert info["metrics"][key] == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key
    assert info["metrics"]["Penetration"] > 0 or info["metrics"]["Floating"] > 0


def test_floor_and_kinematic_contacts_follow_the_importer_rules() -> None:
    """Without a stored floor the env uses the importer's estimate (as the harness does), and its kinematic
    contacts are the importer's labels, with the stillness threshold scaled by fps."""
    fps, T = 120.0, 120
    local = np.broadcast_to(np.eye(3), (T, 22, 3, 3)).copy()
    local[:, 0] = Y_UP_TO_Z_UP  # the upright rest pose
    x = np.maximum(0, np.arange(T) - T // 2) * 0.4 / fps  # standing, then 0.4 m/s: 3.3 mm per 120 fps frame
    trans = np.stack([x, np.zeros(T), np.full(T, 0.93)], axis=1)
    clip = MotionClip(fps, trans, local, Skeleton.smpl().offsets, clip_id="stand-then-walk")
    env = make_env(clips=[clip], fps=fps, physics=False)
    rec = rollout(env, lambda e: e.unwrapped.ground_truth_action(exact=True))[2]["record"]
    assert rec.floor_height == floor_of(clip) < clip.joint_positions[..., 2].min()
    labels = contact_labels(rec.gt_positions, rec.floor_height, fps)
    np.testing.assert_array_equal(rec.contacts[1:], labels[1:])  # step 0 has no previous frame: still
    # Standing feet touch; walking ones beat 0.3 m/s (an unscaled 5 mm/frame would call them still).
    assert rec.contacts[: T // 2 - 2].any() and not rec.contacts[T // 2 + 1 :].any()


def test_episode_record_copies_the_steps_taken() -> None:
    env = make_env(physics=False)
    env.reset(seed=0, options={"clip_id": "synthetic0"})
    for _ in range(3):
        env.step(gt_policy(env))
    rec = env.unwrapped.episode_record()
    assert rec.num_frames == 3 and rec.signal.shape == (3, 54) and rec.offsets.shape == (22, 3)
    rec.pred_positions[:] = 0
    rec.signal[:] = 0
    again = env.unwrapped.episode_record()
    assert again.pred_positions.any() and again.signal.any()


def test_observation_layouts_hold_the_sparse_signal() -> None:
    clip = env_clips(1)[0]
    signal = sparse_signal(clip.global_rotations, clip.joint_positions)
    env = make_env(clips=[clip], window=5, physics=False)
    obs, info = env.reset(seed=0)
    assert info["valid_frames"] == 1 and np.all(obs[:4] == 0)
    np.testing.assert_array_equal(obs[4], signal[0])
    for k in range(1, 8):
        obs, _, _, _, info = env.step(env.unwrapped.ground_truth_action())
        m = min(5, k + 1)
        assert info["valid_frames"] == m and info["frame"] == k
        np.testing.assert_array_equal(obs[5 - m :], signal[k - m + 1 : k + 1])
    frame_env = make_env(clips=[clip], observation="frame", physics=False)
    obs, _ = frame_env.reset(seed=0)
    np.testing.assert_array_equal(obs, signal[0])
    dict_env = make_env(clips=[clip], observation="dict", physics=False)
    obs, _ = dict_env.reset(seed=0)
    assert obs in dict_env.observation_space
    np.testing.assert_array_equal(obs["left_wrist"]["position"], signal[0, 39:42])
    np.testing.assert_array_equal(obs["right_wrist"]["rotation"], signal[0, 12:18])
    np.testing.assert_array_equal(obs["valid"], [1, 1, 1])


def test_predicted_translation_action_layout() -> None:
    env = make_env(translation="action", physics=False)
    assert env.action_space.shape == (135,)
    _, rewards, _ = rollout(env, gt_policy)
    assert max(-r for r in rewards) < 1e-6
    gt_env = make_env(translation="ground_truth", physics=False)
    obs, _ = gt_env.reset(seed=0, options={"clip_id": "synthetic0"})
    _, _, _, _, info = gt_env.step(gt_env.unwrapped.ground_truth_action())
    assert info["joint_errors"][0] < 1e-6


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros(131, np.float32), "shape"),
        (np.zeros((2, 132), np.float32), "shape"),
        (np.full(132, np.nan, np.float32), "NaN"),
        (np.r_[np.zeros(131), np.inf].astype(np.float32), "inf"),
    ],
)
def test_bad_actions_raise_value_error_naming_the_problem(bad, message) -> None:
    env = make_env(physics=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.unwrapped.step(bad)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"window": 2.5}, r"window must be a whole number >= 1, got 2.5"),
        ({"window": "41"}, r"window must be a whole number >= 1, got '41'"),
        ({"window": True}, r"window must be a whole number >= 1, got True"),
        ({"physics": "no"}, r"physics must be True or False, got 'no'"),
        ({"physics": False, "physics_residual": 1}, r"physics_residual must be True or False, got 1"),
        ({"segment_frames": 2.5}, r"segment_frames must be a whole number >= 1 or None, got 2.5"),
        ({"width": 480.5}, r"width must be a whole number >= 1, got 480.5"),
        ({"fps": float("nan")}, r"fps must be a positive number, got nan"),
        ({"terminate_mpjpe": "0.3"}, r"terminate_mpjpe must be a positive number of metres or None, got 0.3"),
        (
            {"physics": False, "segment_frames": 500},
            r"segment_frames=500 is longer than every clip: the longest, 'synthetic1', has 95 frames, so "
            r"segments of at most 94",
        ),
    ],
)
def test_constructor_refuses_non_integers_and_non_bools(kwargs: dict, message: str) -> None:
    clips = [env_clips(1, frames=90)[0], env_clips(2, frames=95)[1]]
    with pytest.raises(ValueError, match=message):
        make_env(clips=clips, **kwargs)


def test_whole_float_sizes_are_accepted_and_reset_options_must_be_whole() -> None:
    env = make_env(physics=False, window=41.0, segment_frames=np.int64(5))
    assert env.unwrapped.window == 41 and env.unwrapped.segment_frames == 5
    _, info = env.reset(seed=0, options={"clip_id": "synthetic0", "num_frames": 3.0})
    assert info["num_frames"] == 3
    with pytest.raises(ValueError, match=r"reset option num_frames must be a whole number, got 2.7"):
        env.reset(options={"num_frames": 2.7})
    with pytest.raises(ValueError, match=r"reset option start_frame must be a whole number, got 1.5"):
        env.reset(options={"start_frame": 1.5})
    with pytest.warns(UserWarning, match=r"segment_frames=92: 1 of 2 clips are too short for it"):
        make_env(
            physics=False, clips=[env_clips(1, frames=90)[0], env_clips(2, frames=95)[1]], segment_frames=92
        )


def test_degenerate_6d_columns_do_not_crash_mujoco() -> None:
    env = make_env()
    env.reset(seed=0)
    zero = np.zeros(132, np.float32)
    parallel = np.tile(np.array([1, 0, 0, 2, 0, 0], np.float32), 22)
    tiny = np.full(132, 1e-30, np.float32)
    for a in (zero, parallel, tiny, np.ones(132, np.float32)):
        obs, reward, _, _, info = env.step(a)
        assert (
            np.isfinite(reward)
            and np.isfinite(info["joint_errors"]).all()
            and np.isfinite(info["penetration"])
        )
    rec = env.unwrapped.episode_record()
    R = rec.pred_local_rotations
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


def test_segments_options_and_their_errors() -> None:
    env = make_env(physics=False)
    _, rewards, info = rollout(
        env, gt_policy, seed=None, options={"clip_id": "synthetic1", "start_frame": 10, "num_frames": 7}
    )
    assert len(rewards) == 7 and info["frame"] == 16 and info["record"].start_frame == 10
    starts = set()
    for seed in range(6):  # random clip and start, reported in the reset info
        _, info = env.reset(seed=seed, options={"num_frames": 12})
        assert 1 <= info["start_frame"] <= 89 - 12 + 1 and info["num_frames"] == 12
        starts.add((info["clip_id"], info["start_frame"]))
    assert len(starts) > 1
    assert env.unwrapped.episode_record().gt_positions.shape[0] == 0
    with pytest.raises(ValueError, match="unknown clip_id"):
        env.reset(options={"clip_id": "nope"})
    with pytest.raises(ValueError, match="num_frames"):
        env.reset(options={"clip_id": "synthetic0", "num_frames": 90})
    with pytest.raises(ValueError, match="start_frame"):
        env.reset(options={"clip_id": "synthetic0", "start_frame": 0})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"clip": "synthetic0"})
    seg = make_env(physics=False, segment_frames=5)
    _, rewards, _ = rollout(seg, gt_policy)
    assert len(rewards) == 5


def test_failure_cutoff_terminates() -> None:
    env = make_env(physics=False, terminate_mpjpe=0.05)
    env.reset(seed=0)
    _, _, terminated, truncated, info = env.step(np.zeros(132, np.float32) + 0.3)
    assert terminated and not truncated and "metrics" in info
    env.reset(seed=0)
    _, _, terminated, truncated, _ = env.step(env.unwrapped.ground_truth_action())
    assert not terminated and not truncated


def test_noise_is_seeded_and_dropout_holds_the_last_pose() -> None:
    noise = {"position_std": 0.01, "rotation_std": 0.02, "dropout_rate": 0.05, "dropout_mean_frames": 10}
    runs = []
    for seed in (3, 3, 4):
        env = make_env(noise=noise, physics=False)
        env.action_space.seed(seed)
        obs, rewards, info = rollout(env, random_policy, seed=seed)
        runs.append((np.array(obs), np.array(rewards), info["record"].tracker_valid))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert not np.array_equal(runs[0][0], runs[2][0])
    valid = runs[0][2]
    assert not valid.all() and valid[:, 0].all()  # hands drop out, the head does not (default)
    # Dropped frames: the hand is frozen (zero velocity, identity rotation delta).
    signal = rollout(make_env(noise=noise, physics=False, observation="frame"), gt_policy, seed=3)[0]
    sig = np.array(signal[:-1])
    k, t = np.argwhere(~valid)[0]
    assert t in (1, 2)
    np.testing.assert_allclose(sig[k, 45 + 3 * t : 48 + 3 * t], 0.0, atol=1e-7)
    np.testing.assert_allclose(sig[k, 18 + 6 * t : 24 + 6 * t], [1, 0, 0, 0, 1, 0], atol=1e-6)
    # Noise makes the GT action imperfect through head alignment but only by about the noise size.
    _, rewards, _ = rollout(make_env(noise={"position_std": 0.01}, physics=False), gt_policy, seed=0)
    assert 0.003 < -np.mean(rewards) < 0.03


def test_noise_module_validation_and_mask() -> None:
    with pytest.raises(ValueError, match="position_std"):
        TrackerNoise(position_std=-1)
    with pytest.raises(ValueError, match="dropout_rate"):
        TrackerNoise(dropout_rate=2)
    with pytest.raises(ValueError, match="unknown tracker noise fields"):
        TrackerNoise.coerce({"sigma": 1})
    rng = np.random.default_rng(0)
    mask = dropout_mask(500, TrackerNoise(dropout_rate=0.2, dropout_trackers=(0, 1, 2)), rng)
    assert mask[0].all() and not mask[1:].all()
    rot = np.broadcast_to(np.eye(3), (50, 3, 3, 3)).copy()
    pos = np.cumsum(np.ones((50, 3, 3)), axis=0)
    r2, p2, v = apply_tracker_noise(rot, pos, TrackerNoise(dropout_rate=0.3), np.random.default_rng(1))
    for t in np.flatnonzero(~v[:, 1]):
        last = max(i for i in range(t) if v[i, 1])
        np.testing.assert_array_equal(p2[t, 1], pos[last, 1])


def test_pickle_mid_episode_continues_identically() -> None:
    env = make_env(noise={"position_std": 0.01})
    env.reset(seed=5)
    for _ in range(3):
        env.step(env.unwrapped.ground_truth_action())
    clone = pickle.loads(pickle.dumps(env))
    a = np.full(132, 0.2, np.float32)
    for _ in range(5):
        o1, r1, *_, i1 = env.step(a)
        o2, r2, *_, i2 = clone.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2 and i1["penetration"] == i2["penetration"]


def _vector_rollout(vec: gym.vector.VectorEnv, steps: int) -> tuple[np.ndarray, int]:
    obs, _ = vec.reset(seed=[0, 1])
    rewards, episodes = [], 0
    for _ in range(steps):
        obs, reward, terminated, truncated, info = vec.step(vec.action_space.sample())
        rewards.append(reward)
        episodes += int(np.sum(terminated | truncated))
    return np.array(rewards), episodes


def test_sync_and_async_vector_envs() -> None:
    clips = env_clips(2, frames=12)
    kw = {"clips": clips, "physics": False}
    fns = [lambda: gym.make("SparseBodyTrack-v0", **kw) for _ in range(2)]
    sync = gym.vector.SyncVectorEnv(fns)
    sync.action_space.seed(0)
    r_sync, ep_sync = _vector_rollout(sync, 30)
    asyn = gym.vector.AsyncVectorEnv(fns)
    asyn.action_space.seed(0)
    r_async, ep_async = _vector_rollout(asyn, 30)
    asyn.close()
    sync.close()
    assert ep_sync >= 4 and ep_sync == ep_async  # 11 steps per episode, NEXT_STEP autoreset in between
    np.testing.assert_array_equal(r_sync, r_async)
    same = gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    same.reset(seed=[0, 1])
    for _ in range(11):
        _, _, _, truncated, info = same.step(same.action_space.sample())
    assert truncated.all() and (info["final_info"]["metrics"]["MPJPE"] > 10).all()
    same.close()


def test_thousands_of_random_steps_and_resets_do_not_grow_memory() -> None:
    env = make_env()
    env.action_space.seed(0)
    starts = [(cid, s) for cid in ("synthetic0", "synthetic1") for s in range(1, 80, 10)]

    def run(n: int, random_segments: bool) -> None:
        for i in range(n // 10):
            cid, start = starts[i % len(starts)]
            opts = (
                {"num_frames": 10}
                if random_segments
                else {"clip_id": cid, "start_frame": start, "num_frames": 10}
            )
            env.reset(options=opts)
            for _ in range(10):
                _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                assert np.isfinite(reward)
            assert truncated

    run(3000, random_segments=True)  # 3000 random steps, 300 random resets: no crash
    run(200, random_segments=False)  # fills the (bounded) ground-truth cache for the fixed segments
    tracemalloc.start()  # (a first traced window replaces buffers allocated before tracing: not a leak)
    run(300, random_segments=False)
    before = tracemalloc.get_traced_memory()[0]
    run(500, random_segments=False)
    after = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    assert after - before < 50_000, f"memory grew by {after - before} bytes over 500 steps and 50 resets"


def test_frame_kinematics_matches_batched_fk() -> None:
    rng = np.random.default_rng(0)
    off = Skeleton.smpl("male").offsets
    kin = FrameKinematics(off)
    for pose in (rng.normal(size=132), np.zeros(132), np.tile([0, 1, 0, 0, -3, 0], 22).astype(float)):
        R = kin.set_pose(pose).copy()
        np.testing.assert_allclose(R, rot6d_to_matrix(pose.reshape(22, 6)), atol=1e-12)
        p, G = kin.forward(np.array([0.1, 0.2, 0.3]))
        pr, gr = forward_kinematics(R, np.array([0.1, 0.2, 0.3]), off)
        np.testing.assert_allclose(p, pr, atol=1e-12)
        np.testing.assert_allclose(G, gr, atol=1e-12)
    assert TRACKED == (15, 20, 21)
