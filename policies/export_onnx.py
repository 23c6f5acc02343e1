"""Streaming trackers as ONNX graphs, their per-frame cache as explicit state (docs/live.md, "ONNX").

One graph is one streamed frame: ``observation`` (1, 54) [docs/conventions.md section 3], ``state``
(W, ...) and ``count`` (1,) int64 in; ``pose`` (1, 132) [section 4], the new ``state`` and ``count`` out.
``state`` holds what the PyTorch tracker caches per frame, newest frame last: AvatarJLM's 45 frame tokens
after the first spatial layer (W = 21 for ``jlm:small``), AvatarPoser's embedded frames (W = 41).
``count`` is how many of the W slots hold frames (it grows to W and stays): the empty slots are hidden
from the temporal attention by a -1e9 logit bias and take no temporal embedding, so the first frames of a
stream give exactly the PyTorch tracker's growing windows. An engine keeps ``state``/``count`` between
frames and starts a stream from zeros (``count`` 0); the shapes never change, so they can be allocated once.

AvatarJLM configurations with ``temporal_band`` k (causal banded attention) cache more and run less: ``state``
(num_blocks, k - 1, 2, 44, D) holds each temporal layer's keys and values of the last k - 1 frames (the
PyTorch tracker's cache), ``count`` how many of those k - 1 slots are filled, and a frame runs every layer
once, for itself (:class:`BandedJLMStep`).

:func:`export_onnx` writes the graph, and beside it the frame graph (:class:`FrameStep`): a frame's slot of
``state`` without the encoder, for frames whose pose is not needed. :class:`policies.onnx_tracker.OnnxTracker`
runs them with onnxruntime behind the ``Tracker`` interface.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torch import nn

from jlm_env.signals import SIGNAL_DIM
from jlm_env.trackers import Tracker
from policies.avatarposer import AvatarPoser
from policies.jlm import NUM_TOKENS, OUTSIDE_BAND, AvatarJLM
from policies.layers import encoder_layer_forward

#: Logit bias of an empty window slot: the -1e9 that hides a banded model's keys (and its padding), whose
#: exp is exactly 0 in float32.
HIDDEN = OUTSIDE_BAND
INPUTS = ("observation", "state", "count")
OUTPUTS = ("pose", "next_state", "next_count")


class StreamStep(nn.Module):
    """One streamed frame of a windowed tracker with its cache as state (module docstring). Subclasses say
    what is cached per frame (:meth:`frame_state`) and how a window of it becomes a pose (:meth:`pose`)."""

    #: A frame's slot of ``state`` depends on that frame alone (so :class:`FrameStep` exists).
    frame_graph = True

    def __init__(self, window: int, state_shape: tuple[int, ...]) -> None:
        super().__init__()
        self.window, self.state_shape = int(window), (int(window),) + tuple(state_shape)

    def frame_state(self, observation: torch.Tensor) -> torch.Tensor:
        """(1, 54) -> (1, ...) what the window caches of this frame."""
        raise NotImplementedError

    def pose(self, state: torch.Tensor, key_bias: torch.Tensor, age: torch.Tensor) -> torch.Tensor:
        """(W, ...) cached window, (1, 1, 1, W) attention bias (0 or HIDDEN), (W,) frame index in the window
        (0 = oldest filled slot) -> (1, 132) pose of the newest frame."""
        raise NotImplementedError

    def forward(
        self, observation: torch.Tensor, state: torch.Tensor, count: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        state = torch.cat([state[1:], self.frame_state(observation)], dim=0)
        count = torch.clamp(count + 1, max=self.window)
        slots = torch.arange(self.window, device=state.device)
        first = self.window - count  # the oldest filled slot
        key_bias = torch.where(slots >= first, 0.0, HIDDEN).to(state.dtype).reshape(1, 1, 1, -1)
        return self.pose(state, key_bias, (slots - first).clamp(min=0)), state, count

    def initial_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.zeros(self.state_shape), torch.zeros(1, dtype=torch.int64)


class JLMStep(StreamStep):
    """AvatarJLM (``temporal_after_first_spatial`` configurations such as ``small``, whose cache is the
    tokens after the first spatial layer, as :class:`policies.jlm.JLMTracker` keeps them)."""

    def __init__(self, model: AvatarJLM, window: int) -> None:
        if not model.config.temporal_after_first_spatial:
            raise ValueError(
                "ONNX export of AvatarJLM needs a configuration whose per-frame cache ends after the first "
                "spatial layer (temporal_after_first_spatial, e.g. jlm:small); jlm:paper re-runs every layer"
            )
        super().__init__(window, (NUM_TOKENS, model.config.token_dim))
        self.model = model

    def frame_state(self, observation: torch.Tensor) -> torch.Tensor:
        return self.model.frame_tokens(observation[None])[0][0]

    def pose(self, state: torch.Tensor, key_bias: torch.Tensor, age: torch.Tensor) -> torch.Tensor:
        m, enc = self.model, self.model.motion_net.transformer
        x = state[None] + m.motion_net.temp_embed[0, age][None]  # (1, W, 45, D)
        ref = x[:, :, -1]
        blocks = m.config.num_blocks
        for i in range(blocks):
            if i > 0:
                x = enc.spatial(i, x, ref)
            x = enc.temporal(i, x, ref, last_only=i == blocks - 1, key_bias=key_bias)
        return m.regress(x)[:, -1]


class BandedJLMStep(nn.Module):
    """AvatarJLM with ``temporal_band`` k: ``state`` (num_blocks, k - 1, 2, 44, D), each temporal layer's keys
    and values of the last k - 1 frames (newest last; ``AlternatingEncoder.temporal_cached``), ``count``
    the filled slots (up to k - 1; the empty ones are hidden). The new frame goes through every layer once,
    attending to its filled slots: ``AvatarJLM.encode_banded`` with a padded past, as ``JLMTracker``'s
    compiled step runs it. No frame graph: a frame's slots need the frames before it. ``window`` is the
    receptive field (what ``prime`` needs)."""

    frame_graph = False

    def __init__(self, model: AvatarJLM, window: int) -> None:
        super().__init__()
        c = model.config
        self.model, self.window, self.slots = model, int(window), c.temporal_band - 1
        self.state_shape = (c.num_blocks, self.slots, 2, NUM_TOKENS - 1, c.token_dim)

    def forward(
        self, observation: torch.Tensor, state: torch.Tensor, count: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        m = self.model
        x, cache = m.encode_banded(m.frame_tokens(observation[None])[0], state.unbind(0), filled=count)
        levels = [kv[1:] for kv in cache]  # the oldest slot leaves, the new frame's keys and values come in
        return m.regress(x)[:, -1], torch.stack(levels), torch.clamp(count + 1, max=self.slots)

    def initial_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.zeros(self.state_shape), torch.zeros(1, dtype=torch.int64)


class AvatarPoserStep(StreamStep):
    """AvatarPoser: the cache is each frame's input embedding; every encoder layer runs on the window."""

    def __init__(self, model: AvatarPoser, window: int) -> None:
        super().__init__(window, (model.config.embed_dim,))
        self.model = model

    def frame_state(self, observation: torch.Tensor) -> torch.Tensor:
        return self.model.linear_embedding(observation)

    def pose(self, state: torch.Tensor, key_bias: torch.Tensor, age: torch.Tensor) -> torch.Tensor:
        layers = self.model.transformer_encoder.layers
        h = state[None]
        for layer in layers[:-1]:
            h = encoder_layer_forward(layer, h, key_bias=key_bias)
        h = encoder_layer_forward(layers[-1], h, last_only=True, key_bias=key_bias)[:, 0]
        return torch.cat([self.model.stabilizer(h), self.model.joint_rotation_decoder(h)], dim=-1)


