"""A streaming tracker exported by :mod:`policies.export_onnx`, run by onnxruntime behind the ``Tracker``
interface (torch-free): ``make_tracker("policies.onnx_tracker:OnnxTracker", weights="jlm.onnx")``, or
``jlm-env serve --tracker policies.onnx_tracker:OnnxTracker --weights jlm.onnx``."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np

from jlm_env.trackers import Tracker, check_observation, check_signals


class OnnxTracker(Tracker):
    """``act`` runs the graph once per frame, keeping its ``state``/``count`` outputs for the next frame;
    ``prime`` pushes frames through the frame graph beside it; ``predict`` streams (the graph is one frame).
    ``threads``: onnxruntime intra-op threads."""

    causal = True

    def __init__(self, weights: str | Path, threads: int = 1) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(weights), options, providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        self.window = int(meta["window"])
        self.state_shape = tuple(json.loads(meta["state_shape"]))
        self.name = f"onnx:{meta.get('tracker', Path(weights).stem)}"
        # the frame graph beside the step graph, when the metadata names one and it is there
        frame = Path(weights).with_name(meta["frame_graph"]) if meta.get("frame_graph") else None
        self.frame_session = (
            ort.InferenceSession(str(frame), options, providers=["CPUExecutionProvider"])
            if frame is not None and frame.is_file()
            else None
        )
        self._fingerprint = f"onnx:{meta.get('fingerprint', self.name)}"
        self.reset()

    @property
    def fingerprint(self) -> str:
        return self._fingerprint

    def __deepcopy__(self, memo: dict) -> OnnxTracker:
        """A new stream sharing the onnxruntime session (its ``run`` is thread-safe; the state is ours)."""
        new = copy.copy(self)
        new.reset()
        return new

    def reset(self) -> None:
        self._state = np.zeros(self.state_shape, dtype=np.float32)
        self._count = np.zeros(1, dtype=np.int64)

    def prime(self, history: np.ndarray) -> None:
        """Push frames without their poses: the frame graph and a shift of ``state`` (a full step per frame
        when the frame graph is missing)."""
        if self.frame_session is None:
            return super().prime(history)
        for frame in check_signals(history)[-self.window :]:
            (slot,) = self.frame_session.run(None, {"observation": frame[None]})
            self._state = np.concatenate([self._state[1:], slot.astype(np.float32)])
            self._count = np.minimum(self._count + 1, self.window)

    def act(self, observation: np.ndarray) -> np.ndarray:
        obs = check_observation(observation)[None]
        pose, self._state, self._count = self.session.run(
            None, {"observation": obs, "state": self._state, "count": self._count}
        )
        return pose[0]
