"""The oracle: true physics matches the plant; whole-route DP beats cruise at equal time."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.features import DS, L_F
from gateway.plan.types import PlanningError
from gateway.service.config import GatewayConfig, with_target
from gateway.service.core import GatewayCore
from replay.eval.closed_loop import route_from_road, run_closed_loop
from replay.eval.oracle import OraclePlanner, TrueDriveline, route_slopes, solve_oracle
from replay.truck.cruise import CruiseController
from replay.truck.params import TruckParams
from replay.truck.plant import GradeRoad
from replay.truck.rig import TruckRig
from replay.truck.scenarios import load_scenario
from replay.truck.simulate import simulate

VT = 22.0


@pytest.fixture(scope="module")
def truck() -> TruckParams:
    return TruckParams.default().vary(9100, 3.0).with_gross_mass(40_000.0)


@pytest.fixture(scope="module")
def hill():
    return load_scenario("crest").section(0.0, 4_000.0, name="crest-4km")


@pytest.mark.parametrize(("mass", "grade"), [(40_000.0, 0.0), (17_000.0, 0.0),
                                             (40_000.0, 0.02)])
def test_true_model_matches_the_plant_at_steady_speed(mass: float, grade: float) -> None:
    p = TruckParams.default().vary(9101, 3.0).with_gross_mass(mass)
    tr = simulate(p, GradeRoad(grade), CruiseController(VT, mass_kg=mass), 2500.0, v0=VT)
    a = tr.arrays
    i = int(np.searchsorted(a["s"], 1000.0))
    plant = (a["fuel_l"][-1] - a["fuel_l"][i]) / (a["s"][-1] - a["s"][i]) * 1e5
    t = TrueDriveline(p).transitions(np.array([VT]), np.array([VT]),
                                     np.array([np.arctan(grade)]), DS)
    model = float(t.fuel_l[0]) / DS * 1e5
    assert model == pytest.approx(plant, rel=0.02)


def test_time_budget_is_met(truck: TruckParams) -> None:
    road = load_scenario("undulating_short").section(0.0, 4_000.0)
    theta = route_slopes(road.altitude_at, road.length)
    sol = solve_oracle(truck, theta, VT, VT)
    assert sol.duration_s <= road.length / VT * 1.0001
    assert sol.mean_speed_mps == pytest.approx(VT, rel=0.01)
    slower = solve_oracle(truck, theta, VT - 1.5, VT)
    assert slower.duration_s > sol.duration_s
    # more time, less fuel (counting the kinetic energy left at the end)
    assert slower.fuel_l + slower.terminal_l < sol.fuel_l + sol.terminal_l
    # a budget no 40 t truck can meet (2 km of 5 % climb): the fastest there is
    fast = solve_oracle(truck, np.full(40, np.arctan(0.05)), VT, VT)
    assert fast.duration_s > 2_000.0 / VT and np.isfinite(fast.fuel_l)


def test_oracle_beats_cruise_control_at_equal_time(truck: TruckParams, hill) -> None:
    rig = TruckRig(truck, hill, CruiseController(VT, mass_kg=truck.gross_mass_kg), v0=VT)
    cc = run_closed_loop(rig, None, distance_m=hill.length)
    theta = route_slopes(hill.altitude_at, hill.length)
    sol = solve_oracle(truck, theta, VT, VT, duration_s=cc.sim_s)
    assert sol.duration_s <= cc.sim_s * 1.0001
    assert sol.fuel_l < cc.fuel_l  # the lower bound for the time CC takes
    # and driven in the closed loop through the gateway's controller and supervisor
    cfg = with_target(GatewayConfig(), VT)
    core = GatewayCore(cfg, None, route_from_road(hill),
                       planner_factory=lambda c, tr: OraclePlanner(truck, sol, tr))
    rig2 = TruckRig(truck, hill, CruiseController(VT, mass_kg=truck.gross_mass_kg), v0=VT)
    res = run_closed_loop(rig2, core, distance_m=hill.length)
    assert res.plans > 50 and res.plan_failures == 0
    assert res.engaged_s > 0.8 * res.sim_s
    assert res.sim_s == pytest.approx(cc.sim_s, rel=0.02)
    assert res.fuel_l < cc.fuel_l


def test_planner_follows_the_solution_and_pads_the_end(truck: TruckParams, hill) -> None:
    theta = route_slopes(hill.altitude_at, hill.length)
    sol = solve_oracle(truck, theta, VT, VT)
    pl = OraclePlanner(truck, sol)
    p = pl.plan(1.0, None, VT, s_now=0.0)
    assert p.v.shape == (L_F,) and p.is_finite()
    np.testing.assert_allclose(p.v, sol.trajectory.v[0, :L_F])
    end = pl.plan(2.0, None, VT, s_now=hill.length - 500.0)  # 10 stages left
    assert end.v.shape == (L_F,) and np.all(end.v[10:] == end.v[9])
    with pytest.raises(PlanningError):
        pl.plan(3.0, None, VT, s_now=hill.length + 1000.0)
    with pytest.raises(PlanningError):
        pl.plan(3.0, None, None, s_now=100.0)
    # a solution that starts further down the route (after an approach): the same plan
    shifted = OraclePlanner(truck, sol, s_offset_m=12_000.0)
    q = shifted.plan(1.0, None, VT, s_now=12_000.0)
    np.testing.assert_allclose(q.v, p.v)
    np.testing.assert_allclose(q.f, p.f)
    assert q.s_start == 12_000.0
    with pytest.raises(PlanningError, match="outside the route"):
        shifted.plan(1.0, None, VT, s_now=11_000.0)  # still on the approach
