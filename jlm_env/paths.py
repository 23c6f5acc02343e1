"""Where default data, the conversion cache and the packaged assets are."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

#: Bump when converted clips change meaning, so stale caches are not reused.
CACHE_VERSION = "v3"


def _repo_root() -> Path | None:
    """The source checkout holding this package, if running from one."""
    root = Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").exists() else None


def shared_data_dir() -> Path | None:
    """The default motion data: ``$JLM_ENV_DATA``, else ``../shared/data`` beside the checkout or the
    working directory. None when nothing is found."""
    env = os.environ.get("JLM_ENV_DATA")
    if env:
        return Path(env)
    candidates = [Path.cwd().parent / "shared" / "data", Path.cwd() / "shared" / "data"]
    root = _repo_root()
    if root is not None:
        candidates.insert(0, root.parent / "shared" / "data")
    return next((c for c in candidates if c.is_dir()), None)


def shared_reference_dir() -> Path | None:
    data = shared_data_dir()
    ref = data.parent / "reference" if data is not None else None
    return ref if ref is not None and ref.is_dir() else None


def cache_dir() -> Path:
    """Converted data: ``$JLM_ENV_CACHE``, else ``.cache/`` in the checkout (git-ignored), else
    ``$XDG_CACHE_HOME/jlm-env``."""
    env = os.environ.get("JLM_ENV_CACHE")
    if env:
        base = Path(env)
    elif (root := _repo_root()) is not None:
        base = root / ".cache"
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "jlm-env"
    return base / CACHE_VERSION


def asset_path(name: str) -> Path:
    """A file of ``assets/`` (installed as the ``jlm_env.assets`` package data)."""
    return Path(str(resources.files("jlm_env.assets").joinpath(name)))
