"""Transformer layer arithmetic shared by the trackers (AvatarJLM's spatial/temporal layers, AvatarPoser's
last layer): PyTorch's encoder layer with its own parameters, written out so that a window's last position
can be computed alone."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def encoder_layer_forward(
    layer: nn.TransformerEncoderLayer,
    x: torch.Tensor,
    last_only: bool = False,
    key_bias: torch.Tensor | None = None,
    queries: int = 0,
) -> torch.Tensor:
    """A post-norm ``nn.TransformerEncoderLayer`` (ReLU, batch_first) on (N, L, D), written out: the same
    numbers as ``layer(x)``, but faster on CPU for many short sequences than PyTorch's fused path.
    ``last_only``: the output at the last position only, (N, 1, D), attending to all L positions: what a
    causal tracker needs from the last layer of a window. ``key_bias``: added to the attention logits,
    broadcast to (N, H, L_query, L): a large negative value hides a position (fixed-size windows that are
    not full yet, as in ``policies.export_onnx``). ``queries``: the outputs at the last ``queries`` positions
    only, (N, queries, D), each attending to all L positions under ``key_bias`` (``last_only`` is
    ``queries=1``; 0 = every position)."""
    if layer.norm_first:
        raise ValueError("encoder_layer_forward: only post-norm layers (norm_first=False)")
    attn = layer.self_attn
    # Contiguous activations: F.linear on a strided 3-D view (a permuted temporal sequence, the last
    # position of a window) falls back to a batched matmul that copies the weight once per sequence (44
    # copies of a 512 x 1536 matrix per temporal layer of jlm:paper: half its time per frame).
    x = x.contiguous()
    N, L, D = x.shape
    H = attn.num_heads
    w, b = attn.in_proj_weight, attn.in_proj_bias
    queries = 1 if last_only else queries
    if 0 < queries < L:
        q_in = x[:, -queries:].contiguous()
        q = F.linear(q_in, w[:D], b[:D])
        k, v = F.linear(x, w[D:], b[D:]).chunk(2, dim=-1)
    else:
        q_in = x
        q, k, v = F.linear(x, w, b).chunk(3, dim=-1)
    heads = lambda t: t.reshape(N, t.shape[1], H, D // H).transpose(1, 2)  # noqa: E731
    a = attention(heads(q), heads(k), heads(v), attn.dropout if layer.training else 0.0, key_bias)
    return layer_tail(layer, q_in, a.transpose(1, 2).reshape(N, q_in.shape[1], D))


def encoder_layer_cached(
    layer: nn.TransformerEncoderLayer,
    x: torch.Tensor,
    past: torch.Tensor | None = None,
    key_bias: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The post-norm layer of :func:`encoder_layer_forward` over time-major sequences with their keys and
    values cached: ``x`` (n, N, D) the newest n positions of N sequences, ``past`` (m, 2, N, D) the keys
    (``[:, 0]``) and values (``[:, 1]``) of the m positions before them (None: none) -> the outputs (n, N,
    D) at the n positions, each attending to all m + n positions under ``key_bias`` (1 or N, 1 or H, n,
    m + n: one bias for all sequences, or one each, as for streams padded each its own way), and the keys
    and values of all m + n positions (m + n, 2, N, D), the next call's ``past``. The same numbers as
    ``encoder_layer_forward`` on the m + n inputs with ``queries=n``, without projecting the past again.
    Time-major, so that a cache is extended and trimmed along its first dimension, and keys apart from
    values, so that each position's keys (and values) are one contiguous block, which the one-query
    products below read fastest (one layer's attention for four streams: 86 against 142 us)."""
    if layer.norm_first:
        raise ValueError("encoder_layer_cached: only post-norm layers (norm_first=False)")
    attn = layer.self_attn
    n, N, D = x.shape
    H, dh = attn.num_heads, D // attn.num_heads
    qkv = F.linear(x, attn.in_proj_weight, attn.in_proj_bias)
    q, kv = qkv[..., :D], qkv[..., D:].view(n, N, 2, D).transpose(1, 2)
    kv = torch.cat([past.to(kv.dtype), kv]) if past is not None else kv.contiguous()
    L = kv.shape[0]
    dropout = attn.dropout if layer.training else 0.0
    if n == 1 and dropout == 0.0 and not x.is_cuda:
        # one query per sequence (streaming): products summed over the head dimension beat L batched
        # 1-row matrix products on CPU
        k, v = kv.view(L, 2, N, H, dh).unbind(1)
        logits = (q.view(1, N, H, dh) * k).sum(-1) * dh**-0.5  # (L, N, H)
        if key_bias is not None:
            logits = logits + key_bias[:, :, 0].permute(2, 0, 1)  # (L, 1 or N, 1 or H)
        a = (torch.softmax(logits, dim=0)[..., None] * v).sum(0).reshape(1, N, D)
    else:
        k, v = kv.view(L, 2, N, H, dh).permute(1, 2, 3, 0, 4)  # each (N, H, L, dh)
        qh = q.reshape(n, N, H, dh).permute(1, 2, 0, 3)
        a = attention(qh, k, v, dropout, key_bias).permute(2, 0, 1, 3).reshape(n, N, D)
    return layer_tail(layer, x, a), kv


def layer_tail(layer: nn.TransformerEncoderLayer, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """The rest of a post-norm layer after the attention heads ``a`` (heads joined) of the positions ``x``:
    the output projection, residual and norm, then the feed-forward, residual and norm. At inference the
    same functions are called directly, not through the modules: the streamed ``jlm`` runs a few dozen
    such calls per frame, and each module call costs a few microseconds of Python."""
    attn = layer.self_attn
    if layer.training:
        h = layer.norm1(x + layer.dropout1(attn.out_proj(a)))
        return layer.norm2(
            h + layer.dropout2(layer.linear2(layer.dropout(layer.activation(layer.linear1(h)))))
        )
    h = _norm(layer.norm1, x + F.linear(a, attn.out_proj.weight, attn.out_proj.bias))
    f = layer.activation(F.linear(h, layer.linear1.weight, layer.linear1.bias))
    return _norm(layer.norm2, h + F.linear(f, layer.linear2.weight, layer.linear2.bias))


def _norm(norm: nn.LayerNorm, x: torch.Tensor) -> torch.Tensor:
    return F.layer_norm(x, norm.normalized_shape, norm.weight, norm.bias, norm.eps)


def attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, dropout: float, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """Softmax attention (N, H, L, dh), ``bias`` added to the logits. Small heads use explicit batched
    products, which beat PyTorch's fused CPU kernel on many short sequences; wide fp32 heads use the fused
    kernel. bf16 on CPU takes the explicit products too, with the softmax in fp32: the fused bf16 kernel
    and bf16's own softmax are both slow there (one spatial layer of jlm:paper, 41 x 8 heads of 45 tokens:
    2.4 ms fused against 1.1 ms). Its logits are rounded to bf16 where the fused kernel keeps them in fp32;
    jlm:paper's bf16 poses are as far from its fp32 ones either way (docs/speed.md)."""
    low = q.dtype == torch.bfloat16
    if q.is_cuda or (q.shape[-1] >= 32 and not low):
        bias = None if bias is None else bias.to(q.dtype)
        return F.scaled_dot_product_attention(q, k, v, attn_mask=bias, dropout_p=dropout)
    logits = (q * q.shape[-1] ** -0.5) @ k.transpose(-1, -2)
    if low:
        logits = logits.float()
    w = torch.softmax(logits if bias is None else logits + bias, dim=-1).to(v.dtype)
    return F.dropout(w, dropout, training=dropout > 0) @ v
