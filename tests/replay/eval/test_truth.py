"""The perfect-model predictor: the plant's own physics, candidate by candidate."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.features import DS, L_F
from replay.eval.truth import TruthPredictor, start_speeds
from replay.truck.params import TruckParams
from replay.truck.plant import GradeRoad, Plant


def _steady(v: float, grade: float = 0.0, n: int = 1) -> np.ndarray:
    fut = np.zeros((n, L_F, 3))
    fut[:, :, 0] = v
    fut[:, :, 2] = np.arctan(grade)
    return fut


def test_start_speed_follows_from_the_first_point():
    fut = _steady(22.0, n=2)
    fut[1, 0, 0] = 23.0
    fut[1, 0, 1] = (23.0 ** 2 - 21.0 ** 2) / (2 * DS)
    assert start_speeds(fut) == pytest.approx([22.0, 21.0])


def test_steady_fuel_matches_the_plant_on_the_flat():
    params = TruckParams.default(40_000.0)
    plant = Plant(params, GradeRoad(0.0), v0=22.0)
    from replay.truck.cruise import CruiseController

    cc = CruiseController(22.0, mass_kg=params.gross_mass_kg)
    for _ in range(6000):  # settle
        plant.step(0.01, cc.demand(plant.v, plant.state.torque_pct, 0.01))
    s0, f0 = plant.s, plant.fuel_l
    for _ in range(20_000):
        plant.step(0.01, cc.demand(plant.v, plant.state.torque_pct, 0.01))
    plant_l_per_m = (plant.fuel_l - f0) / (plant.s - s0)
    pred = TruthPredictor(params).predict(None, None, _steady(22.0))
    truth_l_per_m = float(pred[0, :, 2].sum()) / (L_F * DS)
    assert truth_l_per_m == pytest.approx(plant_l_per_m, rel=0.03)
    assert float(pred[0, 5, 1]) == pytest.approx(plant.state.engine_rpm, rel=0.02)


def test_climbs_cost_more_and_heavier_trucks_more_again():
    flat = TruthPredictor(TruckParams.default(40_000.0)).predict(None, None, _steady(22.0))
    climb = TruthPredictor(TruckParams.default(40_000.0)).predict(None, None,
                                                                  _steady(22.0, 0.01))
    light = TruthPredictor(TruckParams.default(20_000.0)).predict(None, None,
                                                                  _steady(22.0, 0.01))
    f = [float(x[0, :, 2].sum()) for x in (flat, climb, light)]
    assert f[1] > 1.5 * f[0] and f[2] < f[1]


def test_a_climb_beyond_full_load_is_flagged():
    ans = TruthPredictor(TruckParams.default(40_000.0)).answer(_steady(24.0, 0.06))
    assert ans.over_full_load[0] > 0
    assert TruthPredictor(TruckParams.default(40_000.0)).answer(
        _steady(22.0)).over_full_load[0] == 0


def test_npc_truth_drives_in_the_closed_loop():
    from replay.eval import table2 as ev

    row = ev.run_one(ev.RunSpec("npc_truth", "crest", 21.0, 0, distance_m=2500.0,
                                approach_m=0.0))
    assert row["status"] == "ok", row["detail"]
    # from a cold start the first request can come before any history: one failure at most
    assert row["plans"] > 20 and row["plan_failures"] <= 1 and row["engaged_share"] > 0.5
