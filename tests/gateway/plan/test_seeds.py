"""Physics-seeded candidates (gateway.plan.seeds), the time-priced DP and the optimizer's
terminal value (gateway.plan.pcc, gateway.plan.optimize)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gateway.errors import ConfigError
from gateway.features import DS, L_F
from gateway.plan.futures import FutureConfig
from gateway.plan.optimize import Optimizer, OptimizerConfig
from gateway.plan.pcc import PccConfig, PccVehicleModel, flat_time_price, plan_pcc
from gateway.plan.planner import Planner, PlanStepConfig
from gateway.plan.road import Route, RouteTracker
from gateway.plan.seeds import PhysicsSeeds, dedupe, futures_from_speeds
from gateway.plan.testing import PhysicsTestDoublePredictor
from gateway.plan.types import PlanningError
from gateway.service.config import load_config
from tests.gateway.plan.test_planner import filled_store

MODEL = PccVehicleModel(mass_kg=40_000.0)


def crest(n: int = L_F) -> np.ndarray:
    """Slopes [rad] of a 2 % climb to a crest at 1.5 km, then a 2 % descent."""
    th = np.full(n, 0.02)
    th[n // 2:] = -0.02
    return th


def test_futures_from_speeds_follow_the_samplers_acceleration_rule():
    v = np.array([[21.0, 21.5, 22.0], [20.0, 20.0, 20.0]])
    out = futures_from_speeds(v, 20.0, np.array([0.01, 0.0, -0.01]), 50.0)
    assert out.shape == (2, 3, 3) and out.dtype == np.float32
    assert out[0, 0, 1] == pytest.approx((21.0 ** 2 - 20.0 ** 2) / 100.0)
    assert out[1, :, 1] == pytest.approx([0.0, 0.0, 0.0])
    assert out[0, :, 2] == pytest.approx([0.01, 0.0, -0.01])


def test_dedupe_keeps_the_first_of_near_identical_profiles():
    v = np.array([[20.0, 21.0], [20.01, 21.0], [20.0, 21.5], [20.0, 21.51]])
    assert dedupe(v, 0.02).tolist() == [0, 2]
    assert dedupe(v, 0.0).tolist() == [0, 1, 2, 3]


def _greedy(v: np.ndarray, tol: float) -> list[int]:
    """The definition: keep a row when it is farther than tol from every kept one."""
    kept: list[int] = []
    for i in range(v.shape[0]):
        if all(np.max(np.abs(v[i] - v[j])) > tol for j in kept):
            kept.append(i)
    return kept


def test_dedupe_is_the_greedy_definition_with_exact_repeats_and_near_ones():
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 30))
        v = np.round(rng.normal(22.0, 0.03, (n, 4)), 2)  # steps of 0.01: ties at tol
        rep = rng.integers(0, n, n // 2)
        v[rep] = v[rng.integers(0, n, rep.size)]  # exact repeats of other rows
        for tol in (0.0, 0.01, 0.02, 0.05):
            assert dedupe(v, tol).tolist() == _greedy(v, tol)
    assert dedupe(np.zeros((0, 4)), 0.02).tolist() == []


def test_seeds_are_distinct_physical_profiles_from_the_present_speed():
    seeds = PhysicsSeeds(MODEL).futures(21.0, 22.0, crest())
    n = seeds.shape[0]
    assert 3 <= n <= 31 and seeds.shape[1:] == (L_F, 3)
    v = seeds[:, :, 0].astype(np.float64)
    assert np.all(np.max(np.abs(v[:, None] - v[None]), axis=-1)[~np.eye(n, dtype=bool)]
                  > 0.02)  # no two alike
    lo, hi = PccConfig().window(22.0)
    assert v.min() >= lo - 0.05 and v.max() <= hi + 0.05  # inside the DP's window
    # the first point starts from the present speed (a from v0 -> v1)
    v_start = np.sqrt(v[:, 0] ** 2 - 2 * DS * seeds[:, 0, 1])
    np.testing.assert_allclose(v_start, 21.0, atol=1e-3)
    # before the crest some seeds let the speed fall (what the two-anchor lines cannot
    # draw: hold, then drop over the top)
    k = L_F // 2
    assert (v[:, k] < v[:, 0] - 0.3).any()


def test_seeds_respect_the_speed_limit():
    lim = np.full(L_F, np.inf)
    lim[20:40] = 20.0
    v = PhysicsSeeds(MODEL).futures(21.0, 22.0, np.zeros(L_F), lim)[:, :, 0]
    assert np.all(v[:, 20:40] <= 20.0 + 1e-6)


def test_flat_time_price_is_positive_across_gear_changes():
    prices = [flat_time_price(MODEL, vt) for vt in np.arange(17.0, 25.0, 0.25)]
    assert all(p > 0 for p in prices)
    assert prices == sorted(prices)  # aero drag: time costs more the faster the truck goes
    # the local derivative across a shift would be negative: the robust one is not
    v = np.array([19.9, 20.1])
    tr = MODEL.transitions(v, v, np.zeros(2), DS)
    assert tr.gear[0] != tr.gear[1] or flat_time_price(MODEL, 20.0) > 0


def test_the_time_priced_dp_holds_the_target_on_a_flat_road_and_trades_on_a_crest():
    cfg = PccConfig(cost="time")
    flat = plan_pcc(MODEL, cfg, np.zeros(L_F), 22.0, 22.0)
    assert flat.info["cost"] == "time" and flat.info["time_price"] > 0
    assert np.abs(flat.v - 22.0).max() < 0.35
    hill = plan_pcc(MODEL, cfg, crest(), 22.0, 22.0)
    assert hill.v[L_F // 2 - 1] < 21.8  # lets the speed fall on the way up
    assert hill.v[-1] > hill.v[L_F // 2] + 1.5  # and gains it back on the way down
    assert hill.is_finite()
    with pytest.raises(ValueError, match="cost must be"):
        PccConfig(cost="fast")


def test_a_fixed_time_price_overrides_the_models():
    cheap = plan_pcc(MODEL, PccConfig(cost="time", time_price_l_per_s=0.0005), np.zeros(L_F),
                     22.0, 22.0)
    dear = plan_pcc(MODEL, PccConfig(cost="time", time_price_l_per_s=0.02), np.zeros(L_F),
                    22.0, 22.0)
    assert cheap.v.mean() < 21.5 < 23.0 < dear.v.mean() + 1.0
    assert cheap.info["time_price"] == 0.0005


def test_the_terminal_value_charges_kinetic_energy_left_below_the_target():
    opt = Optimizer(OptimizerConfig(terminal_mass_kg=40_000.0, terminal_l_per_j=7e-8))
    assert opt.terminal(np.array([22.0, 23.0, 21.0]), 22.0) == pytest.approx(
        [0.0, 0.0, 7e-8 * 0.5 * 40_000.0 * (22.0 ** 2 - 21.0 ** 2)])
    assert Optimizer().terminal(np.array([10.0]), 22.0) == pytest.approx([0.0])
    fut = np.zeros((2, L_F, 3))
    fut[0, :, 0] = 22.0
    fut[1, :, 0] = 22.0
    fut[1, -1, 0] = 21.0  # the same but ending 1 m/s short
    pred = np.zeros((2, L_F, 3))
    pred[:, :, 2] = 0.01
    total, *_ = opt.costs(fut, pred, 22.0)
    assert total[1] - total[0] == pytest.approx(7e-8 * 0.5 * 40_000.0 * 43.0 +
                                                0.1 * (1.0 / L_F), rel=1e-6)
    with pytest.raises(ValueError):
        OptimizerConfig(terminal_mass_kg=-1.0)


def _route() -> RouteTracker:
    s = np.arange(0.0, 150_000.0, 50.0)
    return RouteTracker(Route.from_arrays(s, 200.0 + 30.0 * np.sin(s / 1500.0)))


def test_the_planner_ranks_seeds_with_the_sampled_candidates():
    st = filled_store()
    fut = FutureConfig(x=8)
    seeded = Planner(PhysicsTestDoublePredictor(), _route(), futures=fut,
                     seeds=PhysicsSeeds(MODEL))
    step = seeded.step(0.0, st, 22.0, v_target=22.0)
    n_seeds = step.plan.n_candidates - 64
    assert n_seeds >= 3 and step.plan.info["n_sampled"] == 64
    assert step.futures.futures.shape[0] == step.predictions.shape[0] == 64 + n_seeds
    assert step.plan.info["seed"] == int(step.plan.index >= 64)
    np.testing.assert_allclose(step.plan.v, step.futures.futures[step.plan.index, :, 0])
    # the paper's family by configuration: the seeds are left out
    paper = Planner(PhysicsTestDoublePredictor(), _route(), futures=fut,
                    config=PlanStepConfig(physics_seeds=False), seeds=PhysicsSeeds(MODEL))
    assert paper.step(0.0, st, 22.0, v_target=22.0).plan.n_candidates == 64


def test_the_planner_prices_time_from_the_seed_model():
    st = filled_store()
    p = Planner(PhysicsTestDoublePredictor(), _route(), futures=FutureConfig(x=8),
                config=PlanStepConfig(cost="time"), seeds=PhysicsSeeds(MODEL))
    plan = p.plan(0.0, st, 22.0, v_target=22.0)
    assert plan.info["time_price"] == pytest.approx(flat_time_price(MODEL, 22.0))
    assert plan.cost.speed > 0  # the time part of the cost


def test_a_failing_seed_dp_is_a_planning_error():
    class Broken(PhysicsSeeds):
        def futures(self, *a, **k):  # type: ignore[no-untyped-def]
            raise PlanningError("empty PCC speed window")

    p = Planner(PhysicsTestDoublePredictor(), _route(), futures=FutureConfig(x=4),
                seeds=Broken(MODEL))
    with pytest.raises(PlanningError, match="physics seeds: empty PCC speed window"):
        p.plan(0.0, filled_store(), 22.0, v_target=22.0)
    assert p.failures == 1


def test_time_priced_members_add_the_oracles_kind_of_profile():
    from gateway.plan.seeds import SeedConfig

    th = crest()
    paper = PhysicsSeeds(MODEL, SeedConfig(time_price_factors=())).futures(22.0, 22.0, th)
    both = PhysicsSeeds(MODEL).futures(22.0, 22.0, th)
    timed = plan_pcc(MODEL, PccConfig(cost="time"), th, 22.0, 22.0).v
    assert both.shape[0] >= paper.shape[0]
    # the time-priced DP's own plan is among the seeds
    assert np.min(np.max(np.abs(both[:, :, 0] - timed[None]), axis=1)) < 1e-3


def test_the_schedule_raises_the_price_of_time_when_the_trip_runs_late():
    from gateway.plan.planner import Schedule

    sch = Schedule(30.0)
    assert sch.factor(0.0, 0.0, 20.0) == 1.0  # starts on schedule
    assert sch.factor(10.0, 200.0, 20.0) == pytest.approx(1.0)  # 20 m/s: on time
    assert sch.factor(20.0, 300.0, 20.0) == pytest.approx(1.0 + 5.0 / 30.0)  # 5 s late
    assert sch.late_s == pytest.approx(5.0)
    assert sch.factor(30.0, 620.0, 20.0) == pytest.approx(1.0 - 1.0 / 30.0)  # 1 s early
    assert sch.factor(40.0, 620.0, 20.0) == pytest.approx(1.0 + 9.0 / 30.0)
    assert sch.factor(200.0, 700.0, 20.0) == 1.0  # a gap in planning: a new schedule
    assert sch.factor(210.0, 700.0, 20.0) == pytest.approx(1.0 + 10.0 / 30.0)
    for t in (220.0, 230.0):
        sch.factor(t, 700.0, 20.0)
    assert sch.factor(240.0, 700.0, 20.0) == 2.0  # 40 s late standing still: clipped
    assert sch.factor(245.0, 700.0, 22.0) == 1.0  # a new target: a new schedule
    assert sch.factor(100.0, 700.0, 22.0) == 1.0  # time ran backwards (a new replay)
    off = Schedule(0.0)
    off.factor(0.0, 0.0, 20.0)
    assert off.factor(10.0, 0.0, 20.0) == 1.0 and off.late_s == 10.0


def test_the_planner_prices_time_by_the_schedule():
    st = filled_store()
    cfg = PlanStepConfig(cost="time", schedule_tau_s=30.0)
    p = Planner(PhysicsTestDoublePredictor(), _route(), futures=FutureConfig(x=4),
                config=cfg, seeds=PhysicsSeeds(MODEL))
    s0 = st.s_last
    first = p.plan(0.0, st, 22.0, s_now=s0, v_target=22.0)
    late = p.plan(10.0, st, 22.0, s_now=s0 + 110.0, v_target=22.0)  # 5 s late
    lam = flat_time_price(MODEL, 22.0)
    assert first.info["time_price"] == pytest.approx(lam) and first.info["late_s"] == 0.0
    assert late.info["late_s"] == pytest.approx(5.0)
    assert late.info["time_price"] == pytest.approx(lam * (1 + 5.0 / 30.0))


def test_the_physics_tiebreak_picks_inside_the_band_by_the_seed_models_cost():
    st = filled_store()
    cfg = PlanStepConfig(cost="time", band_tiebreak="physics")
    opt = OptimizerConfig(indifference=0.05)  # a wide band: the tiebreak decides
    p = Planner(PhysicsTestDoublePredictor(), _route(), futures=FutureConfig(x=6),
                config=cfg, optimizer=opt, seeds=PhysicsSeeds(MODEL))
    step = p.step(0.0, st, 22.0, v_target=22.0)
    plan = step.plan
    best = np.nanmin(plan.costs)
    near = np.flatnonzero(plan.costs <= best * 1.05 + 1e-12)
    second = p.physics_costs(step.futures.futures, 22.0, 22.0, plan.info["time_price"], None)
    assert plan.index in near
    assert second[plan.index] == pytest.approx(np.nanmin(second[near]))
    # NaN (infeasible in the physics) never wins the tiebreak
    o = Optimizer(OptimizerConfig(indifference=0.5))
    fut = np.zeros((3, L_F, 3))
    fut[:, :, 0] = 22.0
    pred = np.full((3, L_F, 3), 0.01)
    pick = o.optimize(0.0, fut, pred, 22.0, 0.0, tiebreak=np.array([np.nan, 2.0, 1.0])).index
    assert pick == 2
    # a function of the band's indices: asked for the band only, the same pick
    asked = []

    def lazy(band):
        asked.append(np.array(band))
        return np.array([np.nan, 2.0, 1.0])[band]

    assert o.optimize(0.0, fut, pred, 22.0, 0.0, tiebreak=lazy).index == 2
    assert sorted(asked[0].tolist()) == [0, 1, 2]
    far = pred.copy()
    far[0, :, 2] = 1.0  # candidate 0 far outside the band: never costed by the tiebreak
    asked.clear()
    assert o.optimize(0.0, fut, far, 22.0, 0.0, tiebreak=lazy).index == 2
    assert sorted(asked[0].tolist()) == [1, 2]


def test_the_stage_cache_gives_the_same_dp_as_computing_every_stage():
    from gateway.plan.dp import StageCache
    from gateway.plan.pcc import paper_cost_members

    cfg = PccConfig()
    route = 0.02 * np.sin(np.arange(200) / 8.0)
    cache = StageCache()
    for k in range(5):  # overlapping look-ahead windows, 50 m apart
        th = route[k:k + L_F]
        v0 = 22.0 + 0.1 * k
        _, _, cached = paper_cost_members(MODEL, cfg, th, v0, 22.0, (0.004,), cache)
        plain_cache = StageCache()  # the same grid, nothing kept from before
        _, _, fresh = paper_cost_members(MODEL, cfg, th, v0, 22.0, (0.004,), plain_cache)
        np.testing.assert_array_equal(cached.v, fresh.v)
        np.testing.assert_array_equal(cached.fuel_l, fresh.fuel_l)
    # after the first window each step computes only the new stage at the horizon's end
    assert cache.misses == (L_F - 1) + 4 and cache.hits == 4 * (L_F - 2)


def test_the_stage_cache_is_bounded_and_keyed_by_the_model():
    from gateway.plan.dp import StageCache
    from gateway.plan.pcc import paper_cost_members

    cache = StageCache(max_entries=70)
    th = 0.01 * np.sin(np.arange(L_F) / 5.0)
    paper_cost_members(MODEL, PccConfig(), th, 22.0, 22.0, (), cache)
    light = MODEL.with_mass(20_000.0)
    _, _, a = paper_cost_members(light, PccConfig(), th, 22.0, 22.0, (), cache)
    _, _, b = paper_cost_members(light, PccConfig(), th, 22.0, 22.0, (), StageCache())
    np.testing.assert_array_equal(a.v, b.v)  # another mass: its own entries
    assert len(cache._d) <= 70


def test_seeds_with_and_without_the_cache_agree_on_the_first_step():
    from gateway.plan.seeds import SeedConfig

    th = crest()
    cached = PhysicsSeeds(MODEL).futures(22.0, 22.0, th)  # grid through the target
    again = PhysicsSeeds(MODEL).futures(22.0, 22.0, th)
    np.testing.assert_array_equal(cached, again)
    plain = PhysicsSeeds(MODEL, SeedConfig(cache_stages=False)).futures(22.0, 22.0, th)
    # v0 = v_target: the two grids coincide
    np.testing.assert_allclose(cached, plain, atol=1e-5)


def test_the_price_of_time_is_computed_once_per_target_and_mass(monkeypatch):
    """The gateway's PCC with the time cost, the seeds and the fleet's PCC driver share
    one cache (``pcc.TimePrices``): a 50 m step with the same target and mass does not
    recompute the flat-road price."""
    import gateway.plan.pcc as pcc

    calls = []
    real = pcc.flat_time_price

    def counting(model, v_target, ds=pcc.DS):
        calls.append((float(model.mass_kg), v_target))
        return real(model, v_target, ds)

    monkeypatch.setattr(pcc, "flat_time_price", counting)
    prices = pcc.TimePrices()
    a = prices.get(MODEL, 22.0)
    assert prices.get(MODEL, 22.0) == a and prices.get(MODEL, 22.0004) == a
    assert len(calls) == 1
    prices.get(MODEL.with_mass(30_000.0), 22.0)
    assert len(calls) == 2  # another mass: another price
    planner = pcc.PccPlanner(MODEL, _route(), config=PccConfig(cost="time"), v_target=22.0)
    first = planner.plan(0.0, None, 22.0, s_now=5_000.0)
    calls.clear()
    second = planner.plan(1.0, None, 22.0, s_now=5_000.0)
    assert calls == [] and np.array_equal(first.v, second.v)
    assert first.info["time_price"] == pytest.approx(real(MODEL, 22.0))


def test_a_prepared_dp_gives_the_same_seeds_and_is_solved_once():
    """``PhysicsSeeds.prepare`` solves a coming look-ahead's DP; ``futures`` on it then
    only rolls it out, with exactly what solving it there would give."""
    th = crest()
    fresh = PhysicsSeeds(MODEL).futures(21.7, 22.0, th)
    seeds = PhysicsSeeds(MODEL)
    seeds.prepare(22.0, 22.0, th)  # expected speed there 22.0, the truck comes at 21.7
    assert (seeds.solved, seeds.reused) == (1, 0)
    np.testing.assert_array_equal(seeds.futures(21.7, 22.0, th), fresh)
    assert (seeds.solved, seeds.reused) == (1, 1)
    # another road, target or mass is a different problem: solved, not reused
    seeds.futures(21.7, 22.0, -th)
    seeds.futures(21.7, 21.0, th)
    seeds.futures(21.7, 22.0, th, mass_kg=30_000.0)
    assert (seeds.solved, seeds.reused) == (4, 1)
    # a speed outside the window moves the grid: that solution is not the prepared one
    seeds.prepare(22.0, 22.0, th)
    far = PhysicsSeeds(MODEL).futures(12.0, 22.0, th)
    np.testing.assert_array_equal(seeds.futures(12.0, 22.0, th), far)


def test_the_solved_dps_kept_are_bounded():
    from gateway.plan.seeds import SeedConfig

    seeds = PhysicsSeeds(MODEL, SeedConfig(solved_slots=2))
    for k in range(5):
        seeds.prepare(22.0, 22.0, crest() * (1.0 + 0.1 * k))
    assert len(seeds._solved) == 2 and seeds.solved == 5
    none = PhysicsSeeds(MODEL, SeedConfig(solved_slots=0))
    none.prepare(22.0, 22.0, crest())
    none.futures(22.0, 22.0, crest())
    assert (none.solved, none.reused) == (2, 0)


def test_seeds_drawn_at_a_spread_of_masses_hold_the_reported_masss_own():
    """``SeedConfig.mass_factors``: the seeds of a lighter and a heavier truck join the
    reported mass's, which stay first and unchanged; a prepared spread is reused whole."""
    from gateway.plan.seeds import SeedConfig

    th = crest()
    own = PhysicsSeeds(MODEL).futures(21.0, 22.0, th, mass_kg=30_000.0)
    spread = PhysicsSeeds(MODEL, SeedConfig(mass_factors=(0.8, 1.2)))
    both = spread.futures(21.0, 22.0, th, mass_kg=30_000.0)
    assert both.shape[0] > own.shape[0]
    np.testing.assert_array_equal(both[:own.shape[0]], own)  # dedupe keeps the first
    heavy = PhysicsSeeds(MODEL).futures(21.0, 22.0, th, mass_kg=36_000.0)
    v = both[:, :, 0].astype(np.float64)
    # every heavy truck's seed is one of them, or within the dedupe tolerance of one
    for row in heavy[:, :, 0].astype(np.float64):
        assert np.min(np.max(np.abs(v - row), axis=1)) <= 0.02 + 1e-6
    assert [m.mass_kg for m in spread.spread_models(30_000.0)] == [30_000.0, 24_000.0,
                                                                 36_000.0]
    assert spread.solved == 3
    spread.prepare(22.0, 22.0, -th, mass_kg=30_000.0)
    assert spread.solved == 6
    prepared = spread.futures(22.0, 22.0, -th, mass_kg=30_000.0)
    assert (spread.solved, spread.reused) == (6, 3)
    fresh = PhysicsSeeds(MODEL, SeedConfig(mass_factors=(0.8, 1.2))).futures(
        22.0, 22.0, -th, mass_kg=30_000.0)
    np.testing.assert_array_equal(prepared, fresh)
    # the spread's models are kept, not rebuilt: their DP stages stay cached
    assert spread.spread_models(30_000.0)[2] is spread.spread_models(30_000.0)[2]


