"""``jlm-env serve`` and ``jlm-env stream`` (docs/live.md). Building the parsers imports neither torch nor
``websockets``; the commands import them when they run."""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import os
from pathlib import Path
from typing import Any

from jlm_env.live.conventions import CONVENTIONS

DEFAULT_PORT = 8765


def _live_extra() -> None:
    try:
        import websockets  # noqa: F401
    except ImportError:
        raise SystemExit(
            "jlm-env: live tracking needs the websockets package: pip install 'jlm-env[live]'"
        ) from None


def _threads(n: int) -> None:
    """Intra-op threads of the tracker's library, set before it is imported (torch reads these)."""
    if n > 0:
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[var] = str(n)


def freeze_startup_heap() -> None:
    """Put everything allocated so far (torch, the tracker's model) out of the cyclic garbage collector's
    reach. Its full collections then walk only what serving allocates: with torch loaded they walked about
    300,000 objects and stopped the whole process for 65 to 90 ms, mid-stream (docs/live.md, "Pauses")."""
    gc.collect()
    gc.freeze()


def _cmd_serve(args: argparse.Namespace) -> int:
    _live_extra()
    _threads(args.threads)
    from jlm_env.live.server import LiveServer, ServerConfig
    from jlm_env.live.session import StreamSettings
    from jlm_env.trackers import make_tracker

    options = {"compile": True} if args.compile else {}
    try:
        tracker = make_tracker(args.tracker, weights=args.weights, **options)
    except TypeError as err:
        if not args.compile:
            raise
        raise SystemExit(
            f"jlm-env serve: --compile: tracker {args.tracker!r} has no compiled step (it takes no "
            f"compile option: {err}); the jlm trackers have one"
        ) from None
    if args.compile and hasattr(tracker, "warm_up"):
        print(f"compiling {tracker.name}'s streaming step (once, before serving)...", flush=True)
        try:
            tracker.warm_up(max_batch=args.max_batch)  # the sessions' copies share what it compiles
        except Exception as err:  # noqa: BLE001 - inductor's errors run to pages; say the likely cause
            first = (str(err).strip().splitlines() or [""])[0][:300]
            raise SystemExit(
                f"jlm-env serve: --compile: compiling failed ({type(err).__name__}: {first}); it needs a "
                "C++ compiler (g++ or clang++); serve without --compile"
            ) from None
    config = ServerConfig(
        host=args.host,
        port=args.port,
        convention=args.convention,
        body=args.body,
        stream=StreamSettings(rate=args.rate, max_gap=args.max_gap),
        workers=args.workers,
        max_batch=args.max_batch,
        batch_wait=args.batch_wait_ms / 1e3,
        max_pending=args.max_pending,
        busy_poll=args.busy_poll,
        arrival=args.arrival,
    )
    server = LiveServer(tracker, config)
    freeze_startup_heap()

    def ready(s: LiveServer) -> None:
        if args.host not in ("127.0.0.1", "localhost", "::1"):
            print(f"warning: listening on {args.host}: no authentication, no TLS (docs/live.md)", flush=True)
        print(
            f"serving {tracker.name} on {s.url} (live view: http://{args.host}:{s.port}/), "
            f"{args.rate:g} Hz, default convention {args.convention}",
            flush=True,
        )

    try:
        asyncio.run(server.run(args.duration or None, ready))
    except KeyboardInterrupt:
        pass
    return 0


def _cmd_stream(args: argparse.Namespace) -> int:
    _live_extra()
    from jlm_env.live.client import Replay, check_stream, load_clip, replay_messages, stream, summary

    clip = load_clip(args.clip, args.protocol, args.data_dir)
    if args.seconds:
        clip = clip[: max(2, int(round(args.seconds * clip.fps)) + 1)]
    lose = None
    if args.lose_hand:
        hand, a, b = args.lose_hand.split(":")
        lose = (hand, float(a), float(b))
    replay = Replay(args.convention, args.rate, args.jitter_ms / 1e3, args.drop, lose, args.clock_offset)
    messages = replay_messages(clip, replay)
    print(
        f"streaming {clip.clip_id}: {len(messages)} frames at {args.rate:g} Hz "
        f"({args.convention}) to {args.url}"
    )
    result = asyncio.run(stream(args.url, messages, args.convention, speed=args.speed, timeout=args.timeout))
    report: dict[str, Any] = summary(result, 1.0 / args.rate)
    exact = args.rate == 60 and not args.jitter_ms and not args.drop and lose is None
    if args.check:
        report["check"] = check_stream(clip, result, args.convention, args.tracker, args.weights)
        tol = args.tolerance if args.tolerance is not None else (1e-5 if exact else 0.02)
        worst = max(report["check"]["max_quat_diff"], report["check"]["max_relative_position_diff"])
        report["check"].update(
            tolerance=tol, passed=bool(worst <= tol and report["check"]["frames_compared"])
        )
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 1 if args.check and not report["check"]["passed"] else 0


