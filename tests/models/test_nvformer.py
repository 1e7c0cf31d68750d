"""NVFormer and the baselines: shapes, the split (context/step), the causal mask."""

from __future__ import annotations

import pytest
import torch

from gateway.errors import ConfigError, ModelError
from gateway.features import L_F, L_H, M, P
from models.baselines import LSTMBaseline, TransformerBaseline, build_model
from models.config import (
    MODEL_KINDS,
    LSTMConfig,
    NVFormerConfig,
    TransformerConfig,
    config_for,
    config_from_dict,
    to_dict,
)
from models.layers import causal_mask
from models.nvformer import NVFormer
from tests.model_fixtures import tiny_config


def _inputs(b: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, P, L_H, M, generator=g), torch.rand(b, L_H, M, generator=g),
            torch.rand(b, L_F, 3, generator=g))


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_forward_shapes(kind: str) -> None:
    model = build_model(tiny_config(kind)).eval()
    out = model(*_inputs(3))
    assert out.shape == (3, L_F, 3)
    assert torch.isfinite(out).all()


def test_build_model_types() -> None:
    assert isinstance(build_model(NVFormerConfig(d_model=16, n_heads=2)), NVFormer)
    assert isinstance(build_model(TransformerConfig(d_model=16, n_heads=2)), TransformerBaseline)
    assert isinstance(build_model(LSTMConfig(d_model=16)), LSTMBaseline)
    with pytest.raises(TypeError):
        build_model(object())


def test_same_embedding_size_across_models() -> None:
    widths = {config_for(k).d_model for k in MODEL_KINDS}
    assert len(widths) == 1


@pytest.mark.parametrize("reduce", [False, True])
def test_context_and_step_shapes(reduce: bool) -> None:
    cfg = tiny_config("nvformer", ctx_reduce=reduce)
    model = NVFormer(cfg).eval()
    samples, latest, futures = _inputs(7)
    ctx = model.context(samples[:1])
    tokens = cfg.l_h // cfg.patch * (1 if reduce else cfg.p)
    assert ctx.shape == (1, tokens, cfg.d_model) and model.sample_former.tokens == tokens
    out = model.step(ctx, latest[:1], futures)  # memory batch 1 shared by 7 candidates
    assert out.shape == (7, L_F, 3)


