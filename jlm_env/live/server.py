"""``jlm-env serve``: the live tracking server (docs/live.md).

A WebSocket server (the ``websockets`` package, asyncio) on the loopback interface by default. Paths:
``/ws`` a tracking session per connection (one :class:`~jlm_env.live.session.Session`, its own tracker
state, freed when the connection ends, cleanly or not); ``/watch`` the live view's feed (the joints of
every session, newest first, a bounded queue per viewer that drops old bodies rather than slowing a
session); ``/`` the live view page itself (``viewer/``).

Tracker work runs in a small thread pool (``workers``), off the event loop, so a session's frame never
blocks another's I/O (``workers=0`` runs it on the loop: less overhead where there is one core); each
connection's frames are worked on in order while the connection goes on being read: a client that sends
faster than the server keeps up has its oldest waiting frames dropped (``max_pending``, each answered
``dropped``), so replies stay fresh and memory bounded. Trackers share their model (read-only) and each
session copies only the stream state (:func:`session_tracker`).
"""

from __future__ import annotations

import asyncio
import copy
import itertools
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from http import HTTPStatus
from pathlib import Path
from typing import Any

import numpy as np
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from jlm_env.live.conventions import get_convention
from jlm_env.live.protocol import (
    PROTOCOL_VERSION,
    Frame,
    Hello,
    ProtocolError,
    Reset,
    body_message,
    dropped_message,
    error_message,
    is_frame,
    parse_message,
    seq_of,
)
from jlm_env.live.session import Reply, Session, StreamSettings
from jlm_env.skeleton import JOINT_NAMES, PARENTS, Skeleton
from jlm_env.trackers import Tracker

LOG = logging.getLogger("jlm_env.live")
VIEWER = Path(__file__).resolve().parent / "viewer"
STATIC = {"/": ("index.html", "text/html; charset=utf-8"), "/viewer.js": ("viewer.js", "text/javascript")}
#: Frames whose work times ``/stats`` summarises (the newest ones).
TIMED_FRAMES = 10_000


@dataclass(frozen=True)
class ServerConfig:
    """Where and how to serve. ``port`` 0 picks a free one (:attr:`LiveServer.port` tells which)."""

    host: str = "127.0.0.1"
    port: int = 8765
    convention: str = "openxr"  # for clients that send no hello
    body: str = "neutral"  # the skeleton bodies are placed on (jlm_env.skeleton.Skeleton.smpl)
    stream: StreamSettings = StreamSettings()
    workers: int = 1  # threads running tracker work (0: on the event loop itself, for one core)
    max_size: int = 64 * 1024  # largest message (bytes); a larger one closes the connection (1009)
    max_queue: int = 16  # incoming messages buffered per connection by the websockets library
    max_pending: int = 2  # messages read and waiting for tracker work; more drop the oldest frame
    ping_interval: float = 5.0  # keepalive: a client silent this long is pinged ...
    ping_timeout: float = 10.0  # ... and dropped (its state freed) if it does not answer in time
    close_timeout: float = 2.0  # how long a closing connection waits for the client's goodbye
    watch_queue: int = 4  # bodies buffered per live-view connection (older ones are dropped)


def session_tracker(prototype: Tracker) -> Tracker:
    """A fresh stream of ``prototype``: a deep copy that shares its ``model`` (read-only at inference)."""
    model = getattr(prototype, "model", None)
    tracker = copy.deepcopy(prototype, {id(model): model} if model is not None else {})
    tracker.reset()
    return tracker


