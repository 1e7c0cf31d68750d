"""Training: loss goes down, checkpoints carry their config, warm-up, grouping, torchrun."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gateway.errors import ConfigError, InputFormatError, ModelError
from models.checkpoint import load_checkpoint
from models.config import TrainConfig
from models.evaluate import evaluate, format_table
from models.train import Dist, grouped_order, lr_at, parse_overrides, train
from tests.model_fixtures import (  # noqa: F401
    quick_train_config,
    tiny_config,
    window_file,
    windows,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def trained(windows, tmp_path_factory):  # noqa: F811
    """The three tiny models trained for a few epochs (shared by the tests below)."""
    root = tmp_path_factory.mktemp("models")
    out = {}
    for kind in ("nvformer", "transformer", "lstm"):
        summary = train(kind, windows, root / kind, quick_train_config(epochs=8),
                        tiny_config(kind), progress=False)
        out[kind] = summary
    return root, out


def test_training_reduces_loss(trained) -> None:
    _, summaries = trained
    for kind, s in summaries.items():
        hist = s["history"]
        assert hist[-1]["train_loss"] < 0.7 * hist[0]["train_loss"], kind
        assert s["best_val_loss"] < hist[0]["val_loss"], kind
        assert s["epochs_run"] == 8


def test_checkpoint_carries_config_norm_and_data(trained, windows) -> None:  # noqa: F811
    root, _ = trained
    ckpt = load_checkpoint(root / "nvformer" / "model.pt")
    assert ckpt.config == tiny_config("nvformer")
    assert ckpt.data_summary["digest"] == windows.digest()
    assert ckpt.data_summary["config"]["stride"] == windows.config.stride
    pts = windows.train_points()
    np.testing.assert_allclose(ckpt.norm.lo, pts.min(axis=0))
    assert ckpt.train_summary["best_epoch"] >= 1
    assert (root / "nvformer" / "last.pt").is_file()
    summary = json.loads((root / "nvformer" / "train_summary.json").read_text())
    assert summary["training"]["epochs_run"] == 8


def test_evaluate_table(trained, window_file) -> None:  # noqa: F811
    root, _ = trained
    from models.evaluate import MASS_ROW

    results = evaluate(root, window_file)
    for split in ("test", "holdout"):  # NVFormer trained with mass_aux: its mass row too
        assert set(results[split]) == {"nvformer", "lstm", "transformer", MASS_ROW}
        for kind in ("nvformer", "lstm", "transformer"):
            figs = results[split][kind]
            assert all(np.isfinite(v) and v >= 0 for v in figs.values())
            assert figs["torque_mse"] >= figs["torque_mae"] ** 2 - 1e-9  # Jensen
        mass = results[split][MASS_ROW]
        assert mass["rmse_t"] > 0 and abs(mass["bias_t"]) <= mass["rmse_t"]
        assert mass["train_rmse_t"] > 0
    # the training trips' figure is the same for both splits (one model, one train split)
    assert results["test"][MASS_ROW]["train_rmse_t"] == results["holdout"][MASS_ROW][
        "train_rmse_t"]
    text = format_table(results)
    assert "held-out truck" in text and "nvformer" in text
    assert text.count("gross-mass estimate: RMSE") == 2


def test_evaluate_refuses_other_data(trained, tmp_path) -> None:
    from models.dataset import DatasetConfig, build_windows
    from tests.synthetic_trips import synthetic_trips

    root, _ = trained
    other = tmp_path / "other.npz"
    build_windows(synthetic_trips(3, 3, 7.0, seed=8), DatasetConfig(stride=3)).save(other)
    with pytest.raises(ModelError, match="other data"):
        evaluate(root, other)


def test_cli_evaluate_json(trained, window_file) -> None:  # noqa: F811
    root, _ = trained
    import contextlib
    import io

    from gateway.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["evaluate", "--models", str(root), "--data", str(window_file), "--json"])
    assert rc == 0
    last = json.loads(buf.getvalue().strip().splitlines()[-1])
    assert set(last) == {"nvformer", "lstm", "transformer"}
    assert set(last["nvformer"]) == {"torque_mae", "torque_mse", "speed_mae", "speed_mse",
                                     "fuel_mae", "fuel_mse"}


def test_cli_evaluate_several_runs_mean_and_median(trained, window_file, tmp_path) -> None:  # noqa: F811
    """Two --models dirs: each table, then mean and median; the JSON is the mean."""
    import contextlib
    import io
    import shutil

    from gateway.cli import main

    root, _ = trained
    second = tmp_path / "run2"
    shutil.copytree(root, second)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["evaluate", "--models", str(root), str(second), "--data", str(window_file),
                   "--json"])
    assert rc == 0
    text = buf.getvalue()
    assert "mean of 2 runs" in text and "median of 2 runs" in text
    assert text.count("better than both baselines on") == 8  # 2 runs + mean + median, x2
    single = evaluate(root, window_file)["test"]
    last = json.loads(text.strip().splitlines()[-1])
    assert set(last) == {"nvformer", "lstm", "transformer"}  # the JSON: the models only
    for kind in last:  # identical copies: the mean is the run
        assert last[kind] == pytest.approx(single[kind])


def test_context_ablation_row(trained, window_file) -> None:  # noqa: F811
    """--ablate-context: NVFormer with zeroed context is its own row, not a baseline."""
    from models.evaluate import NO_CONTEXT, nvformer_wins

    root, _ = trained
    res = evaluate(root, window_file, ablate_context=True)
    for split in ("test", "holdout"):
        plain, zeroed = res[split]["nvformer"], res[split][NO_CONTEXT]
        assert plain != zeroed  # the context changes the predictions
        assert all(np.isfinite(v) for v in zeroed.values())
    assert NO_CONTEXT in format_table(res)
    rows = {k: dict.fromkeys(plain, v) for k, v in
            (("nvformer", 1.0), ("transformer", 2.0), ("lstm", 3.0), (NO_CONTEXT, 0.5))}
    assert nvformer_wins(rows) == 6  # the ablation row is not a baseline to beat


def test_aggregate_and_wins() -> None:
    from models.evaluate import FIGURES, aggregate, nvformer_wins

    def run(nv: float, tr: float, ls: float) -> dict:
        rows = {k: dict.fromkeys(FIGURES, v) for k, v in
                (("nvformer", nv), ("transformer", tr), ("lstm", ls))}
        return {"test": rows, "holdout": rows}

    runs = [run(1.0, 2.0, 3.0), run(4.0, 2.0, 3.0), run(1.0, 5.0, 3.0)]
    mean, median = aggregate(runs, "mean"), aggregate(runs, "median")
    assert mean["test"]["nvformer"]["torque_mae"] == pytest.approx(2.0)
    assert median["test"]["transformer"]["fuel_mse"] == pytest.approx(2.0)
    assert nvformer_wins(runs[0]["test"]) == 6 and nvformer_wins(runs[1]["test"]) == 0
    assert nvformer_wins(mean["test"]) == 6  # 2.0 against 3.0 and 3.0
    both = run(1.0, 2.0, 3.0)["test"]
    both["nvformer"]["speed_mae"] = 2.5  # between the baselines: not better than both
    assert nvformer_wins(both) == 5
    assert nvformer_wins({"nvformer": both["nvformer"]}) is None


def test_warmup_then_decay() -> None:
    cfg = TrainConfig(epochs=20, warmup_epochs=10)
    lrs = [lr_at(s, 10, cfg, 1e-3) for s in range(200)]
    assert lrs[0] < lrs[50] < lrs[99] == pytest.approx(1e-3)
    assert all(a <= b + 1e-12 for a, b in itertools.pairwise(lrs[:100]))
    assert lrs[-1] < 0.1 * 1e-3 + 1e-12


def test_grouped_order_is_a_permutation_in_set_runs() -> None:
    rng = np.random.default_rng(0)
    set_index = np.repeat(np.arange(10), 9)
    idx = np.arange(set_index.size)
    order = grouped_order(idx, set_index, 4, rng)
    assert sorted(order.tolist()) == idx.tolist()
    runs = np.split(set_index[order], np.flatnonzero(np.diff(set_index[order])) + 1)
    assert max(len(r) for r in runs) >= 4  # windows of one set come together
    assert not np.array_equal(order, grouped_order(idx, set_index, 4, np.random.default_rng(1)))


def test_no_training_windows_is_an_error(windows) -> None:  # noqa: F811
    from models.dataset import WindowSet

    empty = WindowSet(windows.points, windows.start[:0], windows.set_index[:0],
                      windows.sample_sets, windows.trip_index[:0], windows.trips,
                      windows.config)
    with pytest.raises(InputFormatError):
        train("lstm", empty, Path("/nonexistent"), quick_train_config(), tiny_config("lstm"),
              progress=False)


def test_parse_overrides() -> None:
    assert parse_overrides(["d_model=48", "dropout=0.2"], "nvformer") == {
        "d_model": 48, "dropout": 0.2}
    with pytest.raises(ConfigError):
        parse_overrides(["nope=1"], "lstm")


@pytest.mark.timeout(120)
def test_torchrun_two_processes_gloo(window_file, tmp_path) -> None:  # noqa: F811
    """DistributedDataParallel through torchrun, 2 CPU processes (gloo)."""
    out = tmp_path / "ddp"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "models.train", "--model", "nvformer", "--data", str(window_file),
        "--out", str(out), "--epochs", "2", "--warmup-epochs", "1", "--batch-size", "64",
        "--threads", "1", "--no-progress", "--set", "d_model=16", "--set", "n_heads=2",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=110,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["world_size"] == 2
    assert summary["epochs_run"] == 2
    ckpt = load_checkpoint(out / "model.pt")
    assert ckpt.train_summary["world_size"] == 2


def test_time_limited_schedule_ends_its_decay_in_time() -> None:
    from models.train import Dist, _fit_schedule

    cfg = TrainConfig(epochs=60, warmup_epochs=10, time_limit_s=100.0)
    assert _fit_schedule(cfg, 10.0, Dist()) == (2, 10)
    assert _fit_schedule(cfg, 40.0, Dist(), 2, (2, 10)) == (2, 5)  # slower: shorter
    assert _fit_schedule(cfg, 0.5, Dist()) == (10, 60)  # everything fits: paper warm-up
    lrs = [lr_at(s, 5, cfg, 1e-3, (2, 10)) for s in range(50)]
    assert lrs[9] == pytest.approx(1e-3) and lrs[-1] < 0.1e-3


def test_parse_bool_override() -> None:
    assert parse_overrides(["point_gate=1"], "nvformer") == {"point_gate": True}
    assert parse_overrides(["point_gate=false"], "nvformer") == {"point_gate": False}
    with pytest.raises(ConfigError):
        parse_overrides(["point_gate=maybe"], "nvformer")


def test_weight_average_follows_the_ramped_decay() -> None:
    from models.train import _averaged, _weights

    net = torch.nn.Linear(2, 1)
    assert _averaged(net, 0.0) is net
    avg = _averaged(net, 0.9)
    with torch.no_grad():
        net.weight.fill_(1.0)
    avg.update_parameters(net)  # the first update copies the weights
    assert torch.equal(_weights(avg)["weight"], torch.ones(1, 2))
    with torch.no_grad():
        net.weight.fill_(3.0)
    avg.update_parameters(net)  # one average so far: beta = min(0.9, 2 / 11)
    beta = 2.0 / 11.0
    torch.testing.assert_close(_weights(avg)["weight"],
                               torch.full((1, 2), beta * 1.0 + (1 - beta) * 3.0))
    assert set(_weights(avg)) == set(net.state_dict())
    with pytest.raises(ConfigError, match="ema decay"):
        _averaged(net, 1.0)


def test_weight_average_checkpoint_is_what_was_validated(windows, tmp_path) -> None:  # noqa: F811
    """The saved best checkpoint is the average: its validation loss is the best one."""
    from models.train import TensorWindows, evaluate_loss

    s = train("transformer", windows, tmp_path / "t", quick_train_config(epochs=3, ema=0.9),
              tiny_config("transformer"), progress=False)
    assert s["train_config"]["ema"] == 0.9
    ckpt = load_checkpoint(tmp_path / "t" / "model.pt")
    data = TensorWindows(windows, ckpt.norm, torch.device("cpu"))
    loss = evaluate_loss(ckpt.build(), data, windows.indices("val"), 256, Dist())
    assert loss == pytest.approx(s["best_val_loss"], rel=1e-5)


def test_mass_aux_teaches_the_context_the_trip_mass(windows, tmp_path) -> None:  # noqa: F811
    """With the auxiliary mass loss the pooled context predicts each trip's gross mass."""
    from models.dataset import mass_stats, trip_masses

    cfg = tiny_config("nvformer", mass_aux=1.0, ctx_noise=0.0)  # the mass loss alone
    s = train("nvformer", windows, tmp_path / "nv", quick_train_config(epochs=12), cfg,
              progress=False)
    assert s["epochs_run"] == 12
    ckpt = load_checkpoint(tmp_path / "nv" / "model.pt")
    assert ckpt.config.mass_aux == 1.0
    assert ckpt.data_summary["mass_scale_kg"] == pytest.approx(
        list(mass_stats(windows, windows.indices("train"))))
    model = ckpt.build().eval()
    idx = windows.indices("train")
    samples, _, _ = windows.gather(idx)
    with torch.no_grad():
        pred = model.mass(model.context(torch.from_numpy(ckpt.norm.normalize(samples))))
    mean, std = mass_stats(windows, idx)
    truth = (trip_masses(windows)[windows.trip_index[idx]] - mean) / std  # std 1
    rmse = float(np.sqrt(np.mean((pred.numpy() - truth) ** 2)))
    assert rmse < 0.6, rmse  # a constant guess gives 1.0
    # the figure npc evaluate prints for such a model, in tonnes
    from models.evaluate import MASS_ROW, context_mass_rmse

    m = context_mass_rmse(ckpt, windows, idx)  # (tiny data: 1 test trip, so the train split)
    assert m is not None and m["windows"] == idx.size
    assert m["rmse_t"] == pytest.approx(rmse * std / 1e3, rel=1e-4)
    bias = float(np.mean(pred.numpy() - truth)) * std / 1e3
    assert m["bias_t"] == pytest.approx(bias, rel=1e-3, abs=1e-6)
    text = format_table({"test": {MASS_ROW: {**m, "train_rmse_t": 0.125}}, "holdout": {}})
    assert f"RMSE {m['rmse_t']:.2f} t, mean error {m['bias_t']:+.2f} t" in text
    assert "on its training trips RMSE 0.12 t" in text


