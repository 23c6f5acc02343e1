"""``jlm-env stream``: replay a clip's head and hands to a live server at real-time rate, in a chosen
convention and rate, and check the bodies that come back against the tracker's ``predict`` on the same clip
(docs/live.md, "Checking a server").

The clip's tracked poses (head and wrists, ``jlm_env.pipeline.tracked_poses``) are resampled to the
chosen rate by timestamp (slerp, linear), optionally with timestamp jitter, dropped frames and a hand lost
for a while, turned into the convention's frames and sent; each reply is matched to its frame by ``seq``.
At 60 Hz, without jitter or drops, frame k of the stream is clip frame k and its body must equal
``predict``'s pose k-1, placed by head alignment, within 1e-5 (positions in metres, quaternion components).
"""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jlm_env.data.resample import slerp_quaternions
from jlm_env.live.conventions import Convention, get_convention
from jlm_env.live.protocol import frame_message
from jlm_env.motion import MotionClip
from jlm_env.pipeline import tracked_poses
from jlm_env.rotations import matrix_to_quat, quat_to_matrix

#: What a reply keeps when a stream does not keep bodies (``stream(..., keep_bodies=False)``).
SLIM = ("type", "seq", "frame", "event")


@dataclass(frozen=True)
class Replay:
    """How a clip is streamed. ``rate``: frames per second sent; ``jitter``: timestamp noise (s, uniform
    +-); ``drop``: share of frames not sent; ``lose_hand``: (hand, first second, last second) during which
    that hand is sent as lost; ``clock_offset``: added to every timestamp (a headset clock is not 0 at
    start)."""

    convention: str = "openxr"
    rate: float = 60.0
    jitter: float = 0.0
    drop: float = 0.0
    lose_hand: tuple[str, float, float] | None = None
    clock_offset: float = 0.0
    seed: int = 0


@dataclass
class StreamResult:
    """What a stream got back: the welcome, the replies by ``seq``, send -> reply latencies (s) by ``seq``,
    and the error replies."""

    welcome: dict[str, Any]
    replies: dict[int, dict[str, Any]] = field(default_factory=dict)
    latency: dict[int, float] = field(default_factory=dict)
    errors: list[dict[str, Any]] = field(default_factory=list)
    sent: int = 0


def load_clip(clip: str, protocol: str = "cmu-sample", data_dir: str | None = None) -> MotionClip:
    """A motion file (a converted ``.npz`` clip, or any importable file, resampled to 60 fps), or the id of
    a clip of ``protocol`` (either split)."""
    from jlm_env.data.dataset import load_split

    path = Path(clip)
    if path.is_file():
        if path.suffix == ".npz":
            return MotionClip.load(path)
        from jlm_env.data.importers import read_motion_file
        from jlm_env.data.resample import resample

        return resample(read_motion_file(path), 60.0)
    for split in ("test", "train"):
        for found in load_split(protocol, split, data_dir=data_dir, progress=False):
            if found.clip_id == clip:
                return found
    raise ValueError(f"{clip!r} is no file and no clip of protocol {protocol!r}")