class LiveServer:
    """The server: ``await start()``, then ``await stop()`` (or ``run`` for both). ``sessions`` maps the
    open tracking connections' ids to their :class:`Session`."""

    def __init__(self, tracker: Tracker, config: ServerConfig = ServerConfig()) -> None:
        get_convention(config.convention)  # fail early on a bad default
        self.prototype, self.config = tracker, config
        self.offsets = Skeleton.smpl(config.body).offsets
        self.sessions: dict[int, Session] = {}
        self.stats = {"sessions": 0, "frames": 0, "errors": 0, "dropped": 0}
        self._work_ms: deque[tuple[float, float]] = deque(maxlen=TIMED_FRAMES)  # (wall, cpu) per frame
        self._watchers: set[asyncio.Queue] = set()
        self._ids = itertools.count(1)
        self._pool = ThreadPoolExecutor(config.workers, "jlm-live") if config.workers > 0 else None
        self._server: Server | None = None
        self.port = config.port

    # ------------------------------------------------------------------------------------ lifecycle

    async def start(self) -> int:
        c = self.config
        self._server = await serve(
            self._handle,
            c.host,
            c.port,
            process_request=self._http,
            compression=None,  # latency over bytes: replies are a few kB on a local link
            max_size=c.max_size,
            max_queue=c.max_queue,
            ping_interval=c.ping_interval,
            ping_timeout=c.ping_timeout,
            close_timeout=c.close_timeout,
        )
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    async def run(
        self, duration: float | None = None, ready: Callable[[LiveServer], None] | None = None
    ) -> None:
        """Serve until cancelled, or for ``duration`` seconds; ``ready`` is called once listening."""
        await self.start()
        if ready is not None:
            ready(self)
        try:
            await asyncio.sleep(duration) if duration else await asyncio.Future()
        finally:
            await self.stop()

    @property
    def url(self) -> str:
        return f"ws://{self.config.host}:{self.port}/ws"

    # ------------------------------------------------------------------------------------ HTTP

    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        path = request.path.split("?", 1)[0]
        if path in ("/ws", "/watch"):
            return None  # the WebSocket handshake goes on
        if path == "/stats":
            body = json.dumps(self.stats_document()).encode()
            headers = Headers([("Content-Type", "application/json"), ("Content-Length", str(len(body)))])
            return Response(HTTPStatus.OK.value, "OK", headers, body)
        if path not in STATIC:
            return connection.respond(HTTPStatus.NOT_FOUND, f"no {path} here: try / (live view) or /ws\n")
        name, kind = STATIC[path]
        body = (VIEWER / name).read_bytes()
        headers = Headers(
            [("Content-Type", kind), ("Content-Length", str(len(body))), ("Cache-Control", "no-store")]
        )
        return Response(HTTPStatus.OK.value, "OK", headers, body)

    # ------------------------------------------------------------------------------------ sessions

    async def _handle(self, ws: ServerConnection) -> None:
        if ws.request is not None and ws.request.path.startswith("/watch"):
            return await self._watch(ws)
        sid = next(self._ids)
        conv = get_convention(self.config.convention)
        tracker = await self._run(session_tracker, self.prototype)
        self.sessions[sid] = Session(tracker, conv, self.offsets, self.config.stream)
        self.stats["sessions"] += 1
        LOG.info("session %d opened from %s", sid, ws.remote_address)
        pending: deque[str | bytes] = deque()
        wake = asyncio.Event()
        reader = asyncio.create_task(self._read(sid, ws, pending, wake))
        try:
            while pending or not reader.done():
                if not pending:
                    wake.clear()
                    await wake.wait()
                    continue
                reply, is_body = await self._run(self._step, sid, pending.popleft())
                await ws.send(reply)
                if is_body and self._watchers:
                    self._publish(sid)
        except ConnectionClosed:
            pass
        finally:
            reader.cancel()
            self.sessions.pop(sid, None)
            LOG.info("session %d closed", sid)

    async def _read(self, sid: int, ws: ServerConnection, pending: deque, wake: asyncio.Event) -> None:
        """Keep reading a connection while its frames are worked on (so its keepalive is answered): at most
        ``max_pending`` messages wait; beyond that the oldest frame is dropped, with a reply saying so (the
        session bridges the gap like a lost packet)."""
        try:
            async for text in ws:
                pending.append(text)
                if len(pending) > self.config.max_pending:
                    dropped = next((m for m in pending if is_frame(m)), None)
                    if dropped is not None:
                        pending.remove(dropped)
                        self.stats["dropped"] += 1
                        await ws.send(dropped_message(seq_of(dropped)))
                wake.set()
        except ConnectionClosed:
            pass
        finally:
            wake.set()

    async def _run(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` in the pool, or right here when there is none (``workers=0``)."""
        if self._pool is None:
            return fn(*args)
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    def _step(self, sid: int, text: str | bytes) -> tuple[str, bool]:
        """One message of session ``sid`` -> (the reply text, whether it is a body) (run in the pool)."""
        session = self.sessions[sid]
        wall, cpu = time.perf_counter(), time.thread_time()
        try:
            msg = parse_message(text)
            if isinstance(msg, Frame):
                self.stats["frames"] += 1
                reply = self._body(session.handle(msg))
                self._work_ms.append(((time.perf_counter() - wall) * 1e3, (time.thread_time() - cpu) * 1e3))
                return reply, True
            if isinstance(msg, Hello):
                conv = get_convention(msg.convention or self.config.convention)
                session.convention = conv
                session.reset()
                return json.dumps(self.welcome(sid, conv.name)), False
            if isinstance(msg, Reset):
                session.reset()
                return json.dumps({"type": "reset", "reason": "client request"}), False
            raise ProtocolError(f"unhandled message {msg!r}")
        except ValueError as err:  # ProtocolError, or an unknown convention
            self.stats["errors"] += 1
            return error_message(str(err), seq_of(text)), False
        except Exception as err:  # noqa: BLE001 - one session's failure must not stop the server
            LOG.exception("session %d: internal error", sid)
            self.stats["errors"] += 1
            return error_message(f"internal error: {type(err).__name__}: {err}", seq_of(text)), False

    def stats_document(self) -> dict[str, Any]:
        """What ``/stats`` serves: counters, open sessions, and the work per frame (parse, session,
        tracker, reply) over the newest frames, wall and CPU time of the thread that did it, in ms. CPU
        time leaves out the time other processes held the core: on a busy machine it is the figure that
        says what the server itself costs."""
        doc: dict[str, Any] = dict(self.stats, open_sessions=len(self.sessions))
        if self._work_ms:
            times = np.array(self._work_ms)
            for k, name in enumerate(("wall", "cpu")):
                p50, p99 = np.percentile(times[:, k], [50, 99])
                doc[f"work_{name}_ms"] = {"p50": round(float(p50), 3), "p99": round(float(p99), 3)}
        return doc

    def _body(self, reply: Reply) -> str:
        return body_message(
            reply.seq, reply.time, reply.frame, reply.frame_time, reply.body, reply.hands, reply.event
        )

    def welcome(self, sid: int, convention: str) -> dict[str, Any]:
        """The ``welcome`` reply to a hello: what the stream will get (docs/live.md)."""
        conv = get_convention(convention)
        return {
            "type": "welcome",
            "protocol": PROTOCOL_VERSION,
            "session": sid,
            "tracker": self.prototype.name,
            "rate": self.config.stream.rate,
            "max_gap": self.config.stream.max_gap,
            "convention": conv.name,
            "body": self.config.body,
            "joints": list(JOINT_NAMES),
            "parents": list(PARENTS),
            "offsets": np.round(conv.offsets_out(self.offsets), 6).tolist(),
        }

    # ------------------------------------------------------------------------------------ live view

    def _publish(self, sid: int) -> None:
        reply = getattr(self.sessions.get(sid), "last_reply", None)
        if reply is None or reply.joints is None:
            return
        text = json.dumps(
            {
                "type": "view",
                "session": sid,
                "frame": reply.frame,
                "hands": list(reply.hands),
                "joints": np.round(reply.joints, 4).tolist(),
            }
        )
        for queue in self._watchers:
            if queue.full():
                queue.get_nowait()  # drop the oldest: a slow viewer must not slow anyone down
            queue.put_nowait(text)

    async def _watch(self, ws: ServerConnection) -> None:
        queue: asyncio.Queue = asyncio.Queue(self.config.watch_queue)
        self._watchers.add(queue)
        try:
            await ws.send(
                json.dumps({"type": "watching", "parents": list(PARENTS), "joints": list(JOINT_NAMES)})
            )
            while True:
                await ws.send(await queue.get())
        except ConnectionClosed:
            pass
        finally:
            self._watchers.discard(queue)


class ServerThread:
    """A :class:`LiveServer` on its own event loop in a background thread, for tests, benchmarks and
    ``jlm-env stream --serve``: ``with ServerThread(server) as s: ... s.url``; stops on exit."""

    def __init__(self, server: LiveServer, timeout: float = 60.0) -> None:
        self.server, self.timeout = server, timeout
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="jlm-live-server", daemon=True)

    def _main(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._task = self._loop.create_task(self.server.run(ready=lambda _: self._ready.set()))
            self._loop.run_until_complete(self._task)
        except asyncio.CancelledError:
            pass
        except BaseException as err:  # noqa: BLE001 - handed to the caller
            self._error = err
        finally:
            self._ready.set()
            self._loop.close()

    def __enter__(self) -> LiveServer:
        self._thread.start()
        if not self._ready.wait(self.timeout) or self._error is not None:
            raise RuntimeError(f"the live server did not start: {self._error!r}")
        return self.server

    def __exit__(self, *exc: object) -> None:
        if self._loop is not None and self._task is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(self.timeout)


def wait_until(condition: Callable[[], bool], timeout: float = 10.0, step: float = 0.02) -> bool:
    """Poll ``condition`` until it holds or ``timeout`` s pass (bounded waits for tests and benchmarks)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(step)
    return bool(condition())
