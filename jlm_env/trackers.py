"""What a tracker is, and how one is found by name: the interface the environment, the harness and the CLI
call, and the catalogue of registered trackers. Numpy only; the learned trackers (torch) are plugins.

A tracker turns a stream of 54-number observations (docs/conventions.md section 3) into 132-number poses
(section 4). ``act`` is streaming and causal; ``predict`` gives the same numbers for a whole sequence.
Head alignment is not the tracker's job: :func:`jlm_env.pipeline.place_poses` does it.

Registration. Every tracker, built-in or not, is one module with one :class:`TrackerRegistration`. The
catalogue finds registrations as the Python packaging ecosystem finds plugins, through entry points of
group ``jlm_env.trackers`` (this project's own trackers are declared in its ``pyproject.toml`` exactly as a
third-party package declares its own), or directly by ``package.module:NAME``. An entry point or
``module:NAME`` may also name a :class:`Tracker` subclass or a factory returning one; it is then wrapped
in a :class:`FixedTracker` registration.

Specs: ``NAME`` or ``NAME:CONFIG`` (``jlm:paper``) for registered trackers; ``package.module:NAME`` or
``package.module:NAME:CONFIG`` for registrations imported directly.
"""

from __future__ import annotations

import importlib
import inspect
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from jlm_env.signals import SIGNAL_DIM

ENTRY_POINT_GROUP = "jlm_env.trackers"


def check_observation(obs: np.ndarray, what: str = "observation") -> np.ndarray:
    """A (54,) finite float observation, or a clear error."""
    obs = np.asarray(obs, dtype=np.float32)
    if obs.shape != (SIGNAL_DIM,):
        raise ValueError(f"{what}: expected shape ({SIGNAL_DIM},), got {obs.shape}")
    if not np.all(np.isfinite(obs)):
        bad = np.flatnonzero(~np.isfinite(obs)).tolist()
        raise ValueError(f"{what}: non-finite values at indices {bad}")
    return obs


def check_signals(signals: np.ndarray) -> np.ndarray:
    """A (T, 54) finite float sequence with T >= 1, or an error naming the first bad frame."""
    s = np.asarray(signals, dtype=np.float32)
    if s.ndim != 2 or s.shape[1] != SIGNAL_DIM or s.shape[0] < 1:
        raise ValueError(f"signals: expected shape (T, {SIGNAL_DIM}) with T >= 1, got {s.shape}")
    finite = np.isfinite(s).all(axis=1)
    if not finite.all():
        raise ValueError(f"signals: non-finite values in frame {int(np.flatnonzero(~finite)[0])}")
    return s


class Tracker(ABC):
    """Sparse signals -> body poses.

    Attributes:
        name: the spec it was built from (``"jlm:small"``, ``"avatarposer"``, ...).
        window: frames the tracker looks at for one output frame.
        causal: True when an output frame depends only on that frame and earlier ones.
        bf16: True when it computes in bf16 (recorded by the harness).
        fingerprint: what identifies its outputs (the name plus, for learned trackers, the weights' hash
            and precision): the harness reuses a stored result only under the same fingerprint.
    """

    name: str = "tracker"
    window: int = 1
    causal: bool = True
    bf16: bool = False

    @property
    def fingerprint(self) -> str:
        return self.name

    @property
    def runs_fk(self) -> bool:
        """True when the tracker runs forward kinematics of its own (AvatarJLM's stage 1), on a skeleton
        that :meth:`set_fk_skeleton` can replace."""
        return False

    def set_fk_skeleton(self, offsets: np.ndarray) -> None:
        """Run the tracker's own FK on these (22, 3) rest offsets from now on (the harness gives each clip's
        body-model skeleton, as the released pipeline does). Only for trackers that :attr:`runs_fk`."""
        raise NotImplementedError(f"tracker {self.name!r} runs no forward kinematics of its own")

    @abstractmethod
    def reset(self) -> None:
        """Forget the stream (start of a new sequence)."""

    @abstractmethod
    def act(self, observation: np.ndarray) -> np.ndarray:
        """One streamed frame: (54,) observation -> (132,) float32 pose of that frame."""

    def prime(self, history: np.ndarray) -> None:
        """Feed past frames (k, 54) into the stream without asking for their poses (resuming a stream,
        benchmarks). The next ``act`` then returns what it would after ``act`` on each of them."""
        for frame in check_signals(history):
            self.act(frame)

    def predict(self, signals: np.ndarray) -> np.ndarray:
        """A whole sequence: (T, 54) -> (T, 132) float32, the same numbers as ``reset()`` then ``act()`` on
        every frame. Subclasses batch this; the default streams (and leaves the stream reset)."""
        s = check_signals(signals)
        self.reset()
        out = np.stack([self.act(frame) for frame in s])
        self.reset()
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, window={self.window}, causal={self.causal})"


# ----------------------------------------------------------------------------------------- registrations


@dataclass(frozen=True)
class TrackerRegistration(ABC):
    """One tracker as the catalogue knows it.

    Attributes:
        name: the registry name (``"jlm"``).
        configs: named configurations, the first the default (empty: none).
        summary: one line for listings.
        demo_rank: the row of ``jlm-env demo`` it takes (lowest first); None: not in the demo.
        supports_bf16: ``build`` takes ``bf16=True``.
    """

    name: str
    configs: tuple[str, ...] = ()
    summary: str = ""
    demo_rank: int | None = None
    supports_bf16: bool = False

    def spec(self, config: str = "") -> str:
        """The canonical spec of a configuration (``"jlm:small"``; the name alone without configs)."""
        config = self.check_config(config)
        return f"{self.name}:{config}" if config else self.name

    def check_config(self, config: str) -> str:
        """``config`` or the default one, checked."""
        if not config:
            return self.configs[0] if self.configs else ""
        if config not in self.configs:
            have = f"configurations {list(self.configs)}" if self.configs else "no named configurations"
            raise ValueError(f"unknown tracker {self.name + ':' + config!r}: {self.name!r} has {have}")
        return config

    def specs(self) -> list[str]:
        """Every spec this registration accepts (``jlm``, ``jlm:paper``, ``jlm:small``)."""
        return [self.name] + [f"{self.name}:{c}" for c in self.configs]

    @abstractmethod
    def build(
        self, config: str = "", weights: str | Path | None = None, device: str = "cpu", **kwargs: Any
    ) -> Tracker:
        """A ready tracker of configuration ``config`` (default when empty)."""


