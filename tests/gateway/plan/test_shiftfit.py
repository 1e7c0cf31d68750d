"""The shift-rule fit: the gear choice a trip's own 50 m points show."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gateway.features import DS, I_S
from gateway.plan.dp import ShiftRule
from gateway.plan.pcc import PccVehicleModel, TimePrices
from gateway.plan.shiftfit import (
    ShiftFitConfig,
    ShiftRuleTracker,
    fit_shift_rule,
    gear_points,
    rule_gears,
)
from gateway.plan.store import History
from gateway.plan.testing import driven_history

SPEC = PccVehicleModel(mass_kg=40_000.0)
# a truck whose gearbox keeps lower engine speeds and no torque reserve (the virtual
# truck's AMT: replay.truck.gearbox)
TRUCK_RULE = ShiftRule(n_low_base_rpm=850.0, n_low_full_rpm=1200.0, econ_reserve=0.0)
TRUCK = replace(SPEC, shift=TRUCK_RULE)


def trip(n: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Slopes (n,) and end speeds (n + 1,) of a rolling road driven at 15-25 m/s."""
    rng = np.random.default_rng(seed)
    s = DS * np.arange(n)
    theta = (0.02 * np.sin(2 * np.pi * s / 2600.0 + rng.uniform(0, 6))
             + 0.004 * rng.standard_normal(n))
    k = np.arange(n + 1) * DS
    v = 20.0 + 4.0 * np.sin(2 * np.pi * k / 5300.0 + rng.uniform(0, 6)) \
        + 0.6 * np.sin(2 * np.pi * k / 900.0)
    return theta, v


def test_gear_points_read_the_gear_from_engine_over_road_speed() -> None:
    theta, v = trip()
    h = driven_history(TRUCK, theta, v)
    pts = gear_points(h, SPEC)
    assert len(pts) == len(h)  # every point is in one gear (no shift inside a segment)
    tr = TRUCK.transitions(v[:-1], v[1:], theta, DS)
    rows = np.arange(len(pts))
    assert np.allclose(pts.rpm[rows, pts.gear], tr.rpm)  # the gear the truck drove in
    assert np.allclose(pts.torque_nm[rows, pts.gear], tr.torque_nm)
    assert len(np.unique(pts.gear)) >= 3  # the road asks for several gears


def test_the_fit_recovers_the_trucks_gear_choice() -> None:
    h = driven_history(TRUCK, *trip(seed=1))
    fit = fit_shift_rule(h, SPEC)
    assert fit is not None and fit.points == len(h)
    assert fit.explained_by < 0.95  # the spec sheet's rule picks another gear often
    assert fit.explained >= 0.98
    # on a trip it has not seen, the fitted rule picks the truck's gear nearly always
    other = gear_points(driven_history(TRUCK, *trip(seed=2)), SPEC)
    assert np.mean(rule_gears(other, fit.rule) == other.gear) >= 0.97
    assert np.mean(rule_gears(other, SPEC.shift) == other.gear) < 0.95
    assert fit.rule.n_low_full_rpm == pytest.approx(1200.0, abs=60.0)


def test_a_truck_that_shifts_as_the_spec_sheet_keeps_the_spec_rule() -> None:
    h = driven_history(SPEC, *trip(seed=3))
    tracker = ShiftRuleTracker(SPEC)
    assert tracker.update(h) == SPEC.shift
    assert tracker.fits == 1 and tracker.moves == 0
    assert tracker.last is not None and tracker.last.explained_by == 1.0


def test_segments_with_a_shift_in_them_and_slow_ones_are_left_out() -> None:
    h = driven_history(TRUCK, *trip())
    d = h.data.copy()
    d[::4, I_S] *= 1.12  # between two gears: a shift inside the segment
    d[1::4, 0] = 4.0  # slow: the driver's and the clutch's gear
    d[2, I_S] = np.nan
    pts = gear_points(History(d, h.s_end, h.valid), SPEC)
    assert len(pts) < 0.5 * len(h) + 1
    invalid = History(h.data, h.s_end, np.zeros(len(h), dtype=bool))
    assert len(gear_points(invalid, SPEC)) == 0


def test_too_few_points_leave_the_rule_alone() -> None:
    theta, v = trip(n=60)
    h = driven_history(TRUCK, theta, v)
    assert fit_shift_rule(h, SPEC) is None
    tracker = ShiftRuleTracker(SPEC)
    assert tracker.update(h) == SPEC.shift and tracker.fits == 0


def test_the_tracker_moves_only_for_a_clear_gain_and_a_step() -> None:
    h = driven_history(TRUCK, *trip(seed=4))
    tracker = ShiftRuleTracker(SPEC)
    first = tracker.update(h)
    assert first != SPEC.shift and tracker.moves == 1
    # the same points again: the rule in use already explains them
    assert tracker.update(h) == first and tracker.moves == 1
    strict = ShiftRuleTracker(SPEC, ShiftFitConfig(min_gain=0.5))
    assert strict.update(h) == SPEC.shift and strict.moves == 0


