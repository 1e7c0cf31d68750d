"""The road-load fit: the mass and rolling resistance a trip's own 50 m points show."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.features import DS
from gateway.plan.pcc import PccVehicleModel, TimePrices
from gateway.plan.roadload import (
    RoadLoadConfig,
    RoadLoadSpec,
    RoadLoadTracker,
    fit_road_load,
)
from gateway.plan.store import History
from gateway.plan.testing import driven_history as drive

SPEC = PccVehicleModel(mass_kg=40_000.0)


def hilly(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = DS * np.arange(n)
    theta = 0.025 * np.sin(2 * np.pi * s / 3000.0) + 0.003 * rng.standard_normal(n)
    v = 22.0 + 0.8 * np.sin(2 * np.pi * np.arange(n + 1) * DS / 1700.0)
    return theta, v


def test_recovers_mass_and_rolling_resistance_on_a_hilly_road() -> None:
    truth = PccVehicleModel(mass_kg=33_000.0, c_rr=0.0075)
    h = drive(truth, *hilly())
    fit = fit_road_load(h, RoadLoadSpec.of(SPEC), 36_000.0)  # the ECU says 9 % heavier
    assert fit is not None
    assert fit.points >= 100
    assert fit.mass_kg == pytest.approx(33_000.0, rel=0.02)
    assert fit.c_rr == pytest.approx(0.0075, abs=0.0004)
    assert fit.rms_n < 100.0


def test_a_flat_road_keeps_the_mass_estimate_and_fits_the_pulling_force() -> None:
    """At constant speed on the flat mass and resistance cannot be told apart, nor road
    load from a pulling-only loss: the prior keeps the ECU's mass and the force the
    engine needs beyond the spec's is split between the two offsets."""
    truth = PccVehicleModel(mass_kg=40_000.0, c_rr=0.0070)
    n = 120
    h = drive(truth, np.zeros(n), np.full(n + 1, 22.0))
    fit = fit_road_load(h, RoadLoadSpec.of(SPEC), 40_000.0)
    assert fit is not None and fit.coast_points == 0
    assert fit.mass_kg == pytest.approx(40_000.0, rel=0.01)
    extra = 40_000.0 * 9.81 * 0.001
    assert fit.offset_n + fit.fired_loss_n == pytest.approx(extra, rel=0.05)
    fitted = SPEC.with_road_load(fit.mass_kg, fit.c_rr, fit.fired_loss_n)
    v = np.full(n + 1, 22.0)
    t_true = truth.transitions(v[:-1], v[1:], np.zeros(n), DS).torque_nm
    t_fit = fitted.transitions(v[:-1], v[1:], np.zeros(n), DS).torque_nm
    np.testing.assert_allclose(t_fit, t_true, rtol=0.01)


def test_coasting_tells_the_road_from_a_pulling_loss() -> None:
    """The road's load acts coasting and pulling, a driveline loss only pulling: with
    both in the past the fit separates them (and drops braked coasting)."""
    truth = PccVehicleModel(mass_kg=36_000.0, c_rr=0.0072, fired_loss_n=300.0)
    theta, v = hilly(n=240, seed=2)
    h = drive(truth, theta, v)
    d = h.data.copy()
    coast = np.flatnonzero(d[:, 3] < -1.0)
    assert coast.size > 20
    braked = coast[::4]  # a retarder holds these: the truck slows where it would not
    d[braked, 1] -= 0.25
    fit = fit_road_load(History(d, h.s_end, h.valid), RoadLoadSpec.of(SPEC), 36_000.0)
    assert fit is not None and fit.coast_points >= 10
    assert fit.c_rr == pytest.approx(0.0072, abs=0.0004)
    assert fit.fired_loss_n == pytest.approx(300.0, abs=120.0)
    assert fit.mass_kg == pytest.approx(36_000.0, rel=0.03)
    # without the coasting points the split is the priors'; with the braked ones kept
    # the road looks far heavier
    alone = fit_road_load(History(d, h.s_end, h.valid), RoadLoadSpec.of(SPEC), 36_000.0,
                          RoadLoadConfig(coast=False))
    assert alone is not None and alone.coast_points == 0
    assert abs(alone.fired_loss_n - 300.0) > abs(fit.fired_loss_n - 300.0)
    braked_kept = fit_road_load(History(d, h.s_end, h.valid), RoadLoadSpec.of(SPEC),
                                36_000.0, RoadLoadConfig(coast_brake_n=1e9, trim_sigmas=50.0))
    assert braked_kept is not None
    assert abs(braked_kept.c_rr - 0.0072) > 2 * abs(fit.c_rr - 0.0072)


