"""The live view in a real headless Chromium: the page the server serves shows the body a streaming
client is tracked as (the page's own record of what it drew, and a screenshot that is not blank)."""

from __future__ import annotations

import asyncio
import threading

import imageio.v2 as imageio
import numpy as np

from jlm_env.live.client import Replay, replay_messages, stream
from jlm_env.skeleton import HEAD
from jlm_env.trackers import make_tracker
from live_helpers import Browser, live_server
from tests.conftest import make_synthetic_clip


def test_live_view_shows_the_tracked_body(tmp_path):
    clip = make_synthetic_clip(360, seed=5)  # 6 s at real time, more than the page needs
    done = threading.Event()
    with live_server(make_tracker("jlm")) as server:

        def client() -> None:
            try:
                asyncio.run(stream(server.url, replay_messages(clip, Replay("zup")), "zup", timeout=20.0))
            finally:
                done.set()

        thread = threading.Thread(target=client, daemon=True)
        thread.start()
        browser = Browser(f"http://127.0.0.1:{server.port}/", tmp_path / "profile")
        try:
            drawn = browser.wait_for("Number(document.body.dataset.frames) > 30", timeout=30.0)
            assert drawn, browser.evaluate("document.body.dataset.status")
            head = np.array([float(v) for v in browser.evaluate("document.body.dataset.head").split(",")])
            text = browser.evaluate("document.getElementById('status').textContent")
            shot = imageio.imread(browser.screenshot(tmp_path / "live.png"))[..., :3].astype(int)
        finally:
            browser.close()
        thread.join(30.0)
    assert done.is_set()
    # the page drew a body whose head is on a head the client sent (zup: our own frame)
    assert np.linalg.norm(clip.joint_positions[:, HEAD] - head, axis=-1).min() < 0.01
    assert "1 body" in text
    blue = (shot[..., 2] > 200) & (shot[..., 0] < 120)  # left-side bones
    red = (shot[..., 0] > 200) & (shot[..., 2] < 120)  # right-side bones
    assert blue.sum() > 200 and red.sum() > 200, (blue.sum(), red.sum())
