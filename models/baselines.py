"""The paper's baselines: they see only the inference primitive (latest + future known part).

Both take the same ``forward(samples, latest, futures)`` as NVFormer so one training loop
serves all three; ``samples`` is ignored. ``step(latest, futures)`` is the exported form:
latest (1 or n, l_h, m) is encoded once and shared by the n candidate futures.
"""

from __future__ import annotations

import torch
from torch import nn

from models.config import LSTMConfig, TransformerConfig
from models.layers import Embedding
from models.nvformer import InferenceDecoder


class TransformerBaseline(nn.Module):
    """Vanilla Transformer: encoder over the latest points, masked decoder over the future."""

    def __init__(self, cfg: TransformerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.net = InferenceDecoder.from_config(cfg, cfg.n_encoder_layers)

    def step(self, latest: torch.Tensor, futures: torch.Tensor) -> torch.Tensor:
        return self.net(latest, futures)  # (n, l_f, m_r)

    def forward(
        self,
        samples: torch.Tensor,
        latest: torch.Tensor,
        futures: torch.Tensor,
        set_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        del samples, set_index  # the baseline sees only the inference primitive
        return self.step(latest, futures)


class LSTMBaseline(nn.Module):
    """LSTM encoder-decoder: the encoder's final (h, c) starts the decoder over the future.

    The decoder reads the embedded known future (v, a, theta) point by point (teacher-free:
    the targets are never fed back), then FC layers give (T, S, f).
    """

    def __init__(self, cfg: LSTMConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        if cfg.n_encoder_layers != cfg.n_decoder_layers:
            raise ValueError("LSTM hands its state over layer-wise: equal layer counts needed")
        self.embed_latest = Embedding(cfg.m, d)  # one step per point (recurrence is cheap)
        self.embed_future = Embedding(cfg.m_f, d, offset=cfg.l_h)
        drop = cfg.dropout if cfg.n_encoder_layers > 1 else 0.0
        self.encoder = nn.LSTM(d, d, cfg.n_encoder_layers, batch_first=True, dropout=drop)
        self.decoder = nn.LSTM(d, d, cfg.n_decoder_layers, batch_first=True, dropout=drop)
        self.head = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, cfg.m_r))

    def step(self, latest: torch.Tensor, futures: torch.Tensor) -> torch.Tensor:
        n = futures.shape[0]
        _, (h, c) = self.encoder(self.embed_latest(latest))  # (layers, B_m, d) each
        h = h.expand(-1, n, -1).contiguous()  # B_m = 1 -> shared by n candidates
        c = c.expand(-1, n, -1).contiguous()
        y, _ = self.decoder(self.embed_future(futures), (h, c))  # (n, l_f, d)
        return self.head(y)  # (n, l_f, m_r)

    def forward(
        self,
        samples: torch.Tensor,
        latest: torch.Tensor,
        futures: torch.Tensor,
        set_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        del samples, set_index
        return self.step(latest, futures)


def build_model(cfg: object) -> nn.Module:
    """The model for a config (NVFormerConfig, TransformerConfig or LSTMConfig)."""
    from models.config import NVFormerConfig
    from models.nvformer import NVFormer

    if isinstance(cfg, NVFormerConfig):
        return NVFormer(cfg)
    if isinstance(cfg, TransformerConfig):
        return TransformerBaseline(cfg)
    if isinstance(cfg, LSTMConfig):
        return LSTMBaseline(cfg)
    raise TypeError(f"no model for config {type(cfg).__name__}")
