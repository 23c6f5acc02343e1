"""A live session: resampling by timestamp to the tracker's rate, gaps and clock jumps, hand loss."""

from __future__ import annotations

import numpy as np

from jlm_env.live.client import Replay, replay_messages
from jlm_env.live.conventions import get_convention
from jlm_env.live.protocol import Frame, parse_message
from jlm_env.live.session import Session, StreamSettings, finish_all
from jlm_env.pipeline import clip_signals
from jlm_env.pose import rotations_to_pose
from jlm_env.rotations import Y_UP_TO_Z_UP
from jlm_env.signals import POS, ROT, decode_signal
from jlm_env.skeleton import HEAD, Skeleton
from jlm_env.trackers import Tracker
from tests.conftest import make_synthetic_clip

OFFSETS = Skeleton.smpl("neutral").offsets


class Recorder(Tracker):
    """Records every observation it is given; answers the rest pose."""

    name = "recorder"

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []
        self.resets = 0
        rest = np.tile(np.eye(3), (22, 1, 1))
        rest[0] = Y_UP_TO_Z_UP
        self.pose = rotations_to_pose(rest)

    def reset(self) -> None:
        self.resets += 1

    def act(self, observation: np.ndarray) -> np.ndarray:
        self.seen.append(np.asarray(observation, dtype=np.float32))
        return self.pose


def run(clip, replay: Replay, max_gap: float = 0.25):
    tracker = Recorder()
    session = Session(tracker, get_convention(replay.convention), OFFSETS, StreamSettings(max_gap=max_gap))
    replies = [session.handle(parse_message(text)) for _, _, text in replay_messages(clip, replay)]
    return tracker, replies


def test_60hz_feeds_the_clip_signals_exactly():
    clip = make_synthetic_clip(61)
    tracker, replies = run(clip, Replay("openxr", 60.0, clock_offset=500.0))
    assert np.allclose(np.stack(tracker.seen), clip_signals(clip), atol=1e-6)
    assert replies[0].frame is None and replies[0].event == "start"
    assert [r.frame for r in replies[1:]] == list(range(1, 61))
    # the body is placed on the frame's own head (head alignment)
    head = get_convention("openxr").position_in(replies[-1].body[2][HEAD])
    assert np.allclose(head, clip.joint_positions[-1, HEAD], atol=1e-9)


def test_other_rates_and_jitter_resample_to_the_tracker_rate():
    clip = make_synthetic_clip(121)  # 2 s
    want = clip_signals(clip)
    for rate, jitter, drop in ((72.0, 0.0, 0.0), (90.0, 0.0, 0.0), (120.0, 0.002, 0.0), (90.0, 0.001, 0.3)):
        tracker, replies = run(clip, Replay("unity", rate, jitter=jitter, drop=drop, seed=1))
        seen = np.stack(tracker.seen)
        n = min(len(seen), len(want))
        assert len(want) - 2 <= len(seen) <= len(want), (rate, len(seen))
        assert np.abs(seen[:n, POS] - want[:n, POS]).max() < 0.01, rate  # within a centimetre
        assert np.abs(seen[:n, ROT] - want[:n, ROT]).max() < 0.03, rate
        assert all(r.event is None for r in replies[1:]), rate
        frames = [r.frame for r in replies if r.frame is not None]
        assert frames == sorted(frames) and frames[-1] == len(seen)


def test_gaps_and_clock_jumps():
    clip = make_synthetic_clip(61)
    msgs = [parse_message(text) for _, _, text in replay_messages(clip, Replay("zup"))]
    tracker = Recorder()
    session = Session(tracker, get_convention("zup"), OFFSETS, StreamSettings(max_gap=0.25))

    def at(msg: Frame, t: float) -> Frame:
        return Frame(t, msg.head, msg.left, msg.right, msg.seq)

    replies = [session.handle(at(m, 10 + k / 60)) for k, m in enumerate(msgs[:10])]
    assert replies[-1].frame == 9
    # a 0.1 s gap (dropped packets) is bridged: 6 grid frames at once, the tracker primed with 5
    r = session.handle(at(msgs[16], 10 + 15 / 60 + 1e-9))
    assert r.frame == 15 and r.event is None and len(tracker.seen) == 15
    # the same time again, or a little earlier: stale, ignored
    r = session.handle(at(msgs[17], 10 + 14 / 60))
    assert r.event.startswith("stale") and r.frame == 15 and len(tracker.seen) == 15
    # a jump forward beyond max_gap restarts the stream
    resets = tracker.resets
    r = session.handle(at(msgs[18], 12.0))
    assert r.event.startswith("restart: a gap of 1.75") and r.frame is None and tracker.resets == resets + 1
    r = session.handle(at(msgs[19], 12.0 + 1 / 60))
    assert r.frame == 1
    # the clock going back by more than max_gap restarts it too
    r = session.handle(at(msgs[20], 5.0))
    assert r.event.startswith("restart: the clock went back by 7.017 s")
    assert r.frame is None