def test_no_mass_row_without_a_mass_head(trained, windows) -> None:  # noqa: F811
    from models.evaluate import context_mass_rmse
    from tests.model_fixtures import random_checkpoint

    root, _ = trained  # trained with the default mass_aux: the row is there
    ckpt = load_checkpoint(root / "nvformer" / "model.pt")
    assert ckpt.config.mass_aux > 0
    assert context_mass_rmse(ckpt, windows, windows.indices("test")) is not None
    plain = random_checkpoint("nvformer", windows, mass_aux=0.0)
    assert context_mass_rmse(plain, windows, windows.indices("test")) is None


def test_mass_aux_without_trip_masses_trains_without_it(windows, tmp_path, caplog) -> None:  # noqa: F811
    """Logs with no known masses: a warning, and the checkpoint says mass_aux 0 (no head)."""
    from dataclasses import replace

    from models.dataset import mass_stats, trip_masses

    assert np.isfinite(trip_masses(windows)).all()
    blind = replace(windows, trips=[{k: v for k, v in t.items() if k != "gross_mass_kg"}
                                    for t in windows.trips])
    assert np.isnan(trip_masses(blind)).all()
    with pytest.raises(InputFormatError, match="gross_mass_kg"):
        mass_stats(blind, blind.indices("train"))
    with caplog.at_level("WARNING", logger="models.train"):
        train("nvformer", blind, tmp_path / "nv", quick_train_config(epochs=1),
              tiny_config("nvformer", mass_aux=0.1), progress=False)
    assert "without the auxiliary mass loss" in caplog.text
    ckpt = load_checkpoint(tmp_path / "nv" / "model.pt")
    assert ckpt.config.mass_aux == 0.0
    assert not any(k.startswith("mass_head.") for k in ckpt.state_dict)