def test_fitted_model_predicts_the_trip_torque_better_than_the_spec_sheet() -> None:
    truth = PccVehicleModel(mass_kg=30_000.0, c_rr=0.0050, cda_m2=6.6)
    theta, v = hilly(seed=3)
    h = drive(truth, theta, v)
    spec = SPEC.with_mass(33_000.0)
    fit = fit_road_load(h, RoadLoadSpec.of(spec), 33_000.0)
    assert fit is not None
    fitted = spec.with_road_load(fit.mass_kg, fit.c_rr, fit.fired_loss_n)

    def torque_error(model: PccVehicleModel) -> float:
        t = model.transitions(v[:-1], v[1:], theta, DS).torque_nm
        return float(np.sqrt(np.mean((t - truth.transitions(v[:-1], v[1:], theta, DS)
                                      .torque_nm) ** 2)))

    assert torque_error(fitted) < 0.3 * torque_error(spec)


def test_coasting_and_braking_points_are_not_fitted() -> None:
    """Below ``fired_min_pct`` (coasting, retarder, brake) the torque misses forces:
    too few fired points leave no fit at all."""
    truth = PccVehicleModel(mass_kg=40_000.0)
    n = 100
    h = drive(truth, np.full(n, -0.03), np.full(n + 1, 22.0))  # a 3 % descent: motoring
    assert fit_road_load(h, RoadLoadSpec.of(SPEC), 40_000.0) is None


def test_outliers_and_gaps_are_dropped() -> None:
    truth = PccVehicleModel(mass_kg=35_000.0, c_rr=0.0065)
    theta, v = hilly(seed=5)
    h = drive(truth, theta, v)
    d = h.data.copy()
    d[::17, 3] *= 0.4  # a torque gap every 17th point (a gear shift's, a gust's)
    valid = h.valid.copy()
    valid[50:60] = False  # a bus outage
    d[55, 3] = np.nan
    fit = fit_road_load(History(d, h.s_end, valid), RoadLoadSpec.of(SPEC), 38_000.0)
    assert fit is not None
    assert fit.mass_kg == pytest.approx(35_000.0, rel=0.03)
    assert fit.c_rr == pytest.approx(0.0065, abs=0.0005)


def test_the_fit_stays_within_its_bounds() -> None:
    truth = PccVehicleModel(mass_kg=20_000.0, c_rr=0.02)
    h = drive(truth, *hilly())
    c = RoadLoadConfig()
    fit = fit_road_load(h, RoadLoadSpec.of(SPEC), 40_000.0, c)
    assert fit is not None
    assert fit.mass_kg >= c.mass_bounds[0] * 40_000.0
    assert fit.c_rr <= c.c_rr_bounds[1] * SPEC.c_rr


def test_tracker_moves_the_model_only_in_steps() -> None:
    truth = PccVehicleModel(mass_kg=33_000.0, c_rr=0.0075)
    h = drive(truth, *hilly(n=240))
    tr = RoadLoadTracker(RoadLoadSpec.of(SPEC))
    assert tr.update(History(h.data[:10], h.s_end[:10], h.valid[:10]), 36_000.0) is None
    seen = []
    for k in range(40, 241, 5):
        cur = tr.update(History(h.data[:k], h.s_end[:k], h.valid[:k]), 36_000.0)
        assert cur is not None
        seen.append((cur.mass_kg, cur.c_rr))
    assert tr.moves < len(seen) // 2  # most steps keep the model (and the DP's caches)
    assert seen[-1][0] == pytest.approx(33_000.0, rel=0.03)
    # a new mass from the bus restarts the fit from that prior
    before = tr.moves
    tr.update(h, 45_000.0)
    assert tr.moves == before + 1


