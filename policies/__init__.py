"""Trackers: sparse signals (headset + two controllers) -> 22-joint SMPL poses.

``make_tracker(spec)`` builds one by name (``tpose``, ``avatarposer``, ``agrol-mlp``, ``jlm``, ``jlm:paper``,
``jlm:small``, a plugin entry point, or ``module:Class``); see ``policies.base`` for the contract.
"""

from policies.base import ModelTracker, Tracker, load_tracker, save_weights
from policies.registry import available_trackers, build_model, make_tracker

__all__ = ["Tracker", "ModelTracker", "load_tracker", "save_weights", "make_tracker", "available_trackers",
           "build_model"]  # fmt: skip
