"""Transformer building blocks shared by NVFormer and the Transformer baseline.

Written out (rather than ``nn.TransformerEncoderLayer``) for two reasons: cross-attention
must broadcast one memory over n candidate queries (memory batch 1, queries batch n)
without tiling it, and the exported ONNX graph must have a dynamic candidate axis and
the kernels onnxruntime runs fastest (attention with equal batches as one
``com.microsoft::MultiHeadAttention`` node, the shared cross-attention as h large
matmuls, the point head's linears as 2-D Gemms). Pre-norm layers (LayerNorm before
each block) train stably at the higher learning rates a CPU budget needs. Shapes:
B batch, L length, d width, h heads.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn


class PositionalEncoding(nn.Module):
    """Sinusoidal positional encoding (Vaswani et al.), added after a linear embedding."""

    def __init__(self, d_model: int, max_len: int = 256) -> None:
        super().__init__()
        pos = torch.arange(max_len, dtype=torch.float32)[:, None]  # (max_len, 1)
        even = torch.arange(0, d_model, 2, dtype=torch.float32)
        div = torch.exp(even * (-math.log(1e4) / d_model))  # (ceil(d/2),)
        pe = torch.zeros(max_len, d_model)
        pe[:, 0::2] = torch.sin(pos * div)
        pe[:, 1::2] = torch.cos(pos * div[: d_model // 2])
        self.register_buffer("pe", pe, persistent=False)  # (max_len, d)

    def forward(self, length: int, offset: int = 0) -> torch.Tensor:
        return self.pe[offset : offset + length]  # (L, d), broadcasts over the batch


class Embedding(nn.Module):
    """Linear embedding plus positional encoding: (B, L, k) -> (B, L / patch, d).

    Each token embeds ``patch`` consecutive points (patch = 1: one token per point).
    """

    def __init__(self, in_features: int, d_model: int, patch: int = 1, offset: int = 0) -> None:
        super().__init__()
        self.k = in_features
        self.patch = patch
        self.proj = nn.Linear(patch * in_features, d_model)
        self.pos = PositionalEncoding(d_model)
        self.offset = offset  # token position of the first point (futures continue history)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        tokens = int(x.shape[-2]) // self.patch  # int: a constant when traced for export
        x = x.reshape(-1, tokens, self.patch * self.k)  # (B, L / patch, patch * k)
        return self.proj(x) + self.pos(tokens, self.offset)


def causal_mask(length: int) -> torch.Tensor:
    """Additive sequence mask (L, L): 0 where query i may see key j <= i, -inf above."""
    return torch.triu(torch.full((length, length), float("-inf")), diagonal=1)


def attention_core(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, heads: int,
                   scale: float, bias: torch.Tensor | None = None,
                   drop: nn.Module | None = None) -> torch.Tensor:
    """Scaled dot-product attention of projected q (B, Lq, d) to k and v (Bm, Lk, d),
    Bm in {1, B}; ``bias`` additive, broadcast to (B, h, Lq, Lk) -> (B, Lq, d)."""
    lq, lk, d = int(q.shape[1]), int(k.shape[1]), int(q.shape[2])  # graph constants
    dh = d // heads
    qh = q.reshape(-1, lq, heads, dh).transpose(1, 2)  # (B, h, Lq, dh)
    kh = k.reshape(-1, lk, heads, dh).transpose(1, 2)  # (Bm, h, Lk, dh)
    vh = v.reshape(-1, lk, heads, dh).transpose(1, 2)  # (Bm, h, Lk, dh)
    att = torch.matmul(qh, kh.transpose(-2, -1)) * scale  # (B, h, Lq, Lk)
    if bias is not None:
        att = att + bias
    att = torch.softmax(att, dim=-1)
    if drop is not None:
        att = drop(att)
    y = torch.matmul(att, vh)  # (B, h, Lq, dh)
    return y.transpose(1, 2).reshape(-1, lq, d)  # (B, Lq, d)


class _FusedAttention(torch.autograd.Function):
    """Scaled dot-product attention that exports as ``com.microsoft::MultiHeadAttention``.

    q (B, Lq, d), k and v (B, Lk, d), bias (1, h, Lq, Lk) additive or None -> (B, Lq, d).
    Used only while tracing for ONNX (no backward). A masked node is written with the
    bias as its 4th input; ``models.export.place_attention_bias`` moves it to the
    ``attention_bias`` slot (input 5) after export.
    """

    @staticmethod
    def forward(ctx: Any, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
                bias: torch.Tensor | None, heads: int, scale: float) -> torch.Tensor:
        return attention_core(q, k, v, heads, scale, bias)  # what the fused node computes

    @staticmethod
    def symbolic(g: Any, q: Any, k: Any, v: Any, bias: Any, heads: int, scale: float) -> Any:
        from torch.onnx import symbolic_helper

        none = bias is None or symbolic_helper._is_none(bias)
        inputs = (q, k, v) if none else (q, k, v, bias)
        out = g.op("com.microsoft::MultiHeadAttention", *inputs,
                   num_heads_i=heads, scale_f=scale)
        out.setType(q.type())  # (B, Lq, d), as the query
        return out


class Attention(nn.Module):
    """Multi-head attention whose keys/values may have batch 1 (shared) or batch B."""

    def __init__(self, d_model: int, n_heads: int, dropout: float) -> None:
        super().__init__()
        self.h = n_heads
        self.dh = d_model // n_heads
        self.d = d_model
        self.q = nn.Linear(d_model, d_model)
        self.kv = nn.Linear(d_model, 2 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.drop = nn.Dropout(dropout)
        self.scale = 1.0 / math.sqrt(self.dh)

    def forward(
        self, x: torch.Tensor, mem: torch.Tensor, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        if mask is None and mem.shape[0] == 1:  # one memory for every query: one matmul
            return self._shared(x, mem)
        if torch.onnx.is_in_onnx_export() and x.shape[0] == mem.shape[0]:
            return self._fused(x, mem, mask)
        k, v = self.kv(mem).chunk(2, dim=-1)  # (Bm, Lk, d) each, Bm in {1, B}
        # mask (Lq, Lk) broadcast over batch and heads
        return self.out(attention_core(self.q(x), k, v, self.h, self.scale, mask, self.drop))

    def _fused(self, x: torch.Tensor, mem: torch.Tensor, mask: torch.Tensor | None
               ) -> torch.Tensor:
        """Export only: the attention core as one onnxruntime MultiHeadAttention node.

        The same arithmetic as the general path (both are ``attention_core``); the fused
        kernel skips the head transposes, the mask add and a softmax pass per layer (about
        0.7 ms of 1.9 per decoder layer at n = 400).
        """
        k, v = self.kv(mem).chunk(2, dim=-1)  # (B, Lk, d) each
        bias = None
        if mask is not None:  # (Lq, Lk) -> (1, h, Lq, Lk): a constant in the graph
            bias = mask.expand(1, self.h, mask.shape[0], mask.shape[1])
        y = _FusedAttention.apply(self.q(x), k, v, bias, self.h, self.scale)  # (B, Lq, d)
        return self.out(y)

    def _shared(self, x: torch.Tensor, mem: torch.Tensor) -> torch.Tensor:
        """Unmasked attention to a batch-1 memory, the B queries as one long sequence.

        The same arithmetic as the general path; B * Lq query rows against Lk keys per
        head is h large matmuls instead of B * h small ones (what the step graph runs).
        """
        lq, lk = int(x.shape[1]), int(mem.shape[1])
        q = self.q(x).reshape(1, -1, self.h, self.dh).transpose(1, 2)  # (1, h, B*Lq, dh)
        k, v = self.kv(mem).chunk(2, dim=-1)  # (1, Lk, d) each
        k = k.reshape(1, lk, self.h, self.dh).permute(0, 2, 3, 1)  # (1, h, dh, Lk)
        v = v.reshape(1, lk, self.h, self.dh).transpose(1, 2)  # (1, h, Lk, dh)
        att = self.drop(torch.softmax(torch.matmul(q, k) * self.scale, dim=-1))  # (1,h,BLq,Lk)
        y = torch.matmul(att, v)  # (1, h, B*Lq, dh)
        y = y.transpose(1, 2).reshape(-1, lq, self.d)  # (B, Lq, d)
        return self.out(y)


class FeedForward(nn.Module):
    def __init__(self, d_model: int, ff_mult: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(d_model, ff_mult * d_model),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(ff_mult * d_model, d_model),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class EncoderLayer(nn.Module):
    """Pre-norm self-attention + feed-forward: (B, L, d) -> (B, L, d)."""

    def __init__(self, d_model: int, n_heads: int, ff_mult: int, dropout: float) -> None:
        super().__init__()
        self.n1 = nn.LayerNorm(d_model)
        self.att = Attention(d_model, n_heads, dropout)
        self.n2 = nn.LayerNorm(d_model)
        self.ff = FeedForward(d_model, ff_mult, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.n1(x)
        x = x + self.drop(self.att(y, y))
        return x + self.drop(self.ff(self.n2(x)))


class Encoder(nn.Module):
    """A stack of encoder layers with a final LayerNorm."""

    def __init__(self, n_layers: int, d_model: int, n_heads: int, ff_mult: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList(
            EncoderLayer(d_model, n_heads, ff_mult, dropout) for _ in range(n_layers)
        )
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x)
        return self.norm(x)


class DecoderLayer(nn.Module):
    """Masked self-attention over the queries, cross-attention to the memory, feed-forward.

    x (n, L_f, d) queries; mem (1 or n, L_m, d) keys/values; mask (L_f, L_f).
    """

    def __init__(self, d_model: int, n_heads: int, ff_mult: int, dropout: float) -> None:
        super().__init__()
        self.n1 = nn.LayerNorm(d_model)
        self.self_att = Attention(d_model, n_heads, dropout)
        self.n2 = nn.LayerNorm(d_model)
        self.cross_att = Attention(d_model, n_heads, dropout)
        self.n3 = nn.LayerNorm(d_model)
        self.ff = FeedForward(d_model, ff_mult, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mem: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        y = self.n1(x)
        x = x + self.drop(self.self_att(y, y, mask))
        x = x + self.drop(self.cross_att(self.n2(x), mem))
        return x + self.drop(self.ff(self.n3(x)))


class Decoder(nn.Module):
    """Decoder stack + final LayerNorm; the causal mask is a buffer (exported as a constant)."""

    def __init__(
        self, n_layers: int, d_model: int, n_heads: int, ff_mult: int, dropout: float, l_f: int
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            DecoderLayer(d_model, n_heads, ff_mult, dropout) for _ in range(n_layers)
        )
        self.norm = nn.LayerNorm(d_model)
        self.register_buffer("mask", causal_mask(l_f), persistent=False)  # (L_f, L_f)

    def forward(self, x: torch.Tensor, mem: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, mem, self.mask)
        return self.norm(x)


def _seq_rows(linear: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """``linear`` over the last axis of a sequence-first (L, n, k): (L, n, out).

    The same arithmetic as ``linear(x)``; a 2-D input exports as one Gemm with its bias
    inside, where a 3-D one is a MatMul plus a separate broadcast Add (slow on the
    head's largest tensors). L is static in the graph, n stays dynamic.
    """
    return linear(x.reshape(-1, x.shape[-1])).reshape(int(x.shape[0]), -1, linear.out_features)


class PointHead(nn.Module):
    """Decoder tokens -> per-point outputs; each point also sees its own known inputs.

    y (n, k, d) token outputs, x (n, k * patch, m_f) the known future -> (n, k * patch, m_r).
    Each token's output is shared by its ``patch`` points, plus a linear embedding of
    the point's own (v, a, theta) and its position inside the token, then GELU and a
    linear layer: point-level detail (engine speed follows v within a gear) without
    per-point attention. Options: ``gate`` adds a multiplicative (GLU-style) term;
    ``rnn`` runs a one-layer GRU or LSTM (``rnn_cell``) over the l_f points
    (``rnn_stride`` points per step,
    causal across steps, per candidate), started from the latest token's encoding, and
    adds its output to the point features: gear state and shift hysteresis are tracked
    along the horizon inside coarse tokens (what the LSTM baseline gets from reading
    every point). The full GRU matters: a minGRU (gates from the input only) and a
    causal convolution were both clearly worse (docs/MODEL.md).
    """

    def __init__(self, d_model: int, m_f: int, m_r: int, patch: int, gate: bool = False,
                 rnn: bool = False, rnn_width: int = 0, rnn_stride: int = 1,
                 rnn_cell: str = "gru") -> None:
        super().__init__()
        self.patch, self.d, self.gate, self.rnn = patch, d_model, gate, rnn
        self.point = nn.Linear(m_f, d_model)
        self.offset = nn.Parameter(torch.zeros(patch, d_model))  # position inside a token
        if gate:  # GLU-style product of token and point terms (e.g. rpm = v x gear ratio)
            self.tok_gate = nn.Linear(d_model, d_model)
            self.point_gate = nn.Linear(m_f, d_model)
        if rnn:
            w = rnn_width or d_model  # the recurrence's state width (its cost is per step)
            self.stride, self.lstm = rnn_stride, rnn_cell == "lstm"  # points per step
            d_in = rnn_stride * d_model
            cell = {"gru": nn.GRU, "lstm": nn.LSTM}[rnn_cell]
            self.gru = cell(d_in, w, 1)  # GRU or LSTM (name kept: checkpoints), (L, n, .)
            self.init = nn.Linear(d_model, w)  # latest encoding -> initial state
            self.mix = nn.Linear(w, d_in)
        self.out = nn.Linear(d_model, m_r)

    def forward(self, y: torch.Tensor, x: torch.Tensor, state: torch.Tensor | None = None
                ) -> torch.Tensor:
        """``state`` (1 or n, d): the encoding of the latest token, starts the recurrence.

        Computed sequence-first, (l_f, n, d): the recurrence's native layout, so neither
        its (n, l_f, d) input nor its output is transposed (two full passes over the
        head's largest tensors); only the small token outputs (n, k, d), the known inputs
        (n, l_f, m_f) and the result (l_f, n, m_r) change layout. Same arithmetic.
        """
        k = int(y.shape[1])  # tokens; static in the graph, only n is dynamic
        length = k * self.patch
        tok = y.transpose(0, 1)[:, None] + self.offset[None, :, None, :]  # (k, patch, n, d)
        tok = tok.reshape(length, -1, self.d)  # (l_f, n, d)
        xs = x.transpose(0, 1)  # (l_f, n, m_f)
        h = nn.functional.gelu(tok + _seq_rows(self.point, xs))  # (l_f, n, d)
        if self.gate:
            h = h * (self.tok_gate(tok) + self.point_gate(xs))
        if self.rnn:
            h = h + self._recurrence(h, state)
        return _seq_rows(self.out, h).transpose(0, 1)  # (n, l_f, m_r)

    def _recurrence(self, h: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        """(l_f, n, d) point features -> (l_f, n, d) the recurrence's contribution."""
        length, s = int(h.shape[0]), self.stride
        hs = h  # (L/s, n, s d): s consecutive points per step
        if s > 1:
            hs = h.reshape(length // s, s, -1, self.d).permute(0, 2, 1, 3)
            hs = hs.reshape(length // s, -1, s * self.d)
        if state is None:
            r, _ = self.gru(hs)  # (L/s, n, w)
        else:  # (1 or n, d) -> (1, n, w): hidden state from the latest encoding
            h0 = torch.tanh(self.init(state)).expand(h.shape[1], -1)[None].contiguous()
            r, _ = self.gru(hs, (h0, torch.zeros_like(h0)) if self.lstm else h0)
        r = nn.functional.gelu(_seq_rows(self.mix, r))  # (L/s, n, s d)
        if s > 1:
            r = r.reshape(length // s, -1, s, self.d).permute(0, 2, 1, 3)
        return r.reshape(length, -1, self.d)
