"""The README's example tracker runs and agrees with the built-in tpose it imitates."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from jlm_env.signals import sparse_signal
from policies.registry import make_tracker
from tests.conftest import make_synthetic_clip

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_example_tracker_matches_tpose() -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    example = next(b for b in blocks if "class StandStill" in b)
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)
    clip = make_synthetic_clip(60)
    signals = sparse_signal(clip.global_rotations, clip.joint_positions)
    ours = namespace["StandStill"]().predict(signals)
    builtin = make_tracker("tpose").predict(signals)
    assert ours.shape == builtin.shape == (59, 132)
    np.testing.assert_allclose(ours, builtin, atol=1e-5)