@dataclass(frozen=True)
class FixedTracker(TrackerRegistration):
    """A registration around a :class:`Tracker` class or factory (unlearned trackers, simple plugins).

    The factory is called with ``**kwargs``, plus ``weights=`` when given (it must accept it) and
    ``device=`` when its signature takes it."""

    factory: Callable[..., Tracker] | None = None

    def build(
        self, config: str = "", weights: str | Path | None = None, device: str = "cpu", **kwargs: Any
    ) -> Tracker:
        self.check_config(config)
        if not callable(self.factory):
            raise TypeError(f"tracker {self.name!r}: {self.factory!r} is not a Tracker class or factory")
        try:
            params = inspect.signature(self.factory).parameters
        except (TypeError, ValueError):
            params = {}
        takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
        extra: dict[str, Any] = {}
        if weights is not None:
            if "weights" not in params and not takes_any:
                raise ValueError(f"tracker {self.name!r} takes no weights (got weights={str(weights)!r})")
            extra["weights"] = str(weights)
        if "device" in params:
            extra["device"] = device
        tracker = self.factory(**extra, **kwargs)
        if not isinstance(tracker, Tracker):
            raise TypeError(
                f"tracker {self.name!r} built a {type(tracker).__name__}, not a jlm_env.trackers.Tracker"
            )
        return tracker


# ----------------------------------------------------------------------------------------- the catalogue


def import_object(ref: str) -> Any:
    """``package.module:Name`` -> the object, with a clear error."""
    module_name, sep, attr = ref.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"expected 'package.module:Name', got {ref!r}")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        raise ValueError(f"tracker {ref!r}: cannot import module {module_name!r} ({err})") from err
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"tracker {ref!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def _as_registration(name: str, obj: Any) -> TrackerRegistration:
    """A registration, or a Tracker class/factory wrapped in one."""
    if isinstance(obj, TrackerRegistration):
        return obj
    if not callable(obj):
        raise TypeError(f"tracker {name!r}: {obj!r} is not a TrackerRegistration, Tracker class or factory")
    return FixedTracker(name=name, factory=obj)


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def registered_names() -> list[str]:
    """Names of the registered trackers, in declaration order (no module is imported)."""
    return list(_entry_points())


def registrations() -> list[TrackerRegistration]:
    """Every registered tracker (imports their modules)."""
    return [find_registration(name) for name in registered_names()]


def find_registration(name: str) -> TrackerRegistration:
    """The registration of an entry-point name or of ``package.module:NAME``."""
    eps = _entry_points()
    if name in eps:
        try:
            obj = eps[name].load()
        except Exception as err:  # noqa: BLE001 - a broken plugin must name itself
            raise ValueError(f"tracker plugin {name!r} ({eps[name].value}) failed to load: {err}") from err
        return _as_registration(name, obj)
    if ":" in name:  # known by its import path, so that a weight file's spec finds it again
        registration = _as_registration(name, import_object(name))
        return registration if registration.name == name else replace(registration, name=name)
    raise ValueError(
        f"unknown tracker {name!r}; available: {available_trackers()} "
        f"(or an entry point of group {ENTRY_POINT_GROUP!r}, or 'package.module:NAME')"
    )


def parse_spec(spec: str) -> tuple[TrackerRegistration, str]:
    """``NAME[:CONFIG]`` or ``package.module:NAME[:CONFIG]`` -> (registration, configuration name)."""
    name, _, config = spec.partition(":")
    if name in _entry_points():
        return find_registration(name), config
    if ":" in spec:  # package.module:NAME[:CONFIG]
        attr, _, config = config.partition(":")
        return find_registration(f"{name}:{attr}"), config
    return find_registration(spec), ""


def available_trackers() -> list[str]:
    """Every spec ``make_tracker`` accepts by name: the registered names, and their configurations for the
    registrations that load (a plugin that fails to load is listed by name only)."""
    out: list[str] = []
    for name in registered_names():
        try:
            out += find_registration(name).specs()
        except (ValueError, TypeError):
            out.append(name)
    return out


def make_tracker(
    spec: str, weights: str | Path | None = None, device: str = "cpu", bf16: bool = False, **kwargs: Any
) -> Tracker:
    """A ready tracker for ``spec`` (see the module docstring). ``bf16`` applies to the trackers that support
    it and is ignored by the others (their ``tracker.bf16`` stays False); ``kwargs`` go to the tracker
    (``batch_size=``, ``offline=True`` for agrol-mlp's offline windows, ...)."""
    registration, config = parse_spec(spec)
    if bf16 and registration.supports_bf16:
        kwargs["bf16"] = True
    return registration.build(config, weights=weights, device=device, **kwargs)


def demo_trackers() -> list[str]:
    """The specs ``jlm-env demo`` evaluates: registrations with a ``demo_rank``, in its order."""
    ranked = [(r.demo_rank, r.name) for r in registrations() if r.demo_rank is not None]
    return [name for _, name in sorted(ranked)]
