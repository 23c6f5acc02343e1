"""AvatarJLM: the released layout, the released computation, streaming == batched, training step."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import roma
import torch

from jlm_env.rotations import Y_UP_TO_Z_UP, axis_angle_to_matrix
from jlm_env.signals import expand_to_full, sparse_signal
from jlm_env.skeleton import HEAD, TRACKED
from jlm_env.trackers import make_tracker
from policies import geometry
from policies.base import ModelTracker
from policies.jlm import REGISTRATION as JLM
from policies.jlm import AvatarJLM, JLMTracker, expand_signal, released_fk_rotation
from tests.conftest import make_synthetic_clip

torch.set_num_threads(1)

TSV = Path("/work/shared/reference/official/avatarjlm_state_dict.tsv")


def official_layout() -> dict[str, tuple[int, ...]]:
    """Parameter names and shapes of the released checkpoints, read in place."""
    if not TSV.is_file():
        pytest.skip(f"{TSV} not present")
    rows = [line.split("\t") for line in TSV.read_text().splitlines() if line.strip()]
    return {name: tuple(int(n) for n in re.findall(r"\d+", shape)) for name, shape in rows}


def signals(num_frames: int, seed: int = 0) -> np.ndarray:
    clip = make_synthetic_clip(num_frames + 1, seed=seed)
    return sparse_signal(clip.global_rotations, clip.joint_positions)


@pytest.fixture(scope="module")
def paper() -> AvatarJLM:
    torch.manual_seed(0)
    return JLM.build_model("paper").eval()


def tiny(**overrides) -> AvatarJLM:
    """The paper's structure (raw 6D, both embeddings before the first layer) at a test size."""
    torch.manual_seed(1)
    kw = dict(static_dim=32, regressor_dim=32, token_dim=16, nhead=2, ff_dim=32, num_blocks=2, head_dim=16)
    return AvatarJLM(JLM.model_config("paper", **{**kw, **overrides})).eval()


# ------------------------------------------------------------------ the released computation, restated


