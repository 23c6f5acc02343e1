"""Arrival times from the client's own clock (jlm_env.live.arrival; docs/live.md, "Arrival times")."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from jlm_env.live.arrival import ArrivalClock, client_time
from jlm_env.live.protocol import frame_message

POSE = (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))


@pytest.mark.parametrize("stamp", [0.0, 1000.05, 12345.678901234, -3.5, 1e-7, 1.5e9])
def test_client_time_reads_a_frames_time_as_the_protocol_writes_it(stamp):
    text = frame_message(stamp, {"head": POSE, "left": POSE, "right": None}, seq=7)
    assert client_time(text) == stamp
    assert client_time(text.encode()) == stamp  # a binary message


@pytest.mark.parametrize(
    "text",
    [
        '{"type": "hello", "convention": "unity"}',  # no time
        '{"type": "frame", "time": null}',
        '{"type": "frame", "time": "1.0"}',  # a string: the batch's parser reports it
        '{"type": "frame", "time": 1e999}',  # not finite
        "not json at all",
        b"\xff\xfe",
    ],
)
def test_client_time_is_none_without_a_finite_number(text):
    assert client_time(text) is None


def test_reads_delayed_by_a_busy_loop_are_mapped_back_to_their_arrival():
    clock, rng = ArrivalClock(), np.random.default_rng(0)
    link, skew = 0.0002, 500.0  # the link's delay; the client's clock is 500 s behind ours
    for k in range(120):  # 2 s at 60 Hz; every third frame waits up to 8 ms to be read
        sent = 10.0 + k / 60 - skew  # the client's stamp
        arrived = sent + skew + link
        read = arrived + (rng.uniform(0.001, 0.008) if k % 3 == 0 else rng.uniform(0.0, 0.00005))
        got = clock.arrival(read, sent)
        assert got <= read + 1e-12  # never later than the read
        if k > 3:
            assert got == pytest.approx(arrived, abs=6e-5)  # the loop's delay is gone


def test_without_a_stamp_the_read_time_stands():
    clock = ArrivalClock()
    clock.arrival(1.0, 0.5)
    assert clock.arrival(2.0, None) == 2.0


def test_a_clock_that_jumps_back_restarts_the_mapping():
    clock = ArrivalClock(max_delay=0.03)
    for k in range(30):
        clock.arrival(1.0 + k / 60, 100.0 + k / 60)
    # the client's clock jumps back 10 s: the old offset would put this frame 10 s in the past
    read = 1.0 + 30 / 60
    assert clock.arrival(read, 90.0 + 30 / 60) == pytest.approx(read)
    assert clock.arrival(read + 1 / 60, 90.0 + 31 / 60) == pytest.approx(read + 1 / 60)


def test_a_clock_that_jumps_ahead_is_followed_at_once():
    clock = ArrivalClock()
    for k in range(30):
        clock.arrival(1.0 + k / 60, 100.0 + k / 60)
    read = 1.0 + 30 / 60
    assert clock.arrival(read, 200.0) == pytest.approx(read)  # a smaller offset: the new smallest


def test_old_offsets_leave_the_window_so_the_mapping_follows_drift():
    clock = ArrivalClock(window=1.0)
    for k in range(600):  # 10 s; the client's clock runs 0.1 % slow, so the offset grows 10 ms
        read = k / 60
        got = clock.arrival(read, read * 0.999)
        assert read - got < 0.0012  # behind by at most the drift of one window (1 ms), not of all 10 s


def test_reset_forgets_the_mapping():
    clock = ArrivalClock()
    clock.arrival(1.0, 0.0)  # offset 1.0
    clock.reset()
    assert clock.arrival(2.0, 0.5) == 2.0  # offset 1.5 stands alone


@pytest.mark.parametrize("arrival", ["client", "read"])
def test_the_server_keeps_a_late_read_frames_arrival_time_by_the_clients_clock(monkeypatch, arrival):
    """``arrival="client"``: a frame that waited 7 ms to be read (a batch held the event loop) keeps its
    arrival time, so the session's rhythm, and the due times the scheduler batches clients in step by,
    are not pushed late. ``"read"`` (the default) stamps it when read."""
    from types import SimpleNamespace

    from jlm_env.live import server as live
    from jlm_env.trackers import make_tracker

    stamps = [100.0 + k / 60 for k in range(3)]  # the client's clock
    reads = [5.0, 5.0 + 1 / 60 + 1e-4, 5.0 + 2 / 60 + 0.007]  # ours: the third read late
    clock = iter(reads)
    monkeypatch.setattr(live, "time", SimpleNamespace(perf_counter=lambda: next(clock)))

    class Socket:  # the frames, then the end of the connection
        async def __aiter__(self):
            for t in stamps:
                yield frame_message(t, {"head": POSE, "left": POSE, "right": POSE}, seq=0)

    config = live.ServerConfig(max_pending=8, arrival=arrival)
    server = live.LiveServer(make_tracker("tpose"), config)
    conn = live._Connection(1, Socket(), session=None)
    asyncio.run(server._read(conn))
    arrivals = [a for _, a in conn.pending]
    if arrival == "client":
        assert arrivals == pytest.approx([5.0, 5.0 + 1 / 60, 5.0 + 2 / 60], abs=1e-9)
        assert conn.interval == pytest.approx(1 / 60, abs=1e-9) and conn.last_arrival == arrivals[-1]
    else:
        assert arrivals == reads


@pytest.mark.parametrize("arrival", ["client", "read"])
def test_a_hello_is_no_beat_of_the_sessions_rhythm(monkeypatch, arrival):
    """A hello comes just before frame 0: counted as a beat, it made the interval 2 ms, and the EWMA took
    some ten frames to reach 1/60 s, so clients starting together were not waited for and their first
    rounds split. Only stamped messages (frames) set the rhythm."""
    from types import SimpleNamespace

    from jlm_env.live import server as live
    from jlm_env.trackers import make_tracker

    reads = iter([5.0, 5.002, 5.002 + 1 / 60, 5.002 + 2 / 60])
    monkeypatch.setattr(live, "time", SimpleNamespace(perf_counter=lambda: next(reads)))

    class Socket:  # a hello, three frames, then the end of the connection
        async def __aiter__(self):
            yield '{"type": "hello", "convention": "openxr"}'
            for k in range(3):
                yield frame_message(100.0 + k / 60, {"head": POSE, "left": POSE, "right": POSE}, seq=k)

    server = live.LiveServer(make_tracker("tpose"), live.ServerConfig(max_pending=8, arrival=arrival))
    conn = live._Connection(1, Socket(), session=None)
    asyncio.run(server._read(conn))
    assert len(conn.pending) == 4
    assert conn.interval == pytest.approx(1 / 60, abs=1e-9)
    assert conn.last_arrival == pytest.approx(5.002 + 2 / 60, abs=1e-9)


def test_a_session_with_one_frame_is_expected_at_the_trackers_rate():
    """Before its second frame a session has no interval; the scheduler takes it to send at the stream
    rate (60 Hz), so a batch waits for it then, and not once it is overdue by half a period."""
    from jlm_env.live import server as live
    from jlm_env.trackers import make_tracker

    server = live.LiveServer(make_tracker("jlm"), live.ServerConfig())
    ready = live._Connection(1, None, session=None)
    ready.pending.append(("frame", 10.0 + 1 / 60))
    one_frame = live._Connection(2, None, session=None, last_arrival=10.0)
    server._conns = {1: ready, 2: one_frame}
    now = 10.0 + 1 / 60
    assert server._expected([ready], now + 0.002, now)  # due at 10 + 1/60: wait for it
    assert not server._expected([ready], now - 0.002, now - 0.004)  # not due by the deadline
    late = now + 0.6 / 60
    assert not server._expected([ready], late + 0.002, late)  # overdue by more than half a period
    one_frame.last_arrival = None  # connected, no frame yet: nothing to go by
    assert not server._expected([ready], now + 0.002, now)


def test_an_unknown_arrival_is_refused():
    from jlm_env.live import server as live
    from jlm_env.trackers import make_tracker

    with pytest.raises(ValueError, match="--arrival"):
        live.LiveServer(make_tracker("tpose"), live.ServerConfig(arrival="kernel"))
