"""The T-pose floor and the two released baselines (AvatarPoser, AGRoL-MLP) as trackers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from jlm_env.pose import pose_to_rotations
from jlm_env.rotations import Y_UP_TO_Z_UP, matrix_to_rot6d, rot_x, rot_z
from jlm_env.signals import sparse_signal
from policies.agrol_mlp import AgrolMLP, AgrolMLPConfig
from policies.avatarposer import AvatarPoser, AvatarPoserConfig
from policies.base import ModelTracker
from policies.registration import build_model, tracker_for_model
from policies.tpose import TPoseTracker, heading
from tests.conftest import make_synthetic_clip

torch.set_num_threads(1)


def signals(num_frames: int, seed: int = 0) -> np.ndarray:
    clip = make_synthetic_clip(num_frames + 1, seed=seed)
    return sparse_signal(clip.global_rotations, clip.joint_positions)


# ------------------------------------------------------------------------------------------- tpose


def test_tpose_faces_the_head_heading() -> None:
    yaw = np.deg2rad(np.array([0.0, 30.0, -100.0, 170.0]))
    pitch = np.array([0.0, 40.0, -60.0, 10.0])  # looking up/down must not change the heading
    pairs = zip(yaw, pitch, strict=True)
    heads = np.stack([rot_z(np.rad2deg(y)) @ Y_UP_TO_Z_UP @ rot_x(p) for y, p in pairs])
    s = np.zeros((4, 54), dtype=np.float32)
    s[:, 0:6] = matrix_to_rot6d(heads)
    poses = TPoseTracker().predict(s)
    local = pose_to_rotations(poses)
    for k in range(4):
        assert np.allclose(local[k, 0], rot_z(np.rad2deg(yaw[k])) @ Y_UP_TO_Z_UP, atol=1e-5)
        assert np.allclose(local[k, 1:], np.eye(3), atol=1e-6)
    assert np.allclose(np.cos(heading(heads) - yaw), 1.0, atol=1e-9)
    straight_down = rot_z(50.0) @ Y_UP_TO_Z_UP @ rot_x(90.0)  # forward axis vertical: the left axis decides
    assert np.isclose(np.cos(heading(straight_down[None])[0] - np.deg2rad(50.0)), 1.0, atol=1e-9)


def test_tpose_act_equals_predict_and_checks_input() -> None:
    s = signals(10)
    tracker = TPoseTracker()
    assert np.allclose(np.stack([tracker.act(f) for f in s]), tracker.predict(s), atol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        tracker.act(np.zeros(53))
    bad = s.copy()
    bad[7, 3] = np.nan
    with pytest.raises(ValueError, match="frame 7"):
        tracker.predict(bad)


# ------------------------------------------------------------------------------------- avatarposer


def test_avatarposer_as_released() -> None:
    model = AvatarPoser(AvatarPoserConfig())
    n = sum(p.numel() for p in model.parameters())
    assert 4.0e6 < n < 4.2e6, n
    prefixes = {k.split(".")[0] for k in model.state_dict()}
    assert prefixes == {"linear_embedding", "transformer_encoder", "stabilizer", "joint_rotation_decoder"}
    assert "transformer_encoder.layers.2.linear1.weight" in model.state_dict()
    assert (
        "stabilizer.2.weight" in model.state_dict() and "joint_rotation_decoder.2.bias" in model.state_dict()
    )
    assert model.transformer_encoder.layers[0].linear1.out_features == 2048
    x = torch.from_numpy(np.stack([signals(12, 1), signals(12, 2)]))
    out = model(x)
    assert out["pose"].shape == (2, 132) and model.output_frames == "last"
    out["pose"].abs().mean().backward()
    assert all(p.grad is not None for p in model.parameters())


def test_avatarposer_last_position_path_equals_the_stock_encoder() -> None:
    """In eval mode the last layer computes the last frame only; the numbers are the stock encoder's."""
    torch.manual_seed(0)
    model = AvatarPoser(AvatarPoserConfig(embed_dim=32, nhead=4, ff_dim=64, head_hidden=16)).eval()
    x = torch.from_numpy(np.stack([signals(41, 1), signals(41, 2)]))
    with torch.no_grad():
        h = model.transformer_encoder(model.linear_embedding(x))[:, -1]
        stock = torch.cat([model.stabilizer(h), model.joint_rotation_decoder(h)], dim=-1)
        torch.testing.assert_close(model(x)["pose"], stock, atol=1e-5, rtol=0)