def device_poses(clip: MotionClip, rate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (n,), rotations (n, 3, 3, 3) and positions (n, 3, 3) of head, left and right wrist in ours,
    resampled from the clip's rate to ``rate`` (the clip's own frames when the rates agree)."""
    rot, pos = tracked_poses(clip)
    if abs(rate - clip.fps) < 1e-9:
        return np.arange(len(rot)) / clip.fps, rot, pos
    u = np.arange(int(np.floor((len(rot) - 1) * rate / clip.fps + 1e-9)) + 1) * (clip.fps / rate)
    i0 = np.minimum(np.floor(u + 1e-9).astype(int), len(rot) - 2)
    w = np.clip(u - i0, 0.0, 1.0)
    q = matrix_to_quat(rot)
    rot = quat_to_matrix(slerp_quaternions(q[i0], q[i0 + 1], w[:, None]))
    pos = pos[i0] * (1 - w[:, None, None]) + pos[i0 + 1] * w[:, None, None]
    return u / clip.fps, rot, pos


def device_pose_out(conv: Convention, rotation: np.ndarray, position: np.ndarray) -> tuple:
    """A tracked joint in ours -> the device pose a client of ``conv`` sends (position, wire quaternion)."""
    return conv.position_out(position), conv.matrix_to_quat(conv.rotation_out(rotation))


def replay_messages(clip: MotionClip, replay: Replay) -> list[tuple[float, int, str]]:
    """(send time from the start (s), seq, frame message) of every frame of the replay."""
    conv = get_convention(replay.convention)
    times, rot, pos = device_poses(clip, replay.rate)
    rng = np.random.default_rng(replay.seed)
    stamps = times + rng.uniform(-replay.jitter, replay.jitter, len(times)) if replay.jitter else times
    keep = rng.random(len(times)) >= replay.drop if replay.drop else np.ones(len(times), bool)
    keep[0] = True
    out = []
    for k in np.flatnonzero(keep):
        poses: dict[str, Any] = {
            name: device_pose_out(conv, rot[k, i], pos[k, i])
            for i, name in enumerate(("head", "left", "right"))
        }
        if replay.lose_hand is not None and replay.lose_hand[1] <= times[k] <= replay.lose_hand[2]:
            poses[replay.lose_hand[0]] = None
        out.append(
            (float(times[k]), int(k), frame_message(float(stamps[k]) + replay.clock_offset, poses, int(k)))
        )
    return out


async def stream(
    url: str,
    messages: list[tuple[float, int, str]],
    convention: str = "openxr",
    speed: float = 1.0,
    timeout: float = 10.0,
    keep_bodies: bool = True,
) -> StreamResult:
    """Send ``messages`` to the server at ``url`` (``speed`` 1: real time; 0: each frame once the previous
    one's reply is back) and collect the replies; gives up ``timeout`` s after the last send.
    ``keep_bodies=False`` keeps of each reply only its ``type``, ``seq``, ``frame`` and ``event`` (enough
    for :func:`summary`): a measuring client then holds no growing heap of bodies, whose full garbage
    collections would pause it mid-stream and show up as late frames (docs/live.md, "Pauses")."""
    from websockets.asyncio.client import connect

    async with connect(url, proxy=None, compression=None, open_timeout=timeout) as ws:
        await ws.send(json.dumps({"type": "hello", "convention": convention}))
        result = StreamResult(welcome=json.loads(await asyncio.wait_for(ws.recv(), timeout)))
        if result.welcome.get("type") != "welcome":
            raise RuntimeError(f"the server did not welcome the stream: {result.welcome}")
        sent: dict[int, float] = {}
        wanted = {seq for _, seq, _ in messages}
        got_one = asyncio.Event()

        async def receive() -> None:
            while wanted - result.replies.keys():
                text = await ws.recv()
                now = time.perf_counter()
                reply = json.loads(text)
                seq = reply.get("seq")
                if reply.get("type") == "error":
                    result.errors.append(reply)
                    wanted.discard(seq)
                elif reply.get("type") == "body" and seq in sent:
                    result.replies[seq] = reply if keep_bodies else {k: reply.get(k) for k in SLIM}
                    result.latency[seq] = now - sent[seq]
                got_one.set()

        receiver = asyncio.create_task(receive())
        t0 = time.perf_counter()
        try:
            for t, seq, text in messages:
                if speed > 0:
                    await asyncio.sleep(max(0.0, t0 + t / speed - time.perf_counter()))
                else:
                    got_one.clear()
                sent[seq] = time.perf_counter()
                await ws.send(text)
                result.sent += 1
                if speed <= 0:
                    await asyncio.wait_for(got_one.wait(), timeout)
            await asyncio.wait_for(receiver, timeout)
        finally:
            receiver.cancel()
        return result


# ------------------------------------------------------------------------------------------ checking


def expected_bodies(
    clip: MotionClip, poses: np.ndarray, offsets: np.ndarray, convention: str
) -> tuple[np.ndarray, np.ndarray]:
    """What a server must send for clip frames 1..T-1 given ``predict``'s poses (T-1, 132): wire
    quaternions (T-1, 22, 4) and joint positions (T-1, 22, 3) in ``convention`` (head alignment on the
    clip's tracked head, as the server places every body)."""
    from jlm_env.pipeline import place_poses, tracked_head

    conv = get_convention(convention)
    placed = place_poses(poses, tracked_head(clip, 1, 1 + len(poses)), offsets)
    glob0 = conv.rotation_out(placed.local_rotations[:, :1])
    local = conv.local_rotation_out(placed.local_rotations[:, 1:])
    quats = conv.matrix_to_quat(np.concatenate([glob0, local], axis=1))
    return quats, conv.position_out(placed.joint_positions)


def compare(result: StreamResult, quats: np.ndarray, positions: np.ndarray) -> dict[str, float]:
    """Largest differences between the bodies received and the expected ones, matched by tracker frame
    (``frame`` k is clip frame k, expected row k-1): quaternion components (up to sign), joint positions
    relative to the head (m; a reply is placed on its own frame's head) and absolute positions (m)."""
    dq, dp, da, n = 0.0, 0.0, 0.0, 0
    for reply in result.replies.values():
        k = reply.get("frame")
        if k is None or not 1 <= k <= len(quats):
            continue
        q = np.asarray(reply["rotations"])
        p = np.asarray(reply["positions"])
        e = quats[k - 1]
        dq = max(dq, float(np.minimum(np.abs(q - e).max(-1), np.abs(q + e).max(-1)).max()))
        rel, rel_e = p - p[15], positions[k - 1] - positions[k - 1][15]
        dp = max(dp, float(np.abs(rel - rel_e).max()))
        da = max(da, float(np.abs(p - positions[k - 1]).max()))
        n += 1
    return {
        "frames_compared": n,
        "max_quat_diff": dq,
        "max_relative_position_diff": dp,
        "max_position_diff": da,
    }


#: Missed frames whose ``seq`` :func:`summary` lists (the first ones): enough to tell a burst (a stall)
#: from a startup or frames spread over the stream.
LISTED_MISSES = 50


def summary(result: StreamResult, period: float) -> dict[str, Any]:
    """Frames sent and answered, latency percentiles (ms) and missed frames: those never answered
    (``lost``), dropped by a server that was behind (``dropped``), or answered later than one frame period
    (``late``); ``missed_seqs``, the first :data:`LISTED_MISSES` of the late and dropped ones."""
    dropped = {s for s, r in result.replies.items() if (r.get("event") or "").startswith("dropped")}
    lat = np.array(sorted(v for s, v in result.latency.items() if s not in dropped)) * 1e3
    late_seqs = {s for s, v in result.latency.items() if s not in dropped and v > period}
    late, lost = len(late_seqs), result.sent - len(result.replies)
    pct = {f"p{q}": round(float(np.percentile(lat, q)), 3) for q in (50, 90, 99)} if len(lat) else {}
    return {
        "sent": result.sent,
        "bodies": len(result.replies) - len(dropped),
        "errors": len(result.errors),
        "latency_ms": dict(pct, max=round(float(lat.max()), 3) if len(lat) else None),
        "missed": {"total": late + lost + len(dropped), "late": late, "dropped": len(dropped), "lost": lost},
        "missed_seqs": sorted(late_seqs | dropped)[:LISTED_MISSES],
    }


def check_stream(
    clip: MotionClip, result: StreamResult, convention: str, tracker: str = "jlm", weights: str | None = None
) -> dict[str, float]:
    """The received bodies against ``predict`` of the same tracker on the clip (:func:`compare`)."""
    from jlm_env.pipeline import clip_signals
    from jlm_env.skeleton import Skeleton
    from jlm_env.trackers import make_tracker

    poses = make_tracker(tracker, weights=weights).predict(clip_signals(clip))
    offsets = Skeleton.smpl(result.welcome.get("body", "neutral")).offsets
    return compare(result, *expected_bodies(clip, poses, offsets, convention))
