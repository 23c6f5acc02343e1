"""Sessions batched together: ``JLMTracker.act_batch`` gives each stream what its own ``act`` gives, and a
server with several clients in step runs their frames as one batch, each client still getting ``predict``'s
bodies within 1e-5 (docs/live.md, "Sessions and load"). All over 127.0.0.1, lock-step streams with
timeouts."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
from websockets.sync.client import connect

from jlm_env.live.client import SLIM, Replay, check_stream, replay_messages, stream, summary
from jlm_env.live.server import act_batch, session_tracker
from jlm_env.pipeline import clip_signals
from jlm_env.trackers import Tracker, make_tracker
from live_helpers import live_server
from test_live_protocol import frame
from tests.conftest import make_synthetic_clip

TIMEOUT = 30.0


class Recorder(Tracker):
    """No batched step: records its observations, answers zeros."""

    name = "recorder"

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def reset(self) -> None:
        self.seen.clear()

    def act(self, observation: np.ndarray) -> np.ndarray:
        self.seen.append(np.asarray(observation, dtype=np.float32))
        return np.zeros(132, np.float32)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One intra-op thread, as ``jlm-env serve`` runs (``--threads 1``): on a small model a second thread
    only costs, and far more on a loaded machine."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def tracker():
    return make_tracker("jlm")


def test_act_batch_equals_act_for_streams_at_different_points(tracker):
    """Four streams started at different frames: windows still growing (different lengths in one batch)
    and full ones (21 frames) side by side, through 40 batched steps; now and then a stream has frames to
    prime first (a gap bridged), as ``prime`` then ``act`` would."""
    signals = clip_signals(make_synthetic_clip(140, seed=1))
    starts = (0, 2, 9, 30)
    batched = [session_tracker(tracker) for _ in starts]
    alone = [session_tracker(tracker) for _ in starts]
    at = list(starts)
    worst = 0.0
    for k in range(40):
        gaps = [(k + i) % 5 if k % 3 == 0 else 0 for i in range(4)]  # 0 to 4 frames primed first
        histories = [signals[a : a + g] if g else None for a, g in zip(at, gaps, strict=True)]
        at = [a + g for a, g in zip(at, gaps, strict=True)]
        obs = np.stack([signals[a] for a in at])
        ours = tracker.act_batch(batched, obs, histories)
        theirs = []
        for t, o, h in zip(alone, obs, histories, strict=True):
            if h is not None:
                t.prime(h)
            theirs.append(t.act(o))
        assert ours.shape == (4, 132) and ours.dtype == np.float32
        worst = max(worst, float(np.abs(ours - np.stack(theirs)).max()))
        at = [a + 1 for a in at]
    assert worst < 1e-6, worst
    # the streams go on alone exactly where they were
    for t, u in zip(batched, alone, strict=True):
        assert np.abs(t.act(signals[130]) - u.act(signals[130])).max() < 1e-6
    # and without histories at all
    ours = tracker.act_batch(batched, signals[131:135])
    assert (
        np.abs(ours - np.stack([u.act(o) for u, o in zip(alone, signals[131:135], strict=True)])).max() < 1e-6
    )


def test_act_batch_refuses_mismatched_streams(tracker):
    other = make_tracker("jlm")  # another model instance
    s = session_tracker(tracker)
    obs = np.zeros((2, 54), np.float32)
    with pytest.raises(ValueError, match="share this tracker's model"):
        tracker.act_batch([s, session_tracker(other)], obs)
    with pytest.raises(ValueError, match="distinct streams"):
        tracker.act_batch([s], obs)
    with pytest.raises(ValueError, match="distinct streams"):
        tracker.act_batch([s, s], obs)
    with pytest.raises(ValueError, match="non-finite"):
        tracker.act_batch([s, session_tracker(tracker)], np.full((2, 54), np.nan, np.float32))
    assert len(s._cache) == 0  # nothing was pushed


def test_act_batch_of_a_tracker_without_one_primes_and_acts_in_turn():
    recorders = [Recorder(), Recorder()]
    poses = act_batch(recorders[0], recorders, [np.zeros(54), np.ones(54)], [None, np.full((2, 54), 2.0)])
    assert len(poses) == 2 and [len(r.seen) for r in recorders] == [1, 3]
    assert [o[0] for o in recorders[1].seen] == [2.0, 2.0, 1.0]  # the history first (Tracker.prime)


def test_four_clients_in_step_are_batched_and_each_gets_predicts_bodies(tracker):
    """Four lock-step clients (each sends its next frame when its reply is back, so they stay in step) in
    three conventions, a fourth joining later (its windows grow while the others' slide): the server runs
    their frames in batches, and every body is ``predict``'s on the client's own clip within 1e-5."""
    clips = [make_synthetic_clip(n, seed=s) for n, s in ((61, 21), (61, 22), (61, 23), (41, 24))]
    conventions = ("openxr", "unity", "zup", "openxr")

    async def client(clip, conv, delay):
        await asyncio.sleep(delay)
        return await stream(server.url, replay_messages(clip, Replay(conv)), conv, speed=0.0, timeout=TIMEOUT)

    with live_server(tracker, batch_wait=0.05) as server:  # a generous wait: batches on a busy machine

        async def all_streams():
            delays = (0.0, 0.0, 0.0, 0.4)
            return await asyncio.gather(*(client(*a) for a in zip(clips, conventions, delays, strict=True)))

        results = asyncio.run(all_streams())
        stats = server.stats_document()
    assert len({r.welcome["session"] for r in results}) == 4
    for clip, conv, result in zip(clips, conventions, results, strict=True):
        assert len(result.replies) == clip.num_frames and not result.errors, conv
        diff = check_stream(clip, result, conv)
        assert diff["frames_compared"] == clip.num_frames - 1
        assert max(diff["max_quat_diff"], diff["max_relative_position_diff"]) < 1e-5, (conv, diff)
    sizes = {int(k): n for k, n in stats["batch_sizes"].items()}
    assert max(sizes) >= 3, sizes
    assert sum(k * n for k, n in sizes.items()) == stats["frames"] == sum(c.num_frames for c in clips)


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
def test_a_bad_frame_in_a_batch_is_its_own_error(tracker):
    """Two clients in one batch, one of them sending a frame whose observation cannot be formed (a
    position so large its velocity overflows): it gets an error, the other its body."""
    with live_server(tracker, batch_wait=0.05) as server:
        with (
            connect(server.url, proxy=None, open_timeout=TIMEOUT) as a,
            connect(server.url, proxy=None, open_timeout=TIMEOUT) as b,
        ):
            for k in range(3):
                a.send(json.dumps(frame(time=1.0 + k / 60, seq=k)))
                b.send(json.dumps(frame(time=1.0 + k / 60, seq=k)))
                assert json.loads(a.recv(TIMEOUT))["type"] == "body"
                assert json.loads(b.recv(TIMEOUT))["type"] == "body"
            bad = frame(time=1.0 + 3 / 60, seq=3)
            bad["head"]["position"] = [1e308, 1.6, 0.0]
            a.send(json.dumps(bad))
            b.send(json.dumps(frame(time=1.0 + 3 / 60, seq=3)))
            reply_a, reply_b = json.loads(a.recv(TIMEOUT)), json.loads(b.recv(TIMEOUT))
    assert reply_a["type"] == "error" and reply_a["seq"] == 3 and "non-finite" in reply_a["error"]
    assert reply_b["type"] == "body" and reply_b["seq"] == 3 and reply_b["frame"] == 3


def test_a_tracker_without_a_batched_step_serves_clients_one_frame_at_a_time():
    """The same model hiding its batched step, two workers: frames are worked on one by one (several at
    once, one per worker) and each client still gets ``predict``'s bodies."""
    unbatched = make_tracker("jlm")
    unbatched.act_batch = None  # as a tracker without one (e.g. policies.onnx_tracker)
    clips = [make_synthetic_clip(41, seed=s) for s in (31, 32, 33)]

    with live_server(unbatched, workers=2) as server:

        async def all_streams():
            return await asyncio.gather(
                *(stream(server.url, replay_messages(c, Replay()), speed=0.0, timeout=TIMEOUT) for c in clips)
            )

        results = asyncio.run(all_streams())
        stats = server.stats_document()
    assert stats["batch_sizes"] == {"1": sum(c.num_frames for c in clips)}
    for clip, result in zip(clips, results, strict=True):
        assert len(result.replies) == clip.num_frames and not result.errors
        diff = check_stream(clip, result, "openxr")
        assert max(diff["max_quat_diff"], diff["max_relative_position_diff"]) < 1e-5, diff


def test_a_measuring_stream_can_keep_no_bodies():
    """``stream(..., keep_bodies=False)`` (the benchmark's clients) keeps only what ``summary`` reads."""
    clip = make_synthetic_clip(21, seed=5)
    with live_server(make_tracker("tpose")) as server:
        result = asyncio.run(
            stream(server.url, replay_messages(clip, Replay()), speed=0.0, timeout=TIMEOUT, keep_bodies=False)
        )
    assert len(result.replies) == clip.num_frames
    assert all(set(r) == set(SLIM) for r in result.replies.values())
    assert [result.replies[k]["frame"] for k in range(1, 21)] == list(range(1, 21))
    s = summary(result, 1.0)
    assert s["bodies"] == s["sent"] == clip.num_frames and s["missed"]["lost"] == 0


def test_summary_counts_and_lists_the_missed_frames():
    """Late (over one period), dropped (the server's ``dropped`` reply) and lost (never answered) frames
    are counted apart, and the late and dropped ones listed by ``seq``, so a report shows whether misses
    came at the start, in a burst or spread out."""
    from jlm_env.live.client import StreamResult

    result = StreamResult(welcome={}, sent=11)
    for k in range(10):
        result.replies[k] = {"seq": k, "frame": k, "event": "dropped: behind" if k == 5 else None}
        result.latency[k] = 0.030 if k in (3, 7) else 0.005
    s = summary(result, 1 / 60)
    assert s["missed"] == {"total": 4, "late": 2, "dropped": 1, "lost": 1}
    assert s["missed_seqs"] == [3, 5, 7] and s["bodies"] == 9
    assert s["latency_ms"]["max"] == 30.0


def test_batched_equals_one_by_one_with_gaps_and_other_rates(tracker):
    """Streams whose frames bridge gaps (dropped frames; a 30 Hz client: two tracker frames per frame) or
    fall between tracker frames (90 Hz), in step: the batched server's bodies are the one-by-one server's
    (``--max-batch 1``) within 1e-5."""
    clip = make_synthetic_clip(61, seed=41)
    replays = (Replay("openxr", drop=0.3, seed=1), Replay("unity", rate=90.0), Replay("zup", rate=30.0))

    def run(**config):
        with live_server(tracker, **config) as server:

            async def all_streams():
                return await asyncio.gather(
                    *(
                        stream(server.url, replay_messages(clip, r), r.convention, speed=0.0, timeout=TIMEOUT)
                        for r in replays
                    )
                )

            return asyncio.run(all_streams()), server.stats_document()

    batched, stats = run(batch_wait=0.05)
    alone, stats_alone = run(max_batch=1)
    assert max(int(k) for k in stats["batch_sizes"]) >= 2 and list(stats_alone["batch_sizes"]) == ["1"]
    for ours, theirs in zip(batched, alone, strict=True):
        assert ours.replies.keys() == theirs.replies.keys() and not ours.errors
        for seq, reply in ours.replies.items():
            other = theirs.replies[seq]
            assert reply["frame"] == other["frame"]
            if "rotations" in reply:
                q, e = np.asarray(reply["rotations"]), np.asarray(other["rotations"])
                assert np.minimum(np.abs(q - e).max(-1), np.abs(q + e).max(-1)).max() < 1e-5, seq
                assert np.abs(np.subtract(reply["positions"], other["positions"])).max() < 1e-5, seq