def test_avatarposer_streaming_equals_batched() -> None:
    torch.manual_seed(0)
    model = build_model("avatarposer")
    tracker = tracker_for_model(model, "avatarposer", batch_size=7)
    assert tracker.window == 41 and tracker.causal
    s = signals(60, seed=3)
    streamed = np.stack([tracker.act(f) for f in s])
    assert np.allclose(streamed, tracker.predict(s), atol=1e-5)
    # Frame 50 sees exactly frames 10..50.
    with torch.no_grad():
        direct = model.eval()(torch.from_numpy(s[10:51])[None])["pose"][0].numpy()
    assert np.allclose(streamed[50], direct, atol=1e-5)


# --------------------------------------------------------------------------------------- agrol-mlp


def test_agrol_mlp_as_released() -> None:
    model = AgrolMLP(AgrolMLPConfig())
    n = sum(p.numel() for p in model.parameters())
    assert 3.6e6 < n < 3.8e6, n
    sd = model.state_dict()
    assert {
        "input_fc.weight",
        "output_fc.bias",
        "motion_mlp.mlps.11.fc0.weight",
        "motion_mlp.mlps.0.norm1.bias",
    } <= set(sd)
    assert sd["motion_mlp.mlps.0.fc0.weight"].shape == (196, 196, 1)
    with pytest.raises(ValueError, match="196"):
        model(torch.zeros(1, 41, 54))


def small_agrol() -> AgrolMLP:
    torch.manual_seed(0)
    return AgrolMLP(AgrolMLPConfig(latent_dim=32, num_layers=2, window=8)).eval()


def test_agrol_mlp_forward_backward() -> None:
    model = small_agrol().train()
    x = torch.from_numpy(np.stack([signals(8, 1), signals(8, 2)]))
    out = model(x)
    assert out["pose"].shape == (2, 8, 132) and model.output_frames == "all"
    out["pose"].abs().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())


def test_agrol_mlp_fast_paths_match_the_released_convolution() -> None:
    """The frame mixing as one matrix product equals the released Conv1d over frames, and ``last_only``
    (what the causal tracker runs) equals the last frame of the full forward pass."""
    model = small_agrol()
    x = torch.from_numpy(np.stack([signals(8, 1), signals(8, 2), signals(8, 3)]))
    with torch.no_grad():
        h = model.input_fc(x)
        for block in model.motion_mlp.mlps:  # the released block: Conv1d(frames, frames, 1) on (B, F, D)
            h = h + F.silu(block.fc0(block.norm0(h)))
            h = h + F.silu(block.fc1(block.norm1(h)))
        released = model.output_fc(h)
        full, last = model(x)["pose"], model(x, last_only=True)["pose"]
    assert last.shape == (3, 1, 132)
    torch.testing.assert_close(full, released, atol=1e-5, rtol=0)
    torch.testing.assert_close(last[:, 0], released[:, -1], atol=1e-5, rtol=0)


def test_agrol_mlp_streaming_is_causal_and_equals_batched() -> None:
    model = small_agrol()
    tracker = tracker_for_model(model, "agrol-mlp", batch_size=3)
    assert tracker.start == "pad" and tracker.causal and tracker.window == 8
    s = signals(20, seed=4)
    streamed = np.stack([tracker.act(f) for f in s])
    assert np.allclose(streamed, tracker.predict(s), atol=1e-5)
    with torch.no_grad():  # frame 2: the window is the first frame repeated, then frames 0..2
        padded = np.concatenate([np.repeat(s[:1], 5, axis=0), s[:3]])
        direct = model(torch.from_numpy(padded)[None])["pose"][0, -1].numpy()
    assert np.allclose(streamed[2], direct, atol=1e-5)
    # Causal: changing the future does not change the past.
    later = s.copy()
    later[15:] += 0.5
    assert np.allclose(tracker.predict(later)[:15], streamed[:15], atol=1e-5)


def test_agrol_mlp_offline_mode() -> None:
    model = small_agrol()
    tracker = ModelTracker(model, window=8, name="agrol-mlp", offline=True)
    assert not tracker.causal
    s = signals(21, seed=5)
    out = tracker.predict(s)
    with torch.no_grad():
        first = model(torch.from_numpy(s[:8])[None])["pose"][0].numpy()
        last = model(torch.from_numpy(s[13:21])[None])["pose"][0].numpy()
    assert np.allclose(out[:8], first, atol=1e-5) and np.allclose(out[13:], last, atol=1e-5)
    assert tracker.predict(s[:5]).shape == (5, 132)
    with pytest.raises(RuntimeError, match="offline"):
        tracker.act(s[0])
    with pytest.raises(ValueError, match="every frame"):
        ModelTracker(AvatarPoser(AvatarPoserConfig(num_layers=1)), window=4, offline=True)
