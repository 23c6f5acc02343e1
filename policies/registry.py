"""Tracker names -> trackers: built-ins, plugins (entry points) and ``module:Class``.

``make_tracker(spec)`` resolves ``spec`` in this order:

1. a built-in name: ``tpose``, ``avatarposer``, ``agrol-mlp``, ``jlm``, or ``jlm:<config>`` (``jlm:paper``,
   ``jlm:small``). Learned ones load ``weights`` or, by default, the shipped file
   ``policies/weights/<spec with ':' as '-'>.pt`` (``jlm`` and ``jlm:small``: ``jlm.pt`` or ``jlm-small.pt``,
   whichever exists);
2. an entry point of group ``jlm_env.trackers`` (``[project.entry-points."jlm_env.trackers"]`` in a
   plugin's pyproject): it names a :class:`~policies.base.Tracker` subclass or a factory returning one;
3. ``package.module:Name``, the same kind of object imported directly.

Plugins and ``module:Class`` objects are called with ``**kwargs``, plus ``weights=`` when given and
``device=`` when their signature takes it.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import fields
from importlib import metadata
from pathlib import Path
from typing import Any

import torch
from torch import nn

from policies.base import ModelTracker, Tracker

ENTRY_POINT_GROUP = "jlm_env.trackers"

#: built-in learned trackers: name -> model class (``module:Class``).
MODEL_CLASSES: dict[str, str] = {
    "avatarposer": "policies.avatarposer:AvatarPoser",
    "agrol-mlp": "policies.agrol_mlp:AgrolMLP",
    "jlm": "policies.jlm:AvatarJLM",
}
#: trackers with a dedicated streaming class (per-frame caches); others use ModelTracker.
TRACKER_CLASSES: dict[str, str] = {"jlm": "policies.streaming:JLMTracker"}
BUILTIN_UNLEARNED: dict[str, str] = {"tpose": "policies.tpose:TPoseTracker"}
JLM_CONFIG_NAMES: tuple[str, ...] = ("paper", "small")

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def import_object(ref: str) -> Any:
    """``package.module:Name`` -> the object, with a clear error."""
    module_name, sep, attr = ref.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"expected 'package.module:Name', got {ref!r}")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        raise ValueError(f"tracker {ref!r}: cannot import module {module_name!r} ({err})") from err
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"tracker {ref!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def available_trackers() -> list[str]:
    """Every spec ``make_tracker`` accepts by name (built-ins, jlm configurations, installed plugins)."""
    names = list(BUILTIN_UNLEARNED) + list(MODEL_CLASSES) + [f"jlm:{c}" for c in JLM_CONFIG_NAMES]
    return names + sorted(n for n in _entry_points() if n not in names)


def _split(spec: str) -> tuple[str, str]:
    base, _, variant = spec.partition(":")
    return base, variant


def is_builtin(spec: str) -> bool:
    return _split(spec)[0] in MODEL_CLASSES or spec in BUILTIN_UNLEARNED


def model_class(name: str) -> type[nn.Module]:
    base = _split(name)[0]
    if base not in MODEL_CLASSES:
        raise ValueError(f"unknown model {name!r}; built-in models: {sorted(MODEL_CLASSES)}")
    return import_object(MODEL_CLASSES[base])


def build_model(spec: str, **overrides: Any) -> nn.Module:
    """A freshly initialised built-in model (for training and benchmarks): ``avatarposer``, ``agrol-mlp``,
    ``jlm:paper``, ``jlm:small`` (``jlm`` = ``jlm:small``). ``overrides`` replace config fields."""
    base, variant = _split(spec)
    cls = model_class(base)
    if base == "jlm":
        from policies.jlm import named_config

        cfg = named_config(variant or "small")
    elif variant:
        raise ValueError(f"tracker {base!r} has no named configurations (got {spec!r})")
    else:
        cfg = cls.config_class()
    unknown = set(overrides) - {f.name for f in fields(cfg)}
    if unknown:
        raise ValueError(f"{spec}: unknown config fields {sorted(unknown)}")
    return cls(type(cfg)(**{**vars(cfg), **overrides}))


def default_weights_path(spec: str) -> Path:
    """Where the shipped weights of a built-in learned tracker live (the file may not exist). ``jlm`` and
    ``jlm:small`` share the shipped small file: ``jlm.pt``, or ``jlm-small.pt`` when only that one exists."""
    if spec in ("jlm", "jlm:small"):
        main, small = WEIGHTS_DIR / "jlm.pt", WEIGHTS_DIR / "jlm-small.pt"
        first, second = (main, small) if spec == "jlm" else (small, main)
        return first if first.exists() or not second.exists() else second
    return WEIGHTS_DIR / f"{spec.replace(':', '-')}.pt"


def model_from_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[nn.Module, str]:
    """Load a weight file -> (model in eval mode on ``device``, tracker name).

    Accepts the project's ``{"config", "state_dict", "tracker"}`` files and the released AvatarJLM
    ``{"params": state_dict}`` checkpoint (loaded as ``jlm:paper``, strictly)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weight file {path} does not exist")
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises many kinds here
        raise ValueError(f"{path}: not a readable PyTorch weight file ({err})") from err
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path}: expected a dict, got {type(ckpt).__name__}")
    if "params" in ckpt and "state_dict" not in ckpt:
        from policies.jlm import AvatarJLM, named_config

        model, name, state = AvatarJLM(named_config("paper")), "jlm:paper", ckpt["params"]
    else:
        missing = [k for k in ("config", "state_dict", "tracker") if k not in ckpt]
        if missing:
            raise ValueError(f"{path}: missing key(s) {missing}; expected a file written by "
                             "policies.base.save_weights or a released {'params': ...} checkpoint")  # fmt: skip
        name, state = str(ckpt["tracker"]), ckpt["state_dict"]
        cls = model_class(name)
        known = {f.name for f in fields(cls.config_class)}
        unknown = set(ckpt["config"]) - known
        if unknown:
            raise ValueError(f"{path}: config field(s) {sorted(unknown)} unknown to {cls.__name__}")
        model = cls(cls.config_class(**ckpt["config"]))
    result = model.load_state_dict(state, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ValueError(f"{path}: state dict does not match {type(model).__name__} ({name}): "
                         f"missing {result.missing_keys[:8]}, unexpected {result.unexpected_keys[:8]}")  # fmt: skip
    return model.to(device).eval(), name


def tracker_for_model(model: nn.Module, name: str, **kwargs: Any) -> Tracker:
    """The right tracker class around a built-in model (window from its config unless given)."""
    base = _split(name)[0]
    cls = import_object(TRACKER_CLASSES[base]) if base in TRACKER_CLASSES else ModelTracker
    kwargs.setdefault("window", model.config.window)
    kwargs.setdefault("start", getattr(model, "window_start", "grow"))
    return cls(model, name=name, **kwargs)


def _instantiate(spec: str, obj: Any, weights: str | None, device: str, kwargs: dict[str, Any]) -> Tracker:
    if not callable(obj):
        raise TypeError(f"tracker {spec!r}: {obj!r} is not a Tracker class or factory")
    try:
        params = inspect.signature(obj).parameters
    except (TypeError, ValueError):
        params = {}
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    extra: dict[str, Any] = {}
    if weights is not None:
        if "weights" not in params and not var_kw:
            raise TypeError(f"tracker {spec!r} takes no weights (got weights={weights!r})")
        extra["weights"] = weights
    if "device" in params:
        extra["device"] = device
    tracker = obj(**extra, **kwargs)
    if not isinstance(tracker, Tracker):
        raise TypeError(f"tracker {spec!r} built a {type(tracker).__name__}, not a policies.base.Tracker")
    return tracker


def make_tracker(spec: str, weights: str | Path | None = None, device: str = "cpu", **kwargs: Any) -> Tracker:
    """A ready tracker for ``spec`` (see the module docstring). ``kwargs`` go to the tracker
    (``bf16=True``, ``batch_size=``, ``offline=True`` for agrol-mlp's 196-frame offline mode, ...)."""
    if spec in BUILTIN_UNLEARNED:
        if weights is not None:
            raise ValueError(f"tracker {spec!r} has no weights (got {weights})")
        return import_object(BUILTIN_UNLEARNED[spec])(**kwargs)
    base, variant = _split(spec)
    if base in MODEL_CLASSES:
        if variant and (base != "jlm" or variant not in JLM_CONFIG_NAMES):
            raise ValueError(f"unknown tracker {spec!r}; available: {available_trackers()}")
        path = Path(weights) if weights is not None else default_weights_path(spec)
        if not path.is_file():
            how = (f"pass --weights PATH, or train them with `jlm-env train --tracker {spec}` "
                   f"(the trainer writes {default_weights_path(spec)})")  # fmt: skip
            raise FileNotFoundError(f"no weights for tracker {spec!r} at {path}: {how}")
        model, stored = model_from_checkpoint(path, device=device)
        if _split(stored)[0] != base or (variant and _split(stored)[1] and stored != spec):
            raise ValueError(f"{path} holds weights of tracker {stored!r}, not {spec!r}")
        return tracker_for_model(model, spec if variant else stored, **kwargs)
    eps = _entry_points()
    if spec in eps:
        try:
            obj = eps[spec].load()
        except Exception as err:  # noqa: BLE001 - a broken plugin must name itself
            raise ValueError(f"tracker plugin {spec!r} ({eps[spec].value}) failed to load: {err}") from err
        return _instantiate(spec, obj, None if weights is None else str(weights), device, kwargs)
    if ":" in spec:
        return _instantiate(spec, import_object(spec), None if weights is None else str(weights), device, kwargs)
    raise ValueError(f"unknown tracker {spec!r}; available: {available_trackers()} "
                     "(or an entry point of group 'jlm_env.trackers', or 'package.module:Class')")  # fmt: skip
