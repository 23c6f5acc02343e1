"""Helpers of the live tests (and of scripts/live_view.py): a server in a thread or a subprocess, a raw
WebSocket client that can go silent, and headless Chromium driven over the DevTools protocol. Everything
talks to 127.0.0.1 only, with timeouts."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import select
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

from jlm_env.live.server import LiveServer, ServerConfig, ServerThread
from jlm_env.trackers import Tracker

try:
    from browser_helpers import HEADLESS_FLAGS, chromium
except ImportError:  # imported as tests.live_helpers (bench/live.py), tests/ not on sys.path
    from tests.browser_helpers import HEADLESS_FLAGS, chromium


@contextlib.contextmanager
def live_server(tracker: Tracker, **config) -> Iterator[LiveServer]:
    """A :class:`LiveServer` on a free loopback port in a background thread."""
    with ServerThread(LiveServer(tracker, ServerConfig(port=0, **config))) as server:
        yield server


@contextlib.contextmanager
def serve_process(*args: str, timeout: float = 90.0, cpus: set[int] | None = None) -> Iterator[str]:
    """``jlm-env serve --port 0 ...`` in a subprocess (on ``cpus`` only, when given); yields its ws:// URL;
    terminated on exit (and by itself after ``timeout`` s)."""
    cmd = [sys.executable, "-m", "jlm_env.cli", "serve", "--port", "0", "--duration", str(timeout), *args]
    pin = (lambda: os.sched_setaffinity(0, cpus)) if cpus else None
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=pin)
    try:
        end, seen = time.monotonic() + timeout, []
        while time.monotonic() < end:
            ready, _, _ = select.select([proc.stdout], [], [], 1.0)
            if ready:
                line = proc.stdout.readline()
                seen.append(line)
                if line.startswith("serving "):
                    yield line.split(" on ", 1)[1].split()[0]
                    return
                if not line and proc.poll() is not None:
                    break
        raise RuntimeError(f"jlm-env serve did not start: {''.join(seen)[-2000:]}")
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


class RawClient:
    """A WebSocket client written out on a plain socket, so a test can make it vanish: ``abort()`` closes
    the socket without a closing handshake; ``go_silent`` is simply never reading (no pong)."""

    def __init__(self, port: int, path: str = "/ws", timeout: float = 5.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ConnectionError(head.decode(errors="replace"))

    def send_text(self, text: str) -> None:
        data, mask = text.encode(), os.urandom(4)
        n = len(data)
        header = bytes([0x81]) + (
            bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + n.to_bytes(2, "big")
        )
        self.sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def abort(self) -> None:
        self.sock.close()


class Browser:
    """Headless Chromium with one page, driven over the DevTools protocol (a WebSocket on loopback)."""

    def __init__(self, url: str, profile: Path, size: tuple[int, int] = (1000, 700), timeout: float = 60.0):
        self.timeout = timeout
        self.proc = subprocess.Popen(
            [
                chromium(),
                *HEADLESS_FLAGS,
                "--no-proxy-server",
                f"--user-data-dir={profile}",
                f"--window-size={size[0]},{size[1]}",
                "--remote-debugging-port=0",
                url,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        port_file, end = profile / "DevToolsActivePort", time.monotonic() + timeout
        while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
            if time.monotonic() > end or self.proc.poll() is not None:
                self.close()
                raise RuntimeError("Chromium did not open its DevTools port")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        pages = []
        while not pages and time.monotonic() < end:
            with opener.open(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            time.sleep(0.1)
        from websockets.sync.client import connect

        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(
            connect(pages[0]["webSocketDebuggerUrl"], proxy=None, max_size=None, open_timeout=timeout)
        )
        self._id = 0

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        end = time.monotonic() + self.timeout
        while time.monotonic() < end:
            msg = json.loads(self.ws.recv(timeout=self.timeout))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]
        raise TimeoutError(method)

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 20.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.evaluate(expression):
                return True
            time.sleep(0.1)
        return False

    def screenshot(self, path: Path) -> Path:
        path.write_bytes(base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"]))
        return path

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._stack.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