def test_a_lost_hand_is_held_relative_to_the_head():
    clip = make_synthetic_clip(121)
    tracker, replies = run(clip, Replay("openxr", 60.0, lose_hand=("left", 0.5, 1.5)))
    hands = [r.hands for r in replies]
    assert hands[29] == ("tracked", "tracked") and hands[30] == ("held", "tracked")
    assert hands[90] == ("held", "tracked") and hands[91] == ("tracked", "tracked")
    # signal row k is clip frame k + 1: rows 28 (last tracked) to 89 (last lost) hold one pose in the
    # head's heading frame
    poses = decode_signal(np.stack(tracker.seen)[28:90])
    head_r, head_p = poses.rotations[:, 0], poses.positions[:, 0]
    h = np.arctan2(head_r[:, 1, 2], head_r[:, 0, 2])
    c, s = np.cos(-h), np.sin(-h)
    unturn = np.zeros((len(h), 3, 3))
    unturn[:, 0, 0], unturn[:, 0, 1], unturn[:, 1, 0], unturn[:, 1, 1], unturn[:, 2, 2] = c, -s, s, c, 1
    rel_p = (unturn @ (poses.positions[:, 1] - head_p)[..., None])[..., 0]
    rel_r = unturn @ poses.rotations[:, 1]
    assert np.abs(rel_p - rel_p[0]).max() < 1e-5 and np.abs(rel_r - rel_r[0]).max() < 1e-5
    assert h.std() > 0.01 and np.abs(poses.positions[:, 1] - poses.positions[0, 1]).max() > 0.1  # it moved


def test_a_never_tracked_hand_hangs_beside_the_body():
    clip = make_synthetic_clip(31)
    tracker, replies = run(clip, Replay("openxr", 60.0, lose_hand=("right", 0.0, 1.0)))
    assert all(r.hands == ("tracked", "nominal") for r in replies)
    seen = np.stack(tracker.seen)
    right = seen[:, 42:45] - seen[:, 36:39]
    assert np.allclose(right[:, 2], -0.65, atol=1e-6)  # 65 cm below the head
    assert replies[-1].body is not None and np.isfinite(replies[-1].joints).all()


def test_finishing_a_batch_of_sessions_equals_finishing_each():
    """A server batch finishes its sessions' replies in one computation (sessions grouped by convention
    and body): the same replies as one by one, a session without a pose yet included."""
    clip = make_synthetic_clip(6)
    conventions = ["openxr", "unity", "openxr", "zup"]
    sessions = [Session(Recorder(), get_convention(c), OFFSETS, StreamSettings()) for c in conventions]
    alone = [Session(Recorder(), get_convention(c), OFFSETS, StreamSettings()) for c in conventions]
    streams = [replay_messages(clip, Replay(c, 60.0)) for c in conventions]
    rng = np.random.default_rng(0)
    for k in range(6):
        poses = [rng.normal(size=132).astype(np.float32) for _ in sessions]
        # session 3 sends its first frame again and again (stale): no pose yet, nothing to place
        frames = [parse_message(streams[i][k if i < 3 else 0][2]) for i in range(4)]
        steps = [s.begin(f) for s, f in zip(sessions, frames, strict=True)]
        got = finish_all(
            sessions,
            steps,
            [p if st.observation is not None else None for p, st in zip(poses, steps, strict=True)],
        )
        for s, f, p, r in zip(alone, frames, poses, got, strict=True):
            step = s.begin(f)
            one = s.finish(step, p if step.observation is not None else None)
            assert (one.seq, one.frame, one.event, one.hands) == (r.seq, r.frame, r.event, r.hands)
            assert (one.body is None) == (r.body is None)
            if one.body is not None:
                for a, b in zip(one.body, r.body, strict=True):
                    assert np.allclose(a, b, atol=1e-12)
                assert np.allclose(one.joints, r.joints, atol=1e-12)
    assert got[0].body is not None and got[3].body is None


def test_a_degenerate_pose_leaves_the_other_bodies_on_the_fast_path() -> None:
    """A batch of poses (a server's bodies) with one degenerate 6D column: that body takes
    ``rot6d_to_matrix``'s general path and stays a rotation, the others keep the fast path's numbers."""
    from jlm_env.pose import pose_to_rotations

    rng = np.random.default_rng(4)
    poses = rng.normal(size=(5, 132))
    local = pose_to_rotations(poses)
    degenerate = poses.copy()
    degenerate[1, :6] = 0.0  # one zero column: the batch takes rot6d_to_matrix's general path
    mixed = pose_to_rotations(degenerate)
    assert np.array_equal(mixed[[0, 2, 3, 4]], local[[0, 2, 3, 4]])  # the fast path's numbers, exactly
    assert np.array_equal(mixed[1, 1:], local[1, 1:]) and np.allclose(np.linalg.det(mixed[1, 0]), 1.0)
