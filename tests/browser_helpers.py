"""Headless Chromium for the tests that open a page in a real browser (the report, the live view)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
#: Flags every test run of Chromium takes: headless as root, and no connection attempts of its own (this
#: machine's network is closed, and it would try at every start).
HEADLESS_FLAGS: tuple[str, ...] = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def chromium() -> str:
    """The Chromium executable, or a test failure saying how to install it."""
    path = shutil.which("chromium") or (CHROMIUM if Path(CHROMIUM).exists() else None)
    if path is None:
        pytest.fail(
            "headless Chromium is not installed (looked for `chromium` on PATH and /usr/bin/chromium); "
            "`make test` installs it (apt-get install chromium)"
        )
    return path