def test_shared_memory_equals_tiled_inputs() -> None:
    model = NVFormer(tiny_config("nvformer")).eval()
    samples, latest, futures = _inputs(6)
    with torch.no_grad():
        split = model.step(model.context(samples[:1]), latest[:1], futures)
        tiled = model(samples[:1].expand(6, -1, -1, -1), latest[:1].expand(6, -1, -1), futures)
    torch.testing.assert_close(split, tiled, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", ["transformer", "lstm"])
def test_baseline_shared_latest_equals_tiled(kind: str) -> None:
    model = build_model(tiny_config(kind)).eval()
    _, latest, futures = _inputs(5)
    with torch.no_grad():
        shared = model.step(latest[:1], futures)
        tiled = model.step(latest[:1].expand(5, -1, -1), futures)
    torch.testing.assert_close(shared, tiled, rtol=1e-5, atol=1e-6)


def test_set_index_path_equals_full_samples() -> None:
    model = NVFormer(tiny_config("nvformer")).eval()
    samples, latest, futures = _inputs(4)
    sets = samples[:2]
    index = torch.tensor([0, 1, 1, 0])
    with torch.no_grad():
        a = model(sets, latest, futures, index)
        b = model(sets[index], latest, futures)
    torch.testing.assert_close(a, b)


def test_causal_mask_values() -> None:
    m = causal_mask(4)
    assert torch.equal(torch.isinf(m), torch.triu(torch.ones(4, 4, dtype=torch.bool), 1))
    assert (m[~torch.isinf(m)] == 0).all()


@pytest.mark.parametrize("kind", ["nvformer", "transformer", "lstm"])
def test_decoder_is_causal(kind: str) -> None:
    """Changing the future from token k on leaves every earlier token's output unchanged."""
    cfg = tiny_config(kind)
    model = build_model(cfg).eval()
    samples, latest, futures = _inputs(1)
    patch = getattr(cfg, "patch", 1)
    cut = 4 * patch  # first point of decoder token 4
    changed = futures.clone()
    changed[:, cut:] = torch.rand_like(changed[:, cut:])
    with torch.no_grad():
        a, b = model(samples, latest, futures), model(samples, latest, changed)
    torch.testing.assert_close(a[:, :cut], b[:, :cut], rtol=0, atol=1e-6)
    assert (a[:, cut:] - b[:, cut:]).abs().max() > 1e-4  # the later outputs do see it


def test_nvformer_uses_the_sample_primitives() -> None:
    model = NVFormer(tiny_config("nvformer")).eval()
    samples, latest, futures = _inputs(1)
    with torch.no_grad():
        a = model(samples, latest, futures)
        b = model(torch.rand_like(samples), latest, futures)
    assert (a - b).abs().max() > 1e-4


def test_baselines_ignore_the_sample_primitives() -> None:
    for kind in ("transformer", "lstm"):
        model = build_model(tiny_config(kind)).eval()
        samples, latest, futures = _inputs(1)
        with torch.no_grad():
            torch.testing.assert_close(model(samples, latest, futures),
                                       model(torch.rand_like(samples), latest, futures))


def test_config_roundtrip_and_errors() -> None:
    for kind in MODEL_KINDS:
        cfg = config_for(kind, d_model=48)
        assert config_from_dict(to_dict(cfg)) == cfg
    with pytest.raises(ConfigError):
        config_for("gru")
    with pytest.raises(ConfigError):
        config_for("nvformer", no_such_field=1)
    with pytest.raises(ConfigError):
        config_for("nvformer", d_model=30, n_heads=4)
    with pytest.raises(ModelError):
        config_from_dict({"d_model": 16})
    with pytest.raises(ConfigError):
        config_for("nvformer", rnn_cell="tcn")
    with pytest.raises(ConfigError):
        config_for("transformer", rnn_stride=7)  # 60 future points are not 7-divisible
    old = to_dict(config_for("nvformer"))  # a file written before the recurrent head
    for key in ("point_rnn", "rnn_width", "rnn_stride", "rnn_cell"):
        del old[key]
    assert config_from_dict(old).point_rnn is False


def test_patch_must_divide_lengths() -> None:
    with pytest.raises(ValueError):
        NVFormer(tiny_config("nvformer", patch=7))


def test_gated_point_head_is_causal_and_used() -> None:
    cfg = tiny_config("nvformer", point_gate=True)
    model = NVFormer(cfg).eval()
    samples, latest, futures = _inputs(2)
    cut = 4 * cfg.patch
    changed = futures.clone()
    changed[:, cut:] += 0.5
    with torch.no_grad():
        a, b = model(samples, latest, futures), model(samples, latest, changed)
    assert a.shape == (2, L_F, 3)
    torch.testing.assert_close(a[:, :cut], b[:, :cut], rtol=0, atol=1e-6)
    assert hasattr(model.inference.head, "tok_gate")


@pytest.mark.parametrize("cell,stride", [("gru", 1), ("lstm", 1), ("lstm", 2)])
def test_recurrent_point_head_starts_from_the_latest_state(cell: str, stride: int) -> None:
    """The per-point recurrence's initial state comes from the latest encoding."""
    cfg = tiny_config("nvformer", point_rnn=True, rnn_cell=cell, rnn_stride=stride)
    model = NVFormer(cfg).eval()
    head = model.inference.head
    assert hasattr(head, "gru") and hasattr(head, "init")
    samples, latest, futures = _inputs(3)
    changed = latest.clone()
    changed[:, -1] += 0.5  # only the most recent point differs
    with torch.no_grad():
        a, b = model(samples, latest, futures), model(samples, changed, futures)
        y = torch.randn(3, L_F // cfg.patch, cfg.d_model)
        state = torch.randn(1, cfg.d_model)
        with_state = head(y, futures, state)
        without = head(y, futures)
        tiled = head(y, futures, state.expand(3, -1))
    assert not torch.allclose(a[:, 0], b[:, 0])
    assert not torch.allclose(with_state, without)
    torch.testing.assert_close(with_state, tiled, rtol=0, atol=1e-6)


def test_context_regularisation_only_in_training() -> None:
    cfg = tiny_config("nvformer", ctx_dropout=1.0, ctx_noise=0.5)
    model = NVFormer(cfg)
    samples, latest, futures = _inputs(2)
    other = torch.rand_like(samples)
    model.eval()
    with torch.no_grad():
        a, b = model(samples, latest, futures), model(other, latest, futures)
    assert not torch.allclose(a, b)  # eval: the context is used as it is
    model.train()
    with torch.no_grad():  # training with ctx_dropout = 1: every context is zeroed
        c, d = model(samples, latest, futures), model(other, latest, futures)
    torch.testing.assert_close(c, d)


def test_shared_encoder_option_reuses_the_inference_encoder() -> None:
    model = NVFormer(tiny_config("nvformer", share_encoder=True, ctx_reduce=True)).eval()
    assert model.sample_former.encoder is model.inference.encoder
    assert model.sample_former.embed is model.inference.embed_latest
    samples, latest, futures = _inputs(2)
    with torch.no_grad():
        # the reduce layer starts as the mean over the primitives: equal primitives give
        # the encoding of one primitive (before the final LayerNorm)
        same = samples[:, :1].expand(-1, P, -1, -1)
        ctx = model.context(same)
        one = model.sample_former.norm(model.inference.encoder(
            model.inference.embed_latest(samples[:, 0])))
    torch.testing.assert_close(ctx, one, rtol=1e-4, atol=1e-5)
    assert model(samples, latest, futures).shape == (2, L_F, 3)


@pytest.mark.parametrize("masked", [False, True])
def test_fused_attention_wiring_equals_the_general_path(masked: bool) -> None:
    """The export path (``_fused``: k/v split, the mask as a (1, h, Lq, Lk) bias) gives the
    module's own output; that onnxruntime's node computes the same is the export parity
    test's job (tests/models/test_export.py)."""
    from models.layers import Attention

    torch.manual_seed(0)
    att = Attention(16, 4, 0.0).eval()
    x = torch.rand(5, 6, 16)
    mask = causal_mask(6) if masked else None
    with torch.no_grad():
        torch.testing.assert_close(att._fused(x, x, mask), att(x, x, mask),
                                   rtol=1e-5, atol=1e-6)


def test_row_linear_equals_the_linear() -> None:
    from models.layers import _seq_rows

    lin = torch.nn.Linear(3, 8)
    x = torch.rand(60, 4, 3)
    torch.testing.assert_close(_seq_rows(lin, x), lin(x))


def _batch_first_head(head, y, x, state):  # the head as written batch-first (reference)
    gelu = torch.nn.functional.gelu
    n, k, d = y.shape
    tok = (y[:, :, None, :] + head.offset).reshape(n, k * head.patch, d)
    h = gelu(tok + head.point(x))
    length, s = h.shape[1], head.stride
    hs = h.reshape(n, length // s, s * d).transpose(0, 1)  # (L/s, n, s d)
    h0 = torch.tanh(head.init(state)).expand(n, -1)[None].contiguous()
    r, _ = head.gru(hs, (h0, torch.zeros_like(h0)) if head.lstm else h0)
    r = gelu(head.mix(r.transpose(0, 1))).reshape(n, length, d)
    return head.out(h + r)


@pytest.mark.parametrize("cell,stride", [("lstm", 1), ("gru", 1), ("lstm", 2), ("gru", 5)])
def test_sequence_first_head_equals_batch_first(cell: str, stride: int) -> None:
    """The head runs (l_f, n, d) inside; the arithmetic is the batch-first one."""
    from models.layers import PointHead

    torch.manual_seed(0)
    head = PointHead(16, 3, 3, 10, rnn=True, rnn_stride=stride, rnn_cell=cell).eval()
    y, x, state = torch.rand(7, 6, 16), torch.rand(7, 60, 3), torch.rand(1, 16)
    with torch.no_grad():
        torch.testing.assert_close(head(y, x, state), _batch_first_head(head, y, x, state),
                                   rtol=1e-5, atol=1e-6)


def test_mass_head_per_window_and_only_when_configured() -> None:
    """with_mass: the pooled context's mass per window (set_index mapped); same output."""
    model = NVFormer(tiny_config("nvformer", mass_aux=0.1)).eval()
    samples, latest, futures = _inputs(4)
    sets, index = samples[:2], torch.tensor([0, 1, 1, 0])
    with torch.no_grad():
        out, mass = model(sets, latest, futures, index, with_mass=True)
        torch.testing.assert_close(out, model(sets, latest, futures, index))
        torch.testing.assert_close(mass, model.mass(model.context(sets))[index])
    assert mass.shape == (4,)
    assert mass[0] == mass[3] and mass[0] != mass[1]
    plain = NVFormer(tiny_config("nvformer", mass_aux=0.0))
    assert plain.mass_head is None
    with pytest.raises(ValueError, match="mass_aux"):
        plain.mass(torch.zeros(1, 4, 16))


def test_checkpoints_from_before_the_mass_head_load_without_it() -> None:
    cfg = tiny_config("nvformer")
    assert cfg.mass_aux > 0  # the shipped default
    old = {k: v for k, v in to_dict(cfg).items() if k != "mass_aux"}
    legacy = config_from_dict(old)
    assert legacy.mass_aux == 0.0
    assert NVFormer(legacy).mass_head is None