def test_the_seed_model_and_its_caches_tell_shift_rules_apart() -> None:
    from gateway.plan.dp import model_key
    from gateway.plan.seeds import PhysicsSeeds

    assert model_key(SPEC) != model_key(TRUCK)
    prices = TimePrices(DS)
    # at 20 m/s the truck's rule keeps a higher gear: a cheaper second (a cache that
    # ignored the rule would hand the first model's price to the second)
    assert prices.get(SPEC, 20.0) > prices.get(TRUCK, 20.0)
    seeds = PhysicsSeeds(SPEC)
    theta = np.full(60, 0.012)
    a = seeds.futures(20.0, 22.0, theta, mass_kg=40_000.0)
    assert seeds.set_shift(TRUCK_RULE) and not seeds.set_shift(TRUCK_RULE)
    assert seeds.model_at(40_000.0).shift == TRUCK_RULE  # type: ignore[attr-defined]
    b = seeds.futures(20.0, 22.0, theta, mass_kg=40_000.0)
    fresh = PhysicsSeeds(TRUCK).futures(20.0, 22.0, theta, mass_kg=40_000.0)
    assert np.array_equal(b, fresh)  # nothing of the spec rule's solution reused
    assert a.shape != b.shape or not np.array_equal(a, b)


def test_config_is_checked() -> None:
    with pytest.raises(ValueError):
        ShiftFitConfig(min_points=0)
    with pytest.raises(ValueError):
        ShiftFitConfig(ratio_tol=0.2)


def test_the_planner_fits_the_rule_and_plans_the_same_with_and_without_prepare() -> None:
    """A step plans with the rule fitted to the history kept at an earlier step's end
    (fitted by :meth:`Planner.prepare`, or by the step when prepare did not run): the
    plans are the same either way, and the seed model ends on the truck's rule."""
    from gateway.plan.accumulate import Primitive
    from gateway.plan.futures import FutureConfig
    from gateway.plan.planner import Planner, PlanStepConfig
    from gateway.plan.road import Route, RouteTracker
    from gateway.plan.seeds import PhysicsSeeds
    from gateway.plan.store import PrimitiveStore
    from gateway.plan.testing import PhysicsTestDoublePredictor

    theta, v = trip(n=240, seed=5)
    h = driven_history(TRUCK, theta, v)
    s = np.arange(0.0, 40_000.0, 50.0)
    route = RouteTracker(Route.from_arrays(s, 200.0 + 20.0 * np.sin(s / 1300.0)))

    def run(prepare: bool) -> tuple[list[tuple[float, ...]], Planner]:
        p = Planner(PhysicsTestDoublePredictor(), route, futures=FutureConfig(x=4),
                    config=PlanStepConfig(shift_fit=True, shift_refit_m=500.0),
                    seeds=PhysicsSeeds(SPEC))
        st = PrimitiveStore()
        out = []
        for k in range(len(h)):
            st.append(Primitive(float(h.s_end[k]), 2.3 * k, *map(float, h.data[k]), True))
            if k < 40 or k % 5:
                continue
            plan = p.plan(0.0, st, float(h.data[k, 0]), v_target=22.0, mass_kg=40_000.0)
            out.append((plan.info["shift_base_rpm"], plan.info["shift_full_rpm"],
                        plan.info["shift_reserve"], *plan.v[:5]))
            if prepare:
                p.prepare(route.lookahead(float(h.s_end[k]) + DS), 22.0,
                          plan.speed_at(float(h.s_end[k]) + DS), 40_000.0)
        return out, p

    with_prep, p = run(True)
    without, _ = run(False)
    assert with_prep == without
    assert with_prep[0][:3] == (900.0, 1250.0, 0.1)  # too few points at first: the spec's
    assert p.shift is not None and p.shift.moves >= 1
    assert p.seeds is not None and p.seeds.model_at(40_000.0).shift == p.shift.rule  # type: ignore[attr-defined]
    assert with_prep[-1][2] <= 0.05 + 1e-9
    with pytest.raises(ValueError, match="shift_fit needs the physics seeds"):
        Planner(PhysicsTestDoublePredictor(), route, config=PlanStepConfig(shift_fit=True))


def test_the_gateway_configuration_checks_shift_fit() -> None:
    from gateway.errors import ConfigError
    from gateway.service.config import load_config

    assert load_config(None, {"planner.shift_fit": True}).planner.shift_fit
    with pytest.raises(ConfigError, match=r"planner\.shift_fit"):
        load_config(None, {"planner.shift_fit": True, "planner.physics_seeds": False,
                           "planner.feedforward": "model"})