def test_the_seed_model_and_its_caches_tell_road_loads_apart() -> None:
    from gateway.plan.dp import model_key
    from gateway.plan.roadload import RoadLoad
    from gateway.plan.seeds import PhysicsSeeds

    seeds = PhysicsSeeds(SPEC)
    assert seeds.model_at(36_000.0).mass_kg == 36_000.0  # the bus's mass, spec sheet
    seeds.road_load = RoadLoad(33_000.0, 0.0070, 150.0)
    a = seeds.model_at(36_000.0)  # the fit instead of the bus's mass
    assert (a.mass_kg, a.c_rr, a.fired_loss_n) == (33_000.0, 0.0070, 150.0)
    seeds.road_load = RoadLoad(33_000.0, 0.0070, 150.0)  # an equal fit: the same model
    assert seeds.model_at(None) is a
    seeds.road_load = RoadLoad(33_000.0, 0.0080, 150.0)
    b = seeds.model_at(None)
    assert b.c_rr == 0.0080 and model_key(a) != model_key(b)
    assert model_key(SPEC.with_mass(33_000.0)) != model_key(a)  # same mass, other load
    prices = TimePrices()
    assert prices.get(a, 22.0) != prices.get(b, 22.0)
    # the seeds of the two road loads on one look-ahead differ (the DP's caches apart)
    th = np.full(60, 0.02)
    seeds.road_load = RoadLoad(33_000.0, 0.0070)
    lo = seeds.futures(22.0, 22.0, th)
    seeds.road_load = RoadLoad(33_000.0, 0.0120)
    hi = seeds.futures(22.0, 22.0, th)
    assert lo.shape != hi.shape or not np.allclose(lo, hi)


def test_a_pulling_loss_costs_torque_only_while_pulling() -> None:
    lossy = SPEC.with_road_load(40_000.0, SPEC.c_rr, 400.0)
    v = np.full(3, 22.0)
    pull = lossy.transitions(v, v, np.zeros(3), DS).torque_nm \
        - SPEC.transitions(v, v, np.zeros(3), DS).torque_nm
    assert np.all(pull > 0)
    coast = lossy.transitions(v, v, np.full(3, -0.04), DS)
    spec_coast = SPEC.transitions(v, v, np.full(3, -0.04), DS)
    np.testing.assert_allclose(coast.torque_nm, spec_coast.torque_nm)
    np.testing.assert_allclose(coast.fuel_l, spec_coast.fuel_l)


def test_config_is_checked() -> None:
    with pytest.raises(ValueError):
        RoadLoadConfig(min_points=2)
    with pytest.raises(ValueError):
        RoadLoadConfig(mass_bounds=(1.1, 1.3))


def test_the_planner_gives_the_seed_model_the_trips_road_load() -> None:
    from gateway.features import L_F
    from gateway.plan.accumulate import Primitive
    from gateway.plan.futures import FutureConfig
    from gateway.plan.planner import Planner, PlanStepConfig
    from gateway.plan.road import Route, RouteTracker
    from gateway.plan.seeds import PhysicsSeeds
    from gateway.plan.store import PrimitiveStore
    from gateway.plan.testing import PhysicsTestDoublePredictor

    truth = PccVehicleModel(mass_kg=33_000.0, c_rr=0.0075)
    h = drive(truth, *hilly(n=240))
    st = PrimitiveStore()
    for k in range(len(h)):
        st.append(Primitive(float(h.s_end[k]), 2.3 * k, *map(float, h.data[k]), True))
    s = np.arange(0.0, 30_000.0, 50.0)
    tracker = RouteTracker(Route.from_arrays(s, 200.0 + 30.0 * np.sin(s / 1500.0)))

    def planner(road_load: bool) -> Planner:
        return Planner(PhysicsTestDoublePredictor(), tracker, futures=FutureConfig(x=4),
                       config=PlanStepConfig(road_load=road_load),
                       seeds=PhysicsSeeds(SPEC))

    fitted, plain = planner(True), planner(False)
    a = fitted.step(0.0, st, 22.0, v_target=22.0, mass_kg=36_000.0)
    b = plain.step(0.0, st, 22.0, v_target=22.0, mass_kg=36_000.0)
    assert a.plan.info["c_rr"] == pytest.approx(0.0075, abs=0.0004)
    assert a.plan.info["mass_kg"] == pytest.approx(33_000.0, rel=0.02)
    assert b.plan.info["mass_kg"] == 36_000.0 and "c_rr" not in b.plan.info
    n = a.plan.info["n_sampled"]
    seeds_a = a.futures.futures[n:, :, 0]
    seeds_b = b.futures.futures[b.plan.info["n_sampled"]:, :, 0]
    assert seeds_a.shape[1] == L_F
    assert seeds_a.shape != seeds_b.shape or not np.allclose(seeds_a, seeds_b)
    # the next step's prepared DP is the fitted model's too
    assert fitted.seeds is not None
    model = fitted.seeds.model_at(36_000.0)
    assert (model.mass_kg, model.c_rr) == (a.plan.info["mass_kg"],
                                                       a.plan.info["c_rr"])
    with pytest.raises(ValueError, match="road_load needs the physics seeds"):
        Planner(PhysicsTestDoublePredictor(), tracker, config=PlanStepConfig(road_load=True))


