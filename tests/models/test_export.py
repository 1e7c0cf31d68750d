"""ONNX export: split graphs, dynamic candidate axis, metadata, torch/onnxruntime parity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from gateway.features import FEATURES, L_F, L_H
from gateway.plan.predict import GRAPH_FILES, REQUIRED_METADATA, load_predictor
from models.checkpoint import load_checkpoint, save_checkpoint
from models.export import OPSET, export_checkpoint, export_path
from tests.model_fixtures import physical_inputs, random_checkpoint, windows  # noqa: F401


@pytest.fixture(scope="module")
def exported(windows, tmp_path_factory):  # noqa: F811
    out = {}
    for kind in ("nvformer", "transformer", "lstm"):
        ckpt = random_checkpoint(kind, windows, seed=1)
        d = tmp_path_factory.mktemp(kind)
        export_checkpoint(ckpt, d)
        out[kind] = (ckpt, d)
    return out


def test_files_opset_and_metadata(exported) -> None:
    ckpt, d = exported["nvformer"]
    assert sorted(p.name for p in d.iterdir()) == sorted(GRAPH_FILES.values())
    for name in GRAPH_FILES.values():
        proto = onnx.load(str(d / name))
        assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
        meta = {p.key: json.loads(p.value) for p in proto.metadata_props}
        assert set(REQUIRED_METADATA) <= set(meta)
        assert meta["features"] == list(FEATURES)
        assert meta["model_id"] == ckpt.model_id
        assert meta["l_h"] == L_H and meta["l_f"] == L_F and meta["p"] == 10
        assert meta["norm_min"] == ckpt.norm.lo.tolist()
        assert meta["data_summary"]["digest"] == ckpt.data_summary["digest"]
    assert OPSET >= 17
    _, bd = exported["lstm"]
    assert [p.name for p in bd.iterdir()] == ["step.onnx"]


def _torch_normalised(ckpt, samples, latest, futures):
    model = ckpt.build().eval()
    n = len(futures)
    with torch.no_grad():
        return model(
            torch.from_numpy(samples)[None].expand(n, -1, -1, -1),
            torch.from_numpy(latest)[None].expand(n, -1, -1),
            torch.from_numpy(futures),
        ).numpy()


@pytest.mark.parametrize("kind", ["nvformer", "transformer", "lstm"])
def test_parity_torch_vs_onnxruntime_on_test_windows(exported, windows, kind) -> None:  # noqa: F811
    ckpt, d = exported[kind]
    pred = load_predictor(d, threads=1)
    norm = ckpt.norm
    worst = 0.0
    for k in (0, 3, 7):
        samples, latest, futures, _ = physical_inputs(windows, "test", k, n=6)
        s, la = norm.normalize(samples), norm.normalize(latest)
        f = norm.normalize(futures, np.array([0, 1, 2]))
        ref = _torch_normalised(ckpt, s, la, f)
        got = pred.predict_normalized(s, la, f)
        worst = max(worst, float(np.abs(ref - got).max()))
    assert worst < 1e-4


@pytest.mark.parametrize("n", [1, 2, 33])
def test_dynamic_candidate_axis_and_naive_equivalence(exported, windows, n) -> None:  # noqa: F811
    _, d = exported["nvformer"]
    split = load_predictor(d, threads=1)
    naive = load_predictor(d, threads=1, naive=True)
    samples, latest, futures, _ = physical_inputs(windows, "test", 1, n=max(n, 2))
    futures = futures[:n]
    a = split.predict(samples, latest, futures)
    b = naive.predict(samples, latest, futures)
    assert a.shape == (n, L_F, 3)
    # physical units: compare at the normalised 1e-4 scale
    span = split.info.norm.span[3:]
    assert np.abs((a - b) / span).max() < 1e-4


def test_export_path_writes_summary_and_checkpoint(windows, tmp_path: Path) -> None:  # noqa: F811
    ckpt = random_checkpoint("transformer", windows)
    src = tmp_path / "ck" / "model.pt"
    save_checkpoint(ckpt, src)
    files = export_path(src, tmp_path / "out")
    names = {p.name for p in files}
    assert {"step.onnx", "summary.json", "model.pt"} <= names
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["model_id"] == ckpt.model_id
    assert load_checkpoint(tmp_path / "out" / "model.pt").model_id == ckpt.model_id


def test_attention_exports_as_fused_nodes_with_the_mask_as_attention_bias(exported) -> None:
    """Self-attention is one MultiHeadAttention node per layer; the causal mask is input 5."""
    _, d = exported["nvformer"]
    proto = onnx.load(str(d / GRAPH_FILES["step"]))
    assert any(o.domain == "com.microsoft" for o in proto.opset_import)
    mha = [n for n in proto.graph.node if n.op_type == "MultiHeadAttention"]
    masked = [n for n in mha if len(n.input) == 6]
    assert masked and all(n.input[3] == "" and n.input[4] == "" and n.input[5] for n in masked)
    assert all(len(n.input) in (3, 6) for n in mha)  # never a bias in the projection slot
    # context graph: the Sample Former's unmasked self-attention, fused as well
    ctx = onnx.load(str(d / GRAPH_FILES["context"]))
    assert any(n.op_type == "MultiHeadAttention" for n in ctx.graph.node)


def test_place_attention_bias_moves_only_four_input_nodes() -> None:
    from onnx import helper

    from models.export import place_attention_bias

    ms = "com.microsoft"
    nodes = [
        helper.make_node("MultiHeadAttention", ["q", "k", "v", "m"], ["o1"], domain=ms),
        helper.make_node("MultiHeadAttention", ["q", "k", "v"], ["o2"], domain=ms),
        helper.make_node("Add", ["a", "b"], ["o3"]),
    ]
    model = helper.make_model(helper.make_graph(nodes, "g", [], []))
    assert place_attention_bias(model) == 1
    assert list(model.graph.node[0].input) == ["q", "k", "v", "", "", "m"]
    assert list(model.graph.node[1].input) == ["q", "k", "v"]
    assert list(model.graph.node[2].input) == ["a", "b"]


def test_mass_head_is_not_exported_and_parity_holds(windows, tmp_path: Path) -> None:  # noqa: F811
    """A model trained with the auxiliary mass loss exports the same two graphs."""
    ckpt = random_checkpoint("nvformer", windows, seed=2, mass_aux=0.1)
    assert any(k.startswith("mass_head.") for k in ckpt.state_dict)
    export_checkpoint(ckpt, tmp_path)
    pred = load_predictor(tmp_path, threads=1)
    samples, latest, futures, _ = physical_inputs(windows, "test", 2, n=4)
    norm = ckpt.norm
    s, la = norm.normalize(samples), norm.normalize(latest)
    f = norm.normalize(futures, np.array([0, 1, 2]))
    got = pred.predict_normalized(s, la, f)
    assert np.abs(_torch_normalised(ckpt, s, la, f) - got).max() < 1e-4
