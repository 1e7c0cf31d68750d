"""``npc eval``: fitting and aggregation on synthetic numbers, and a tiny run end to end."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from gateway.cli import main
from replay.eval import table2 as ev


def test_fit_reads_a_line_and_a_parabola() -> None:
    v = [19.0, 20.0, 22.0, 24.0]
    assert ev.fit_at(v, [2 * x + 3 for x in v]) == pytest.approx(46.0)
    assert ev.fit_at(v, [0.5 * x * x - x for x in v], degree=2) == pytest.approx(
        0.5 * 21.5 ** 2 - 21.5)
    # least squares, not interpolation: noise averages out
    y = [2 * x + 3 + e for x, e in zip(v, [0.1, -0.1, -0.1, 0.1], strict=True)]
    assert ev.fit_at(v, y) == pytest.approx(46.0, abs=0.05)


def test_fit_degree_follows_the_points() -> None:
    v5 = [19.0, 20.0, 21.0, 22.0, 24.0]
    par = [0.5 * x * x for x in v5]
    assert ev.fit_at(v5, par, degree=0) == pytest.approx(0.5 * 21.5 ** 2)  # auto: quadratic
    assert ev.fit_at(v5[:3], par[:3], degree=0) != pytest.approx(0.5 * 21.5 ** 2)  # linear
    assert ev.fit_at([21.0], [30.0]) == 30.0
    assert ev.fit_at([21.0, 21.0], [30.0, 32.0]) == 31.0  # one distinct speed: the mean
    assert ev.fit_at([20.0, 23.0], [30.0, 33.0], degree=2) == pytest.approx(31.5)
    assert ev.fit_at([20.0, float("nan"), 23.0], [30.0, 1.0, 33.0]) == pytest.approx(31.5)
    assert math.isnan(ev.fit_at([], []))


def _rows(method: str, road: str, fuel_at, targets=(20.0, 21.0, 23.0), bias=0.2,
          status="ok") -> list[dict]:
    out = []
    for vt in targets:
        v = vt + bias
        out.append({"method": method, "road": road, "v_target": vt, "mean_speed_mps": v,
                    "fuel_l_per_100km": fuel_at(v), "status": status, "engaged_share": 0.9})
    return out


def test_aggregate_averages_savings_and_gap() -> None:
    rows = []
    lines = {"pcc": (30.0, 40.0), "cc": (31.0, 42.0), "oracle": (28.0, 37.0),
             "npc_nvformer": (29.0, 39.0)}
    for m, (a, b) in lines.items():
        rows += _rows(m, "r1", lambda v, a=a: a + 2.0 * (v - 21.5))
        rows += _rows(m, "r2", lambda v, b=b: b + 1.0 * (v - 21.5), bias=-0.4)
    s = ev.aggregate(rows, ("pcc", "cc", "oracle", "npc_nvformer", "npc_lstm"),
                     missing={"npc_lstm": "model artifact missing"})
    assert s["pcc"].fuel_l_per_100km == pytest.approx(35.0)
    assert s["cc"].fuel_l_per_100km == pytest.approx(36.5)
    assert s["npc_nvformer"].fuel_l_per_100km == pytest.approx(34.0)
    assert s["pcc"].speed_diff == pytest.approx(0.3)  # mean of |0.2| and |-0.4|
    assert s["pcc"].speed_bias == pytest.approx(-0.1)
    assert s["pcc"].cost == pytest.approx(35.03)
    assert s["npc_nvformer"].saving_vs_pcc_pct == pytest.approx(100 * 1.0 / 35.0)
    assert s["npc_nvformer"].saving_vs_cc_pct == pytest.approx(100 * 2.5 / 36.5)
    assert s["npc_nvformer"].gap_to_oracle_pct == pytest.approx(100 * 1.5 / 32.5)
    assert s["oracle"].gap_to_oracle_pct == pytest.approx(0.0)
    assert s["npc_lstm"].missing == "model artifact missing"
    assert s["npc_lstm"].fuel_l_per_100km is None
    assert s["pcc"].roads == 2 and s["pcc"].runs == 6
    table = ev.markdown_table(s, "t")
    assert "missing: model artifact missing" in table and "| PCC | 35.00 |" in table
    js = ev.json_methods(s)
    assert set(js["pcc"]) >= {"fuel_l_per_100km", "speed_diff", "cost"}
    assert js["npc_lstm"]["fuel_l_per_100km"] is None and "missing" in js["npc_lstm"]


def test_aggregate_compares_on_common_roads_only() -> None:
    rows = _rows("pcc", "r1", lambda v: 30.0) + _rows("pcc", "r2", lambda v: 50.0)
    rows += _rows("cc", "r1", lambda v: 33.0)
    rows += _rows("cc", "r2", lambda v: 99.0, status="error")
    s = ev.aggregate(rows, ("pcc", "cc"))
    assert s["pcc"].roads == 1 and s["pcc"].fuel_l_per_100km == pytest.approx(30.0)
    assert s["cc"].failed_runs == 3
    assert s["pcc"].per_road["r2"]["fuel"] == pytest.approx(50.0)  # kept per road
    assert s["pcc"].saving_vs_cc_pct == pytest.approx(100 * 3.0 / 33.0)


def test_the_same_set_speed_figures_pair_each_run_with_cruise_control_at_its_target() -> None:
    rows = _rows("cc", "r1", lambda v: 40.0, bias=0.3) + _rows("cc", "r2", lambda v: 30.0,
                                                               bias=0.3)
    rows += _rows("npc_nvformer", "r1", lambda v: 38.0, bias=0.1)  # 5 % less, 0.2 slower
    rows += _rows("npc_nvformer", "r2", lambda v: 30.0, bias=0.3)  # the same
    rows += _rows("pcc", "r1", lambda v: 36.0, targets=(20.0, 21.0), bias=0.3)
    rows += _rows("pcc", "r2", lambda v: 30.0, targets=(20.0, 21.0, 23.0), bias=0.3)
    s = ev.aggregate(rows, ("pcc", "cc", "npc_nvformer"))
    n = s["npc_nvformer"]
    assert n.same_set_saving_vs_cc_pct == pytest.approx(2.5)
    assert n.same_set_speed_vs_cc_mps == pytest.approx(-0.1)
    assert n.same_set_pairs == 6
    assert s["pcc"].same_set_pairs == 5  # only the targets it drove
    assert s["pcc"].same_set_saving_vs_cc_pct == pytest.approx(100 * 4.0 / 40.0 * 2 / 5)
    assert s["cc"].same_set_saving_vs_cc_pct is None  # not against itself
    table = ev.markdown_table(s)
    assert "at the same set speed" in table and "NPC NVFormer +2.50 % at -0.10 m/s" in table
    assert ev.json_methods(s)["npc_nvformer"]["same_set_pairs"] == 6
    # without cruise control among the methods: no such figures, no note
    alone = ev.aggregate([r for r in rows if r["method"] != "cc"], ("pcc", "npc_nvformer"))
    assert alone["npc_nvformer"].same_set_saving_vs_cc_pct is None
    assert "same set speed" not in ev.markdown_table(alone)


def test_method_without_runs_is_missing_not_zero() -> None:
    s = ev.aggregate(_rows("pcc", "r1", lambda v: 30.0), ("pcc", "oracle"))
    assert s["oracle"].missing == "no completed runs"
    assert s["pcc"].gap_to_oracle_pct is None


def test_eval_trucks_are_new_trucks_at_loads_inside_the_fleet() -> None:
    from replay.truck.fleet import paper_fleet, world_fleet

    fleet = paper_fleet(0)
    a, b = ev.eval_truck(0), ev.eval_truck(1)
    for t in (a, b):
        assert 15_000.0 <= t.gross_mass_kg <= 49_000.0
        assert t.meta["vary_seed"] not in fleet.truck_seeds
    assert a.cda_m2 != b.cda_m2
    assert {ev.eval_truck(i).gross_mass_kg for i in range(5)} == set(ev.EVAL_MASSES_KG)
    assert all(m > 49_000.0 for m in ev.EXTRAPOLATION_MASSES_KG)
    est = ev.pcc_mass_estimate(0, a.gross_mass_kg, 8.5)
    assert 0.04 < abs(est / a.gross_mass_kg - 1.0) < 0.13
    wf = world_fleet(0)
    c = ev.eval_conditions(0, a, 1.0)
    assert c.truck_seed not in wf.truck_seeds
    assert c.trip_seed not in {t.seed for t in wf.trips}


def test_eval_pcc_reads_the_ecu_estimate_not_the_truth() -> None:
    for k in (0.0, 1.0):
        row = ev.run_one(ev.RunSpec("pcc", "crest", 21.0, 2, distance_m=300.0,
                                    approach_m=0.0, world_k=k))
        assert row["status"] == "ok", row
        assert row["est_mass_kg"] == row["world_ecu_mass_kg"] != row["mass_kg"]
        assert row["world_k"] == k and "world_tyre_class" in row
    # the PCC's model is the spec sheet and the ECU's mass, whatever the truth is
    truth = ev.eval_truck(2)
    c1 = ev.eval_conditions(2, truth, 1.0)
    c2 = replace(c1, gross_mass_kg=49_000.0, cda_m2=7.4, tyre_label_kg_per_t=8.0,
                 ambient_c=-15.0, wind_mean_mps=9.0)
    assert ev.pcc_vehicle_model(c1.ecu_values()) == ev.pcc_vehicle_model(c2.ecu_values())


def test_tiny_evaluation_end_to_end(tmp_path) -> None:
    cfg = ev.EvalConfig(methods=("pcc", "cc", "oracle", "npc_nvformer"), roads=("crest",),
                        targets=(20.5, 22.5), distance_m=700.0, approach_m=600.0, jobs=1,
                        progress=False, model_dir=str(tmp_path / "no-model"))
    res = ev.evaluate(cfg, tmp_path / "out", "tiny")
    ok = [r for r in res.rows if r["status"] == "ok"]
    assert len(ok) == 6, res.rows
    for r in ok:
        assert 600.0 < r["distance_m"] < 800.0 and r["fuel_l"] > 0.0
        if r["method"] != "cc":
            assert r["plans"] >= 5
    assert res.summary["npc_nvformer"].missing.startswith("model artifact")
    assert res.summary["oracle_dp"].fuel_l_per_100km is not None  # the DP's own bound
    js = res.to_json()
    assert set(js["methods"]) == set(cfg.methods) and "oracle_dp" in js
    for m in ("pcc", "cc", "oracle"):
        assert res.summary[m].fuel_l_per_100km is not None
    out = tmp_path / "out"
    assert (out / "table.md").read_text().count("| PCC |") == 1
    assert (out / "summary.png").stat().st_size > 0
    assert (out / "plots" / "crest.png").exists()
    with (out / "runs.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 6
    series = sorted((out / "runs").glob("*.csv"))
    assert len(series) == 6
    with series[0].open() as fh:
        head = next(csv.reader(fh))
    assert {"s", "v", "fuel_l", "engaged"} <= set(head)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["methods"]["npc_nvformer"]["fuel_l_per_100km"] is None


def test_cli_json_last_line(tmp_path, capsys) -> None:
    rc = main(["eval", "--scenarios", "flat", "--speeds", "21,22", "--distance", "400",
               "--approach", "0", "--jobs", "1", "--methods", "cc,pcc", "--json", "--no-progress",
               "--no-plots", "--out", str(tmp_path)])
    assert rc == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    doc = json.loads(last)
    assert set(doc["methods"]) == {"cc", "pcc"}
    assert np.isfinite(doc["methods"]["pcc"]["fuel_l_per_100km"])


def test_cli_rejects_unknown_names(tmp_path) -> None:
    assert main(["eval", "--methods", "magic", "--out", str(tmp_path)]) != 0
    assert main(["eval", "--scenarios", "atlantis", "--out", str(tmp_path)]) != 0
    assert main(["eval", "--approach", "-5", "--out", str(tmp_path)]) != 0
    assert main(["eval", "--approach", "50000", "--out", str(tmp_path)]) != 0


def test_subset_keeps_each_scenario_on_its_truck() -> None:
    from replay.truck.scenarios import scenario_names

    names = scenario_names()
    cfg = ev.EvalConfig(methods=("cc",), targets=(21.0,))
    full = {s.road: s.road_index for s in ev.specs_for(cfg, names, ("cc",), None)}
    sub = ev.specs_for(cfg, ("crest", "flat"), ("cc",), None)
    assert [s.road_index for s in sub] == [full["crest"], full["flat"]]
    assert all(s.approach_m == ev.APPROACH_M for s in sub)


def test_the_approach_is_driven_but_not_measured() -> None:
    cold = ev.run_one(ev.RunSpec("pcc", "crest", 21.0, 5, distance_m=600.0, approach_m=0.0))
    warm = ev.run_one(ev.RunSpec("pcc", "crest", 21.0, 5, distance_m=600.0,
                                 approach_m=1_500.0))
    for row in (cold, warm):
        assert row["status"] == "ok", row
        assert 590.0 < row["distance_m"] < 640.0 and row["plans"] >= 5
    # the same 600 m measured after a different start: close, not identical
    assert warm["fuel_l"] != cold["fuel_l"]
    assert warm["fuel_l"] == pytest.approx(cold["fuel_l"], rel=0.5)


def test_npc_method_drives_with_an_exported_model(tmp_path) -> None:
    """The NPC path of the evaluation with an (untrained) exported model: it must drive,
    plan and be reported like any other method (the shipped models are used by default)."""
    pytest.importorskip("torch")
    from models.dataset import DatasetConfig, build_windows
    from models.export import export_checkpoint
    from tests.model_fixtures import random_checkpoint
    from tests.synthetic_trips import synthetic_trips

    windows = build_windows(synthetic_trips(2, 1, 8.0, seed=2), DatasetConfig(stride=5))

    export_checkpoint(random_checkpoint("lstm", windows, seed=3), tmp_path / "lstm")
    cfg = ev.EvalConfig(methods=("npc_lstm",), roads=("flat",), targets=(21.0,),
                        distance_m=600.0, approach_m=0.0, jobs=1, progress=False, plots=False,
                        write_series=False, model_dir=str(tmp_path / "lstm"))
    res = ev.evaluate(cfg, None, "npc")
    (row,) = res.rows
    assert row["status"] == "ok", row
    assert row["plans"] >= 5 and 550.0 < row["distance_m"] < 700.0
    assert res.summary["npc_lstm"].fuel_l_per_100km is not None


def test_oracle_bound_rows_never_narrow_the_comparison() -> None:
    rows = _rows("pcc", "r1", lambda v: 30.0) + _rows("pcc", "r2", lambda v: 40.0)
    for road, forced in (("r1", 0), ("r2", 3)):
        for r in _rows("oracle", road, lambda v: 29.0):
            r.update(oracle_dp_l_per_100km=27.0, oracle_dp_mean_speed_mps=r["mean_speed_mps"],
                     oracle_dp_forced_moves=forced)
            rows.append(r)
    dp = ev.oracle_dp_rows(rows)
    assert {r["road"] for r in dp} == {"r1"}  # r2's bound is not drivable: left out
    s = ev.aggregate(rows + dp, ("pcc", "oracle", "oracle_dp"))
    assert s["pcc"].roads == 2 and s["pcc"].gap_to_oracle_pct == pytest.approx(
        100 * (35.0 - 29.0) / 29.0)
    assert s["oracle_dp"].missing == "not available on 1 of 2 roads (r2)"
    assert s["oracle_dp"].fuel_l_per_100km is None
    full = ev.aggregate([r for r in rows + dp if r["road"] == "r1"],
                        ("pcc", "oracle", "oracle_dp"))
    assert full["oracle_dp"].fuel_l_per_100km == pytest.approx(27.0)


def test_set_overrides_reach_the_gateway_and_bad_keys_fail_early(tmp_path, capsys) -> None:
    spec = ev.RunSpec("pcc", "flat", 21.0, 0, distance_m=500.0, approach_m=0.0,
                      overrides=(("planner.continuity_band_mps", 0.0),))
    row = ev.run_one(spec)
    assert row["status"] == "ok" and row["plans"] >= 5
    bad = ev.run_one(ev.RunSpec("pcc", "flat", 21.0, 0, distance_m=300.0, approach_m=0.0,
                                overrides=(("planner.indifference", 0.9),)))
    assert bad["status"] == "error" and "indifference" in bad["detail"]
    # the CLI checks the overrides before driving anything
    assert main(["eval", "--set", "planner.nope=1", "--out", str(tmp_path)]) != 0
    assert main(["eval", "--set", "planner.indifference=0.9", "--out", str(tmp_path)]) != 0
    rc = main(["eval", "--scenarios", "flat", "--speeds", "21", "--distance", "300",
               "--approach", "0", "--jobs", "1", "--methods", "cc,pcc", "--json",
               "--no-progress", "--no-plots", "--set", "planner.indifference=0",
               "--out", str(tmp_path / "ok")])
    assert rc == 0


def test_an_impossible_approach_is_an_error_row() -> None:
    for a in (-1.0, 50_000.0):
        row = ev.run_one(ev.RunSpec("cc", "flat", 21.0, 0, distance_m=200.0, approach_m=a))
        assert row["status"] == "error" and "approach" in row["detail"]


def test_worker_processes_give_the_serial_results(tmp_path, capsys) -> None:
    """--jobs 2 runs in spawned workers (replay.workers) and must change nothing."""
    docs = []
    for jobs in ("1", "2"):
        rc = main(["eval", "--scenarios", "flat", "--speeds", "21,22", "--distance", "400",
                   "--approach", "0", "--jobs", jobs, "--methods", "cc,pcc", "--json",
                   "--no-progress", "--no-plots", "--out", str(tmp_path / jobs)])
        assert rc == 0
        docs.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))
    assert docs[0]["methods"] == docs[1]["methods"]


def test_pcc_plan_unchanged_when_the_truth_changes() -> None:
    from gateway.plan.pcc import PccConfig, plan_pcc

    truth = ev.eval_truck(1)
    c1 = ev.eval_conditions(1, truth, 1.0)
    c2 = replace(c1, gross_mass_kg=20_000.0, trailer="container_flatbed", cda_m2=7.3,
                 tyre_label_kg_per_t=7.9, air_density=1.35, wind_mean_mps=8.0, wet_share=1.0)
    theta = np.radians(np.r_[np.full(20, 1.5), np.full(20, -2.0), np.zeros(20)])
    plans = [plan_pcc(ev.pcc_vehicle_model(c.ecu_values()), PccConfig(), theta, 21.0, 21.5)
             for c in (c1, c2)]
    assert np.array_equal(plans[0].v, plans[1].v) and np.array_equal(plans[0].f, plans[1].f)
    # ... and it does move with what the ECU reports
    c3 = replace(c1, ecu_mass_kg=c1.ecu_mass_kg * 1.3)
    p3 = plan_pcc(ev.pcc_vehicle_model(c3.ecu_values()), PccConfig(), theta, 21.0, 21.5)
    assert not np.array_equal(p3.f, plans[0].f)


def test_pcc_rule_plan_unchanged_when_the_truth_changes() -> None:
    from gateway.plan.pcc_rule import RulePccConfig, plan_rule

    truth = ev.eval_truck(3)
    c1 = ev.eval_conditions(3, truth, 1.0)
    c2 = replace(c1, gross_mass_kg=16_000.0, trailer="tanker", cda_m2=5.3,
                 tyre_label_kg_per_t=4.2, air_density=1.10, wind_mean_mps=10.0, wet_share=1.0)
    theta = np.arctan(np.r_[np.zeros(25), np.full(12, -0.03), np.full(10, 0.03), np.zeros(13)])
    plans = [plan_rule(ev.pcc_vehicle_model(c.ecu_values()), RulePccConfig(), theta, 21.0, 21.0)
             for c in (c1, c2)]
    assert np.array_equal(plans[0].v, plans[1].v) and np.array_equal(plans[0].T, plans[1].T)
    assert plans[0].info["mass_kg"] == c1.ecu_mass_kg != truth.gross_mass_kg
    c3 = replace(c1, ecu_mass_kg=c1.ecu_mass_kg * 1.3)  # what the ECU reports moves it
    p3 = plan_rule(ev.pcc_vehicle_model(c3.ecu_values()), RulePccConfig(), theta, 21.0, 21.0)
    assert not np.array_equal(p3.T, plans[0].T)


def test_pcc_rule_closed_loop_smoke(tmp_path, capsys) -> None:
    """``--methods pcc_rule``: 2 km of the crest road from a cold start, through the gateway."""
    rc = main(["eval", "--scenarios", "crest", "--speeds", "21", "--distance", "2000",
               "--approach", "0", "--jobs", "1", "--methods", "pcc_rule", "--json",
               "--no-progress", "--no-plots", "--out", str(tmp_path)])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(doc["methods"]) == {"pcc_rule"} and doc["world_k"] == 1.0
    assert np.isfinite(doc["methods"]["pcc_rule"]["fuel_l_per_100km"])
    with (tmp_path / "runs.csv").open() as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["status"] == "ok" and row["method"] == "pcc_rule", row
    assert float(row["engaged_share"]) > 0.8 and int(row["plans"]) >= 30
    assert int(row["plan_failures"]) == 0 and int(row["disengagements"]) == 0
    # the ECU's estimate, not the truck's true mass
    assert float(row["est_mass_kg"]) == float(row["world_ecu_mass_kg"]) != float(row["mass_kg"])
    assert abs(float(row["mean_speed_mps"]) - 21.0) < 8 / 3.6


def test_sensitivity_table(tmp_path) -> None:
    cfg = ev.EvalConfig(methods=("cc", "pcc", "pcc_rule", "oracle"), roads=("crest",),
                        distance_m=400.0,
                        approach_m=0.0, jobs=1, progress=False, plots=False,
                        write_series=False)
    doc = ev.sensitivity(cfg, tmp_path, ks=(0.0, 2.0))
    assert set(doc["oracle_headroom_pct"]) == {"0", "2"}
    for m in ("cc", "pcc", "pcc_rule", "oracle"):
        for k in ("0", "2"):
            assert np.isfinite(doc["methods"][m][k]["fuel"])
    assert doc["methods"]["cc"]["0"]["fuel"] != doc["methods"]["cc"]["2"]["fuel"]
    assert (tmp_path / "sensitivity.md").read_text().count("| CC |") == 1
    assert (tmp_path / "sensitivity.md").read_text().count("| Rule-based PCC") == 1
    assert (tmp_path / "k2" / "runs.csv").exists()


def test_a_road_whose_targets_no_method_holds_is_read_where_they_drove() -> None:
    """long_climb-like: every run 2-3 m/s below its target; a parabola through those
    points read at 21.5 m/s would extrapolate, so the road is read at the highest speed
    every method reached, and the table says so."""
    rows = []
    for m, a, bias in (("pcc", 40.0, -2.6), ("cc", 42.0, -2.9), ("oracle", 39.0, -2.5)):
        rows += _rows(m, "climb", lambda v, a=a: a + 4.0 * (v - 19.0) ** 2 + v, bias=bias)
        rows += _rows(m, "flat", lambda v, a=a: a - 10.0 + 0.5 * v)
    s = ev.aggregate(rows, ("pcc", "cc", "oracle"), degree=2)
    hi = 23.0 - 2.9  # cc's fastest run: the lowest top speed of the three
    assert ev.read_speeds({m: {"climb": [r for r in rows if r["method"] == m
                                         and r["road"] == "climb"]}
                           for m in ("pcc", "cc", "oracle")}, ("pcc", "cc", "oracle")) == {
        "climb": pytest.approx(hi)}
    for m, a in (("pcc", 40.0), ("cc", 42.0), ("oracle", 39.0)):
        assert s[m].per_road["climb"]["read_at_mps"] == pytest.approx(hi)
        assert s[m].per_road["climb"]["fuel"] == pytest.approx(a + 4.0 * (hi - 19.0) ** 2 + hi,
                                                               rel=1e-6)
        assert s[m].per_road["flat"]["read_at_mps"] == pytest.approx(21.5)
    assert s["pcc"].read_off == {"climb": pytest.approx(hi)} and s["pcc"].roads == 2
    assert "climb at" in ev.markdown_table(s)
    assert ev.json_methods(s)["pcc"]["read_off"] == s["pcc"].read_off


def test_a_road_with_no_speed_every_method_reached_is_left_out_and_named() -> None:
    rows = _rows("pcc", "r1", lambda v: 30.0) + _rows("cc", "r1", lambda v: 33.0)
    rows += _rows("pcc", "r2", lambda v: 50.0, bias=-4.0)  # pcc never above 19.6 m/s
    rows += _rows("cc", "r2", lambda v: 60.0, bias=+1.0)   # cc never below 20.4 m/s
    s = ev.aggregate(rows, ("pcc", "cc"))
    assert s["pcc"].roads == 1 and s["pcc"].fuel_l_per_100km == pytest.approx(30.0)
    assert s["pcc"].unread_roads == ["r2"] and s["pcc"].per_road["r2"]["read_at_mps"] is None
    assert "Left out of the averages" in ev.markdown_table(s)


def test_from_runs_rereads_a_table_and_a_rerun_method_replaces_its_runs(tmp_path,
                                                                       capsys) -> None:
    """``npc eval --from-runs A B``: A's table again from its runs.csv; a method B re-ran
    replaces A's runs of it; runs that do not make one table are an error."""
    base = ["eval", "--scenarios", "flat", "--speeds", "21,22", "--distance", "400",
            "--approach", "0", "--jobs", "1", "--json", "--no-progress", "--no-plots"]
    a, b, c, out = (tmp_path / k for k in ("a", "b", "c", "out"))
    assert main([*base, "--methods", "cc,pcc", "--out", str(a)]) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["eval", "--from-runs", str(a), "--json", "--out", str(out)]) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["methods"] == first["methods"]
    # pcc re-run on another world: B's pcc replaces A's, so the worlds mix -> an error
    assert main([*base, "--methods", "pcc", "--world", "0", "--out", str(b)]) == 0
    capsys.readouterr()
    assert main(["eval", "--from-runs", str(a), str(b), "--out", str(out)]) != 0
    assert "different worlds" in capsys.readouterr().err
    assert main([*base, "--methods", "pcc", "--mass-error-pct", "3", "--out", str(b)]) == 0
    capsys.readouterr()
    assert main(["eval", "--from-runs", str(a), str(b), "--out", str(out)]) != 0
    assert "different ECU mass errors" in capsys.readouterr().err
    # the same world: B's pcc rows are what the table reads (here: the same drives)
    assert main([*base, "--methods", "pcc", "--out", str(c)]) == 0
    capsys.readouterr()
    assert main(["eval", "--from-runs", str(a), str(c), "--json", "--out", str(out)]) == 0
    merged = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert merged["methods"]["pcc"] == first["methods"]["pcc"]
    assert (out / "sources.txt").read_text() == f"pcc: {c}\ncc: {a}\n"
    assert main(["eval", "--from-runs", str(tmp_path / "nothing"), "--out", str(out)]) != 0
    assert "no runs.csv" in capsys.readouterr().err