def test_the_gateway_configuration_checks_road_load() -> None:
    from gateway.errors import ConfigError
    from gateway.service.config import load_config

    assert load_config(None, {"planner.road_load": True}).planner.road_load
    with pytest.raises(ConfigError, match=r"planner\.road_load"):
        load_config(None, {"planner.road_load": True, "planner.physics_seeds": False,
                           "planner.feedforward": "model"})


def test_a_step_plans_with_the_fit_before_it_so_prepare_solves_a_moved_model() -> None:
    """Step k plans with the road load fitted up to step k-1 and fits its own history for
    step k+1: the plans are the same with and without :meth:`Planner.prepare`, and a
    model that moved is solved there, not in the next step."""
    from gateway.plan.accumulate import Primitive
    from gateway.plan.futures import FutureConfig
    from gateway.plan.planner import Planner, PlanStepConfig
    from gateway.plan.road import Route, RouteTracker
    from gateway.plan.seeds import PhysicsSeeds
    from gateway.plan.store import PrimitiveStore
    from gateway.plan.testing import PhysicsTestDoublePredictor

    theta, v = hilly(n=300, seed=4)
    dry = drive(PccVehicleModel(mass_kg=30_000.0, c_rr=0.0060), theta[:150], v[:151])
    wet = drive(PccVehicleModel(mass_kg=30_000.0, c_rr=0.0085), theta[150:], v[150:])
    h = History(np.concatenate([dry.data, wet.data]), DS * np.arange(1, 301, dtype=float),
                np.ones(300, dtype=bool))  # rain from 7.5 km on
    s = np.arange(0.0, 40_000.0, 50.0)
    tracker = RouteTracker(Route.from_arrays(s, 200.0 + 20.0 * np.sin(s / 1300.0)))

    def run(prepare: bool) -> tuple[list[tuple[float, ...]], Planner]:
        p = Planner(PhysicsTestDoublePredictor(), tracker, futures=FutureConfig(x=4),
                    config=PlanStepConfig(road_load=True), seeds=PhysicsSeeds(SPEC))
        st = PrimitiveStore()
        out = []
        for k in range(len(h)):
            st.append(Primitive(float(h.s_end[k]), 2.3 * k, *map(float, h.data[k]), True))
            if not 120 <= k < 200:
                continue
            plan = p.plan(0.0, st, float(h.data[k, 0]), v_target=22.0, mass_kg=34_000.0)
            out.append((plan.info["mass_kg"], plan.info["c_rr"], *plan.v[:5]))
            if prepare:
                p.prepare(tracker.lookahead(float(h.s_end[k]) + DS), 22.0,
                          plan.speed_at(float(h.s_end[k]) + DS), 34_000.0)
        return out, p

    with_prep, p = run(True)
    without, _ = run(False)
    assert with_prep == without
    assert p.road_load is not None and p.road_load.moves >= 2  # it did move
    assert with_prep[-1][0] == pytest.approx(30_000.0, rel=0.04)
    assert with_prep[-1][1] > with_prep[0][1] + 0.0003  # towards the wet road's
    assert p.seeds is not None and p.seeds.reused >= len(with_prep) - 2
