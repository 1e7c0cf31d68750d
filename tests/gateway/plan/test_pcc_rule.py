"""Rule-based PCC (VECTO-style): crest, dip, flat, the speed limits swept, the mass it
uses and the planning interface."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.features import DS, L_F
from gateway.plan.pcc import PccVehicleModel
from gateway.plan.pcc_rule import RulePccConfig, RulePccPlanner, build_planner, plan_rule
from gateway.plan.road import Route, RouteTracker
from gateway.plan.types import Plan, PlanningError
from gateway.service.config import GatewayConfig

MODEL = PccVehicleModel(mass_kg=40_000.0)
CFG = RulePccConfig()
KMH = 1.0 / 3.6
VT = 22.0


def road(*parts: tuple[int, float]) -> np.ndarray:
    """Slopes [rad] of ``L_F`` stages from (stages, grade) parts, flat to the end."""
    g = np.concatenate([np.full(n, grade) for n, grade in parts])
    return np.arctan(np.concatenate([g, np.zeros(L_F - g.size)]))


def test_flat_road_holds_the_set_speed() -> None:
    p = plan_rule(MODEL, CFG, np.zeros(L_F), VT, VT)
    assert isinstance(p, Plan) and p.is_finite()
    assert np.allclose(p.v, VT) and p.info["coast_stages"] == 0
    assert np.all(p.T > 10.0) and np.ptp(p.T) < 1e-9 and np.all(p.f > 0)


def test_before_a_crest_the_speed_drops_within_8_kmh_and_returns() -> None:
    # flat, then a 3 % descent from stage 30 (the crest at 1,500 m), flat after it
    p = plan_rule(MODEL, CFG, road((30, 0.0), (12, -0.03)), VT, VT)
    before = p.v[:30]
    assert before.min() < VT - 0.5  # it lets the speed drop before the crest ...
    assert before.min() >= VT - 8 * KMH - 1e-9  # ... by at most 8 km/h
    first_coast = int(np.flatnonzero(p.T[:30] == 0.0)[0])
    assert 0 < first_coast < 30 and np.all(p.T[first_coast:30] == 0.0)  # coasting
    assert (30 - first_coast) * DS <= CFG.preview_crest_m
    assert p.v.max() <= VT + 5 * KMH + 1e-9
    assert p.v[-1] == pytest.approx(VT) and np.allclose(p.v[-8:], VT)  # back to the set speed


def test_a_crest_beyond_the_preview_is_not_prepared_for() -> None:
    p = plan_rule(MODEL, CFG, road((45, 0.0), (10, -0.03)), VT, VT)
    n_far = int((45 * DS - CFG.preview_crest_m) / DS)
    assert np.allclose(p.v[:n_far], VT) and np.all(p.T[:n_far] > 0)


def test_before_a_dip_it_coasts_within_5_kmh_over() -> None:
    # flat, a 3 % descent from stage 15, then a 3 % climb: a dip
    p = plan_rule(MODEL, CFG, road((15, 0.0), (10, -0.03), (15, 0.03)), VT, VT)
    coast = np.flatnonzero(p.T[:15] <= 0.5)
    assert coast.size > 0 and (15 - coast[0]) * DS <= CFG.preview_dip_m
    assert np.all(p.T[coast[0]:25] <= 0.5)  # coasts from there through the descent
    assert p.v[:25].max() > VT + 0.5  # the descent is let run above the set speed ...
    assert p.v.max() <= VT + 5 * KMH + 1e-9  # ... by at most 5 km/h
    assert p.v.min() >= VT - 8 * KMH - 1e-9


def test_a_dip_further_than_1000_m_waits() -> None:
    p = plan_rule(MODEL, CFG, road((35, 0.0), (8, -0.03), (10, 0.03)), VT, VT)
    n_far = int((35 * DS - CFG.preview_dip_m) / DS)
    assert np.allclose(p.v[:n_far], VT) and np.all(p.T[:n_far] > 0)


def test_limits_are_never_exceeded_swept() -> None:
    rng = np.random.default_rng(7)
    for case in range(120):
        vt = float(rng.choice((19.44, 20.28, 21.11, 21.94, 22.78, 23.61)))
        mass = float(rng.uniform(15_000.0, 49_000.0))
        kind = case % 3
        if kind == 0:  # random hills
            grades = np.repeat(rng.uniform(-0.05, 0.05, 12), 5)
        elif kind == 1:  # a single steep crest somewhere
            grades = np.zeros(L_F)
            a = int(rng.integers(0, 50))
            grades[max(a - 10, 0):a] = rng.uniform(0.0, 0.06)
            grades[a:a + 15] = -rng.uniform(0.01, 0.07)
        else:  # smooth undulation
            grades = 0.04 * np.sin(np.arange(L_F) / rng.uniform(3.0, 12.0))
        v0 = float(rng.uniform(vt - 4.0, vt + 3.0))  # also starting outside the window
        p = plan_rule(PccVehicleModel(mass_kg=mass), CFG, np.arctan(grades), v0, vt)
        lo, hi = CFG.window(vt)
        assert p.is_finite(), case
        assert np.all(p.v >= lo - 1e-9) and np.all(p.v <= hi + 1e-9), case
        assert lo >= vt - 8 * KMH - 1e-9 and hi <= vt + 5 * KMH + 1e-9
        assert np.all(p.v >= CFG.v_min) and np.all(p.v <= CFG.v_max), case
        assert np.all(p.T >= 0.0) and np.all(p.T <= 100.0 + 1e-6), case
        assert np.all(p.f >= 0.0), case


def test_the_plan_follows_the_mass_it_is_given() -> None:
    """The rule knows the mass only from its model (the caller fills it with the ECU's
    estimate: ``tests/replay/eval`` shows the truth never reaches it)."""
    theta = road((10, 0.02), (20, -0.03))
    light = plan_rule(PccVehicleModel(mass_kg=20_000.0), CFG, theta, VT, VT)
    heavy = plan_rule(PccVehicleModel(mass_kg=44_000.0), CFG, theta, VT, VT)
    assert light.info["mass_kg"] == 20_000.0 and heavy.info["mass_kg"] == 44_000.0
    assert not np.array_equal(light.T, heavy.T)
    again = plan_rule(PccVehicleModel(mass_kg=44_000.0), CFG, theta, VT, VT)
    assert np.array_equal(again.v, heavy.v) and np.array_equal(again.T, heavy.T)


def test_eco_roll_threshold_and_neutral_prediction() -> None:
    theta = road((30, 0.0), (12, -0.03))
    slow = RulePccConfig(eco_roll_min_mps=VT + 1.0)  # never coasts at this speed
    p = plan_rule(MODEL, slow, theta, VT, VT)
    assert p.info["coast_stages"] == 0 and np.allclose(p.v, VT)
    neutral = plan_rule(MODEL, RulePccConfig(eco_roll_neutral=True), theta, VT, VT)
    in_gear = plan_rule(MODEL, CFG, theta, VT, VT)
    # no engine drag in neutral: it glides further, so it starts coasting earlier
    first = [int(np.flatnonzero(q.T == 0.0)[0]) for q in (neutral, in_gear)]
    assert first[0] < first[1]
    assert neutral.f[first[0]] > 0.0 and in_gear.f[first[1]] == 0.0  # idle vs fuel cut


def test_planner_interface_and_errors() -> None:
    s = np.arange(0.0, 6_001.0, 50.0)
    z = np.where(s < 2_000.0, 0.0, -0.03 * (s - 2_000.0))
    tracker = RouteTracker(Route.from_arrays(s, z))
    planner = build_planner(GatewayConfig(), tracker, MODEL)
    assert isinstance(planner, RulePccPlanner) and planner.name == "pcc_rule"
    p = planner.plan(1.0, None, 22.0, s_now=1_000.0, v_target=22.0)
    assert p.s_start == 1_000.0 and p.s[0] == 1_050.0 and p.s.shape == (L_F,)
    assert p.info["route_state"] == "on_route" and p.info["coast_stages"] > 0
    with pytest.raises(PlanningError):
        planner.plan(1.0, None, float("nan"), s_now=1_000.0)
    with pytest.raises(PlanningError):
        planner.plan(1.0, None, 22.0, s_now=-500.0)  # before the route
    with pytest.raises(PlanningError):
        planner.plan(1.0, None, 22.0)  # no position
    with pytest.raises(PlanningError):
        RulePccPlanner(MODEL).plan(1.0, None, 22.0, s_now=0.0)  # no route
    with pytest.raises(PlanningError):
        plan_rule(MODEL, CFG, np.full(L_F, np.nan), VT, VT)
    assert planner.failures == 3 and planner.steps == 4
    # the allowed band stays inside the supervisor's speed window
    lim = GatewayConfig().limits
    assert planner.config.under_mps <= lim.speed_window_mps
    assert planner.config.v_max < lim.max_speed_mps