def test_by_condition_needs_a_fleet_manifest(trained, window_file) -> None:  # noqa: F811
    from gateway.errors import InputFormatError
    from models.evaluate import evaluate_by_condition

    root, _ = trained
    with pytest.raises(InputFormatError, match="manifest"):
        evaluate_by_condition(root, window_file)


def test_by_condition_table_and_cli(trained, windows, window_file, tmp_path, capsys) -> None:  # noqa: F811
    """Every window of the test split and the held-out truck lands in one band per
    condition; the band MAEs are the windows' MAEs (a one-label band equals Table I)."""
    import contextlib
    import io
    import shutil

    from gateway.cli import main
    from models.evaluate import evaluate_by_condition

    root, _ = trained
    data = tmp_path / "fleet"
    data.mkdir()
    cache = data / window_file.name
    shutil.copy(window_file, cache)
    trips = []
    for k, t in enumerate(windows.trips):  # loads 18..42 t, cold and warm, calm and windy
        trips.append({"name": t["name"], "gross_mass_kg": 18_000.0 + 3_000.0 * k,
                      "style": ("cc", "eco")[k % 2],
                      "world": {"ambient_c": -5.0 + 5.0 * k, "wind_mean_mps": 3.0}})
    (data / "manifest.json").write_text(json.dumps({"trips": trips}))
    table = evaluate_by_condition(root, cache)
    n_eval = windows.indices("test").size + windows.indices("holdout").size
    for band in ("load", "temperature", "wind", "driver"):
        assert sum(row["windows"] for row in table[band].values()) == n_eval
    (only,) = table["wind"].values()  # every trip in 2.5-4 m/s
    full = evaluate(root, cache)
    for kind in ("nvformer", "lstm", "transformer"):
        n_test, n_hold = windows.indices("test").size, windows.indices("holdout").size
        pooled = (full["test"][kind]["torque_mae"] * n_test
                  + full["holdout"][kind]["torque_mae"] * n_hold) / (n_test + n_hold)
        assert only[kind]["torque_mae"] == pytest.approx(pooled, rel=1e-5)
    assert set(table["driver"]) <= {"cc", "eco"}
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["evaluate", "--models", str(root), "--data", str(cache), "--by-condition",
                   "--json"])
    assert rc == 0
    text = buf.getvalue()
    assert "Table I by trip condition" in text and "load: nvformer better than" in text
    last = json.loads(text.strip().splitlines()[-1])
    assert last["by_condition"]["wind"] == json.loads(json.dumps(table["wind"]))
