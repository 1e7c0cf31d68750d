"""Model and training configurations (one dataclass each, a reason on every field).

Defaults follow the NPC paper's settings (2 encoder and 2 decoder layers, 8 heads,
p = 10, Adam, batch 256, MSE, warm-up of 10 epochs) except where the truck's 2-core
planning budget or this project's CPU training budget says otherwise; those fields say
why. Every checkpoint and every exported file carries its config as a dict
(``asdict``), so a model can always be rebuilt from its own file.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

from gateway.features import L_F, L_H, M_F, M_R, M, P

ModelKind = Literal["nvformer", "lstm", "transformer"]
MODEL_KINDS: tuple[str, ...] = ("nvformer", "lstm", "transformer")

# One embedding size for all three models (the paper compares them at equal width).
# 32 is the width chosen from the step-graph latency sweep (see docs/MODEL.md): 400
# candidates take ~21 ms single-thread CPU (~14 ms on 2 threads), leaving room in the
# 25 ms planning step for the samplers and the optimizer; 48/64 take ~35 ms CPU.
D_MODEL = 32
# Points per token (every sequence: sample primitives, latest, future). Per-candidate
# decoder cost is linear in its query count and attention's elementwise work dominates
# at these widths, so tokens of PATCH consecutive 50 m points are what makes 400
# candidates fit the 25 ms budget (and CPU training fit its 2 h); 1 reproduces the
# paper's one token per point. Must divide l_h and l_f.
PATCH = 5


@dataclass
class NVFormerConfig:
    d_model: int = D_MODEL  # embedding width shared by every input, layer and model
    n_heads: int = 4  # paper: 8; 4 costs 0.6x the step time of 8 at d=32 (docs/MODEL.md)
    n_sample_layers: int = 2  # n_s: Sample Former encoder layers (paper: 2)
    n_inference_layers: int = 2  # n_i: Inference Former encoder layers (paper: 2)
    n_decoder_layers: int = 2  # decoder layers (paper: 2)
    ff_mult: int = 4  # feed-forward width = ff_mult * d_model (vanilla Transformer ratio)
    patch: int = PATCH  # points per token in every sequence (1 = one token per point)
    point_gate: bool = False  # per-point head with a multiplicative (GLU-style) term
    dropout: float = 0.1  # regularises a small data set; off in eval/export
    p: int = P  # number of sample primitives per window (paper: 10)
    l_h: int = L_H  # history length in points (2 km at 50 m)
    l_f: int = L_F  # future length in points (3 km at 50 m)
    m: int = M  # features per point (v, a, theta, T, S, f)
    m_f: int = M_F  # known future features (v, a, theta): the decoder queries
    m_r: int = M_R  # predicted features (T, S, f): the head's width
    kind: str = "nvformer"  # recorded in checkpoints and ONNX metadata


@dataclass
class TransformerConfig:
    d_model: int = D_MODEL  # same width as NVFormer, for a fair comparison
    n_heads: int = 4  # same as NVFormer (paper: 8 for both)
    n_encoder_layers: int = 2  # paper: 2 encoder layers for all models
    n_decoder_layers: int = 2  # paper: 2 decoder layers for all models
    ff_mult: int = 4  # feed-forward width = ff_mult * d_model
    patch: int = PATCH  # same tokenisation as NVFormer
    point_gate: bool = False  # same per-point head as NVFormer
    dropout: float = 0.1  # as NVFormer
    l_h: int = L_H  # sees only the inference primitive: latest l_h points ...
    l_f: int = L_F  # ... and the known part of the next l_f points
    m: int = M  # features of a latest point
    m_f: int = M_F  # known future features
    m_r: int = M_R  # predicted features
    kind: str = "transformer"


@dataclass
class LSTMConfig:
    d_model: int = D_MODEL  # embedding and hidden width, same as the other models
    n_encoder_layers: int = 2  # paper: 2 encoder layers
    n_decoder_layers: int = 2  # paper: 2 decoder layers (state handed over layer-wise)
    dropout: float = 0.1  # between stacked LSTM layers
    l_h: int = L_H  # latest points
    l_f: int = L_F  # future points
    m: int = M
    m_f: int = M_F
    m_r: int = M_R
    kind: str = "lstm"


ModelConfig = NVFormerConfig | TransformerConfig | LSTMConfig


@dataclass
class TrainConfig:
    epochs: int = 60  # upper bound; early stopping usually ends sooner
    batch_size: int = 256  # paper: 256 (per process under DDP: global = 256 x world size)
    lr: float | None = None  # peak Adam lr; None = the model kind's default below
    lr_by_kind: dict[str, float] = field(
        default_factory=lambda: {"nvformer": 1e-3, "transformer": 1e-3, "lstm": 2e-3}
    )  # paper used 1e-5 / 1e-4 over hundreds of GPU epochs; tens of CPU epochs need more
    warmup_epochs: int = 10  # paper: linear warm-up over 10 epochs (all models here)
    min_lr_frac: float = 0.05  # cosine decay after warm-up ends at this fraction of lr
    weight_decay: float = 0.0  # plain Adam as in the paper
    grad_clip: float = 1.0  # keeps early high-lr steps of the attention models finite
    patience: int = 10  # early stopping: epochs without a better validation loss
    min_delta: float = 1e-6  # what counts as "better" for early stopping
    seed: int = 0  # seeds torch, numpy and the window shuffle (per rank: seed + rank)
    threads: int = 0  # torch intra-op threads per process; 0 = cores / world size
    max_train_windows: int = 0  # 0 = all; >0 subsamples the training split (quick runs)
    time_limit_s: float = 0.0  # 0 = none; stop after the epoch that crosses it
    loss: str = "mse"  # paper: MSE on the normalised (T, S, f)
    group: int = 8  # windows sharing a sample set per batch slot: Sample Former runs once
    # per distinct set in a batch (<= 32 sets x 8 windows at batch 256): cheaper steps


def config_for(kind: str, **overrides: Any) -> ModelConfig:
    """The default config of a model kind, with field overrides (unknown keys rejected)."""
    from gateway.errors import ConfigError

    classes: dict[str, type] = {
        "nvformer": NVFormerConfig,
        "transformer": TransformerConfig,
        "lstm": LSTMConfig,
    }
    if kind not in classes:
        raise ConfigError(f"model kind must be one of {MODEL_KINDS}, got {kind!r}")
    cls = classes[kind]
    names = {f.name for f in fields(cls)}
    unknown = set(overrides) - names
    if unknown:
        raise ConfigError(f"{kind} config has no field(s) {sorted(unknown)}")
    cfg = cls(**overrides)
    if hasattr(cfg, "n_heads") and cfg.d_model % cfg.n_heads:
        raise ConfigError(f"d_model {cfg.d_model} must be divisible by n_heads {cfg.n_heads}")
    return cfg


def config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """Rebuild a model config from ``asdict`` output (checkpoint or ONNX metadata)."""
    data = dict(data)
    kind = data.pop("kind", None)
    if kind is None:
        from gateway.errors import ModelError

        raise ModelError("model config has no 'kind'")
    return config_for(kind, **data)


def to_dict(cfg: Any) -> dict[str, Any]:
    return asdict(cfg)