def test_hand_backs_are_summed_over_the_averaged_roads() -> None:
    rows = []
    for m in ("pcc", "cc", "npc_nvformer"):
        for road, fuel in (("r1", 30.0), ("r2", 40.0), ("r3", 50.0)):
            rs = _rows(m, road, lambda v, f=fuel: f)
            for k, r in enumerate(rs):
                r["disengagements"] = 0 if m == "cc" else k  # 0 + 1 + 2 per road
                r["plans"] = 0 if m == "cc" else 60  # CC: no gateway planned
                r["disengage_reasons"] = "retarder_active;speed_window" if k == 2 else \
                    ("speed_window" if k == 1 else "")
            rows += rs
    rows = [r for r in rows if not (r["method"] == "pcc" and r["road"] == "r3")]
    s = ev.aggregate(rows, ("pcc", "cc", "npc_nvformer"))
    n = s["npc_nvformer"]
    assert n.roads == 2 and n.handbacks == 6 and n.retarder_runs == 2  # r3 not averaged
    assert n.per_road["r3"]["handbacks"] == 3
    assert s["cc"].handbacks is None  # no gateway, nothing to hand back
    table = ev.markdown_table(s)
    assert "| Hand-backs (retarder runs) |" in table and "| 6 (2) | 2 | 6 |" in table
    assert ev.json_methods(s)["npc_nvformer"]["handbacks"] == 6
    # runs from before the column: unknown, not zero
    old = [{k: v for k, v in r.items() if k != "disengagements"} for r in rows]
    assert ev.aggregate(old, ("pcc", "npc_nvformer"))["npc_nvformer"].handbacks is None
