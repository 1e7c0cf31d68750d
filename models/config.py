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
# 32 is the width chosen from the step-graph latency sweep (see docs/MODEL.md): with
# the recurrent head, 400 candidates take ~18.5 ms on 2 threads, leaving room in the
# 25 ms planning step for the samplers and the optimizer; 48/64 cost 1.6-1.7x.
D_MODEL = 32
# Points per token (every sequence: sample primitives, latest, future). Per-candidate
# decoder cost is linear in its query count and attention's elementwise work dominates
# at these widths, so tokens of PATCH consecutive 50 m points are what makes 400
# candidates fit the 25 ms budget (and CPU training fit its 2 h); 1 reproduces the
# paper's one token per point. Must divide l_h and l_f. 10 (not 5) pays for the
# per-point recurrence in the head, which carries the 50 m detail (val 25.1 at 10 vs
# 26.1 at 5, docs/MODEL.md).
PATCH = 10


@dataclass
class NVFormerConfig:
    d_model: int = D_MODEL  # embedding width shared by every input, layer and model
    n_heads: int = 4  # paper: 8; 4 costs 0.6x the step time of 8 at d=32 (docs/MODEL.md)
    n_sample_layers: int = 2  # n_s: Sample Former encoder layers (paper: 2)
    share_encoder: bool = False  # Sample Former reuses the Inference Former's embedding
    # and encoder (then n_s = n_i): past windows encoded like the latest one
    ctx_reduce: bool = False  # paper: an FC over the primitive axis -> l_h/patch tokens,
    # which mixes unrelated positions of the p primitives; False keeps all p l_h/patch
    # encoded past tokens as cross-attention keys, so a future segment reads the past
    # segments like it (val 12.2 vs 12.9 x1e-4, and better on the held-out truck)
    ctx_noise: float = 0.3  # training only: Gaussian noise (std) on the context tokens
    # after the mass head reads them (they are layer-normed: std 1): the decoder learns to
    # use a context as uncertain as a new trip's, not one that names a training trip
    # (with mass_aux 1.0 better than both baselines on 12 + 12 of Table I's figures over
    # seeds 0 and 1, against 9 + 11 for mass_aux 0.1 without noise, docs/MODEL.md; 1.0
    # without the mass loss did not stop the overfitting: val 20-28 x1e-4 vs train 14)
    ctx_dropout: float = 0.5  # training only: share of sample sets whose context is zeroed;
    # without it the context names one of the 13 training trips and NVFormer overfits
    # (full fleet: val 17.6 vs train 9.7 x1e-4; with 0.5 val tracks train, docs/MODEL.md)
    mass_aux: float = 1.0  # training only: weight of an auxiliary loss, the trip's gross
    # mass (trip metadata, e.g. the fleet manifest) predicted from the pooled context, so
    # the Sample Former learns to read the mass from the past climbs (without it, zeroing
    # the context cost only 0.2 % of the test torque MAE; with 0.1 11 %); 0 = off; 0.1
    # beat 0.01 on validation (8.7 vs 9.1 x1e-4), 1.0 with ctx_noise 0.3 beat 0.1, 0.3
    # and 0.3 with noise on Table I (docs/MODEL.md). Windows of trips without a known
    # mass do not count (none known: trained without). Not exported.
    n_inference_layers: int = 2  # n_i: Inference Former encoder layers (paper: 2)
    n_decoder_layers: int = 2  # decoder layers (paper: 2)
    ff_mult: int = 4  # feed-forward width = ff_mult * d_model (vanilla Transformer ratio)
    patch: int = PATCH  # points per token in every sequence (1 = one token per point)
    point_gate: bool = False  # per-point head with a multiplicative (GLU-style) term
    point_rnn: bool = True  # per-point GRU in the head, started from the latest encoding:
    # gear and shift state point by point inside 500 m tokens (val loss 26 vs 37 x1e-4 on
    # an 8,000-window subset at 40 epochs, docs/MODEL.md)
    rnn_width: int = 0  # the GRU's state width (0 = d_model); 16 saved ~4 ms of the ~8 ms
    # its 60 sequential steps cost at n = 400, but lost the gain (val 35 vs 26 x1e-4)
    rnn_stride: int = 1  # points per GRU step: 2 or 5 cut its cost, but val 31/30 vs 25
    rnn_cell: str = "lstm"  # "gru" or "lstm": same accuracy (val 25.1 vs 26.1 x1e-4), but
    # onnxruntime's LSTM kernel is faster (8 vs 14 ms single-thread at n = 400)
    dropout: float = 0.0  # none: no overfitting at 20k windows (val <= train loss), and
    # 0.1 slowed every model's convergence in a CPU budget (docs/MODEL.md)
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
    point_rnn: bool = True  # same per-point head as NVFormer
    rnn_width: int = 0  # same as NVFormer
    rnn_stride: int = 1  # same as NVFormer
    rnn_cell: str = "lstm"  # same as NVFormer
    dropout: float = 0.0  # as NVFormer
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
    dropout: float = 0.0  # between stacked LSTM layers; 0.1 was worse (29.9 vs 34.1 x1e-4)
    l_h: int = L_H  # latest points
    l_f: int = L_F  # future points
    m: int = M
    m_f: int = M_F
    m_r: int = M_R
    kind: str = "lstm"


ModelConfig = NVFormerConfig | TransformerConfig | LSTMConfig
CONFIG_CLASSES: dict[str, type] = {
    "nvformer": NVFormerConfig, "transformer": TransformerConfig, "lstm": LSTMConfig,
}


