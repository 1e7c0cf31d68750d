"""NVFormer (NPC paper, section II-D), split the way the truck runs it.

Read bottom-up: ``NVFormer.forward`` = ``step(context(samples), latest, futures)``.

- ``context(samples)``: the Sample Former. Each of the p sample primitives (l_h x m) is
  embedded (linear + positional encoding, ``patch`` points per token) and encoded by n_s
  Transformer encoder layers (shared weights, the p primitives as a batch). The shipped
  config keeps all p x l_h/patch encoded tokens as the context (``ctx_reduce=False``);
  the paper's fully connected layer over the primitive axis (p tokens of one position
  -> one) is ``ctx_reduce=True``. Runs once per sample-primitive refresh (about every
  100 km) on the truck; its output is cached. In training, whole contexts are zeroed
  for a share ``ctx_dropout`` of the sample sets (see ``_regularise``).
- ``step(ctx, latest, futures)``: the Inference Former encodes the latest l_h x m points
  once; the memory is [context tokens ; latest tokens] with batch 1, shared by all n
  candidate futures (never tiled). The decoder's queries are the embedded future
  (v, a, theta) with a causal sequence mask; cross-attention reads the shared memory;
  a per-point head (``PointHead``: the token's output + the point's own known inputs +
  a recurrence along the horizon started from the latest token) gives (T, S, f) per
  future point.

All tensors are normalised to [0, 1] (see ``models.normalize``).
"""

from __future__ import annotations

import torch
from torch import nn

from models.config import NVFormerConfig, TransformerConfig, context_tokens
from models.layers import Decoder, Embedding, Encoder, PointHead


class SampleFormer(nn.Module):
    """(B, p, l_h, m) sample primitives -> (B, tokens, d) context tokens."""

    def __init__(self, cfg: NVFormerConfig, shared: tuple[nn.Module, nn.Module] | None = None
                 ) -> None:
        super().__init__()
        self.cfg = cfg
        if shared is not None:  # the Inference Former's embedding and encoder (share_encoder)
            self.embed, self.encoder = shared
        else:
            self.embed = Embedding(cfg.m, cfg.d_model, cfg.patch)
            self.encoder = Encoder(
                cfg.n_sample_layers, cfg.d_model, cfg.n_heads, cfg.ff_mult, cfg.dropout
            )
        # FC over the primitive axis: p encoded values of one position -> one token
        self.reduce = nn.Linear(cfg.p * cfg.d_model, cfg.d_model) if cfg.ctx_reduce else None
        if shared is not None and self.reduce is not None:  # start as the primitives' mean
            with torch.no_grad():
                self.reduce.weight.copy_(torch.eye(cfg.d_model).repeat(1, cfg.p) / cfg.p)
                self.reduce.bias.zero_()
        self.norm = nn.LayerNorm(cfg.d_model)

    @property
    def tokens(self) -> int:
        """Context tokens: l_h / patch (reduced over the primitives) or p l_h / patch."""
        return context_tokens(self.cfg)

    def forward(self, samples: torch.Tensor) -> torch.Tensor:
        p, d = self.cfg.p, self.cfg.d_model
        k = self.cfg.l_h // self.cfg.patch  # tokens per primitive
        x = samples.reshape(-1, self.cfg.l_h, self.cfg.m)  # (B*p, l_h, m)
        x = self.encoder(self.embed(x))  # (B*p, k, d)
        if self.reduce is None:  # every encoded past token stays a key: (B, p*k, d)
            return self.norm(x.reshape(-1, p * k, d))
        x = x.reshape(-1, p, k, d).transpose(1, 2)  # (B, k, p, d)
        x = x.reshape(-1, k, p * d)  # (B, k, p*d)
        return self.norm(self.reduce(x))  # (B, k, d)


