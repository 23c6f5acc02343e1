"""The live server over loopback: malformed input gets a clear error and everyone keeps being served,
several clients at once each with their own tracker state, a vanished client frees its state, and
``jlm-env stream`` against ``jlm-env serve`` gives ``predict``'s bodies within 1e-5 at 60 Hz."""

from __future__ import annotations

import asyncio
import json
import shutil
import threading
import time
import urllib.request

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from jlm_env.cli import main
from jlm_env.live.client import Replay, check_stream, replay_messages, stream
from jlm_env.live.server import wait_until
from jlm_env.pose import rotations_to_pose
from jlm_env.rotations import Y_UP_TO_Z_UP
from jlm_env.trackers import Tracker, make_tracker
from live_helpers import RawClient, live_server, serve_process
from test_live_protocol import MALFORMED, frame
from tests.conftest import make_synthetic_clip

TIMEOUT = 20.0
REST_POSE = rotations_to_pose(np.concatenate([Y_UP_TO_Z_UP[None], np.tile(np.eye(3), (21, 1, 1))]))


@pytest.fixture(scope="module")
def tracker():
    return make_tracker("jlm")


@pytest.fixture(scope="module")
def server(tracker):
    with live_server(tracker) as s:
        yield s


def ws(server, **kw):
    return connect(server.url, proxy=None, compression=None, open_timeout=TIMEOUT, **kw)


def test_hello_gets_a_welcome_with_the_rig(server):
    with ws(server) as c:
        c.send(json.dumps({"type": "hello", "convention": "unity"}))
        w = json.loads(c.recv(TIMEOUT))
        c.send('{"type": "reset"}')
        assert json.loads(c.recv(TIMEOUT)) == {"type": "reset", "reason": "client request"}
    assert w["type"] == "welcome" and w["convention"] == "unity" and w["rate"] == 60.0
    assert w["tracker"] == "jlm:small" and len(w["joints"]) == len(w["offsets"]) == 22
    assert w["offsets"][1][0] < 0  # the left hip is at Unity -x


def test_malformed_messages_get_errors_and_everyone_keeps_being_served(server, tracker):
    clip = make_synthetic_clip(61, seed=2)
    other: dict = {}

    def bystander() -> None:  # a client streaming meanwhile (lock-step: timing-free on a busy machine)
        msgs = replay_messages(clip, Replay("openxr"))
        other["result"] = asyncio.run(stream(server.url, msgs, "openxr", speed=0.0, timeout=TIMEOUT))

    thread = threading.Thread(target=bystander)
    thread.start()
    cases = [(t, w) for t, w in MALFORMED if isinstance(t, str)] + [
        (
            '{"type": "hello", "convention": "unreal"}',
            "unknown convention 'unreal'; known: openxr, unity, zup",
        )
    ]
    with ws(server) as c:
        for text, words in cases:
            c.send(text)
            reply = json.loads(c.recv(TIMEOUT))
            assert reply["type"] == "error" and words in reply["error"], (text, reply)
        c.send(b"\x00\x01")
        assert "binary message" in json.loads(c.recv(TIMEOUT))["error"]
        # an error tagged with the frame's seq when it can be read
        c.send(json.dumps(frame(time="soon", seq=41)))
        assert json.loads(c.recv(TIMEOUT))["seq"] == 41
        # and the same connection still tracks
        for k in range(3):
            c.send(json.dumps(frame(time=1.0 + k / 60, seq=k)))
            reply = json.loads(c.recv(TIMEOUT))
            assert reply["type"] == "body" and reply["seq"] == k
        assert reply["frame"] == 2 and len(reply["rotations"]) == 22
    thread.join(TIMEOUT)
    result = other["result"]
    assert len(result.replies) == 61 and not result.errors
    diff = check_stream(clip, result, "openxr")
    assert max(diff["max_quat_diff"], diff["max_relative_position_diff"]) < 1e-5, diff


def test_an_oversized_message_closes_only_its_connection(server):
    with ws(server) as c:
        c.send("x" * (server.config.max_size + 1))
        with pytest.raises(ConnectionClosed) as err:
            c.recv(TIMEOUT)
        assert err.value.rcvd is not None and err.value.rcvd.code == 1009  # message too big
    with ws(server) as c:
        c.send(json.dumps(frame()))
        assert json.loads(c.recv(TIMEOUT))["type"] == "body"


def test_several_clients_at_once_each_with_its_own_stream(server, tracker):
    """Three streams interleaved on one server (lock-step, so that a busy test machine drops no frame)."""
    clips = [make_synthetic_clip(61, seed=s) for s in (3, 4, 5)]
    conventions = ("openxr", "unity", "zup")

    async def all_streams():
        return await asyncio.gather(
            *(
                stream(server.url, replay_messages(c, Replay(v)), v, speed=0.0, timeout=TIMEOUT)
                for c, v in zip(clips, conventions, strict=True)
            )
        )

    results = asyncio.run(all_streams())
    sessions = {r.welcome["session"] for r in results}
    assert len(sessions) == 3
    for clip, conv, result in zip(clips, conventions, results, strict=True):
        assert len(result.replies) == 61, conv
        diff = check_stream(clip, result, conv)
        assert max(diff["max_quat_diff"], diff["max_relative_position_diff"]) < 1e-5, (conv, diff)


