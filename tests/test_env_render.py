"""check_env (with its render checks) and rgb_array rendering, in a subprocess so MUJOCO_GL can be chosen
before MuJoCo is imported (other tests may already have imported it with the default backend)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

SCRIPT = r"""
import json, sys, warnings
sys.path.insert(0, sys.argv[1])
import numpy as np
import gymnasium as gym
from gymnasium.utils.env_checker import check_env
from env_helpers import make_env
try:
    import mujoco
    mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()
except Exception as err:
    print(json.dumps({"no_gl": str(err)})); sys.exit(0)
out = {}
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    for kw in ({}, {"observation": "dict", "noise": {"position_std": 0.01, "dropout_rate": 0.05}},
               {"observation": "frame", "translation": "action", "render_mode": "rgb_array"}):
        env = make_env(**kw)
        check_env(env.unwrapped)
        env.close()
out["warnings"] = [str(w.message) for w in caught]
env = make_env(render_mode="rgb_array", width=160, height=120)
env.reset(seed=0, options={"clip_id": "synthetic0"})
ghost_only = env.render()
env.step(env.unwrapped.ground_truth_action())
good = env.render()
env.step(np.tile(np.array([0, 0, 1, 0, 1, 0], np.float32), 22))
bad = env.render()
def red(img):  # pixels of the error colour at large error: strong red, weak green/blue
    img = img.astype(int)
    return int(((img[..., 0] > 150) & (img[..., 1] < 90) & (img[..., 2] < 90)).sum())
out.update(shape=list(good.shape), dtype=str(good.dtype), std=float(good.std()),
           red_good=red(good), red_bad=red(bad), differs=bool((ghost_only != good).any()))
env.close()
print(json.dumps(out))
"""


def test_check_env_without_warnings_and_rgb_array_rendering() -> None:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(HERE)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=HERE.parent,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if "no_gl" in out:
        pytest.skip(f"no offscreen OpenGL here (MUJOCO_GL={env['MUJOCO_GL']}): {out['no_gl']}")
    assert out["warnings"] == []
    assert out["shape"] == [120, 160, 3] and out["dtype"] == "uint8" and out["std"] > 5
    assert out["differs"]  # the predicted body appears after the first step
    assert out["red_good"] < 20 < out["red_bad"]  # error colouring: grey when right, red when wrong


HEADLESS = r"""
import json, sys
first = sys.argv[1]
if first == "mujoco":  # mujoco imported before anything could choose its backend: a clear error
    import mujoco
elif first == "cli":  # the jlm-env command sets the default before its sub-commands import mujoco
    import jlm_env.cli
    import mujoco
from jlm_env.envs.render import BodyRenderer
from jlm_env.physics.replay import Replayer
import numpy as np
try:
    r = BodyRenderer(64, 48)
except RuntimeError as err:
    print(json.dumps({"error": str(err)})); sys.exit(0)
offsets = Replayer().offsets
img = r.draw_ground_truth(offsets, 0.0, (np.array([0.0, 0.0, 0.93]), np.tile(np.eye(3), (22, 1, 1))))
r.close()
print(json.dumps({"shape": list(img.shape), "std": float(img.std())}))
"""


@pytest.mark.parametrize("first", ["render", "cli", "mujoco"])
def test_headless_rendering_needs_no_mujoco_gl(first: str) -> None:
    """No MUJOCO_GL and no display: EGL is chosen by default, or (mujoco imported first) a clear error."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.run(
        [sys.executable, "-c", HEADLESS, first],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        cwd=HERE.parent,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if first == "mujoco":
        assert "MUJOCO_GL=egl" in out["error"] and "GLFW" in out["error"]
        return
    if "error" in out and "offscreen rendering failed" in out["error"]:
        pytest.skip(f"no EGL here: {out['error']}")
    assert out.get("shape") == [48, 64, 3] and out["std"] > 5, out
