"""What a training run depends on (:class:`TrainConfig`), importable without torch so that ``jlm-env``'s
parser is built fast; the loop is :mod:`policies.train`."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

#: Tensor dtypes a weight file can be exported with (``policies.registration.export_weights``,
#: ``--export-dtype``, ``train-export``); here, torch-free, so that the parsers need no torch.
EXPORT_DTYPES: tuple[str, ...] = ("float16", "bfloat16", "float32")


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in checkpoints and weight files)."""

    tracker: str = "jlm"  # a learned tracker's registered name (jlm, avatarposer, agrol-mlp, a plugin)
    config: str = ""  # its named configuration ("" = its default; jlm: small | paper)
    protocol: str = "cmu-sample"
    out: str = "runs/train"
    steps: int = 1000
    batch_size: int = 32
    lr: float = 1e-4
    lr_decay_at: float = 0.6  # fraction of the steps after which the LR is multiplied by lr_gamma
    lr_gamma: float = 0.1
    window: int = 0  # 0 = the model's own window
    dropout: float = -1.0  # < 0 = the model's own; only for models whose configuration has a dropout
    model_options: str = ""  # other model-config fields, "token_dim=32,ff_dim=64" (stored in the weights)
    seed: int = 0
    bf16: bool = False
    grad_clip: float = 0.0  # 0 = off (the released configs do not clip)
    mirror_probability: float = 0.5
    max_yaw_degrees: float = 180.0
    body_scale_range: float = 0.0  # body-size augmentation: factor in [1 - r, 1 + r] (0 = off)
    speed_range: float = 0.0  # playback-speed augmentation: factor in [1 - r, 1 + r] (0 = off)
    masked_training: bool = False  # AvatarJLM's random token masking (models that take a token_mask)
    val_every: int = 500  # 0 = only at the end
    val_clips: int = 6  # test clips used for interval validation (0 = all)
    val_frames: int = 300  # first frames of each of them (0 = all)
    log_every: int = 10
    checkpoint_every: int = 250
    workers: int = 0
    threads: int = 0  # torch intra-op threads (0 = leave torch's default)
    device: str = "auto"
    max_minutes: float = 0.0  # wall-clock budget for the optimisation steps (0 = none)
    stop_after: int = 0  # checkpoint and stop at this step without finishing (tests a kill / resume)
    test_eval: bool = False  # at the end, evaluate the best weights on the whole test split
    test_frames: int = 0  # frames per clip of that final evaluation (0 = all)
    offline_eval: bool = False  # evaluate with non-causal full windows (AGRoL's protocol; agrol-mlp only)

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError(
                f"steps, batch_size and lr must be positive (got {self.steps}, {self.batch_size}, {self.lr})"
            )
        if not 0.0 < self.lr_decay_at <= 1.0:
            raise ValueError(f"lr_decay_at must be in (0, 1], got {self.lr_decay_at}")
        if self.dropout >= 1.0:
            raise ValueError(f"dropout must be < 1 (or < 0 for the model's own), got {self.dropout}")
        if self.log_every < 1 or self.checkpoint_every < 1:
            raise ValueError("log_every and checkpoint_every must be >= 1")

    @property
    def spec(self) -> str:
        """The tracker spec (``jlm:small``; the name alone when no configuration is given)."""
        return f"{self.tracker}:{self.config}" if self.config else self.tracker


def parse_model_options(text: str, config_class: type) -> dict[str, Any]:
    """``"token_dim=32,ff_dim=64"`` -> ``{"token_dim": 32, "ff_dim": 64}``, each value converted to the type
    of that field of ``config_class`` (a dataclass); an unknown field or a bad value is a clear error."""
    types = {f.name: type(f.default) for f in fields(config_class)}
    out: dict[str, Any] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in types:
            raise ValueError(
                f"--model-options: expected FIELD=VALUE with FIELD one of {sorted(types)}, got {item!r}"
            )
        kind = types[key]
        try:
            if kind is bool:
                if value.strip().lower() not in ("true", "false", "1", "0"):
                    raise ValueError(value)
                out[key] = value.strip().lower() in ("true", "1")
            else:
                out[key] = kind(value.strip())
        except ValueError:
            raise ValueError(f"--model-options: {key} takes a {kind.__name__}, got {value!r}") from None
    return out


def model_overrides(cfg: TrainConfig, config_class: type) -> dict[str, Any]:
    """The model-config fields a run replaces (``--model-options``, window, dropout), checked against the
    model's configuration dataclass."""
    out = parse_model_options(cfg.model_options, config_class)
    if cfg.window:
        out["window"] = cfg.window
    if cfg.dropout >= 0:
        if "dropout" not in {f.name for f in fields(config_class)}:
            raise ValueError(f"--dropout: {cfg.tracker} has no dropout layers")
        out["dropout"] = cfg.dropout
    return out
