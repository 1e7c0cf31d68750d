"""When the truck's own cruise control would arrive (gateway.plan.arrival) and the
schedule that prices time by it (gateway.plan.planner.Schedule, planner.arrival)."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.errors import ConfigError
from gateway.plan.arrival import CruiseArrival, CruiseReference, cruise_step
from gateway.plan.pcc import PccVehicleModel
from gateway.plan.planner import Planner, PlanStepConfig, Schedule
from gateway.plan.road import Route, RouteTracker
from gateway.plan.seeds import PhysicsSeeds
from gateway.plan.testing import PhysicsTestDoublePredictor
from gateway.plan.types import PlanningError
from gateway.service.config import load_config
from tests.gateway.plan.test_planner import filled_store

MODEL = PccVehicleModel(mass_kg=40_000.0)
V_SET = 22.0
OVER = 5.0 / 3.6


def graded(grade_pct: float, length_m: float = 20_000.0, flat_m: float = 0.0) -> RouteTracker:
    """``flat_m`` of flat road, then ``grade_pct`` for the rest."""
    s = np.arange(0.0, length_m + 1.0, 50.0)
    g = np.where(s < flat_m, 0.0, grade_pct)
    return RouteTracker(Route.from_grade(s, g))


def test_the_cruise_step_holds_the_set_speed_where_the_engine_can():
    assert cruise_step(MODEL, V_SET, 0.0, V_SET, V_SET + OVER) == pytest.approx(V_SET, abs=0.03)
    # a gentle grade either way: still the set speed
    assert cruise_step(MODEL, V_SET, 0.005, V_SET, V_SET + OVER) == pytest.approx(V_SET, abs=0.03)
    assert cruise_step(MODEL, V_SET, -0.003, V_SET, V_SET + OVER) == pytest.approx(V_SET,
                                                                                   abs=0.03)


def test_the_cruise_step_coasts_faster_downhill_and_slows_at_full_load_uphill():
    down = cruise_step(MODEL, V_SET, -0.05, V_SET, V_SET + OVER)
    assert V_SET + 0.1 < down <= V_SET + OVER  # gravity carries it above the set speed
    assert cruise_step(MODEL, V_SET + OVER, -0.05, V_SET, V_SET + OVER) == pytest.approx(
        V_SET + OVER, abs=1e-9)  # the downhill control holds it at set + overspeed
    up = cruise_step(MODEL, V_SET, 0.06, V_SET, V_SET + OVER)
    assert up < V_SET - 0.1  # full load cannot hold 22 m/s on 6 %
    # above the set speed on a flat road it coasts back down, not below the set speed
    back = cruise_step(MODEL, V_SET + 1.0, 0.0, V_SET, V_SET + OVER)
    assert V_SET <= back < V_SET + 1.0


def test_on_a_flat_road_cruise_control_arrives_as_driving_at_the_set_speed():
    ref = CruiseReference(MODEL, graded(0.0), V_SET, s0=1000.0, v0=V_SET)
    assert ref.elapsed(500.0) == 0.0  # before the start
    assert ref.elapsed(1000.0) == 0.0
    for s in (1025.0, 3000.0, 9000.0):
        assert ref.elapsed(s) == pytest.approx((s - 1000.0) / V_SET, rel=2e-3)
    # past the route's end the road is flat: the same rule
    assert ref.elapsed(30_000.0) == pytest.approx(29_000.0 / V_SET, rel=2e-3)


def test_on_a_descent_cruise_control_runs_ahead_of_the_set_speed_and_stays_below_the_cap():
    ref = CruiseReference(MODEL, graded(-4.0, flat_m=2000.0), V_SET, s0=0.0, v0=V_SET)
    t = ref.elapsed(12_000.0)
    assert t < 12_000.0 / V_SET - 10.0  # well ahead of the set speed's schedule
    v = np.array([ref.speed(s) for s in np.arange(0.0, 12_000.0, 50.0)])
    assert v.max() <= V_SET + OVER + 1e-9
    assert v.max() == pytest.approx(V_SET + OVER, abs=1e-6)  # the long descent reaches it
    assert np.all(v[:40] == pytest.approx(V_SET, abs=0.05))  # flat lead-in at the set speed
    # elapsed is the integral of ds / v: monotone, consistent with the speeds
    ts = np.array([ref.elapsed(s) for s in np.arange(0.0, 12_000.0, 50.0)])
    assert np.all(np.diff(ts) > 0)


def test_on_a_climb_cruise_control_falls_behind_the_set_speed():
    ref = CruiseReference(MODEL, graded(5.0, flat_m=1000.0), V_SET, s0=0.0, v0=V_SET)
    assert ref.elapsed(6000.0) > 6000.0 / V_SET + 10.0
    assert ref.speed(6000.0) < V_SET - 2.0


def test_the_route_limit_caps_cruise_control_on_a_descent():
    s = np.arange(0.0, 20_001.0, 50.0)
    z = -0.04 * s
    lim = np.full(s.shape, V_SET + 0.5)
    ref = CruiseReference(MODEL, RouteTracker(Route.from_arrays(s, z, lim)), V_SET, 0.0, V_SET)
    ref.elapsed(8000.0)
    assert max(ref.speed(x) for x in np.arange(0.0, 8000.0, 50.0)) <= V_SET + 0.5 + 1e-9


def test_the_reference_refuses_non_finite_starts_and_distances():
    with pytest.raises(PlanningError, match="finite start"):
        CruiseReference(MODEL, graded(0.0), float("nan"), 0.0, V_SET)
    with pytest.raises(PlanningError, match="finite start"):
        CruiseReference(MODEL, graded(0.0), V_SET, 0.0, 0.0)
    ref = CruiseReference(MODEL, graded(0.0), V_SET, 0.0, V_SET)
    with pytest.raises(PlanningError, match="non-finite"):
        ref.elapsed(float("inf"))
    with pytest.raises(PlanningError, match="needs the route"):
        CruiseArrival(lambda m: MODEL, None).start(0.0, V_SET, V_SET, None)


def test_the_schedule_with_cruise_arrival_is_late_against_cruise_control_not_the_target():
    route = graded(-4.0, flat_m=1000.0)
    masses = []

    def model_at(m):
        masses.append(m)
        return MODEL

    sch = Schedule(10.0, reference=CruiseArrival(model_at, route))
    plain = Schedule(10.0)
    assert sch.factor(0.0, 0.0, V_SET, V_SET, 38_000.0) == 1.0
    assert masses == [38_000.0]  # the reference is in the model at the truck's mass
    ref = CruiseReference(MODEL, route, V_SET, 0.0, V_SET)
    plain.factor(0.0, 0.0, V_SET)
    for s in np.arange(50.0, 5001.0, 50.0):  # the truck drove at exactly the set speed
        t = s / V_SET
        f = sch.factor(t, s, V_SET, V_SET, 38_000.0)
        assert plain.factor(t, s, V_SET) == pytest.approx(1.0)
    assert sch.late_s == pytest.approx(t - ref.elapsed(s))  # cruise control was faster
    assert sch.late_s > 5.0 and f == pytest.approx(min(1.0 + sch.late_s / 10.0, 2.0))
    # a new target restarts the reference from the present place and speed
    assert sch.factor(t + 1.0, s + 20.0, 21.0, 21.5, 38_000.0) == 1.0
    assert sch.late_s == 0.0 and len(masses) == 2


def _route_flat() -> RouteTracker:
    return graded(0.0, length_m=150_000.0)


def test_the_planner_with_cruise_arrival_prices_time_by_cruise_controls_schedule():
    st = filled_store()
    cfg = PlanStepConfig(cost="time", schedule_tau_s=30.0, arrival="cruise")
    p = Planner(PhysicsTestDoublePredictor(), _route_flat(), config=cfg,
                seeds=PhysicsSeeds(MODEL))
    s0 = st.s_last
    p.plan(0.0, st, 22.0, s_now=s0, v_target=22.0)
    late = p.plan(10.0, st, 22.0, s_now=s0 + 110.0, v_target=22.0)
    # on a flat road cruise control drives at the set speed: 5 s late, as with "target"
    assert late.info["late_s"] == pytest.approx(5.0, abs=0.05)
    with pytest.raises(ValueError, match="physics seeds"):
        Planner(PhysicsTestDoublePredictor(), _route_flat(), config=cfg)
    with pytest.raises(ValueError, match="arrival must be"):
        Planner(PhysicsTestDoublePredictor(), _route_flat(),
                config=PlanStepConfig(arrival="bus"), seeds=PhysicsSeeds(MODEL))


def test_the_configuration_checks_cruise_arrival_and_its_requirements():
    ok = load_config(None, {"planner.arrival": "cruise", "planner.schedule_tau_s": 10.0})
    assert ok.planner.arrival == "cruise"
    # the arrival's price alone keeps a schedule too
    assert load_config(None, {"planner.arrival": "cruise",
                              "planner.arrival_price": 2.0}).planner.arrival_price == 2.0
    for bad in ({"planner.arrival": "late"},
                {"planner.arrival": "cruise", "planner.schedule_tau_s": 0.0},
                {"planner.arrival": "cruise", "planner.schedule_tau_s": 10.0,
                 "planner.cost": "paper"},
                {"planner.arrival": "cruise", "planner.schedule_tau_s": 10.0,
                 "planner.physics_seeds": False},
                {"planner.cruise_overspeed_mps": 6.0},
                {"planner.arrival_price": -1.0},
                {"planner.arrival_price": 1.0, "planner.cost": "paper"}):
        with pytest.raises(ConfigError, match="planner"):
            load_config(None, bad)


def test_the_arrival_prices_only_the_seconds_over_its_budget():
    from gateway.features import DS, L_F
    from gateway.plan.optimize import Arrival, Optimizer, OptimizerConfig, durations

    fut = np.zeros((3, L_F, 3))
    for i, v in enumerate((21.0, 22.0, 23.0)):
        fut[i, :, 0] = v
    pred = np.full((3, L_F, 3), 0.01)
    pred[:, :, 2] = np.array([0.010, 0.011, 0.013])[:, None]  # faster costs more fuel
    dur = durations(fut, DS)
    o = Optimizer(OptimizerConfig(indifference=0.0))
    lam = 0.002
    plain = o.costs(fut, pred, 22.0, lam)[0]
    budget = float(dur[1])  # 22 m/s is exactly on time
    timed = o.costs(fut, pred, 22.0, lam, arrival=Arrival(budget, 0.05))[0]
    np.testing.assert_allclose(timed[1:], plain[1:])  # on time or early: no change
    assert timed[0] == pytest.approx(plain[0] + 0.05 * (dur[0] - budget))
    assert o.optimize(0.0, fut, pred, 22.0, 0.0, time_price=lam).index == 0  # slow: cheap
    pick = o.optimize(0.0, fut, pred, 22.0, 0.0, time_price=lam, arrival=Arrival(budget, 0.05))
    assert pick.index == 1  # being late now costs more than the fuel it saves
    # without a price of time (the paper's cost) the arrival has no seconds to price
    np.testing.assert_allclose(o.costs(fut, pred, 22.0, 0.0, arrival=Arrival(0.0, 1.0))[0],
                               o.costs(fut, pred, 22.0, 0.0)[0])


def test_the_schedules_budget_is_its_time_over_the_look_ahead_less_the_lateness():
    sch = Schedule(0.0)
    with pytest.raises(PlanningError, match="not started"):
        sch.budget(0.0, 3000.0)
    sch.factor(0.0, 0.0, 20.0)
    assert sch.budget(0.0, 3000.0) == pytest.approx(150.0)
    sch.factor(15.0, 200.0, 20.0)  # 5 s late
    assert sch.budget(200.0, 3200.0) == pytest.approx(145.0)
    route = graded(-4.0, flat_m=1000.0)
    cr = Schedule(0.0, reference=CruiseArrival(lambda m: MODEL, route))
    cr.factor(0.0, 0.0, V_SET, V_SET)
    ref = CruiseReference(MODEL, route, V_SET, 0.0, V_SET)
    assert cr.budget(0.0, 3000.0) == pytest.approx(ref.elapsed(3000.0))
    assert cr.budget(0.0, 3000.0) < 3000.0 / V_SET  # the descent: cruise control is faster


def test_the_planner_with_an_arrival_price_keeps_to_the_schedule_at_the_horizon():
    st = filled_store()
    s0 = st.s_last
    base = dict(cost="time", arrival="cruise")
    p = Planner(PhysicsTestDoublePredictor(), _route_flat(),
                config=PlanStepConfig(**base, arrival_price=2.0), seeds=PhysicsSeeds(MODEL))
    p.plan(0.0, st, 22.0, s_now=s0, v_target=22.0)
    late = p.plan(10.0, st, 22.0, s_now=s0 + 110.0, v_target=22.0)  # 5 s late
    assert late.info["late_s"] == pytest.approx(5.0, abs=0.05)
    # the flat road at the set speed: 3 km in 136.4 s, less the 5 s already lost
    assert late.info["arrival_budget_s"] == pytest.approx(3000.0 / 22.0 - 5.0, abs=0.2)
    # the price of time itself stays the flat one without a schedule tau
    p0 = Planner(PhysicsTestDoublePredictor(), _route_flat(), config=PlanStepConfig(**base,
                 schedule_tau_s=0.0, arrival_price=2.0), seeds=PhysicsSeeds(MODEL))
    first = p0.plan(0.0, st, 22.0, s_now=s0, v_target=22.0)
    assert first.info["time_price"] == pytest.approx(p0.price_of_time(22.0))
    # late, the plan is no slower than without the arrival's price
    q = Planner(PhysicsTestDoublePredictor(), _route_flat(),
                config=PlanStepConfig(cost="time"), seeds=PhysicsSeeds(MODEL))
    q.plan(0.0, st, 22.0, s_now=s0, v_target=22.0)
    free = q.plan(10.0, st, 22.0, s_now=s0 + 110.0, v_target=22.0)
    assert late.v.mean() >= free.v.mean() - 1e-9