def register(subparsers: Any) -> None:
    """Add ``serve`` and ``stream`` to the ``jlm-env`` command."""
    p = subparsers.add_parser(
        "serve",
        help="live tracking server: head and hand poses in over a WebSocket, a body out per frame",
        description="Serve a tracker to live clients over WebSocket (docs/live.md): ws://HOST:PORT/ws for "
        "tracking sessions, http://HOST:PORT/ for the live view. Loopback only unless --host says otherwise.",
    )
    p.add_argument("--tracker", default="jlm", help="tracker spec (default jlm, the shipped AvatarJLM small)")
    p.add_argument("--weights", default=None, help="weight file of the tracker (default: its shipped one)")
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on (default loopback)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="port (0: any free one)")
    p.add_argument(
        "--convention", default="openxr", choices=list(CONVENTIONS), help="for clients without hello"
    )
    p.add_argument("--rate", type=float, default=60.0, help="the tracker's frame rate (Hz)")
    p.add_argument("--max-gap", type=float, default=0.25, help="longest gap (s) bridged before a restart")
    p.add_argument("--body", default="neutral", help="skeleton the body is placed on (neutral, male, female)")
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        help="threads running tracker work (default 0: on the event loop; N for slow trackers, or ones "
        "that release the GIL, such as the ONNX graph)",
    )
    p.add_argument(
        "--max-batch",
        type=int,
        default=32,
        help="sessions' frames in one batched tracker step (1: no batching)",
    )
    p.add_argument(
        "--batch-wait-ms", type=float, default=2.0, help="how long a batch may wait for sessions due by then"
    )
    p.add_argument(
        "--max-pending", type=int, default=2, help="frames waiting per client before the oldest is dropped"
    )
    p.add_argument(
        "--busy-poll",
        action="store_true",
        help="poll sockets without sleeping: lower latency on a core of its own, at 100%% of it "
        "(needs --workers 0)",
    )
    p.add_argument(
        "--arrival",
        choices=("read", "client"),  # jlm_env.live.server.ARRIVALS (not imported: websockets loads late)
        default="read",
        help="a frame's arrival time, by which clients in step are batched: when it is read (default), or "
        "from the client's own frame time (client: a batch on the event loop cannot delay it, so rounds "
        "of clients in step hold together with --busy-poll; staggered clients then wait more; docs/live.md)",
    )
    p.add_argument(
        "--compile",
        action="store_true",
        help="compile the tracker's streaming steps (a lone frame, and a batch of clients in step) with "
        "torch.compile before serving (jlm: 15 to 80 s at startup, needs a C++ compiler; a lone frame's "
        "tracker step then takes under half as long)",
    )
    p.add_argument("--threads", type=int, default=1, help="intra-op threads of the tracker (0: its default)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: never)")
    p.set_defaults(func=_cmd_serve)

    s = subparsers.add_parser(
        "stream",
        help="replay a clip's head and hands to a live server in real time, and check the bodies",
        description="Replay CLIP (a clip id of --protocol, or a motion file) to a jlm-env serve at "
        "real-time rate; print latency percentiles and, with --check, the largest difference from the "
        "tracker's predict on the same clip (at 60 Hz without jitter or drops it must be within 1e-5).",
    )
    s.add_argument("clip", help="clip id (e.g. 07_05) or a motion file (.npz, .bvh, ...)")
    s.add_argument("--url", default=f"ws://127.0.0.1:{DEFAULT_PORT}/ws", help="server (default: loopback)")
    s.add_argument("--convention", default="openxr", choices=list(CONVENTIONS))
    s.add_argument("--rate", type=float, default=60.0, help="frames per second sent (72, 90, 120, ...)")
    s.add_argument(
        "--speed", type=float, default=1.0, help="1: real time; 0: each frame after the last reply"
    )
    s.add_argument("--seconds", type=float, default=0.0, help="only the clip's first seconds (0: all)")
    s.add_argument("--jitter-ms", type=float, default=0.0, help="uniform timestamp noise (+- ms)")
    s.add_argument("--drop", type=float, default=0.0, help="share of frames not sent")
    s.add_argument("--lose-hand", default="", metavar="HAND:FROM:TO", help="send left|right lost from..to s")
    s.add_argument("--clock-offset", type=float, default=1000.0, help="added to every timestamp (s)")
    s.add_argument("--check", action="store_true", help="compare the bodies with the tracker's predict")
    s.add_argument("--tracker", default="jlm", help="tracker spec the server runs (for --check)")
    s.add_argument("--weights", default=None, help="its weight file (for --check)")
    s.add_argument(
        "--tolerance", type=float, default=None, help="--check bound (default 1e-5 at 60 Hz, else 0.02)"
    )
    s.add_argument("--protocol", default="cmu-sample", help="protocol a clip id belongs to")
    s.add_argument("--data-dir", default=None, help="motion data folder (default ../shared/data)")
    s.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for replies")
    s.add_argument("--out", default="", help="also write the report (JSON) here")
    s.set_defaults(func=_cmd_stream)
