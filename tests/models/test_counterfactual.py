"""Counterfactual candidates (models.counterfactual) and their loss in training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from gateway.errors import InputFormatError
from gateway.features import I_F, I_V, L_F

pytest.importorskip("replay.truck.fleet")

from models.counterfactual import CfConfig, CfSet, build, lookahead_z
from models.dataset import DatasetConfig, load_windows
from replay.truck import fleet
from tests.model_fixtures import quick_train_config, tiny_config

CFG = CfConfig(every=3, lines=6, seeds=3, splits=("train", "val", "test"))


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory) -> Path:
    spec = fleet.world_fleet(5, 1.0, trips=4, leg_km=(7.5, 8.0))
    out = tmp_path_factory.mktemp("cf-fleet")
    fleet.generate(spec, out, workers=1, mcap="none")
    return out


@pytest.fixture(scope="module")
def ws(fleet_dir):
    return load_windows(fleet_dir, DatasetConfig(stride=4, holdout_truck=None))


@pytest.fixture(scope="module")
def cf(ws, fleet_dir) -> CfSet:
    return build(ws, fleet_dir, CFG)


def test_the_manifest_rebuilds_each_trips_truck(fleet_dir) -> None:
    m = fleet.load_manifest(fleet_dir)
    spec = fleet.spec_from_dict(m["spec"])
    assert spec == fleet.world_fleet(5, 1.0, trips=4, leg_km=(7.5, 8.0))
    for entry, trip in zip(m["trips"], spec.trips, strict=True):
        assert fleet.trip_name(trip) == entry["name"]
        assert fleet.trip_params(spec, trip).gross_mass_kg == entry["gross_mass_kg"]
    with pytest.raises(InputFormatError, match="not a fleet spec"):
        fleet.spec_from_dict({"name": "x"})


def test_states_hold_the_driven_profile_lines_and_seeds(ws, cf) -> None:
    n, k = cf.valid.shape
    assert k == CFG.k and n >= 10 and cf.futures.shape == (n, k, L_F, 3)
    assert cf.meta["states"] == n and cf.meta["windows_hash"] == ws.digest()
    _, latest, future = ws.gather(cf.window)
    np.testing.assert_array_equal(cf.futures[:, 0], future[:, :, :3])  # k = 0: as driven
    # every candidate rides the state's road and starts near its present speed
    np.testing.assert_array_equal(cf.futures[..., 2],
                                  np.broadcast_to(future[:, None, :, 2], cf.futures[..., 2].shape))
    v0 = latest[:, -1, I_V]
    lines = cf.futures[:, 1 : 1 + CFG.lines, 0, 0]  # the sampler's lines start from v0
    assert np.all(np.abs(lines - v0[:, None]) < 1.0)
    assert cf.valid.mean() > 0.8
    # the candidates differ: their true fuel spreads around the driven one's
    fuel = cf.target[..., 2].sum(-1)
    spread = np.nanmax(np.where(cf.valid, fuel, np.nan), axis=1) - np.nanmin(
        np.where(cf.valid, fuel, np.nan), axis=1)
    assert np.median(spread) > 0.01  # litres over 3 km


def test_the_true_answer_to_the_driven_profile_matches_what_the_truck_reported(ws, cf) -> None:
    """The rebuilt truck is the one that drove: its physics on the driven profile gives
    the fleet's (ECU-reported) 3 km fuel within the quasi-static model's few per cent."""
    _, _, future = ws.gather(cf.window)
    ok = cf.valid[:, 0]
    observed = future[ok, :, I_F].sum(axis=1)
    true = cf.target[ok, 0, :, 2].sum(axis=1)
    assert np.corrcoef(observed, true)[0, 1] > 0.9
    assert 0.85 < float(np.median(true / observed)) < 1.1


def test_save_load_and_a_set_of_other_windows_is_refused(ws, cf, tmp_path) -> None:
    path = tmp_path / "cf.npz"
    cf.save(path)
    again = CfSet.load(path)
    np.testing.assert_array_equal(again.futures, cf.futures)
    assert again.meta == cf.meta
    again.check_windows(ws)
    again.meta["windows_hash"] = "0000"
    with pytest.raises(InputFormatError, match="other windows"):
        again.check_windows(ws)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputFormatError, match="not a counterfactual set"):
        CfSet.load(tmp_path / "bad.npz")


def test_the_loss_sees_differences_only_and_ignores_infeasible_candidates(ws, cf) -> None:
    from gateway.plan.predict import Normalization
    from models.train import CfTensors

    pts = ws.train_points()
    t = CfTensors(cf, ws, Normalization(pts.min(axis=0), pts.max(axis=0)), torch.device("cpu"))
    states = torch.arange(4)
    out = torch.zeros(4 * t.k, L_F, 3)
    # the true fuel shifted by a constant per state: nothing to learn
    out[..., 2] = (t.fuel[states] + torch.arange(4.0)[:, None]).reshape(-1, 1)
    assert float(t.loss(out, states)) == pytest.approx(0.0, abs=1e-10)
    wrong = out.clone()
    wrong[::t.k, :, 2] += 0.1  # the first candidate of every state predicted too dear
    assert float(t.loss(wrong, states)) > 1e-4
    # predicting no difference at all costs the true differences' variance
    assert float(t.loss(torch.zeros_like(out), states)) == pytest.approx(
        t.true_variance(states)) and t.true_variance(states) > 0
    t.valid[states, 0] = False  # ... but it is not feasible: not counted
    assert float(t.loss(wrong, states)) == pytest.approx(0.0, abs=1e-10)


def test_training_with_counterfactuals_reports_and_selects_by_the_objective(ws, cf,
                                                                          tmp_path) -> None:
    from models.train import train

    tcfg = quick_train_config(epochs=2, counterfactual_batch=4, counterfactual_weight=10.0)
    summary = train("nvformer", ws, tmp_path / "m", tcfg, tiny_config("nvformer"),
                    progress=False, counterfactual=cf)
    assert summary["selected_by"] == "val_objective"
    for row in summary["history"]:
        assert row["val_objective"] == pytest.approx(row["val_loss"] + 10.0 * row["val_cf_loss"])
    plain = train("nvformer", ws, tmp_path / "p", tcfg, tiny_config("nvformer"), progress=False)
    assert plain["selected_by"] == "val_loss" and "val_cf_loss" not in plain["history"][0]


def test_lookahead_z_integrates_the_slopes() -> None:
    z = lookahead_z(np.full(4, 0.01), 50.0)
    assert z.shape == (5,) and z[0] == 0.0 and z[-1] == pytest.approx(200.0 * np.tan(0.01))


def test_score_says_how_much_of_the_candidates_differences_a_model_misses(ws, cf,
                                                                         tmp_path) -> None:
    from models.cf_score import score
    from models.checkpoint import save_checkpoint
    from tests.model_fixtures import random_checkpoint

    path = tmp_path / "model.pt"
    save_checkpoint(random_checkpoint("nvformer", ws), path)
    r = score(path, ws, cf, "train")
    assert r["states"] > 0 and r["true_variance"] > 0
    assert r["unexplained"] == pytest.approx(r["cf_mse"] / r["true_variance"])
    # any split the set was built with; a split it was not built with says how to get it
    if cf.meta["by_split"]["test"]:
        assert score(path, ws, cf, "test")["states"] > 0
    with pytest.raises(InputFormatError, match="--splits holdout"):
        score(path, ws, cf, "holdout")
    with pytest.raises(InputFormatError, match="split must be one of"):
        score(path, ws, cf, "bogus")


def test_the_command_builds_then_scores(fleet_dir, ws, tmp_path, capsys) -> None:
    import json

    from models.cf_score import main as score_main
    from models.checkpoint import save_checkpoint
    from models.counterfactual import main
    from tests.model_fixtures import random_checkpoint

    out = tmp_path / "cf.npz"
    args = ["--data", str(fleet_dir), "--out", str(out), "--stride", "4",
            "--holdout-truck", "none"]
    assert main([*args, "--every", "5", "--lines", "3", "--seeds", "2"]) == 0
    built = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert built["states"] == len(CfSet.load(out)) > 0 and built["k"] == 6
    ckpt = tmp_path / "model.pt"
    save_checkpoint(random_checkpoint("lstm", ws), ckpt)
    assert score_main([str(ckpt), "--data", str(fleet_dir), "--cf", str(out), "--stride", "4",
                       "--holdout-truck", "none", "--split", "train"]) == 0
    (row,) = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["model"] == str(ckpt) and row["unexplained"] > 0


def test_a_seed_run_trains_with_the_counterfactual_set(fleet_dir, tmp_path) -> None:
    """``models.ship --seeds ... --counterfactual FILE``: each task loads the set and its
    loss joins training (selection by the objective), for the windows the task loads."""
    import json

    from models.seeds import SeedRun, run_one

    path = tmp_path / "cf.npz"
    build(load_windows(fleet_dir, DatasetConfig(stride=4)), fleet_dir, CFG).save(path)
    run = SeedRun("lstm", fleet_dir, 4, tmp_path / "work", tmp_path / "out",
                  quick_train_config(epochs=1, counterfactual_batch=4), tiny_config("lstm"),
                  counterfactual=path)
    assert run_one(run)["epochs_run"] == 1
    summary = json.loads((tmp_path / "work" / "train_summary.json").read_text())
    assert summary["training"]["selected_by"] == "val_objective"
    assert summary["data"]["counterfactual"]["batch"] == 4
    assert (tmp_path / "out" / "step.onnx").is_file()


def test_train_seeds_on_one_split_with_the_set_built_on_it(fleet_dir, ws, cf, tmp_path,
                                                           capsys) -> None:
    """``npc train --seed 1 --split-seed 0``: another initialisation on the split the
    counterfactual set was built from (``--seed`` alone also reshuffles the split)."""
    from models.checkpoint import load_checkpoint
    from models.train import main

    path = tmp_path / "cf.npz"
    cf.save(path)
    out = tmp_path / "m"
    rc = main(["--model", "nvformer", "--data", str(fleet_dir), "--stride", "4",
               "--holdout-truck", "none", "--out", str(out), "--epochs", "1",
               "--warmup-epochs", "1", "--batch-size", "64", "--threads", "1",
               "--no-progress", "--set", "d_model=16", "--set", "n_heads=2",
               "--seed", "1", "--split-seed", "0", "--counterfactual", str(path),
               "--counterfactual-batch", "4"])
    assert rc == 0
    ckpt = load_checkpoint(out / "model.pt")
    assert ckpt.data_summary["digest"] == ws.digest()
    assert ckpt.data_summary["config"]["seed"] == 0
    assert ckpt.train_summary["train_config"]["seed"] == 1