def stream_step(tracker: Tracker) -> StreamStep | BandedJLMStep:
    """The streaming step of a built tracker, in eval mode: :class:`BandedJLMStep` for a banded jlm (the
    shipped one), else the :class:`StreamStep` of a windowed ``jlm:small`` or ``avatarposer``."""
    model = getattr(tracker, "model", None)
    if getattr(tracker, "offline", False) or getattr(tracker, "start", "grow") != "grow":
        raise ValueError(f"tracker {tracker.name!r}: only causal, growing-window trackers export")
    if isinstance(model, AvatarJLM) and model.config.temporal_band > 0:
        if model.config.temporal_band < 2:
            raise ValueError(f"tracker {tracker.name!r}: a band of 1 frame has no state to export")
        return BandedJLMStep(model, tracker.window).eval()
    if isinstance(model, AvatarJLM):
        return JLMStep(model, tracker.window).eval()
    if isinstance(model, AvatarPoser):
        return AvatarPoserStep(model, tracker.window).eval()
    raise ValueError(
        f"tracker {tracker.name!r}: no ONNX streaming step for {type(model).__name__} (jlm, avatarposer)"
    )


class FrameStep(nn.Module):
    """The per-frame half of a :class:`StreamStep`: ``observation`` (1, 54) -> ``frame_state`` (1, ...), the
    slot a frame adds to ``state``. Pushing a frame this way (shift ``state`` by one, append it, ``count``
    + 1 up to W) skips the window's encoder: what a client does with frames it needs no pose of (a gap to
    fill in, catching up)."""

    def __init__(self, step: StreamStep) -> None:
        super().__init__()
        self.step = step

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.step.frame_state(observation)