def tgm_quaternion(R: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """torchgeometry's rotation_matrix_to_quaternion, restated literally (transpose, masks as floats)."""
    rt = R.transpose(1, 2)
    d2 = (rt[:, 2, 2] < eps).float()
    d0_d1 = (rt[:, 0, 0] > rt[:, 1, 1]).float()
    d0_nd1 = (rt[:, 0, 0] < -rt[:, 1, 1]).float()
    t0 = 1 + rt[:, 0, 0] - rt[:, 1, 1] - rt[:, 2, 2]
    q0 = torch.stack(
        [rt[:, 1, 2] - rt[:, 2, 1], t0, rt[:, 0, 1] + rt[:, 1, 0], rt[:, 2, 0] + rt[:, 0, 2]], -1
    )
    t1 = 1 - rt[:, 0, 0] + rt[:, 1, 1] - rt[:, 2, 2]
    q1 = torch.stack(
        [rt[:, 2, 0] - rt[:, 0, 2], rt[:, 0, 1] + rt[:, 1, 0], t1, rt[:, 1, 2] + rt[:, 2, 1]], -1
    )
    t2 = 1 - rt[:, 0, 0] - rt[:, 1, 1] + rt[:, 2, 2]
    q2 = torch.stack(
        [rt[:, 0, 1] - rt[:, 1, 0], rt[:, 2, 0] + rt[:, 0, 2], rt[:, 1, 2] + rt[:, 2, 1], t2], -1
    )
    t3 = 1 + rt[:, 0, 0] + rt[:, 1, 1] + rt[:, 2, 2]
    q3 = torch.stack(
        [t3, rt[:, 1, 2] - rt[:, 2, 1], rt[:, 2, 0] - rt[:, 0, 2], rt[:, 0, 1] - rt[:, 1, 0]], -1
    )
    c0, c1 = (d2 * d0_d1)[:, None], (d2 * (1 - d0_d1))[:, None]
    c2, c3 = ((1 - d2) * d0_nd1)[:, None], ((1 - d2) * (1 - d0_nd1))[:, None]
    q = q0 * c0 + q1 * c1 + q2 * c2 + q3 * c3
    t = t0[:, None] * c0 + t1[:, None] * c1 + t2[:, None] * c2 + t3[:, None] * c3
    return q / torch.sqrt(t) * 0.5


def released_fk_matrix(d6: torch.Tensor) -> torch.Tensor:
    """6D -> raw matrix -> tgm quaternion -> axis-angle -> Rodrigues (the SMPL body model's path)."""
    shape = d6.shape[:-1]
    q = tgm_quaternion(geometry.rot6d_to_matrix_raw(d6.reshape(-1, 6)))
    aa = roma.unitquat_to_rotvec(torch.cat([q[:, 1:], q[:, :1]], -1) / q.norm(dim=-1, keepdim=True))
    return roma.rotvec_to_rotmat(aa).reshape(shape + (3, 3))


def released_forward(model: AvatarJLM, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The released AvatarJLM forward pass restated step by step with stock PyTorch layers on all 45 tokens,
    in-place resets and a Python loop for the global rotations. Returns (pose, stage-1 pose, stage-1
    head-relative positions)."""
    c = model.config
    B, T, _ = x.shape
    inp = torch.from_numpy(expand_to_full(x.numpy(), c.fill)).reshape(B, T, 22, 18)
    gt_rot = inp[:, :, list(TRACKED), 0:6]
    gt_pos = inp[:, :, list(TRACKED), 12:15]
    rel_gt = gt_pos - gt_pos[:, :, :1]
    static = model.linear_embedding_static(inp.reshape(B, T, -1))
    p1 = model.joint_regressor.regressor(static)
    d6 = p1.reshape(B, T, 22, 6)
    fk_rot = released_fk_matrix(d6) if c.rot6d == "raw" else None
    pos, _ = geometry.forward_kinematics(fk_rot, None, model.offsets)
    rel = (pos - pos[:, :, HEAD : HEAD + 1]).clone()
    loc = geometry.rot6d_to_matrix_raw(d6).reshape(B * T, 22, 3, 3)
    glob = loc.clone()
    for j, parent in enumerate((-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)):
        if parent >= 0:
            glob[:, j] = glob[:, parent] @ glob[:, j]
    rot = torch.cat([glob[..., :, 0], glob[..., :, 1]], -1).reshape(B, T, 22, 6)
    rel[:, :, list(TRACKED)] = rel_gt
    rot[:, :, list(TRACKED)] = gt_rot
    tokens = torch.cat(
        [
            model.position_embedding(rel),
            model.rotation_embedding(rot),
            model.input_token_embedding(static)[:, :, None],
        ],
        dim=2,
    )
    net = model.motion_net
    feat = tokens + net.joint_position_embed + net.temp_embed[:, :T]
    input_token = feat[:, :, -1].clone()
    for i in range(c.num_blocks):
        feat = net.transformer.STB[i](feat.reshape(B * T, 45, -1)).reshape(B, T, 45, -1)
        feat[:, :, -1] = input_token
        feat = net.transformer.TTB[i](feat.permute(0, 2, 1, 3).reshape(B * 45, T, -1))
        feat = feat.reshape(B, 45, T, -1).permute(0, 2, 1, 3).clone()
        feat[:, :, -1] = input_token
    pose = net.param_regressor(feat.reshape(B * T, -1)).reshape(B, T, -1)
    return pose, p1, rel


# --------------------------------------------------------------------------------------------- tests


def test_paper_parameter_count(paper: AvatarJLM) -> None:
    n = sum(p.numel() for p in paper.parameters())
    assert 63.7e6 < n < 63.9e6, n


def test_paper_state_dict_is_the_official_layout(paper: AvatarJLM, tmp_path: Path) -> None:
    layout = official_layout()
    ours = {k: tuple(v.shape) for k, v in paper.state_dict().items()}
    assert ours == layout
    # A random state dict in the official layout loads strictly, directly and as a released checkpoint.
    gen = torch.Generator().manual_seed(3)
    sd = {k: torch.randn(shape, generator=gen) * 0.02 for k, shape in layout.items()}
    model = AvatarJLM(JLM.model_config("paper"))
    model.load_state_dict(sd, strict=True)
    path = tmp_path / "released.pth"
    torch.save({"params": sd}, path)
    tracker = make_tracker("jlm:paper", weights=str(path))
    assert isinstance(tracker, JLMTracker) and tracker.name == "jlm:paper" and tracker.window == 41
    loaded = tracker.model.state_dict()
    for k in ("motion_net.param_regressor.0.weight", "linear_embedding_static.bias", "motion_net.temp_embed"):
        assert torch.equal(loaded[k], sd[k])
    # One key missing: a clear error naming it.
    del sd["motion_net.temp_embed"]
    torch.save({"params": sd}, path)
    with pytest.raises(ValueError, match="missing.*temp_embed"):
        make_tracker("jlm:paper", weights=str(path))


def test_paper_forward_reproduces_the_released_computation(paper: AvatarJLM) -> None:
    x = torch.from_numpy(signals(4))[None]
    with torch.no_grad():
        out = paper(x)
        pose, p1, rel = released_forward(paper, x)
    assert torch.allclose(out["stage1_pose"], p1, atol=1e-5)
    assert torch.allclose(out["stage1_positions"], rel, atol=1e-5)
    assert torch.allclose(out["pose"], pose, atol=1e-4), (out["pose"] - pose).abs().max()


def test_paper_streams_like_its_batched_windows(paper: AvatarJLM) -> None:
    s = signals(5, seed=2)
    tracker = JLMTracker(paper, window=3, name="jlm:paper")
    streamed = np.stack([tracker.act(f) for f in s])
    assert np.allclose(streamed, tracker.predict(s), atol=1e-5)
    reference = ModelTracker(paper, window=3).predict(s)  # the plain forward pass on every window
    assert np.allclose(streamed, reference, atol=1e-4), np.abs(streamed - reference).max()


def test_tiny_paper_structure_matches_released_forward_on_batches() -> None:
    model = tiny()
    x = torch.from_numpy(np.stack([signals(9, seed=s) for s in (4, 5)]))
    with torch.no_grad():
        out = model(x)
        pose, _, _ = released_forward(model, x)
    assert torch.allclose(out["pose"], pose, atol=1e-5)


def test_released_fk_rotation() -> None:
    gen = np.random.default_rng(0)
    R = torch.from_numpy(axis_angle_to_matrix(gen.normal(size=(200, 3)) * 1.5)).float()
    d6 = torch.cat([R[..., :, 0], R[..., :, 1]], -1)
    assert torch.allclose(released_fk_rotation(d6), R, atol=1e-5)  # proper rotations pass unchanged
    noisy = d6 + 0.05 * torch.from_numpy(gen.normal(size=d6.shape)).float()  # non-orthonormal predictions
    ours, theirs = released_fk_rotation(noisy), released_fk_matrix(noisy)
    assert torch.allclose(ours, theirs, atol=1e-5)
    assert torch.allclose(ours.transpose(-1, -2) @ ours, torch.eye(3).expand(200, 3, 3), atol=1e-5)


def test_expand_signal_matches_numpy() -> None:
    s = signals(6)
    ours = expand_signal(torch.from_numpy(s)).reshape(6, -1).numpy()
    assert np.array_equal(ours, expand_to_full(s))


def test_stage1_replaces_tracked_joints() -> None:
    model = JLM.build_model("small").eval()
    s = signals(3)
    with torch.no_grad():
        out = model(torch.from_numpy(s)[None])
    pos = s[:, 36:45].reshape(3, 3, 3)
    expected = pos - pos[:, :1]
    got = out["stage1_positions"][0, :, list(TRACKED)].numpy()
    assert np.allclose(got, expected, atol=1e-6)
    assert out["pose"].shape == (1, 3, 132) and out["stage1_pose"].shape == (1, 3, 132)


def _angles_from_rest(pose: torch.Tensor) -> np.ndarray:
    """Degrees between each local rotation of (..., 132) poses and the identity (root excluded)."""
    R = geometry.rot6d_to_matrix(pose.reshape(-1, 22, 6))[:, 1:]
    cos = (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos.numpy(), -1, 1)))


def test_small_starts_at_the_rest_pose_and_paper_keeps_the_released_init() -> None:
    torch.manual_seed(0)
    x = torch.from_numpy(signals(8))[None]
    small, paper_like = JLM.build_model("small").eval(), JLM.build_model("small", rest_pose_init=False).eval()
    with torch.no_grad():
        out, plain = small(x), paper_like(x)
    assert _angles_from_rest(out["pose"]).max() < 15 and _angles_from_rest(out["stage1_pose"]).max() < 15
    R0 = geometry.rot6d_to_matrix(out["pose"][0, :, :6]).numpy()
    assert np.allclose(R0, Y_UP_TO_Z_UP, atol=0.1)  # the root starts upright
    assert _angles_from_rest(plain["pose"]).mean() > 30  # PyTorch's default init: far from any pose
    assert JLM.model_config("small").rest_pose_init and not JLM.model_config("paper").rest_pose_init


def test_small_streaming_equals_batched_and_forward() -> None:
    torch.manual_seed(0)
    model = JLM.build_model("small").eval()
    s = signals(50, seed=7)
    tracker = JLMTracker(model, window=41, name="jlm:small", batch_size=4)
    streamed = np.stack([tracker.act(f) for f in s])
    batched = tracker.predict(s)
    assert np.allclose(streamed, batched, atol=1e-5), np.abs(streamed - batched).max()
    reference = ModelTracker(model, window=41).predict(s)
    assert np.allclose(streamed, reference, atol=1e-4), np.abs(streamed - reference).max()
    tracker.reset()
    assert np.allclose(tracker.act(s[0]), streamed[0], atol=1e-6)  # reset starts a new stream


def banded(band: int = 5, **overrides) -> AvatarJLM:
    """``small`` with causal banded temporal attention, its offset biases made non-zero."""
    torch.manual_seed(2)
    model = JLM.build_model("small", temporal_band=band, window=12, **overrides).eval()
    with torch.no_grad():
        model.motion_net.temporal_bias.normal_()
    return model


def test_band_bias_is_causal_banded_and_relative() -> None:
    from policies.jlm import OUTSIDE_BAND, band_bias

    bias = torch.arange(6.0).reshape(2, 3)  # 2 heads, offsets 0, 1, 2
    full = band_bias(bias, 5, 5)[0]
    assert full.shape == (2, 5, 5)
    for t in range(5):
        for j in range(5):
            expected = bias[:, t - j] if 0 <= t - j < 3 else torch.full((2,), OUTSIDE_BAND)
            assert torch.equal(full[:, t, j], expected), (t, j)
    assert torch.equal(band_bias(bias, 2, 5)[0], full[:, 3:])  # the last queries of the same frames
    for keys in (1, 3):  # one query (a streamed frame) over its past, all within the band
        assert torch.equal(band_bias(bias, 1, keys)[0], band_bias(bias, keys, keys)[0][:, -1:])


def test_the_cached_layer_equals_the_layer_on_the_whole_sequence() -> None:
    """A key/value cache gives a layer's numbers without projecting the past again: one query (streaming)
    and several (training, ``predict``), with and without a past, a bias hiding keys included."""
    from policies.layers import encoder_layer_cached, encoder_layer_forward

    torch.manual_seed(4)
    layer = torch.nn.TransformerEncoderLayer(16, 2, 24, dropout=0.0, batch_first=True).eval()
    seq = torch.randn(7, 9, 16)  # 7 sequences of 9 positions
    bias = torch.randn(1, 2, 9, 9)
    bias[..., 0] = -1e9  # the first position hidden from every query
    with torch.no_grad():
        whole, kv = encoder_layer_cached(layer, seq.transpose(0, 1), None, bias)
        assert torch.allclose(
            whole.transpose(0, 1), encoder_layer_forward(layer, seq, key_bias=bias), atol=1e-5
        )
        assert kv.shape == (9, 2, 7, 16)
        for n in (1, 3):  # the last n positions after the first 9 - n, from the cache of those
            _, past = encoder_layer_cached(layer, seq[:, : 9 - n].transpose(0, 1))
            out, kv_all = encoder_layer_cached(
                layer, seq[:, 9 - n :].transpose(0, 1), past, bias[:, :, 9 - n :]
            )
            expected = encoder_layer_forward(layer, seq, key_bias=bias[:, :, 9 - n :], queries=n)
            assert torch.allclose(out.transpose(0, 1), expected, atol=1e-5), n
            assert torch.allclose(kv_all, kv, atol=1e-6)


@pytest.mark.parametrize("head_width", [8, 64])
def test_bf16_attention_on_cpu_is_the_fused_fp32_attention_within_bf16_rounding(head_width: int) -> None:
    """bf16 on CPU takes explicit products with an fp32 softmax (faster than the fused kernel there): the
    attention of the bf16-rounded inputs as PyTorch's fused fp32 kernel computes it, within bf16's
    rounding of the logits and the output, a key bias included; a key the bias hides gets no weight."""
    import torch.nn.functional as F

    from policies.layers import attention

    torch.manual_seed(5)
    q, k, v = (torch.randn(6, 4, 9, head_width) for _ in range(3))
    bias = torch.zeros(1, 4, 9, 9)
    bias[..., 2] = -1e9  # key 2 hidden from every query
    low = attention(*(t.bfloat16() for t in (q, k, v)), 0.0, bias)
    assert low.dtype == torch.bfloat16
    rounded = [t.bfloat16().float() for t in (q, k, v)]
    exact = F.scaled_dot_product_attention(*rounded, attn_mask=bias)
    assert torch.allclose(low.float(), exact, atol=2e-2, rtol=1e-2), (low.float() - exact).abs().max()
    v2 = v.clone()
    v2[..., 2, :] += 10.0  # the hidden key's values change nothing
    assert torch.equal(attention(q.bfloat16(), k.bfloat16(), v2.bfloat16(), 0.0, bias), low)


@pytest.mark.parametrize("first_spatial_cached", [True, False])
def test_banded_streaming_equals_predict_prime_batch_and_forward(first_spatial_cached: bool) -> None:
    model = banded(temporal_after_first_spatial=first_spatial_cached)
    assert "motion_net.temp_embed" not in model.state_dict()  # no absolute place in a window
    s = signals(60, seed=11)
    tracker = JLMTracker(model, frame_chunk=16)
    assert tracker.window == 2 * (5 - 1) + 1  # the receptive field of two banded layers
    streamed = np.stack([tracker.act(f) for f in s])
    predicted = tracker.predict(s)  # four chunks, each continuing the one before
    assert np.allclose(streamed, predicted, atol=1e-5), np.abs(streamed - predicted).max()
    with torch.no_grad():  # the training forward on a window from the clip's start: the same poses
        forward = model(torch.from_numpy(s[None, :12]))["pose"][0].numpy()
    assert np.allclose(forward, predicted[:12], atol=1e-5)
    tracker.reset()
    tracker.prime(s[:40])  # the last 9 frames of it are all the next frame needs
    assert np.allclose(tracker.act(s[40]), predicted[40], atol=1e-5)
    streams = [JLMTracker(model) for _ in range(3)]
    rows = []
    for t in range(20):  # stream 1 joins at its frame 7 with a history, stream 2 starts at frame 0
        histories = [None, s[:7] if t == 0 else None, None]
        obs = np.stack([s[t], s[t + 7], s[t]])
        rows.append(streams[0].act_batch(streams, obs, histories))
    rows = np.stack(rows)
    assert np.allclose(rows[:, 0], predicted[:20], atol=1e-5)
    assert np.allclose(rows[:, 1], predicted[7:27], atol=1e-5)
    with pytest.raises(ValueError, match="banded"):
        JLMTracker(model, window=21)
    assert JLM.tracker_for(model, "jlm:small").window == model.context_frames == 9  # not the crop, 12


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile's inductor needs a C++ compiler")
def test_compiled_streaming_gives_the_eager_poses(monkeypatch) -> None:
    """``compile=True``: the streaming step compiled whole, the same poses as eager, for one stream
    (``act``) and for several at once (``act_batch``: one graph for any number of streams), from a
    stream's first frame (its growing past padded to the steady length, the padding hidden) and for
    streams whose pasts differ in length in one batch. The weights are frozen: inductor packs the matrix
    products for oneDNN, which it does only for frozen weights (its own counter says so). ``warm_up``
    compiles both ahead and leaves the tracker reset; copies sharing the model (a server's sessions)
    share the compiled steps, and batches of any size mixed with lone frames compile nothing more (nor
    fall back to eager: an input that a graph does not fit fails here); a pickled copy shares nothing."""
    import copy
    import pickle

    from torch._dynamo.utils import counters  # inductor's pattern-matcher counts (private but stable)

    from policies import jlm

    monkeypatch.setattr(jlm, "STEADY_STANCE", "fail_on_recompile")

    model = banded()
    s = signals(24, seed=13)
    plain = JLMTracker(model)
    eager = np.stack([plain.act(f) for f in s])
    tracker = JLMTracker(model, compile=True)
    counters.clear()
    tracker.warm_up(max_batch=3)
    key = ("banded_step", torch.get_num_threads(), id(model))
    assert set(tracker._compiled) == {key, key + ("batch",)} and tracker._past is None  # compiled, reset
    if torch.backends.mkldnn.is_available():
        assert counters["inductor"]["mkldnn_linear_weight_pack_matcher_count"] > 0, dict(counters)
    session = copy.deepcopy(tracker, {id(model): model})
    single, lone = tracker._compiled[key], []
    tracker._compiled[key] = lambda *args: lone.append(len(args[0])) or single(*args)
    compiled = np.stack([session.act(f) for f in s])
    assert lone == [1] * len(s)  # every frame took the graph, the growing start too
    assert np.allclose(compiled, eager, atol=1e-5), np.abs(compiled - eager).max()
    assert session._compiled is tracker._compiled and len(tracker._compiled) == 2
    graphs = counters["stats"]["unique_graphs"]
    batched, calls = tracker._compiled[key + ("batch",)], []
    tracker._compiled[key + ("batch",)] = lambda *args: calls.append(len(args[0])) or batched(*args)
    # four streams, each at its own place in the clip: batches of 4, 3 and 2 and lone frames, against
    # the same streams run eagerly, frame by frame (no padding)
    same = [copy.deepcopy(tracker, {id(model): model}) for _ in range(4)]
    twins = [JLMTracker(model) for _ in range(4)]
    sizes = []
    for t in range(12):  # the pasts fill in 4 frames; then a full batch, smaller ones, lone frames
        rows = [0, 1, 2, 3] if t % 4 in (0, 1) else [0, 2, 3] if t % 4 == 2 else [1]
        rows = rows if t < 11 else [2, 3]
        obs = np.stack([s[t + 3 * k] for k in rows])
        if len(rows) > 1:
            sizes.append(len(rows))
            got = tracker.act_batch([same[k] for k in rows], obs)
            want = np.stack([twins[k].act(o) for k, o in zip(rows, obs, strict=True)])
        else:
            got, want = same[rows[0]].act(obs[0])[None], twins[rows[0]].act(obs[0])[None]
        assert np.allclose(got, want, atol=1e-5), (t, np.abs(got - want).max())
    # a stream starting beside one with a full past: one batch, the fresh stream's past padded
    fresh, fresh_twin = copy.deepcopy(tracker, {id(model): model}), JLMTracker(model)
    assert calls == sizes  # every batch took the batched graph, those at the growing start too
    calls.clear()
    for t in range(2):
        got = tracker.act_batch([same[0], fresh], s[t : t + 2])
        want = np.stack([twins[0].act(s[t]), fresh_twin.act(s[t + 1])])
        assert np.allclose(got, want, atol=1e-5), np.abs(got - want).max()
    assert counters["stats"]["unique_graphs"] == graphs  # nothing was compiled again
    assert calls == [2, 2]  # one batch each, of both streams
    assert pickle.loads(pickle.dumps(tracker))._compiled == {}


def test_the_steady_stance_is_held_while_any_thread_is_inside_and_then_given_back() -> None:
    """Dynamo's stance is one setting for the whole process. Two threads' compiled steps overlap (a
    server's ``--workers 2``; the graph releases the GIL): the first in sets the steady stance, the last
    out puts back what was there, whatever the order they leave in (with ``set_stance`` entered and left
    per call, the first in leaving first had left the steady stance set for good). A step's first call,
    which compiles, waits until no steady call is running."""
    import threading

    from torch._dynamo import eval_frame  # the stance's only reader (private)

    from policies.jlm import _STANCE

    def stance() -> str:
        return eval_frame._stance.stance

    assert stance() == "default"
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen: list[str] = []

    def first() -> None:
        with _STANCE("eager_on_recompile"):
            a_in.set()
            b_in.wait(5)
        a_out.set()

    def second() -> None:
        a_in.wait(5)
        with _STANCE("eager_on_recompile"):
            b_in.set()
            a_out.wait(5)
            seen.append(stance())  # the first has left: still held for this one

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert seen == ["eager_on_recompile"] and stance() == "default"
    with _STANCE("fail_on_recompile"):  # and a lone caller's is set and given back
        assert stance() == "fail_on_recompile"
    assert stance() == "default"
    # a first call, which compiles, waits for the steady callers to leave and runs at the default stance
    inside, leave, compiling = threading.Event(), threading.Event(), threading.Event()

    def steady() -> None:
        with _STANCE("eager_on_recompile"):
            inside.set()
            leave.wait(5)

    def compile_first() -> None:
        inside.wait(5)
        with _STANCE.apart():
            seen.append(stance())
            compiling.set()

    threads = [threading.Thread(target=steady), threading.Thread(target=compile_first)]
    for t in threads:
        t.start()
    assert inside.wait(5) and not compiling.wait(0.2)  # kept apart while the steady call runs
    leave.set()
    for t in threads:
        t.join(10)
    assert compiling.is_set() and seen[-1] == "default"


def test_banded_frames_never_see_the_future_or_beyond_the_field() -> None:
    model = banded()
    s = signals(30, seed=12)
    base = JLMTracker(model).predict(s)
    later = s.copy()
    later[20:] += 0.5  # a change from frame 20 on: poses before it must not move
    moved = np.abs(JLMTracker(model).predict(later) - base).max(axis=1)
    assert moved[:20].max() == 0 and moved[20] > 0
    earlier = s.copy()
    earlier[:5] += 0.5  # frames 0-4 reach frame 4 + 8 at most (two layers of band 5)
    moved = np.abs(JLMTracker(model).predict(earlier) - base).max(axis=1)
    assert moved[12] > 0 and moved[13:].max() == 0


def test_small_bf16_stays_close_to_fp32() -> None:
    torch.manual_seed(0)
    model = JLM.build_model("small").eval()
    s = signals(45, seed=8)
    fp32 = JLMTracker(model, window=41).predict(s)
    bf16_tracker = JLMTracker(model, window=41, bf16=True)
    bf16 = bf16_tracker.predict(s)
    assert bf16.dtype == np.float32
    assert not np.array_equal(bf16, fp32)  # autocast really ran in bf16
    assert np.abs(bf16 - fp32).max() < 0.1
    assert np.allclose(np.stack([bf16_tracker.act(f) for f in s[:3]]), bf16[:3], atol=2e-2)


def test_bf16_weight_twin_gives_autocast_numbers_bit_for_bit_and_shares_the_rest() -> None:
    from policies.base import bf16_weight_twin

    torch.manual_seed(1)
    model = JLM.build_model("small").eval()
    s = signals(30, seed=9)
    twin_tracker = JLMTracker(model, bf16=True)
    plain_autocast = JLMTracker(model, bf16=True)
    plain_autocast._encoder = model  # the encoder's fp32 weights, rounded by autocast on every call
    np.testing.assert_array_equal(twin_tracker.predict(s), plain_autocast.predict(s))
    twin = bf16_weight_twin(model, "motion_net.transformer")
    layer = twin.motion_net.transformer
    assert {p.dtype for n, p in layer.named_parameters() if n.endswith("proj_weight")} == {torch.bfloat16}
    assert twin.linear_embedding_static.weight is model.linear_embedding_static.weight  # shared, not copied
    assert model.motion_net.transformer.state_dict().keys() == layer.state_dict().keys()
    assert {p.dtype for p in model.parameters()} == {torch.float32}  # the model itself is untouched


@pytest.mark.parametrize("config", ["small", "tiny-paper", "banded"])
def test_forward_backward_reaches_every_parameter(config: str) -> None:
    model = {"small": lambda: JLM.build_model("small"), "tiny-paper": tiny, "banded": banded}[config]()
    model.train()
    x = torch.from_numpy(np.stack([signals(8, seed=1), signals(8, seed=2)]))
    mask = torch.zeros(2, 8, 22, dtype=torch.bool)
    mask[:, :, 4] = True
    out = model(x, token_mask=mask)
    loss = out["pose"].abs().mean() + out["stage1_positions"].abs().mean() + out["stage1_pose"].abs().mean()
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    if config != "banded":
        assert model.motion_net.temp_embed.grad[:, 8:].abs().sum() == 0  # beyond the window: untouched


def test_token_mask_changes_the_output_and_is_checked() -> None:
    model = JLM.build_model("small").eval()
    x = torch.from_numpy(signals(5))[None]
    mask = torch.zeros(1, 5, 44, dtype=torch.bool)
    mask[:, :, 0] = True
    with torch.no_grad():
        assert not torch.allclose(model(x)["pose"], model(x, token_mask=mask)["pose"])
    with pytest.raises(ValueError, match="token_mask"):
        model(x, token_mask=torch.zeros(1, 5, 7, dtype=torch.bool))


def test_bad_input_is_refused() -> None:
    model = JLM.build_model("small")
    with pytest.raises(ValueError, match="54"):
        model(torch.zeros(1, 4, 50))
    with pytest.raises(ValueError, match="temporal embedding"):
        model.encode(torch.zeros(1, 201, 45, model.config.token_dim))
    with pytest.raises(ValueError, match="configuration"):
        JLM.build_model("huge")
