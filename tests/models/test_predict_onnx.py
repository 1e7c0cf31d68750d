"""gateway.plan.predict: validation (ModelError cases), physical units, context cache, no torch."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from gateway.errors import ModelError
from gateway.features import L_F, L_H, M, P
from gateway.plan.predict import Normalization, OnnxPredictor, load_predictor
from gateway.plan.predictor import Predictor
from models.export import export_checkpoint, metadata
from tests.model_fixtures import physical_inputs, random_checkpoint, windows  # noqa: F401


@pytest.fixture(scope="module")
def model_dir(windows, tmp_path_factory) -> Path:  # noqa: F811
    d = tmp_path_factory.mktemp("nv")
    export_checkpoint(random_checkpoint("nvformer", windows, seed=2), d)
    return d


@pytest.fixture
def copy_dir(model_dir: Path, tmp_path: Path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(model_dir, d)
    return d


def test_implements_predictor_in_physical_units(model_dir, windows) -> None:  # noqa: F811
    pred: Predictor = load_predictor(model_dir, threads=1)
    samples, latest, futures, _ = physical_inputs(windows, "test", 2, n=4)
    out = pred.predict(samples, latest, futures)
    assert out.shape == (4, L_F, 3) and out.dtype == np.float64
    norm = pred.info.norm
    raw = pred.predict_normalized(norm.normalize(samples), norm.normalize(latest),
                                  norm.normalize(futures, np.array([0, 1, 2])))
    np.testing.assert_allclose(out, raw * norm.span[3:] + norm.lo[3:], rtol=1e-6, atol=1e-9)


def test_context_is_cached_by_content(model_dir, windows) -> None:  # noqa: F811
    pred = load_predictor(model_dir, threads=1)
    samples, latest, futures, _ = physical_inputs(windows, "test", 0, n=3)
    a = pred.predict(samples, latest, futures)
    b = pred.predict(samples.copy(), latest, futures)  # same content, other object
    assert pred.context_runs == 1 and pred.context_hits == 1
    np.testing.assert_array_equal(a, b)
    changed = samples.copy()
    changed[0, 0, 0] += 1.0
    pred.predict(changed, latest, futures)
    assert pred.context_runs == 2


def test_missing_directory_and_files(model_dir, copy_dir, tmp_path) -> None:
    with pytest.raises(ModelError, match="directory missing"):
        load_predictor(tmp_path / "nowhere")
    (copy_dir / "context.onnx").unlink()
    with pytest.raises(ModelError, match="missing"):
        load_predictor(copy_dir)
    with pytest.raises(ModelError, match="naive"):
        OnnxPredictor(_baseline_dir(tmp_path), naive=True)


def _baseline_dir(tmp_path: Path) -> Path:
    from models.dataset import DatasetConfig, build_windows
    from tests.synthetic_trips import synthetic_trips

    ws = build_windows(synthetic_trips(2, 2, 7.0, seed=9), DatasetConfig(holdout_truck=None))
    d = tmp_path / "lstm"
    export_checkpoint(random_checkpoint("lstm", ws), d)
    return d


def test_corrupt_file(copy_dir) -> None:
    (copy_dir / "step.onnx").write_bytes(b"\x00garbage" * 100)
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        load_predictor(copy_dir)


def test_missing_metadata(copy_dir) -> None:
    proto = onnx.load(str(copy_dir / "step.onnx"))
    kept = [p for p in proto.metadata_props if p.key != "norm_min"]
    del proto.metadata_props[:]
    proto.metadata_props.extend(kept)
    onnx.save(proto, str(copy_dir / "step.onnx"))
    with pytest.raises(ModelError, match="metadata missing"):
        load_predictor(copy_dir)


def test_companion_from_another_export(copy_dir, windows) -> None:  # noqa: F811
    other = copy_dir.parent / "other"
    export_checkpoint(random_checkpoint("nvformer", windows, seed=99), other)
    shutil.copyfile(other / "context.onnx", copy_dir / "context.onnx")
    with pytest.raises(ModelError, match="different exports"):
        load_predictor(copy_dir)


def _fake_step(path: Path, meta: dict[str, str], latest_shape, names=("ctx", "latest", "futures"),
               out_name: str = "out") -> None:
    """A tiny graph with the right metadata and chosen input shapes/names."""
    d = json.loads(meta["d_model"])
    c = json.loads(meta["ctx_tokens"])
    shapes = {names[0]: [1, c, d], names[1]: list(latest_shape), names[2]: ["n", L_F, 3]}
    inputs = [helper.make_tensor_value_info(k, TensorProto.FLOAT, v) for k, v in shapes.items()]
    out = helper.make_tensor_value_info(out_name, TensorProto.FLOAT, ["n", L_F, 3])
    node = helper.make_node("Identity", [names[2]], [out_name])
    graph = helper.make_graph([node], "fake", inputs, [out])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    onnx.save(model, str(path))


def test_wrong_input_shape(copy_dir, windows) -> None:  # noqa: F811
    meta = metadata(random_checkpoint("nvformer", windows, seed=2), "step")
    proto = onnx.load(str(copy_dir / "step.onnx"))
    meta["model_id"] = json.dumps(json.loads(
        {p.key: p.value for p in proto.metadata_props}["model_id"]))
    _fake_step(copy_dir / "step.onnx", meta, (1, L_H + 1, M))
    with pytest.raises(ModelError, match="has shape"):
        load_predictor(copy_dir)


def test_wrong_input_names(copy_dir, windows) -> None:  # noqa: F811
    meta = metadata(random_checkpoint("nvformer", windows, seed=2), "step")
    _fake_step(copy_dir / "step.onnx", meta, (1, L_H, M), names=("ctx", "history", "futures"))
    with pytest.raises(ModelError, match="input names"):
        load_predictor(copy_dir)


def test_wrong_output_name(copy_dir, windows) -> None:  # noqa: F811
    meta = metadata(random_checkpoint("nvformer", windows, seed=2), "step")
    _fake_step(copy_dir / "step.onnx", meta, (1, L_H, M), out_name="y")
    with pytest.raises(ModelError, match="output names"):
        load_predictor(copy_dir)


def test_metadata_that_disagrees_with_the_gateway(copy_dir, windows) -> None:  # noqa: F811
    meta = metadata(random_checkpoint("nvformer", windows, seed=2), "step")
    meta["l_h"] = json.dumps(20)
    _fake_step(copy_dir / "step.onnx", meta, (1, L_H, M))
    with pytest.raises(ModelError, match="l_h"):
        load_predictor(copy_dir)
    meta["l_h"] = json.dumps(L_H)
    meta["features"] = json.dumps(["a", "v", "theta", "T", "S", "f"])
    _fake_step(copy_dir / "step.onnx", meta, (1, L_H, M))
    with pytest.raises(ModelError, match="feature order"):
        load_predictor(copy_dir)


def test_bad_call_shapes(model_dir) -> None:
    pred = load_predictor(model_dir, threads=1)
    ok_s, ok_l = np.zeros((P, L_H, M)), np.zeros((L_H, M))
    with pytest.raises(ModelError, match="samples"):
        pred.predict(np.zeros((P - 1, L_H, M)), ok_l, np.zeros((2, L_F, 3)))
    with pytest.raises(ModelError, match="latest"):
        pred.predict(ok_s, np.zeros((L_H, 3)), np.zeros((2, L_F, 3)))
    with pytest.raises(ModelError, match="futures"):
        pred.predict(ok_s, ok_l, np.zeros((2, L_F, 6)))
    with pytest.raises(ModelError, match="futures"):
        pred.predict(ok_s, ok_l, np.zeros((0, L_F, 3)))


def test_normalization_validation() -> None:
    with pytest.raises(ModelError):
        Normalization(np.zeros(5), np.ones(5))
    with pytest.raises(ModelError):
        Normalization(np.ones(6), np.zeros(6))
    n = Normalization(np.zeros(6), np.array([1, 1, 1, 0, 2, 4.0]))
    assert n.span[3] == 1.0  # constant feature: no division by zero
    x = np.array([[0.5, 0.5, 0.5, 0.0, 1.0, 2.0]])
    np.testing.assert_allclose(n.denormalize(n.normalize(x)), x, rtol=1e-6)


def test_gateway_predict_does_not_import_torch() -> None:
    code = ("import sys, gateway.plan.predict, gateway.plan.planner; "
            "sys.exit(1 if 'torch' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