class InferenceDecoder(nn.Module):
    """Inference Former + decoder + head; also the whole Transformer baseline.

    ``forward(latest (B_m, l_h, m), futures (n, l_f, m_f), ctx (B_m, L_c, d) | None)``
    -> (n, l_f, m_r), with B_m = 1 (shared by n candidates) or B_m = n.
    """

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        n_encoder_layers: int,
        n_decoder_layers: int,
        ff_mult: int,
        dropout: float,
        l_h: int,
        l_f: int,
        m: int,
        m_f: int,
        m_r: int,
        patch: int = 1,
        point_gate: bool = False,
        point_rnn: bool = False,
        rnn_width: int = 0,
        rnn_stride: int = 1,
        rnn_cell: str = "gru",
    ) -> None:
        super().__init__()
        if l_f % patch or l_h % patch:
            raise ValueError(f"patch {patch} must divide l_h {l_h} and l_f {l_f}")
        self.l_f, self.m_r = l_f, m_r
        self.embed_latest = Embedding(m, d_model, patch)
        self.encoder = Encoder(n_encoder_layers, d_model, n_heads, ff_mult, dropout)
        # one decoder query per `patch` future points; positions continue the history
        self.embed_future = Embedding(m_f, d_model, patch, offset=l_h // patch)
        self.decoder = Decoder(n_decoder_layers, d_model, n_heads, ff_mult, dropout, l_f // patch)
        self.head = PointHead(d_model, m_f, m_r, patch, point_gate, point_rnn, rnn_width,
                              rnn_stride, rnn_cell)

    @classmethod
    def from_config(cls, cfg: NVFormerConfig | TransformerConfig, n_encoder_layers: int
                    ) -> InferenceDecoder:
        """Built from a model config (NVFormer's or the Transformer baseline's)."""
        return cls(cfg.d_model, cfg.n_heads, n_encoder_layers, cfg.n_decoder_layers,
                   cfg.ff_mult, cfg.dropout, cfg.l_h, cfg.l_f, cfg.m, cfg.m_f, cfg.m_r,
                   cfg.patch, cfg.point_gate, cfg.point_rnn,
                   cfg.rnn_width, cfg.rnn_stride, cfg.rnn_cell)

    def forward(
        self, latest: torch.Tensor, futures: torch.Tensor, ctx: torch.Tensor | None = None
    ) -> torch.Tensor:
        mem = self.encoder(self.embed_latest(latest))  # (B_m, l_h/patch, d), once
        state = mem[:, -1]  # (B_m, d): the most recent token, starts the point head's GRU
        if ctx is not None:
            mem = torch.cat([ctx, mem], dim=1)  # (B_m, 2 l_h/patch, d)
        q = self.embed_future(futures)  # (n, k = l_f/patch, d)
        y = self.decoder(q, mem)  # (n, k, d); memory broadcast when B_m = 1
        return self.head(y, futures, state)  # (n, l_f, m_r)


class NVFormer(nn.Module):
    def __init__(self, cfg: NVFormerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.inference = InferenceDecoder.from_config(cfg, cfg.n_inference_layers)
        shared = (self.inference.embed_latest, self.inference.encoder) \
            if cfg.share_encoder else None
        self.sample_former = SampleFormer(cfg, shared)
        # training only (mass_aux > 0): pooled context -> the trip's normalised gross mass
        self.mass_head = nn.Linear(cfg.d_model, 1) if cfg.mass_aux > 0 else None

    def _regularise(self, ctx: torch.Tensor) -> torch.Tensor:
        """Training only: noise on the context tokens and whole-context dropout.

        With 13 training trips the context can name the trip, and the decoder then learns
        per-trip corrections that are wrong on a new trip; noise limits what the context
        can carry to coarse trip properties (mass, truck), and dropping it keeps the
        latest-data path able to predict on its own.
        """
        if self.cfg.ctx_noise > 0:
            ctx = ctx + self.cfg.ctx_noise * torch.randn_like(ctx)
        if self.cfg.ctx_dropout > 0:
            keep = torch.rand(ctx.shape[0], 1, 1, device=ctx.device) >= self.cfg.ctx_dropout
            ctx = ctx * keep
        return ctx

    def context(self, samples: torch.Tensor) -> torch.Tensor:
        """(B, p, l_h, m) -> (B, tokens, d): run once per sample-primitive refresh."""
        return self.sample_former(samples)

    def mass(self, ctx: torch.Tensor) -> torch.Tensor:
        """(B, tokens, d) context -> (B,) normalised gross mass (the auxiliary task)."""
        if self.mass_head is None:
            raise ValueError("mass: the config has mass_aux = 0 (no mass head)")
        return self.mass_head(ctx.mean(dim=1))[:, 0]

    def step(self, ctx: torch.Tensor, latest: torch.Tensor, futures: torch.Tensor) -> torch.Tensor:
        """ctx (B_m, l_h, d), latest (B_m, l_h, m), futures (n, l_f, m_f) -> (n, l_f, m_r)."""
        return self.inference(latest, futures, ctx)

    def forward(
        self,
        samples: torch.Tensor,
        latest: torch.Tensor,
        futures: torch.Tensor,
        set_index: torch.Tensor | None = None,
        with_mass: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Training/unsplit form: latest and futures have batch B -> (B, l_f, m_r).

        samples is (B, p, l_h, m), or with ``set_index`` (B,) the U distinct sample sets
        (U, p, l_h, m) of the batch: the Sample Former then runs U times, not B.
        ``with_mass``: also the auxiliary mass prediction per window (B,), read from the
        context before its training noise and dropout.
        """
        ctx = self.context(samples)  # (B or U, l_h/patch, d)
        mass = self.mass(ctx) if with_mass else None  # (B or U,)
        if self.training and (self.cfg.ctx_noise > 0 or self.cfg.ctx_dropout > 0):
            ctx = self._regularise(ctx)
        if set_index is not None:
            ctx = ctx[set_index]  # (B, l_h/patch, d)
            mass = None if mass is None else mass[set_index]
        out = self.step(ctx, latest, futures)
        return out if mass is None else (out, mass)
