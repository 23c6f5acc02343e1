"""A learned tracker's registration, and its weight files.

A learned tracker is one module that ends with one :class:`LearnedTracker`: its model class, named
configurations, training loss, streaming tracker class and shipped weights file. Training, evaluation,
benchmarks and the CLI read everything from it (through :func:`jlm_env.trackers.make_tracker` or
:func:`learned`); nothing else names a tracker.

Models (``nn.Module``) take the raw sparse signal ``x: (B, W, 54)`` (docs/conventions.md section 3) and
return a dict with ``"pose"``: (B, W, 132) for ``output_frames = "all"`` models, (B, 132) for ``"last"``
models (section 4 for the layout); jlm adds its stage-1 outputs. Each model class has ``config_class`` (a
dataclass) and is built as ``Model(config)``.

Weight files are ``torch.save({"config": asdict(cfg), "state_dict": sd, "tracker": spec, ...})``
(:func:`save_weights`); a registration may also read other checkpoint layouts (AvatarJLM's released
``{"params": state_dict}``) through its ``foreign_checkpoint`` hook.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from jlm_env.io_utils import atomic_write
from jlm_env.trackers import Tracker, TrackerRegistration, parse_spec, registrations
from policies.base import ModelTracker
from policies.train_config import EXPORT_DTYPES

#: Where shipped weight files live.
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

LossFn = Callable[..., tuple[torch.Tensor, dict[str, torch.Tensor]]]
#: ``foreign_checkpoint(ckpt) -> (configuration name, state_dict)`` or None when the layout is not its own.
ForeignReader = Callable[[dict[str, Any]], "tuple[str, dict[str, torch.Tensor]] | None"]


@dataclass(frozen=True)
class LearnedTracker(TrackerRegistration):
    """The registration of a trainable tracker.

    Attributes:
        model: the ``nn.Module`` class (with ``config_class``).
        config_presets: configuration name -> its configuration (a dataclass of ``model.config_class``),
            the first the default; empty: one configuration, ``model.config_class()``.
        loss: ``loss(outputs, targets) -> (loss, terms)`` of :mod:`policies.losses`.
        tracker: the streaming tracker class around a model (:class:`ModelTracker` or a subclass).
        weights_files: configuration -> shipped file name under :data:`WEIGHTS_DIR`; other configurations
            use ``NAME-CONFIG.pt`` (``NAME.pt`` without configurations).
        foreign_checkpoint: reads checkpoints of another layout (see :data:`ForeignReader`).
    """

    model: type[nn.Module] | None = None
    config_presets: Mapping[str, Any] = field(default_factory=dict)
    loss: LossFn | None = None
    tracker: type[ModelTracker] = ModelTracker
    weights_files: Mapping[str, str] = field(default_factory=dict)
    foreign_checkpoint: ForeignReader | None = None
    supports_bf16: bool = True

    def __post_init__(self) -> None:
        if self.model is None or self.loss is None:
            raise TypeError(f"LearnedTracker {self.name!r} needs a model class and a loss")
        if not self.configs and self.config_presets:
            object.__setattr__(self, "configs", tuple(self.config_presets))

    # ------------------------------------------------------------------------------------ models

    def model_config(self, config: str = "", **overrides: Any) -> Any:
        """The dataclass configuration ``config`` (default when empty), with fields replaced."""
        config = self.check_config(config)
        base = self.config_presets[config] if config else self.model.config_class()
        known = {f.name for f in fields(base)}
        unknown = set(overrides) - known
        if unknown:
            raise ValueError(
                f"{self.spec(config)}: unknown config fields {sorted(unknown)}; known: {sorted(known)}"
            )
        return replace(base, **overrides)

    def build_model(self, config: str = "", **overrides: Any) -> nn.Module:
        """A freshly initialised model (training, benchmarks)."""
        return self.model(self.model_config(config, **overrides))

    def tracker_for(
        self, model: nn.Module, spec: str, weights_digest: str = "", **kwargs: Any
    ) -> ModelTracker:
        """The streaming tracker around ``model`` (the model's own window unless given: its
        ``context_frames`` where it has one, else its configuration's ``window``); ``weights_digest`` names
        the weight file it came from (:func:`file_digest`) in the tracker's fingerprint."""
        kwargs.setdefault("window", getattr(model, "context_frames", model.config.window))
        kwargs.setdefault("start", getattr(model, "window_start", "grow"))
        tracker = self.tracker(model, name=spec, **kwargs)
        tracker.weights_digest = weights_digest
        return tracker

    # ------------------------------------------------------------------------------------ weights

    def default_weights(self, config: str = "") -> Path:
        """Where the shipped weights of a configuration live (the file may not exist)."""
        config = self.check_config(config)
        default = f"{self.name}-{config}.pt" if config else f"{self.name}.pt"
        return WEIGHTS_DIR / self.weights_files.get(config, default)

    def build(
        self, config: str = "", weights: str | Path | None = None, device: str = "cpu", **kwargs: Any
    ) -> Tracker:
        spec = self.spec(config)
        path = Path(weights) if weights is not None else self.default_weights(config)
        if not path.is_file():
            how = (
                f"pass --weights PATH, or train them with `jlm-env train --tracker {spec}` "
                f"(the trainer writes {self.default_weights(config)} with --export)"
            )
            raise FileNotFoundError(f"no weights for tracker {spec!r} at {path}: {how}")
        model, stored = self.read_weights(path, device=device)
        if config and stored not in (spec, self.name):
            raise ValueError(f"{path} holds weights of tracker {stored!r}, not {spec!r}")
        return self.tracker_for(model, spec if config else stored, file_digest(path), **kwargs)

    def read_weights(self, path: str | Path, device: str | torch.device = "cpu") -> tuple[nn.Module, str]:
        """A weight file of this tracker -> (model in eval mode on ``device``, stored spec)."""
        path, ckpt = Path(path), _load_checkpoint(path, device)
        foreign = self.foreign_checkpoint(ckpt) if self.foreign_checkpoint is not None else None
        if foreign is not None:
            config, state = foreign
            model, spec = self.build_model(config), self.spec(config)
        else:
            missing = [k for k in ("config", "state_dict", "tracker") if k not in ckpt]
            if missing:
                raise ValueError(
                    f"{path}: missing key(s) {missing}; expected a file written by "
                    "policies.registration.save_weights"
                    + (" or a released checkpoint" if self.foreign_checkpoint else "")
                )
            spec, state = str(ckpt["tracker"]), ckpt["state_dict"]
            if spec != self.name and not spec.startswith(self.name + ":"):
                raise ValueError(f"{path} holds weights of tracker {spec!r}, not {self.name!r}")
            known = {f.name for f in fields(self.model.config_class)}
            unknown = set(ckpt["config"]) - known
            if unknown:
                raise ValueError(
                    f"{path}: config field(s) {sorted(unknown)} unknown to {self.model.__name__}"
                )
            model = self.model(self.model.config_class(**ckpt["config"]))
        try:
            result = model.load_state_dict(state, strict=False)
        except RuntimeError as err:  # tensor shapes that do not fit the configuration
            detail = " ".join(str(err).split())[:400]
            raise ValueError(
                f"{path}: state dict does not fit {type(model).__name__} ({spec}): {detail}"
            ) from None
        if result.missing_keys or result.unexpected_keys:
            raise ValueError(
                f"{path}: state dict does not match {type(model).__name__} ({spec}): "
                f"missing {result.missing_keys[:8]}, unexpected {result.unexpected_keys[:8]}"
            )
        return model.to(device).eval(), spec


def learned(spec: str) -> tuple[LearnedTracker, str]:
    """(registration, configuration) of a learned tracker's spec, or a clear error."""
    registration, config = parse_spec(spec)
    if not isinstance(registration, LearnedTracker):
        raise ValueError(
            f"tracker {registration.name!r} is not trainable (it has no LearnedTracker registration)"
        )
    return registration, registration.check_config(config)


def build_model(spec: str, **overrides: Any) -> nn.Module:
    """A freshly initialised model of a learned tracker's spec (``jlm:paper``), config fields replaced."""
    registration, config = learned(spec)
    return registration.build_model(config, **overrides)


def tracker_for_model(model: nn.Module, spec: str, **kwargs: Any) -> ModelTracker:
    """The registration's streaming tracker around a model of ``spec`` (benchmarks, tests, training)."""
    registration, config = learned(spec)
    return registration.tracker_for(model, registration.spec(config), **kwargs)


def _load_checkpoint(path: str | Path, device: str | torch.device) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weight file {path} does not exist")
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        raise ValueError(
            f"device {device!r}: this PyTorch ({torch.__version__}) sees no CUDA device; use --device cpu"
        )
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises many kinds here
        raise ValueError(f"{path}: not a readable PyTorch weight file ({err})") from err
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path}: expected a dict, got {type(ckpt).__name__}")
    return ckpt


