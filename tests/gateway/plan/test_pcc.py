"""PCC: the DP engine against brute force, and the planner's behaviour on constructed roads."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from gateway.features import DS, L_F
from gateway.plan.dp import (
    DpProblem,
    Transitions,
    rollout,
    rollout_path,
    solve_dp,
    speed_grid,
)
from gateway.plan.pcc import (
    GenericEngine,
    PccConfig,
    PccPlanner,
    PccVehicleModel,
    build_planner,
    estimate_mass,
    head_plan,
    plan_pcc,
)
from gateway.plan.road import Route, RouteTracker
from gateway.plan.types import Plan, PlanningError
from gateway.service.config import GatewayConfig

MODEL = PccVehicleModel(mass_kg=40_000.0)
CFG = PccConfig()


def slopes(grades: np.ndarray) -> np.ndarray:
    return np.arctan(np.asarray(grades, dtype=np.float64))


# --- the DP engine --------------------------------------------------------------------------


class ToyModel:
    """A tiny convex truck: fuel ~ positive work, no gears; some moves infeasible."""

    reference_torque_nm = 100.0
    mass_kg = 1000.0

    def fuel_per_joule_l(self, g_per_kwh: float) -> float:
        return 1e-6

    def transitions(self, v0, v1, theta, ds) -> Transitions:
        v0, v1, th = np.broadcast_arrays(np.asarray(v0, float), np.asarray(v1, float),
                                         np.asarray(theta, float))
        f = self.mass_kg * (v1 ** 2 - v0 ** 2) / (2 * ds) + 50.0 * np.sin(th) * 100 + 0.5 * v1 ** 2
        fuel = 1e-5 * np.maximum(f, 0.0) * ds + 1e-4 * (f > 0)
        dt = ds / np.maximum(0.5 * (v0 + v1), 0.1)
        feasible = f < 400.0
        return Transitions(fuel, dt, f, np.full(f.shape, 1000.0), np.ones(f.shape, int),
                           feasible)


def brute_force(model, pb: DpProblem, v0: float) -> np.ndarray:
    """Best total cost per batch member by enumerating every grid path."""
    n = pb.theta.shape[0]
    vg = pb.v_grid
    best = np.full(pb.a.shape[0], np.inf)
    for path in itertools.product(range(vg.size), repeat=n):
        v_end = vg[list(path)]
        v_start = np.concatenate(([v0], v_end[:-1]))
        tr = model.transitions(v_start, v_end, pb.theta, pb.ds)
        # moves beyond max_dv are not considered by the DP after the first stage
        if np.any(np.abs(np.diff(v_end)) > pb.max_dv + 1e-12):
            continue
        if not tr.feasible.all():
            continue
        for b in range(best.size):
            c = (pb.w_fuel * tr.fuel_l + pb.penalty[list(path)] + pb.a[b] * v_end
                 + pb.lam[b] * tr.dt_s + pb.accel_penalty * (v_end - v_start) ** 2).sum() \
                + pb.terminal[b, path[-1]]
            best[b] = min(best[b], c)
    return best


def test_dp_matches_brute_force() -> None:
    model = ToyModel()
    vg = np.linspace(8.0, 12.0, 5)
    theta = slopes([0.0, 0.02, -0.03, 0.01])
    pb = DpProblem(theta=theta, v_grid=vg, a=np.array([0.0, -0.002, 0.003]),
                   lam=np.array([0.0, 0.001, 0.0]),
                   terminal=np.outer([1.0, 0.5, 2.0], (10.0 - vg) ** 2) * 1e-3,
                   penalty=np.array([0.01, 0.0, 0.0, 0.0, 0.02]), ds=DS, max_dv=2.0,
                   accel_penalty=0.003)
    sol = solve_dp(model, pb)
    ro = rollout(model, sol, v0=10.3)
    got = ((pb.w_fuel * ro.fuel_l + pb.a[:, None] * ro.v + pb.lam[:, None] * ro.dt_s).sum(1)
           + ro.penalty + ro.terminal)  # penalty: window + smoothness
    want = brute_force(model, pb, 10.3)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    # the path alone (what the physics seeds read) is the rollout's
    np.testing.assert_array_equal(vg[rollout_path(model, sol, 10.3)], ro.v)
    np.testing.assert_array_equal(vg[rollout_path(model, sol, 10.3, 1, 2)],
                                  rollout(model, sol, 10.3, 1, 2).v)


def test_speed_grid_contains_present_speed_and_window() -> None:
    for v0 in (17.3, 22.0, 21.987, 26.0):
        g = speed_grid(19.5, 23.3, v0, 41)
        assert np.min(np.abs(g - v0)) < 1e-9
        assert g[0] <= 19.5 + 1e-9 and g[-1] >= 23.3 - 0.2
        assert np.all(np.diff(g) > 0)


@pytest.mark.parametrize("v0", [17.3, 21.1, 22.0, 26.0])
def test_speed_grid_with_edges_holds_them_and_keeps_its_spacing(v0) -> None:
    from gateway.plan.dp import grid_step

    lo, hi, a = 19.61, 23.41, 22.11  # the target's window: edges off the target's grid
    plain = speed_grid(lo, hi, v0, 41, anchor=a)
    g = speed_grid(lo, hi, v0, 41, anchor=a, edges=True)
    for x in (lo, hi):
        assert np.min(np.abs(g - x)) < 1e-12
    assert np.all(np.diff(g) > 0)
    assert set(plain.tolist()) <= set(g.tolist()) and g.size == plain.size + 2
    assert grid_step(g) == pytest.approx(grid_step(plain))
    # edges splitting the lowest gaps (the floor a hair above a grid speed)
    low = speed_grid(19.6, 23.4, 21.303, 41, edges=True)
    assert np.diff(low)[:2].min() < 0.1 * grid_step(low)
    assert grid_step(low) == pytest.approx(3.8 / 40)
    assert grid_step(plain) == float(plain[1] - plain[0])  # uniform: its first gap
    # edges already on the grid are not repeated
    on = speed_grid(19.6, 23.4, 22.0, 39, anchor=22.0)  # spacing 0.1 through both
    assert speed_grid(19.6, 23.4, 22.0, 39, anchor=22.0, edges=True).size == on.size


def test_stage_cache_keeps_grids_with_the_same_ends_apart() -> None:
    """Two grids with the same size and ends but another speed inside (an inserted edge
    moves the speeds between) must not share stage transitions."""
    from gateway.plan.dp import StageCache

    vg1 = np.linspace(20.0, 24.0, 41)
    vg2 = vg1.copy()
    vg2[20] += 0.03
    offsets = np.arange(-3, 4)
    nxt = np.clip(np.arange(41)[:, None] + offsets[None, :], 0, 40)
    th = np.array([0.01, -0.02])
    cache = StageCache()
    for vg in (vg1, vg2):
        fuel, _, _ = cache.transitions(MODEL, vg, nxt, th, DS)
        want = MODEL.transitions(vg[None, :, None], vg[nxt][None], th[:, None, None], DS)
        np.testing.assert_array_equal(fuel, want.fuel_l)
    assert cache.misses == 4 and cache.hits == 0


# --- the planner's behaviour -------------------------------------------------------------------


def test_flat_road_holds_target() -> None:
    p = plan_pcc(MODEL, CFG, np.zeros(L_F), 22.0, 22.0)
    assert p.v.shape == (L_F,) and p.T.shape == (L_F,)
    assert np.all(np.abs(p.v[:45] - 22.0) < 0.35)
    assert abs(p.cost.mean_v - 22.0) < 0.4
    # the torque of holding the speed: positive, far from full load
    assert 20.0 < float(np.median(p.T[:45])) < 80.0


def test_reduces_torque_before_a_crest() -> None:
    g = np.r_[np.zeros(20), np.full(20, 0.015), np.full(20, -0.015)]
    p = plan_pcc(MODEL, CFG, slopes(g), 22.0, 22.0)
    hold = MODEL.transitions(np.array([22.0]), np.array([22.0]), slopes([0.015]), DS)
    t_hold = float(100.0 * hold.torque_nm[0] / MODEL.reference_torque_nm)
    before_top = p.T[30:40]
    assert float(before_top.mean()) < t_hold - 10.0  # eases off on the last 500 m
    assert p.v[39] < p.v[19] - 1.5  # trades speed for height, regained downhill
    assert p.v[-1] > p.v[39] + 1.0
    flat = plan_pcc(MODEL, CFG, np.zeros(L_F), 22.0, 22.0)
    assert float(p.T[30:40].mean()) < float(flat.T[30:40].mean()) + t_hold


@pytest.mark.parametrize(("grade", "after"), [(-0.05, 0.0), (-0.02, 0.02), (0.0, 0.0),
                                              (0.02, -0.02), (0.03, -0.05)])
def test_respects_speed_window(grade: float, after: float) -> None:
    g = np.r_[np.full(30, grade), np.full(30, after)]
    vt = 21.0
    lo, hi = CFG.window(vt)
    step = (hi - lo) / (CFG.n_speeds - 1)  # the grid is aligned to the present speed
    p = plan_pcc(MODEL, CFG, slopes(g), vt, vt)
    assert np.all(p.v >= lo - step - 1e-9) and np.all(p.v <= hi + 1e-9)
    assert p.info["forced_moves"] == 0


def test_climb_too_steep_to_hold_still_plans_full_load() -> None:
    g = np.r_[np.full(30, 0.05), np.zeros(30)]
    p = plan_pcc(MODEL, CFG, slopes(g), 21.0, 21.0)
    assert p.is_finite() and int(p.info["forced_moves"]) > 0
    assert float(np.median(p.T[5:30])) > 80.0


def test_below_window_start_climbs_back() -> None:
    vt = 22.0
    p = plan_pcc(MODEL, CFG, np.zeros(L_F), 18.0, vt)
    lo, _ = CFG.window(vt)
    assert p.v[0] >= 18.0 - 1e-9
    assert np.all(p.v[25:] >= lo - 1e-9)  # back inside the window
    assert p.T[0] > 50.0


def test_mass_error_changes_the_plan() -> None:
    g = np.r_[np.zeros(10), np.full(15, 0.03), np.full(15, -0.03), np.zeros(20)]
    th = slopes(g)
    a = plan_pcc(MODEL, CFG, th, 22.0, 22.0)
    b = plan_pcc(MODEL.with_mass(40_000.0 * 1.085), CFG, th, 22.0, 22.0)
    assert not np.allclose(a.T, b.T)
    assert b.cost.fuel_l > a.cost.fuel_l  # a heavier truck is expected to burn more
    assert float(np.mean(b.T[10:25])) > float(np.mean(a.T[10:25]))


def test_generic_engine_is_bsfc_shaped() -> None:
    e = GenericEngine()
    rpm = np.array([1100.0, 1100.0, 1100.0])
    tq = np.array([400.0, 1300.0, 2100.0])
    bsfc = e.fuel_gph(rpm, tq) / (tq * rpm * np.pi / 30 / 1000)
    assert 178.0 < bsfc[1] < 195.0  # best region
    assert bsfc[0] > bsfc[1] + 15.0  # part load is worse
    assert e.fuel_gph(np.array([1200.0]), np.array([0.0]))[0] > 0.0  # firing costs fuel


def test_estimate_mass_error_is_seeded_with_both_signs() -> None:
    est = np.array([estimate_mass(40_000.0, 8.5, seed=s) for s in range(400)])
    err = est / 40_000.0 - 1.0
    assert estimate_mass(40_000.0, 8.5, seed=7) == estimate_mass(40_000.0, 8.5, seed=7)
    assert (err > 0).any() and (err < 0).any()
    assert 0.075 < float(np.mean(np.abs(err))) < 0.095
    assert float(np.max(np.abs(err))) <= 0.1275 + 1e-12


def _tracker(length: float = 8_000.0) -> RouteTracker:
    s = np.arange(0.0, length + 1.0, 10.0)
    z = 20.0 * np.sin(s / 900.0)
    return RouteTracker(Route.from_arrays(s, z, name="wavy"))


def test_planner_interface_and_errors() -> None:
    pl = PccPlanner(MODEL, _tracker(), config=CFG, v_target=21.0)
    plan = pl.plan(10.0, None, 21.0, s_now=1000.0)
    assert isinstance(plan, Plan) and plan.is_finite()
    assert plan.s[0] == pytest.approx(1000.0 + DS) and plan.s.shape == (L_F,)
    assert plan.v_target == 21.0 and plan.info["planner"] == "pcc"
    assert plan.cost.total == pytest.approx(plan.cost.fuel + plan.cost.speed)
    with pytest.raises(PlanningError):
        pl.plan(11.0, None, 21.0, s_now=50_000.0)  # off the route
    with pytest.raises(PlanningError):
        pl.plan(11.0, None, float("nan"), s_now=1000.0)
    with pytest.raises(PlanningError):
        PccPlanner(MODEL, None).plan(0.0, None, 21.0, s_now=0.0)  # no route
    assert pl.failures == 2 and pl.steps == 3


def test_build_planner_from_gateway_config() -> None:
    cfg = GatewayConfig()
    cfg = replace(cfg, planner=replace(cfg.planner, target_speed_mps=20.0))
    pl = build_planner(cfg, _tracker())
    assert isinstance(pl, PccPlanner) and pl.v_target == 20.0
    assert pl.model.mass_kg == 40_000.0
    lo, hi = pl.config.window(20.0)
    assert lo >= cfg.limits.min_speed_mps and hi <= cfg.limits.max_speed_mps
    assert 20.0 - lo < cfg.limits.speed_window_mps  # inside the supervisor's window
    own = build_planner(cfg, None, PccVehicleModel(mass_kg=31_000.0))
    assert own.model.mass_kg == 31_000.0
    # the baseline's DP keeps the plain grid unless told (planner.pcc_grid_edges)
    assert pl.config.grid_edges is False
    edged = build_planner(replace(cfg, planner=replace(cfg.planner, pcc_grid_edges=True)),
                          _tracker())
    assert edged.config.grid_edges is True
    # the look-ahead beyond the plan (planner.tail_m), off unless told
    assert pl.config.tail_m == 0.0 and pl.config.n_points == L_F
    tailed = build_planner(replace(cfg, planner=replace(cfg.planner, tail_m=3000.0)),
                           _tracker())
    assert tailed.config.tail_m == 3000.0 and tailed.config.n_points == 2 * L_F


@pytest.mark.parametrize(("tail_grade", "sign"), [(-0.04, -1.0), (0.03, 1.0)])
def test_tail_prices_the_end_speed_by_the_road_after_the_plan(tail_grade, sign) -> None:
    """A steep descent just past the 3 km: the DP that sees it ends the plan slower (the
    descent gives the speed back for nothing); a climb there: faster (momentum is worth
    more than the kinetic energy's fuel equivalent when the climb would pull it down)."""
    n = L_F
    theta = slopes(np.r_[np.zeros(n), np.full(20, tail_grade), np.zeros(n - 20)])
    cfg = replace(CFG, cost="time")
    plain = plan_pcc(MODEL, cfg, theta[:n], 22.0, 22.0)
    tailed = plan_pcc(MODEL, replace(cfg, tail_m=3000.0), theta, 22.0, 22.0)
    assert tailed.v.shape == (2 * n,)
    head = head_plan(tailed, n)
    assert head.v.shape == head.T.shape == head.s.shape == head.f.shape == (n,)
    assert head.info["horizon_points"] == 2 * n and head.s_end == pytest.approx(n * DS)
    assert sign * (head.v[-1] - plain.v[-1]) > 0.3
    # a flat tail changes little: the plan still holds the target
    flat = head_plan(plan_pcc(MODEL, replace(cfg, tail_m=3000.0), np.zeros(2 * n), 22.0,
                              22.0), n)
    assert np.all(np.abs(flat.v[:45] - 22.0) < 0.35)


def test_planner_with_a_tail_reads_the_longer_lookahead_and_plans_the_plan_only() -> None:
    tr = _tracker(12_000.0)
    cfg = replace(CFG, cost="time", tail_m=2000.0)
    pl = PccPlanner(MODEL, tr, config=cfg, v_target=21.0)
    plan = pl.plan(0.0, None, 21.0, s_now=1000.0)
    assert plan.v.shape == (L_F,) and plan.info["horizon_points"] == L_F + 40
    # the same from a request's look-ahead, and one drawn for the plan alone still plans
    same = pl.plan(0.0, None, 21.0, s_now=1000.0, lookahead=tr.lookahead(1000.0, L_F + 40))
    np.testing.assert_array_equal(same.v, plan.v)
    short = pl.plan(0.0, None, 21.0, s_now=1000.0, lookahead=tr.lookahead(1000.0))
    assert short.v.shape == (L_F,) and "horizon_points" not in short.info
    with pytest.raises(PlanningError, match="look-ahead has 30 points"):
        pl.plan(0.0, None, 21.0, s_now=1000.0, lookahead=tr.lookahead(1000.0, 30))
    with pytest.raises(ValueError):
        PccConfig(tail_m=-1.0)


def test_invalid_model_rejected() -> None:
    with pytest.raises(ValueError):
        PccVehicleModel(mass_kg=-1.0)
    with pytest.raises(ValueError):
        PccConfig(n_speeds=1)


def test_bench_reports_percentiles() -> None:
    import argparse

    from gateway.bench import pcc as bench_pcc

    parser = argparse.ArgumentParser()
    bench_pcc.add_arguments(parser)
    out = bench_pcc.run(parser.parse_args(["--steps", "3"]))
    assert out["steps"] == 3 and out["stages"] == L_F
    assert 0.0 < out["cpu_p50_ms"] <= out["cpu_p99_ms"] and out["p50_ms"] > 0.0


def test_mass_models_keep_their_last_slots_and_identities() -> None:
    from gateway.plan.pcc import MassModels

    base = PccVehicleModel(mass_kg=30_000.0)
    one = MassModels(base)
    assert one.get(None) is base and one.get(30_020.0) is base  # rounded to 100 kg
    a = one.get(24_000.0)
    assert a.mass_kg == 24_000.0 and one.get(24_030.0) is a
    one.get(36_000.0)
    assert one.get(24_000.0) is not a  # one slot: rebuilt
    three = MassModels(base, slots=2)
    a, b = three.get(24_000.0), three.get(36_000.0)
    assert three.get(24_000.0) is a and three.get(36_000.0) is b
    three.get(40_000.0)  # evicts the least recently used (24 t)
    assert three.get(36_000.0) is b and three.get(24_000.0) is not a