@dataclass
class TrainConfig:
    epochs: int = 100  # upper bound (cosine schedule length); at 60 the best epochs were 56-60
    batch_size: int = 256  # paper: 256 (per process under DDP: global = 256 x world size)
    lr: float | None = None  # peak Adam lr; None = the model kind's default below
    lr_by_kind: dict[str, float] = field(
        default_factory=lambda: {"nvformer": 2e-3, "transformer": 2e-3, "lstm": 2e-3}
    )  # paper used 1e-5 / 1e-4 over hundreds of GPU epochs; tens of CPU epochs need more
    # (2e-3 beat 1e-3 for NVFormer: val 26 vs 37 x1e-4, same subset and epochs)
    warmup_epochs: int = 10  # paper: linear warm-up over 10 epochs (all models here)
    min_lr_frac: float = 0.05  # cosine decay after warm-up ends at this fraction of lr
    weight_decay: float = 0.0  # plain Adam as in the paper
    grad_clip: float = 1.0  # keeps early high-lr steps of the attention models finite
    patience: int = 25  # early stopping: epochs without a better validation loss (10 cut
    # NVFormer off at epoch 50 of 60, before the cosine decay's best last epochs)
    min_delta: float = 1e-6  # what counts as "better" for early stopping
    seed: int = 0  # seeds torch, numpy and the window shuffle (per rank: seed + rank)
    threads: int = 0  # torch intra-op threads per process; 0 = cores / world size
    max_train_windows: int = 0  # 0 = all; >0 subsamples the training split (quick runs)
    time_limit_s: float = 0.0  # 0 = none; stop after the epoch that crosses it
    loss: str = "mse"  # paper: MSE on the normalised (T, S, f)
    ema: float = 0.0  # 0 = off; else the per-step decay of an exponential moving average of
    # the weights, which is what is validated and saved (0.998: about 6 epochs of memory)
    group: int = 8  # windows sharing a sample set per batch slot: Sample Former runs once
    # per distinct set in a batch (<= 32 sets x 8 windows at batch 256): cheaper steps
    # with a counterfactual set (models.counterfactual, --counterfactual): states per step
    # whose candidates join the batch (8 states x 21 candidates = 168 more rows than the
    # 256 windows), and the weight of their loss (the candidates' predicted minus true
    # differences of mean normalised fuel from their state's mean, squared). Its scale,
    # measured on the world fleet: the true differences' variance is 2.5e-5, and the
    # world-fleet NVFormers trained without the term leave 43-62 % of it unexplained
    # (1.1-1.6e-5) where their point MSE is 1.2e-3; 50 gives the term about half the
    # point loss' weight at those values
    counterfactual_batch: int = 8
    counterfactual_weight: float = 50.0


def context_tokens(cfg: NVFormerConfig) -> int:
    """Sample Former output length: l_h / patch (reduced over primitives) or p l_h / patch."""
    k = cfg.l_h // cfg.patch
    return k if cfg.ctx_reduce else cfg.p * k


def config_for(kind: str, **overrides: Any) -> ModelConfig:
    """The default config of a model kind, with field overrides (unknown keys rejected)."""
    from gateway.errors import ConfigError

    if kind not in CONFIG_CLASSES:
        raise ConfigError(f"model kind must be one of {MODEL_KINDS}, got {kind!r}")
    cls = CONFIG_CLASSES[kind]
    names = {f.name for f in fields(cls)}
    unknown = set(overrides) - names
    if unknown:
        raise ConfigError(f"{kind} config has no field(s) {sorted(unknown)}")
    cfg = cls(**overrides)
    if getattr(cfg, "rnn_cell", "gru") not in ("gru", "lstm"):
        raise ConfigError(f"rnn_cell must be 'gru' or 'lstm', got {cfg.rnn_cell!r}")
    stride = getattr(cfg, "rnn_stride", 1)
    if stride < 1 or cfg.l_f % stride:
        raise ConfigError(f"rnn_stride {stride} must be >= 1 and divide l_f {cfg.l_f}")
    if hasattr(cfg, "n_heads") and cfg.d_model % cfg.n_heads:
        raise ConfigError(f"d_model {cfg.d_model} must be divisible by n_heads {cfg.n_heads}")
    return cfg


# Fields added after models were shipped, with the value older files were trained with.
LEGACY_DEFAULTS: dict[str, Any] = {"point_rnn": False, "rnn_width": 0, "rnn_stride": 1,
                                   "rnn_cell": "gru",
                                   "share_encoder": False, "ctx_noise": 0.0,
                                   "ctx_dropout": 0.0, "ctx_reduce": True, "mass_aux": 0.0}


def kind_has(kind: object, name: str) -> bool:
    cls = CONFIG_CLASSES.get(str(kind))
    return cls is not None and name in {f.name for f in fields(cls)}


def config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """Rebuild a model config from ``asdict`` output (checkpoint or ONNX metadata)."""
    data = dict(data)
    for key, value in LEGACY_DEFAULTS.items():  # files written before the field existed
        if key not in data and kind_has(data.get("kind"), key):
            data[key] = value
    kind = data.pop("kind", None)
    if kind is None:
        from gateway.errors import ModelError

        raise ModelError("model config has no 'kind'")
    return config_for(kind, **data)


def to_dict(cfg: Any) -> dict[str, Any]:
    return asdict(cfg)