def test_the_mass_spread_is_configured_and_checked():
    cfg = load_config(None, {"planner.seed_mass_spread": 0.1})
    assert cfg.planner.seed_mass_spread == 0.1
    with pytest.raises(ConfigError, match="seed_mass_spread"):
        load_config(None, {"planner.seed_mass_spread": 0.5})
    from gateway.service.core import planner_from_config

    planner = planner_from_config(cfg, PhysicsTestDoublePredictor(), None)
    assert planner.seeds is not None and planner.seeds.config.mass_factors == (0.9, 1.1)
    plain = planner_from_config(load_config(None, {"planner.seed_mass_spread": 0.0}),
                                PhysicsTestDoublePredictor(), None)
    assert plain.seeds is not None and plain.seeds.config.mass_factors == ()


def test_the_planner_prepares_the_next_step_with_the_same_plan():
    st = filled_store()
    route = _route()
    fut = FutureConfig(x=8)
    prepared = Planner(PhysicsTestDoublePredictor(), route, futures=fut,
                       seeds=PhysicsSeeds(MODEL))
    plain = Planner(PhysicsTestDoublePredictor(), route, futures=fut,
                    seeds=PhysicsSeeds(MODEL))
    s0 = float(st.s_last)
    for k in range(4):
        la = route.lookahead(s0 + DS * k)
        a = prepared.plan(0.0, st, 22.0, s_now=s0, v_target=22.0, lookahead=la)
        b = plain.plan(0.0, st, 22.0, s_now=s0, v_target=22.0, lookahead=la)
        assert a.index == b.index
        np.testing.assert_array_equal(a.v, b.v)
        assert prepared.prepare(route.lookahead(s0 + DS * (k + 1)), 22.0, a.speed_at(s0 + DS))
    assert prepared.seeds is not None and plain.seeds is not None
    assert (prepared.seeds.solved, prepared.seeds.reused) == (5, 3)
    assert (plain.seeds.solved, plain.seeds.reused) == (4, 0)
    # nothing to prepare: no seeds, off the route, or no finite speed
    paper = Planner(PhysicsTestDoublePredictor(), route, futures=fut,
                    config=PlanStepConfig(physics_seeds=False), seeds=PhysicsSeeds(MODEL))
    assert not paper.prepare(route.lookahead(s0), 22.0, 22.0)
    assert not prepared.prepare(route.lookahead(-5_000.0), 22.0, 22.0)
    assert not prepared.prepare(route.lookahead(s0), 22.0, float("nan"))