def file_digest(path: str | Path) -> str:
    """First 16 hex digits of a file's SHA-256 (identifies the weights behind a result)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def save_weights(path: str | Path, model: nn.Module, tracker: str, **extra: Any) -> Path:
    """Atomically write a weight file: config, state_dict, tracker spec, extras."""
    payload = {"config": asdict(model.config), "state_dict": model.state_dict(), "tracker": tracker, **extra}
    return atomic_write(path, lambda f: torch.save(payload, f))


def load_tracker(path: str | Path, device: str | torch.device = "cpu", **kwargs: Any) -> Tracker:
    """A tracker from a weight file of any registered learned tracker (the file names its tracker; a
    checkpoint of another layout is offered to each registration's ``foreign_checkpoint``). ``kwargs`` go to
    the tracker (``bf16``, ``batch_size``, ``offline``, ...)."""
    ckpt = _load_checkpoint(path, device)
    if "tracker" in ckpt:
        registration, _ = learned(str(ckpt["tracker"]))
    else:
        readers = [r for r in registrations() if isinstance(r, LearnedTracker) and r.foreign_checkpoint]
        registration = next((r for r in readers if r.foreign_checkpoint(ckpt) is not None), None)
        if registration is None:
            raise ValueError(
                f"{path}: missing key(s) {[k for k in ('config', 'state_dict', 'tracker') if k not in ckpt]}"
                "; expected a file written by policies.registration.save_weights"
            )
    model, spec = registration.read_weights(path, device=device)
    return registration.tracker_for(model, spec, file_digest(path), **kwargs)


def export_weights(src: str | Path, dst: str | Path, dtype: str = "float16") -> Path:
    """Copy a weight file, its floating-point tensors stored as ``dtype`` (float16 halves the size of the
    shipped files; models load them into float32 parameters). Written atomically."""
    if dtype not in EXPORT_DTYPES:
        raise ValueError(f"export dtype must be one of {', '.join(EXPORT_DTYPES)}, got {dtype!r}")
    ck = torch.load(src, map_location="cpu", weights_only=True)
    if "state_dict" not in ck:
        raise ValueError(f"{src}: not a weight file of policies.registration.save_weights")
    to = getattr(torch, dtype)
    ck["state_dict"] = {k: v.to(to) if v.is_floating_point() else v for k, v in ck["state_dict"].items()}
    ck["stored_dtype"] = dtype
    return atomic_write(dst, lambda f: torch.save(ck, f))
