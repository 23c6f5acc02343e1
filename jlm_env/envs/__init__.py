"""Gymnasium environments. The classes live in submodules (imported on use, not here)."""
