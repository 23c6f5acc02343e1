"""jlm-env: full-body avatar tracking from a headset and two controllers.

Importing the package registers the Gymnasium environment ``SparseBodyTrack-v0`` (Gymnasium 1.x no longer
loads plugins from entry points); the environment's module is imported only by ``gym.make``. On a machine
without a display it also defaults ``MUJOCO_GL`` to ``egl``, before any of its modules imports MuJoCo.
"""

from __future__ import annotations

import os

__version__ = "0.1.0"


def _default_headless_gl() -> None:
    """MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` once, when it is first imported: without a display,
    offscreen rendering (the env's rgb_array, ``jlm-env render``, evaluation videos) needs EGL, not GLFW.
    A value the user set is kept; ``jlm_env.envs.render`` says clearly when MuJoCo was imported first."""
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")


def _register_envs() -> None:
    """Register ``SparseBodyTrack-v0`` once (idempotent: a re-import or reload does not re-register)."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # gymnasium is a dependency; tolerate its absence for non-env uses
        return
    if "SparseBodyTrack-v0" not in registry:
        register(id="SparseBodyTrack-v0", entry_point="jlm_env.envs.sparse_body_track:SparseBodyTrackEnv")


_default_headless_gl()
_register_envs()