def test_a_vanished_client_frees_its_state(tracker):
    with live_server(tracker, ping_interval=0.3, ping_timeout=0.3) as server:
        gone = RawClient(server.port)  # closes its socket without a closing handshake
        silent = RawClient(server.port)  # stays connected but never reads again (no pong)
        for c in (gone, silent):
            c.send_text(json.dumps(frame()))
        assert wait_until(lambda: len(server.sessions) == 2, TIMEOUT)
        assert wait_until(lambda: server.stats["frames"] == 2, TIMEOUT)
        gone.abort()
        assert wait_until(lambda: len(server.sessions) == 1, TIMEOUT)
        assert wait_until(lambda: len(server.sessions) == 0, TIMEOUT)  # the keepalive gives up on it
        stats = json.loads(
            urllib.request.build_opener(urllib.request.ProxyHandler({}))
            .open(f"http://127.0.0.1:{server.port}/stats", timeout=TIMEOUT)
            .read()
        )
        assert stats["open_sessions"] == 0 and stats["sessions"] == 2 and stats["work_cpu_ms"]["p50"] > 0
        silent.abort()
        with ws(server) as c:  # and it still serves
            c.send(json.dumps(frame()))
            assert json.loads(c.recv(TIMEOUT))["type"] == "body"


@pytest.mark.parametrize(
    "compiled",
    [
        False,
        pytest.param(
            True,
            marks=pytest.mark.skipif(shutil.which("g++") is None, reason="compiling needs a C++ compiler"),
        ),
    ],
    ids=["eager", "compiled"],
)
def test_stream_command_against_serve_command_equals_predict(tmp_path, capsys, compiled):
    """The loopback test: ``jlm-env serve`` in a subprocess, ``jlm-env stream --check`` at 60 Hz in real
    time, OpenXR convention (the server told to keep every frame however busy the test machine is). With
    ``--compile`` (the streaming step compiled at startup, shared by the sessions) the same bodies."""
    path = make_synthetic_clip(91, seed=7).save(tmp_path / "clip.npz")
    extra = ["--compile"] if compiled else []
    with serve_process("--tracker", "jlm", "--max-pending", "1000", *extra, timeout=240.0) as url:
        out = tmp_path / "report.json"
        code = main(
            ["stream", str(path), "--url", url, "--convention", "openxr", "--check", "--out", str(out)]
        )
        stats_url = url.replace("ws://", "http://").replace("/ws", "/stats")
        with urllib.request.urlopen(stats_url, timeout=10) as r:
            stats = json.loads(r.read())
    assert stats["gc_frozen_objects"] > 10_000  # the startup heap (torch, the model) is out of the GC's walk
    report = json.loads(out.read_text())
    assert code == 0, report
    assert report["sent"] == report["bodies"] == 91 and report["errors"] == 0
    check = report["check"]
    assert check["frames_compared"] == 90 and check["passed"] and check["tolerance"] == 1e-5
    assert check["max_position_diff"] < 1e-5


def test_serve_compile_names_a_tracker_without_a_compiled_step() -> None:
    with pytest.raises(SystemExit, match="--compile: tracker 'tpose' has no compiled step"):
        main(["serve", "--tracker", "tpose", "--compile", "--duration", "1"])


class SlowTracker(Tracker):
    """The rest pose, 30 ms a frame: a server that cannot keep up."""

    name = "slow"

    def reset(self) -> None:
        pass

    def act(self, observation: np.ndarray) -> np.ndarray:
        time.sleep(0.03)
        return REST_POSE


def test_a_server_behind_drops_the_oldest_frames_and_answers_each(tmp_path):
    with live_server(SlowTracker(), max_pending=2) as server, ws(server) as c:
        for k in range(20):  # 20 frames at once, no waiting
            c.send(json.dumps(frame(time=1.0 + k / 60, seq=k)))
        replies = [json.loads(c.recv(TIMEOUT)) for _ in range(20)]
        dropped = [r for r in replies if (r["event"] or "").startswith("dropped")]
        assert sorted(r["seq"] for r in replies) == list(range(20))  # one reply per frame
        assert dropped and server.stats["dropped"] == len(dropped)
        assert replies[-1]["type"] == "body" and replies[-1]["seq"] == 19 and replies[-1]["frame"] is not None


def test_a_busy_polling_server_serves_the_same_bodies(tracker):
    """``busy_poll`` (one core's event loop never sleeping) changes when work is noticed, not what it
    gives: two streams against it equal ``predict``; it refuses worker threads, whose GIL it would hold."""
    with pytest.raises(ValueError, match="workers=0"):
        live_server(tracker, busy_poll=True, workers=1).__enter__()
    clips = [make_synthetic_clip(61, seed=s) for s in (8, 9)]
    with live_server(tracker, busy_poll=True, workers=0) as server:

        async def both():
            return await asyncio.gather(
                *(
                    stream(server.url, replay_messages(c, Replay("openxr")), "openxr", speed=0.0)
                    for c in clips
                )
            )

        results = asyncio.run(both())
    for clip, result in zip(clips, results, strict=True):
        assert len(result.replies) == 61
        diff = check_stream(clip, result, "openxr")
        assert max(diff["max_quat_diff"], diff["max_relative_position_diff"]) < 1e-5, diff