def test_the_seeds_lower_window_follows_the_configuration_inside_the_supervisors():
    """planner.seed_under_mps sets how far below the target the seeds' DP may go, never
    closer than 0.3 m/s to the supervisor's window; the seeds then go that low on a
    crest where the physics asks for it."""
    from gateway.service.config import load_config
    from gateway.service.core import planner_from_config

    def seed_dp(**over: object) -> PccConfig:
        planner = planner_from_config(load_config(None, over), PhysicsTestDoublePredictor(),
                                      None)
        assert planner.seeds is not None
        return planner.seeds.dp

    assert seed_dp().under_mps == pytest.approx(2.5)
    assert seed_dp(**{"planner.seed_under_mps": 2.7}).under_mps == pytest.approx(2.7)
    narrow = {"planner.seed_under_mps": 2.7, "limits.speed_window_mps": 2.5}
    assert seed_dp(**narrow).under_mps == pytest.approx(2.2)
    with pytest.raises(Exception, match="seed_under_mps"):
        load_config(None, {"planner.seed_under_mps": 0.1})
    steep = np.full(L_F, 0.03)
    steep[L_F // 3:] = -0.03
    lows = []
    for under in (1.0, 2.7):
        dp = seed_dp(**{"planner.seed_under_mps": under})
        v = PhysicsSeeds(MODEL, replace(PhysicsSeeds(MODEL).config, dp=dp)).futures(
            22.0, 22.0, np.arctan(steep))[:, :, 0]
        lows.append(float(v.min()))
    # (the grid through the target covers the window: its lowest point may lie a step below)
    assert lows[0] >= 22.0 - 1.0 - 0.1 and lows[1] < lows[0] - 0.5


class _FlatFuelPredictor:
    """Every candidate burns the same 0.02 L per segment: a model that cannot rank."""

    def predict(self, samples, latest, futures):
        out = np.zeros((futures.shape[0], futures.shape[1], 3), dtype=np.float32)
        out[:, :, 0], out[:, :, 1], out[:, :, 2] = 500.0, 1200.0, 0.02
        return out


def test_the_physics_weight_blends_the_fuel_the_optimizer_ranks_by():
    st = filled_store()
    opt = OptimizerConfig(indifference=0.0)

    def planner(w: float) -> Planner:
        return Planner(_FlatFuelPredictor(), _route(), futures=FutureConfig(x=6),
                       config=PlanStepConfig(cost="time", physics_weight=w),
                       optimizer=opt, seeds=PhysicsSeeds(MODEL))

    full = planner(1.0)
    step = full.step(0.0, st, 22.0, v_target=22.0)
    fut = step.futures.futures
    # the recorded predictions stay the model's; the ranking is the physics' alone
    assert np.all(step.predictions[:, :, 2] == np.float32(0.02))
    phys = full.physics_fuel(fut, 22.0, None)
    assert np.isfinite(phys).any() and np.nanmax(phys) > np.nanmin(phys)
    blended = full.blend_fuel(fut, step.predictions, 22.0, 1.0, None)
    expect = full.optimizer.costs(fut, blended, 22.0, step.plan.info["time_price"])[0]
    assert step.plan.index == int(np.nanargmin(expect))
    np.testing.assert_allclose(step.plan.costs, expect)
    # half and half, point by point; the model's fuel where the physics cannot drive it
    half = full.blend_fuel(fut, step.predictions, 22.0, 0.5, None)[:, :, 2]
    np.testing.assert_allclose(half, np.where(np.isfinite(phys), 0.5 * 0.02 + 0.5 * phys,
                                              0.02), rtol=1e-6)
    # weight 0: the model's fuel alone (every sampled candidate costs the same fuel)
    none = planner(0.0).step(0.0, st, 22.0, v_target=22.0)
    plain = full.optimizer.costs(fut, none.predictions, 22.0, none.plan.info["time_price"])[0]
    np.testing.assert_allclose(none.plan.costs, plain)


def test_the_physics_weight_needs_the_seed_model_and_a_share():
    with pytest.raises(ValueError, match="physics seeds"):
        Planner(_FlatFuelPredictor(), _route(), config=PlanStepConfig(physics_weight=0.5))
    with pytest.raises(ValueError, match="physics_weight"):
        Planner(_FlatFuelPredictor(), _route(), config=PlanStepConfig(physics_weight=1.5),
                seeds=PhysicsSeeds(MODEL))
    # the gateway's configuration: a share 0..1, and the seeds to blend with
    assert load_config(None, {"planner.physics_weight": 0.5}).planner.physics_weight == 0.5
    for bad in ({"planner.physics_weight": -0.1}, {"planner.physics_weight": 1.1},
                {"planner.physics_weight": 0.5, "planner.physics_seeds": False}):
        with pytest.raises(ConfigError, match="physics_weight"):
            load_config(None, bad)


def test_the_physics_feedforward_gives_the_plan_the_seed_models_torque():
    st = filled_store()
    p = Planner(_FlatFuelPredictor(), _route(), futures=FutureConfig(x=6),
                config=PlanStepConfig(cost="time", feedforward="physics"),
                seeds=PhysicsSeeds(MODEL))
    step = p.step(0.0, st, 22.0, v_target=22.0)
    plan, fut = step.plan, step.futures.futures
    phys = p.physics_predictions(fut, 22.0, None)[plan.index]
    ok = np.isfinite(phys[:, 0])
    assert ok.any()
    # torque and engine speed the physics', where it drives the segment; fuel the model's
    np.testing.assert_allclose(plan.T[ok], phys[ok, 0])
    np.testing.assert_allclose(plan.S[ok], phys[ok, 1])
    assert np.all(plan.T[~ok] == np.float32(500.0))
    np.testing.assert_allclose(plan.f, 0.02, rtol=1e-6)
    assert np.all(step.predictions[:, :, 0] == np.float32(500.0))  # recorded: the model's
    with pytest.raises(ValueError, match="feedforward"):
        Planner(_FlatFuelPredictor(), _route(), config=PlanStepConfig(feedforward="x"),
                seeds=PhysicsSeeds(MODEL))
    with pytest.raises(ValueError, match="physics seeds"):
        Planner(_FlatFuelPredictor(), _route(), config=PlanStepConfig(feedforward="physics"))
    assert load_config(None, {"planner.feedforward": "physics"}).planner.feedforward == \
        "physics"
    for bad in ({"planner.feedforward": "truth"},
                {"planner.feedforward": "physics", "planner.physics_seeds": False}):
        with pytest.raises(ConfigError, match="feedforward"):
            load_config(None, bad)


def _descent(n: int = L_F) -> np.ndarray:
    """Slopes [rad]: 600 m flat, then a 3 % descent (a loaded truck gains speed coasting)."""
    th = np.full(n, -0.03)
    th[:12] = 0.0
    return th


@pytest.mark.parametrize("v_target", [21.11, 22.0, 23.61])
def test_seeds_ride_the_top_of_the_window_down_a_descent(v_target):
    """With the window's edges on the grid a seed rides the descent at the top of the
    window itself; the plain grid stops a spacing inside it (the target's grid through
    v_t misses v_t + over_mps unless over_mps is a multiple of the spacing)."""
    from gateway.plan.seeds import SeedConfig

    th = _descent()
    cfg = PccConfig(cost="time")
    top = min(v_target + cfg.over_mps, cfg.v_max)
    edged = PhysicsSeeds(MODEL, SeedConfig(dp=replace(cfg, grid_edges=True))).futures(
        v_target, v_target, th)
    plain = PhysicsSeeds(MODEL, SeedConfig(dp=cfg)).futures(v_target, v_target, th)
    assert float(np.max(edged[:, :, 0])) == pytest.approx(top, abs=1e-4)
    gap = top - float(np.max(plain[:, :, 0]))
    assert gap > 1e-3  # the plain grid cannot reach it at these targets
    # the edged seeds ride it for a while, not only touch it
    assert int(np.sum(np.abs(edged[:, :, 0] - top) < 1e-4, axis=1).max()) >= 10


def test_the_gateway_draws_seeds_on_a_grid_with_the_window_edges_when_told_to():
    from gateway.plan.pcc import member_problem
    from gateway.service.core import planner_from_config

    assert load_config(None, {}).planner.seed_grid_edges is False  # measured, not shipped

    for value in (True, False):
        cfg = load_config(None, {"planner.seed_grid_edges": value})
        seeds = planner_from_config(cfg, PhysicsTestDoublePredictor(), None).seeds
        assert seeds is not None and seeds.dp.grid_edges is value
        vt = 21.11
        lo, hi = seeds.dp.window(vt)
        vg = member_problem(seeds.model, seeds.dp, np.zeros(L_F), vt, vt, anchored=True)[2].v_grid
        on_grid = [bool(np.min(np.abs(vg - x)) < 1e-9) for x in (lo, hi)]
        assert on_grid == [value, value]


def test_the_dp_margin_above_the_target_reaches_the_seeds_and_the_pcc_baseline():
    """planner.dp_over_mps is the seeds' and PCC's window top; planner.over_mps the
    sampled lines' alone (the two are separate keys, both 1.3 by default)."""
    from gateway.errors import ConfigError
    from gateway.plan.pcc import build_planner
    from gateway.service.core import planner_from_config

    default = load_config(None, {})
    assert default.planner.dp_over_mps == default.planner.over_mps == 1.3
    for over, dp_over in ((1.3, 1.3), (1.1, 1.3), (1.3, 1.0)):
        cfg = load_config(None, {"planner.over_mps": over, "planner.dp_over_mps": dp_over})
        planner = planner_from_config(cfg, PhysicsTestDoublePredictor(), None)
        assert planner.seeds is not None
        assert planner.seeds.dp.window(21.0)[1] == pytest.approx(21.0 + dp_over)
        assert planner.future_sampler.config.over_mps == over
        assert build_planner(cfg, None).config.window(21.0)[1] == pytest.approx(21.0 + dp_over)
    with pytest.raises(ConfigError, match="dp_over_mps"):
        load_config(None, {"planner.dp_over_mps": -0.5})
