"""jlm-env: full-body avatar tracking from a headset and two controllers.

Importing the package registers the Gymnasium environment ``SparseBodyTrack-v0`` (Gymnasium 1.x no longer
loads plugins from entry points); the environment's module is imported only by ``gym.make``.
"""

from __future__ import annotations

__version__ = "0.1.0"


def _register_envs() -> None:
    """Register ``SparseBodyTrack-v0`` once (idempotent: a re-import or reload does not re-register)."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # gymnasium is a dependency; tolerate its absence for non-env uses
        return
    if "SparseBodyTrack-v0" not in registry:
        register(id="SparseBodyTrack-v0", entry_point="jlm_env.envs.sparse_body_track:SparseBodyTrackEnv")


_register_envs()