def frame_graph_path(path: str | Path) -> Path:
    """Where :func:`export_onnx` puts the frame graph beside the step graph ``path``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.frame{path.suffix}")


def _onnx(module: nn.Module, example: tuple, inputs: list[str], outputs: list[str], opset: int) -> Any:
    with torch.no_grad():
        program = torch.onnx.export(
            module, example, input_names=inputs, output_names=outputs, opset_version=opset, dynamo=True
        )
    program.optimize()
    return program.model_proto


def export_onnx(tracker: Tracker, path: str | Path, opset: int = 18) -> Path:
    """Write ``tracker``'s streaming step to ``path`` (fixed shapes; metadata: tracker, window, state
    shape, the I/O names) and, where a frame's slot depends on that frame alone, its :class:`FrameStep`
    beside it (:func:`frame_graph_path`)."""
    import onnx

    step = stream_step(tracker)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    observation = torch.zeros(1, SIGNAL_DIM)
    proto = _onnx(step, (observation, *step.initial_state()), list(INPUTS), list(OUTPUTS), opset)
    meta = {
        "tracker": tracker.name,
        "fingerprint": tracker.fingerprint,
        "window": str(step.window),
        "state_shape": json.dumps(list(step.state_shape)),
        "inputs": ",".join(INPUTS),
        "outputs": ",".join(OUTPUTS),
        "frame_graph": frame_graph_path(path).name if step.frame_graph else "",
        "doc": "one streamed frame: observation (1, 54) -> pose (1, 132); feed next_state/next_count back; "
        "start from zeros (docs/live.md)",
    }
    onnx.helper.set_model_props(proto, meta)
    onnx.save(proto, str(path))
    if step.frame_graph:
        frame = _onnx(FrameStep(step).eval(), (observation,), ["observation"], ["frame_state"], opset)
        onnx.helper.set_model_props(frame, dict(meta, doc="one frame's slot of state, without its pose"))
        onnx.save(frame, str(frame_graph_path(path)))
    else:  # no stale frame graph of an earlier export beside this one
        frame_graph_path(path).unlink(missing_ok=True)
    return path
