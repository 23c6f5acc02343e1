"""``jlm-env serve``: the live tracking server (docs/live.md).

A WebSocket server (the ``websockets`` package, asyncio) on the loopback interface by default. Paths:
``/ws`` a tracking session per connection (one :class:`~jlm_env.live.session.Session`, its own tracker
state, freed when the connection ends, cleanly or not); ``/watch`` the live view's feed (the joints of
every session, newest first, a bounded queue per viewer that drops old bodies rather than slowing a
session); ``/`` the live view page itself (``viewer/``).

One scheduler task does all tracker work. It takes the oldest waiting message of every connection that
has one and works on them as one batch: each session takes its frame up to the tracker, the tracker runs
one batched step for all the frames that need one (``act_batch``: for ``jlm``, one forward for all the
sessions' windows), and each session finishes its reply. Clients in step (several sending at the same
rate) share a batch: the scheduler waits up to ``batch_wait`` (2 ms) for sessions due to send by then, and
never for a lone client. Batches run on the event loop (``workers=0``, the default: a batch of the
shipped ``jlm`` takes a few ms, and a worker thread would only trade the GIL back and forth with the
loop), or in a thread pool (``workers``), off the loop, so that it keeps reading and sending during a
batch: for slow trackers, and for trackers that release the GIL (onnxruntime), whose frames then run side
by side. Each connection is read all the time and is in at most one batch, so its frames are worked on in
order: a client that sends faster than the server keeps up has its oldest waiting frames dropped
(``max_pending``, each answered ``dropped``), so replies stay fresh and memory bounded. Trackers share
their model (read-only) and each session copies only the stream state (:func:`session_tracker`).
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import gc
import itertools
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path
from typing import Any

import numpy as np
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from jlm_env.live.arrival import ArrivalClock, client_time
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
from jlm_env.live.session import Reply, Session, Step, StreamSettings, finish_all
from jlm_env.skeleton import JOINT_NAMES, PARENTS, Skeleton
from jlm_env.trackers import Tracker

LOG = logging.getLogger("jlm_env.live")
VIEWER = Path(__file__).resolve().parent / "viewer"
STATIC = {"/": ("index.html", "text/html; charset=utf-8"), "/viewer.js": ("viewer.js", "text/javascript")}
#: Frames whose work times ``/stats`` summarises (the newest ones).
TIMED_FRAMES = 10_000
#: How a frame's arrival time is taken (docs/live.md, "Arrival times"): when the server reads it, or from
#: its client's own clock mapped to the server's (jlm_env.live.arrival).
ARRIVALS = ("read", "client")


@dataclass(frozen=True)
class ServerConfig:
    """Where and how to serve. ``port`` 0 picks a free one (:attr:`LiveServer.port` tells which)."""

    host: str = "127.0.0.1"
    port: int = 8765
    convention: str = "openxr"  # for clients that send no hello
    body: str = "neutral"  # the skeleton bodies are placed on (jlm_env.skeleton.Skeleton.smpl)
    stream: StreamSettings = StreamSettings()
    workers: int = 0  # threads running tracker work (0: on the event loop itself; docs/live.md)
    max_batch: int = 32  # sessions' frames worked on in one batched tracker step (1: one at a time)
    batch_wait: float = 0.002  # s a batch may wait for the frames of sessions due by then
    max_size: int = 64 * 1024  # largest message (bytes); a larger one closes the connection (1009)
    max_queue: int = 16  # incoming messages buffered per connection by the websockets library
    max_pending: int = 2  # messages read and waiting for tracker work; more drop the oldest frame
    ping_interval: float = 5.0  # keepalive: a client silent this long is pinged ...
    ping_timeout: float = 10.0  # ... and dropped (its state freed) if it does not answer in time
    close_timeout: float = 2.0  # how long a closing connection waits for the client's goodbye
    watch_queue: int = 4  # bodies buffered per live-view connection (older ones are dropped)
    busy_poll: bool = False  # the event loop polls its sockets without sleeping (needs workers=0)
    arrival: str = "read"  # a frame's arrival time: when it is read, or by its client's clock ("client")


@dataclass(eq=False)
class _Connection:
    """A tracking connection, on the event loop: its session; the messages read and waiting (text, arrival
    time) and the replies waiting to be sent (text, whether a body); whether one of its messages is being
    worked on; and its rhythm (the last arrival, the smoothed interval between frames, s), by which
    the scheduler knows whom to wait for. With ``arrival="client"`` arrival times come from the client's
    frame times mapped to the server's clock (``clock``), so a batch that delays the reading of a frame
    does not delay them."""

    sid: int
    ws: ServerConnection
    session: Session
    pending: deque[tuple[str | bytes, float]] = field(default_factory=deque)
    outbox: deque[tuple[str, bool]] = field(default_factory=deque)
    sendable: asyncio.Event = field(default_factory=asyncio.Event)
    busy: bool = False
    clock: ArrivalClock = field(default_factory=ArrivalClock)
    last_arrival: float | None = None
    interval: float | None = None


def act_batch(
    prototype: Tracker,
    trackers: list[Tracker],
    observations: list[np.ndarray],
    histories: list[np.ndarray | None] | None = None,
) -> list[np.ndarray]:
    """One frame for each of ``trackers`` (session streams of ``prototype``), after its history (frames
    to ``prime`` it with first, or None): one batched step when the tracker has one
    (``prototype.act_batch(trackers, (B, 54), histories) -> (B, 132)``, e.g. ``policies.jlm``), else
    ``prime`` and ``act`` of each in turn. A lone frame always takes ``prime`` and ``act``."""
    histories = [None] * len(trackers) if histories is None else histories
    batched = getattr(prototype, "act_batch", None)
    if batched is not None and len(trackers) > 1:
        return list(batched(trackers, np.stack(observations), histories))
    out = []
    for t, o, h in zip(trackers, observations, histories, strict=True):
        if h is not None:
            t.prime(h)
        out.append(t.act(o))
    return out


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
        if config.arrival not in ARRIVALS:
            raise ValueError(
                f"arrival (--arrival) must be one of {', '.join(ARRIVALS)}, got {config.arrival!r}"
            )
        if config.busy_poll and config.workers != 0:
            raise ValueError(
                "busy_poll (--busy-poll) needs workers=0 (--workers 0): "
                "a spinning event loop would hold the GIL the worker threads need"
            )
        self.prototype, self.config = tracker, config
        self.offsets = Skeleton.smpl(config.body).offsets
        self.sessions: dict[int, Session] = {}
        self.stats = {"sessions": 0, "frames": 0, "errors": 0, "dropped": 0}
        self._work_ms: deque[tuple[float, float]] = deque(maxlen=TIMED_FRAMES)  # (wall, cpu) per frame
        self._batch_ms: deque[tuple[int, float, float]] = deque(maxlen=TIMED_FRAMES)  # (frames, wall, cpu)
        self._conns: dict[int, _Connection] = {}
        self._work: asyncio.Event | None = None  # set when the scheduler may have work
        self._scheduler: asyncio.Task | None = None
        self._spinner: asyncio.Task | None = None
        self._in_flight = 0
        self._freed = 0.0  # when a batch last ended (perf_counter): a frame waiting for it waits no more
        self._batches: set[asyncio.Task] = set()  # batches running in the pool
        # frames per batch: a tracker without a batched step takes them one by one (several workers then
        # run several at once, where the tracker releases the GIL, as onnxruntime does)
        self._max_batch = max(1, config.max_batch) if callable(getattr(tracker, "act_batch", None)) else 1
        self._watchers: set[asyncio.Queue] = set()
        self._ids = itertools.count(1)
        self._pool = ThreadPoolExecutor(config.workers, "jlm-live") if config.workers > 0 else None
        self._server: Server | None = None
        self.port = config.port

    # ------------------------------------------------------------------------------------ lifecycle

    async def start(self) -> int:
        c = self.config
        self._work = asyncio.Event()
        self._scheduler = asyncio.create_task(self._schedule())
        if c.busy_poll:
            self._spinner = asyncio.create_task(self._spin())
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
        for task in (self._scheduler, self._spinner):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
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

    @staticmethod
    async def _spin() -> None:
        """Keep the event loop's callback queue never empty, so that it polls its sockets with a zero
        timeout instead of sleeping in the kernel (``busy_poll``). The core then stays awake and its caches
        warm between frames: on an idle core a tracker step after a sleep costs more than back to back
        (docs/live.md, "Busy polling"), at the price of the whole core."""
        while True:
            await asyncio.sleep(0)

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
        session = Session(session_tracker(self.prototype), conv, self.offsets, self.config.stream)
        conn = _Connection(sid, ws, session)
        self.sessions[sid], self._conns[sid] = session, conn
        self.stats["sessions"] += 1
        LOG.info("session %d opened from %s", sid, ws.remote_address)
        reader = asyncio.create_task(self._read(conn))
        try:
            while True:  # send the replies the scheduler leaves in the outbox, in order
                held = len(conn.outbox) > self.config.max_pending  # a full outbox holds back its frames
                while conn.outbox:
                    text, is_body = conn.outbox.popleft()
                    await ws.send(text)
                    if is_body and self._watchers:
                        self._publish(sid)
                if held:
                    self._wake()
                if reader.done() and not conn.pending and not conn.busy:
                    break
                conn.sendable.clear()
                await conn.sendable.wait()
        except ConnectionClosed:
            pass
        finally:
            reader.cancel()
            self._conns.pop(sid, None)
            self.sessions.pop(sid, None)
            LOG.info("session %d closed", sid)

    async def _read(self, conn: _Connection) -> None:
        """Keep reading a connection while its frames are worked on (so its keepalive is answered): at most
        ``max_pending`` messages wait; beyond that the oldest frame is dropped, with a reply saying so (the
        session bridges the gap like a lost packet)."""
        by_client = self.config.arrival == "client"
        try:
            async for text in conn.ws:
                now, sent = time.perf_counter(), client_time(text)
                if by_client:
                    now = conn.clock.arrival(now, sent)
                if sent is not None:  # a frame: the stream's rhythm, for the scheduler's batching
                    if conn.last_arrival is not None:  # (a hello is no beat: it came just before frame 0)
                        dt = now - conn.last_arrival
                        conn.interval = (
                            dt if conn.interval is None else conn.interval + 0.25 * (dt - conn.interval)
                        )
                    conn.last_arrival = now
                conn.pending.append((text, now))
                if len(conn.pending) > self.config.max_pending:
                    dropped = next((m for m in conn.pending if is_frame(m[0])), None)
                    if dropped is not None:
                        conn.pending.remove(dropped)
                        self.stats["dropped"] += 1
                        await conn.ws.send(dropped_message(seq_of(dropped[0])))
                self._wake()
        except ConnectionClosed:
            pass
        finally:
            conn.sendable.set()
            self._wake()

    def _wake(self) -> None:
        if self._work is not None:
            self._work.set()

    # ------------------------------------------------------------------------------------ scheduling

    def _ready(self) -> list[_Connection]:
        """Connections with a message waiting and none being worked on (and not a full outbox: a client
        that does not read its replies), the longest waiting first."""
        ready = [
            c
            for c in self._conns.values()
            if c.pending and not c.busy and len(c.outbox) <= self.config.max_pending
        ]
        return sorted(ready, key=lambda c: c.pending[0][1])[: self._max_batch]

    def _expected(self, ready: list[_Connection], deadline: float, now: float) -> bool:
        """Whether a streaming session not in ``ready`` is due to send its next frame by ``deadline``: its
        last arrival plus its usual interval, not already overdue by more than half an interval (a client
        that stopped is not waited for). A session that has sent one frame has no interval yet and is
        taken to send at the tracker's rate, so clients that start together share their second round."""
        if len(ready) >= self._max_batch:
            return False
        first = 1.0 / self.config.stream.rate
        for c in self._conns.values():
            if c.pending or c.busy or c.last_arrival is None:
                continue
            interval = first if c.interval is None else c.interval
            due = c.last_arrival + interval
            if now - 0.5 * interval < due <= deadline:
                return True
        return False

    async def _schedule(self) -> None:
        """The server's one work loop: take the oldest waiting message of every connection that has one
        and run them as one batch (:meth:`_work_batch`: one batched tracker step for all their frames).
        Before a batch it waits up to ``batch_wait`` s (from the oldest message's arrival) for sessions
        due to send a frame by then, so that clients in step share a batch; a lone client never waits.
        At most ``workers`` batches are in flight (one, on the event loop, for ``workers=0``), and a
        connection is in at most one, so each session's frames are worked on in order."""
        assert self._work is not None
        limit = max(1, self.config.workers)
        while True:
            ready = self._ready() if self._in_flight < limit else []
            if not ready:
                self._work.clear()
                await self._work.wait()
                continue
            if self._max_batch > 1 and self.config.batch_wait > 0:
                deadline = ready[0].pending[0][1] + self.config.batch_wait
                if self.config.arrival == "client":  # a frame that came during a batch gets its wait after it
                    deadline = max(deadline, self._freed + self.config.batch_wait)
                while (now := time.perf_counter()) < deadline and self._expected(ready, deadline, now):
                    self._work.clear()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self._work.wait(), deadline - now)
                    ready = self._ready()
            items = [(c, c.pending.popleft()[0]) for c in ready]
            for c, _ in items:
                c.busy = True
            if self._pool is None:
                self._deliver(items, self._safe_batch(items))
                self._freed = time.perf_counter()
                await asyncio.sleep(0)  # let the replies go out and the sockets be read
            else:
                self._in_flight += 1
                task = asyncio.create_task(self._run_batch(items))
                self._batches.add(task)  # a reference, so that the task is not collected mid-flight
                task.add_done_callback(self._batches.discard)

    async def _run_batch(self, items: list[tuple[_Connection, str | bytes]]) -> None:
        try:
            replies = await asyncio.get_running_loop().run_in_executor(self._pool, self._safe_batch, items)
        finally:
            self._in_flight -= 1
            self._freed = time.perf_counter()
        self._deliver(items, replies)

    def _safe_batch(self, items: list[tuple[_Connection, str | bytes]]) -> list[tuple[str, bool]]:
        """:meth:`_work_batch`, and should it fail as a whole, an error reply to each message (the
        scheduler and the sessions go on)."""
        try:
            return self._work_batch(items)
        except Exception as err:  # noqa: BLE001 - the server goes on
            return [(self._error(c.sid, text, err), False) for c, text in items]

    def _deliver(self, items: list[tuple[_Connection, str | bytes]], replies: list[tuple[str, bool]]) -> None:
        for (conn, _), reply in zip(items, replies, strict=True):
            conn.busy = False
            conn.outbox.append(reply)
            conn.sendable.set()
        self._wake()

    def _work_batch(self, items: list[tuple[_Connection, str | bytes]]) -> list[tuple[str, bool]]:
        """One message of each of several connections -> (the reply text, whether it is a body) each (run
        in the pool, or on the loop for ``workers=0``). Each session takes its frame up to the tracker
        (:meth:`Session.begin`), the frames that need a tracker step get one batched step
        (:func:`act_batch`), and each session finishes its reply. One message's error is its own reply."""
        wall, cpu = time.perf_counter(), time.thread_time()
        replies: list[tuple[str, bool]] = [("", False)] * len(items)  # each one set below
        steps: dict[int, Step] = {}
        for i, (conn, text) in enumerate(items):
            try:
                msg = parse_message(text)
                if isinstance(msg, Frame):
                    self.stats["frames"] += 1
                    steps[i] = conn.session.begin(msg)
                else:
                    replies[i] = (self._control(conn, msg), False)
            except Exception as err:  # noqa: BLE001 - one message's failure is its own reply
                replies[i] = (self._error(conn.sid, text, err), False)
        todo = [i for i, step in steps.items() if step.observation is not None]
        poses: dict[int, np.ndarray] = {}
        if todo:
            try:
                trackers = [items[i][0].session.tracker for i in todo]
                observations = [steps[i].observation for i in todo]
                histories = [steps[i].history for i in todo]
                out = act_batch(self.prototype, trackers, observations, histories)
                poses = dict(zip(todo, out, strict=True))
            except Exception as err:  # noqa: BLE001 - the server goes on
                for i in todo:
                    replies[i] = (self._error(items[i][0].sid, items[i][1], err), False)
                    steps.pop(i)
        done = list(steps)
        try:  # the bodies in one computation; should that fail, each on its own (its error its reply)
            bodies = finish_all(
                [items[i][0].session for i in done], [steps[i] for i in done], [poses.get(i) for i in done]
            )
            for i, reply in zip(done, bodies, strict=True):
                replies[i] = (self._body(reply), True)
        except Exception:  # noqa: BLE001
            for i in done:
                try:
                    replies[i] = (self._body(items[i][0].session.finish(steps[i], poses.get(i))), True)
                except Exception as err:  # noqa: BLE001
                    replies[i] = (self._error(items[i][0].sid, items[i][1], err), False)
        if steps:
            wall, cpu = (time.perf_counter() - wall) * 1e3, (time.thread_time() - cpu) * 1e3
            n = len(steps)
            self._batch_ms.append((n, wall, cpu))
            self._work_ms.extend([(wall / n, cpu / n)] * n)
        return replies

    def _control(self, conn: _Connection, msg: Hello | Reset) -> str:
        """The reply to a hello (a welcome; the stream restarts) or a reset."""
        if isinstance(msg, Hello):
            conv = get_convention(msg.convention or self.config.convention)
            conn.session.convention = conv
            conn.session.reset()
            return json.dumps(self.welcome(conn.sid, conv.name))
        if isinstance(msg, Reset):
            conn.session.reset()
            return json.dumps({"type": "reset", "reason": "client request"})
        raise ProtocolError(f"unhandled message {msg!r}")

    def _error(self, sid: int, text: str | bytes, err: Exception) -> str:
        self.stats["errors"] += 1
        if isinstance(err, ValueError):  # ProtocolError, an unknown convention, a bad observation
            return error_message(str(err), seq_of(text))
        LOG.error("session %d: internal error", sid, exc_info=err)
        return error_message(f"internal error: {type(err).__name__}: {err}", seq_of(text))

    def stats_document(self) -> dict[str, Any]:
        """What ``/stats`` serves: counters, open sessions, and the work per frame (parse, session,
        tracker, reply) over the newest frames, wall and CPU time of the thread that did it, in ms (a
        batch's time shared among its frames); then the batches: how many of each size, and the time of
        one (what a frame in it waits); and the CPU time of the whole process so far (s, I/O and
        scheduling included). CPU time leaves out the time other processes held the core: on a busy
        machine it is the figure that says what the server itself costs."""
        doc: dict[str, Any] = dict(self.stats, open_sessions=len(self.sessions))
        doc["process_cpu_s"] = round(time.process_time(), 3)  # all its threads: I/O and scheduling too
        doc["gc_frozen_objects"] = gc.get_freeze_count()  # jlm-env serve freezes its startup heap
        if self._work_ms:
            times = np.array(self._work_ms)
            for k, name in enumerate(("wall", "cpu")):
                p50, p99 = np.percentile(times[:, k], [50, 99])
                doc[f"work_{name}_ms"] = {"p50": round(float(p50), 3), "p99": round(float(p99), 3)}
        if self._batch_ms:
            batches = np.array(self._batch_ms)
            sizes, counts = np.unique(batches[:, 0].astype(int), return_counts=True)
            doc["batch_sizes"] = {str(k): int(n) for k, n in zip(sizes, counts, strict=True)}
            for k, name in ((1, "wall"), (2, "cpu")):
                p50, p99 = np.percentile(batches[:, k], [50, 99])
                doc[f"batch_{name}_ms"] = {"p50": round(float(p50), 3), "p99": round(float(p99), 3)}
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
