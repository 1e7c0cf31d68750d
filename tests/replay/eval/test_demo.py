"""``npc demo``: outputs and their honesty (the model missing is said, never faked)."""

from __future__ import annotations

import json

import pytest

from gateway.cli import main
from gateway.plan.predict import default_model_dir

HAVE_MODEL = (default_model_dir() / "step.onnx").is_file()


def test_demo_writes_recordings_summary_and_plot(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--distance", "1500", "--predictor",
               "test-double", "--json"])
    assert rc == 0
    for name in ("npc.mcap", "cc.mcap", "summary.json", "comparison.png"):
        assert (out / name).stat().st_size > 1000, name
    summary = json.loads((out / "summary.json").read_text())
    for run in ("npc", "cc"):
        for key in ("fuel_l_per_100km", "mean_speed_mps", "duration_s"):
            assert summary[run][key] > 0
        assert 1490 < summary[run]["distance_m"] < 1600
    assert "TEST DOUBLE" in summary["npc"]["predictor"]
    # the demo's NPC keeps cruise control's arrival: said in the summary
    assert summary["npc_settings"] == {"planner.arrival": "cruise",
                                       "planner.arrival_price": 1.0}
    assert summary["npc"]["tsc1_frames"] > 1000 and summary["npc"]["plans"] > 10
    # cruise control at NPC's mean speed: the fuel comparison that does not reward slowness
    eq, cmp_ = summary["cc_equal_speed"], summary["comparison"]
    assert abs(eq["mean_speed_mps"] - summary["npc"]["mean_speed_mps"]) <= 0.05
    assert 15.0 < eq["set_speed_mps"] < 30.0 and 1 <= eq["runs"] <= 6
    assert cmp_["speed_diff_equal_speed_mps"] == pytest.approx(
        summary["npc"]["mean_speed_mps"] - eq["mean_speed_mps"])
    saving = (eq["fuel_l_per_100km"] - summary["npc"]["fuel_l_per_100km"]) \
        / eq["fuel_l_per_100km"] * 100.0
    assert cmp_["fuel_saving_equal_speed_pct"] == pytest.approx(saving)
    assert cmp_["meets_target"] == (cmp_["fuel_saving_pct"] >= 2.0
                                    and cmp_["speed_diff_mps"] >= -0.2)
    printed = capsys.readouterr().out
    assert "TEST DOUBLE" in printed and "cruise control" in printed
    assert "at equal mean speed" in printed and "CC, equal speed" in printed
    assert json.loads(printed.strip().splitlines()[-1]) == summary
    # the recording is a gateway recording: plans and TSC1 frames replay from it
    from replay.eval.closed_loop import recorded_outputs

    rec = recorded_outputs(out / "npc.mcap")
    assert len(rec.plans) == summary["npc"]["plans"]
    # simulated time: both recordings start at the default --start-time (not 1970)
    from mcap.reader import make_reader

    from replay.mcap.start_time import DEFAULT_START_TIME, parse_start_time

    start = parse_start_time(DEFAULT_START_TIME)
    for name in ("npc.mcap", "cc.mcap"):
        with (out / name).open("rb") as fh:
            first = make_reader(fh).get_summary().statistics.message_start_time
        assert start <= first < start + 10**9, name


@pytest.mark.skipif(HAVE_MODEL, reason="a shipped model exists")
def test_demo_without_shipped_model_says_so(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path / "d"), "--distance", "1000"])
    assert rc != 0
    err = capsys.readouterr().err
    assert "shipped model is missing" in err and "test-double" in err
    assert not (tmp_path / "d" / "summary.json").exists()


@pytest.mark.skipif(not HAVE_MODEL, reason="no shipped model in models/artifacts/nvformer")
def test_demo_with_shipped_model(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--distance", "1500"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["npc"]["predictor"].startswith("onnx")


def test_demo_settings_are_overridable_and_checked_before_anything_drives(tmp_path, capsys):
    from replay.eval.demo import DEMO_SETTINGS, demo_config, toml_setting

    assert demo_config().planner.arrival == DEMO_SETTINGS["planner.arrival"] == "cruise"
    cfg = demo_config(overrides={"planner.arrival": "target"})
    assert cfg.planner.arrival == "target" and cfg.planner.arrival_price == 1.0
    out = tmp_path / "bad"
    assert main(["demo", "--out", str(out), "--distance", "1000", "--predictor",
                 "test-double", "--set", "planner.arrival=\"soon\""]) != 0
    assert "planner.arrival" in capsys.readouterr().err
    assert not out.exists()  # nothing drove, nothing written
    # the realtime gateway gets the same settings as npc run --set arguments (TOML values)
    from gateway.service.run_cli import parse_override

    for key, value in {**DEMO_SETTINGS, "planner.physics_seeds": False, "x": 16}.items():
        assert parse_override(toml_setting(key, value)) == (key, value)


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_MODEL, reason="no shipped model in models/artifacts/nvformer")
def test_the_demo_meets_its_claim_on_the_whole_route(tmp_path):
    """The product's claim on `make demo`'s drive (simulated time, deterministic): with
    the shipped model NPC uses at least 2 % less fuel than cruise control at the same set
    speed, within 0.2 m/s of its mean speed; PCC is in the summary. A retrained model or
    a planner change that loses it fails here, not in front of a new user."""
    from replay.eval.demo import run_demo

    res = run_demo(tmp_path / "demo")
    cmp_ = res["comparison"]
    assert cmp_["meets_target"], cmp_
    assert cmp_["fuel_saving_pct"] >= 2.0 and cmp_["speed_diff_mps"] >= -0.2
    assert res["npc"]["plan_failures"] <= 2 and res["npc"]["engaged_share"] > 0.8
    assert 30.0 < res["pcc"]["fuel_l_per_100km"] < res["cc"]["fuel_l_per_100km"]
    assert "pcc_saving_vs_cc_pct" in cmp_ and (tmp_path / "demo" / "comparison.png").is_file()
