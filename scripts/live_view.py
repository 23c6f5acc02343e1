"""Screenshot of the live view (docs/live_view.png): ``jlm-env serve``'s page in headless Chromium while a
CMU clip streams in at real time (a synthetic clip without the data). All on 127.0.0.1.

    python scripts/live_view.py [--clip 07_05] [--seconds 4] [--out docs/live_view.png]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from jlm_env.live.client import Replay, load_clip, replay_messages, stream  # noqa: E402
from jlm_env.trackers import make_tracker  # noqa: E402
from live_helpers import Browser, live_server  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clip", default="07_05")
    p.add_argument("--seconds", type=float, default=4.0, help="stream this long before the screenshot")
    p.add_argument("--out", default=str(ROOT / "docs/live_view.png"))
    args = p.parse_args()
    try:
        clip = load_clip(args.clip)
    except (ValueError, FileNotFoundError):
        from conftest import make_synthetic_clip

        clip = make_synthetic_clip(600)
    clip = clip[: int((args.seconds + 6) * clip.fps)]
    with live_server(make_tracker("jlm")) as server:
        messages = replay_messages(clip, Replay("openxr", rate=90.0))
        thread = threading.Thread(
            target=lambda: asyncio.run(stream(server.url, messages, "openxr", timeout=20.0)), daemon=True
        )
        with tempfile.TemporaryDirectory() as tmp:
            browser = Browser(f"http://127.0.0.1:{server.port}/", Path(tmp) / "profile", size=(960, 640))
            try:
                thread.start()
                browser.wait_for("Number(document.body.dataset.frames) > 10", timeout=30.0)
                time.sleep(args.seconds)
                print(browser.screenshot(Path(args.out)), clip.clip_id)
            finally:
                browser.close()
        thread.join(30.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
