"""One 50 m planning step end to end with the physics test double, and its failures."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from gateway.bench.plan import add_arguments, run
from gateway.features import L_F
from gateway.plan.accumulate import Primitive
from gateway.plan.futures import FutureConfig
from gateway.plan.optimize import OptimizerConfig
from gateway.plan.planner import Planner, PlanStepConfig
from gateway.plan.road import Route, RouteTracker
from gateway.plan.sampling import InsufficientHistory, Tier
from gateway.plan.store import PrimitiveStore
from gateway.plan.testing import PhysicsTestDoublePredictor, synthetic_history
from gateway.plan.types import PlanningError


def filled_store(n=2200, valid=None) -> PrimitiveStore:
    st = PrimitiveStore()
    for k, row in enumerate(synthetic_history(n)):
        st.append(Primitive(50.0 * (k + 1), 2.3 * k, *map(float, row),
                            True if valid is None else bool(valid[k])))
    return st


def route(length=150_000.0, hill_at=None) -> Route:
    s = np.arange(0.0, length, 50.0)
    z = 200.0 + 10.0 * np.sin(s / 2000.0)
    if hill_at is not None:
        z = z + 40.0 * np.exp(-(((s - hill_at) / 600.0) ** 2))
    return Route.from_arrays(s, z)


def test_plan_step_end_to_end():
    st = filled_store()
    pred = PhysicsTestDoublePredictor()
    planner = Planner(pred, RouteTracker(route()), futures=FutureConfig(x=12))
    step = planner.step(100.0, st, 21.5)
    plan = step.plan
    assert plan.n_candidates == 144 and 0 <= plan.index < 144
    assert plan.v.shape == plan.T.shape == plan.S.shape == plan.f.shape == (L_F,)
    assert plan.is_finite() and plan.s_start == st.s_last and plan.v_start == 21.5
    assert np.all((plan.v >= 19.0 - 1e-6) | (plan.s < plan.s_start + 1000))
    np.testing.assert_allclose(plan.v, step.futures.futures[plan.index, :, 0])
    np.testing.assert_allclose(plan.f, step.predictions[plan.index, :, 2])
    # the chosen plan is the cheapest or, within the optimizer's indifference band, the
    # one nearest the target speed
    best = np.nanmin(plan.costs)
    assert best <= plan.cost.total <= best * (1 + planner.optimizer.config.indifference) + 1e-9
    assert plan.info["tier"] == int(Tier.FULL) and plan.info["route_state"] == "on_route"
    assert pred.calls == 1


def test_ranking_on_a_hill_is_by_cost():
    st = filled_store()
    s_now = st.s_last
    planner = Planner(PhysicsTestDoublePredictor(), RouteTracker(route(hill_at=s_now + 1500)))
    step = planner.step(0.0, st, 22.0, v_target=22.0)
    costs = step.plan.costs[step.plan.ranking]
    # the chosen plan first (the cheapest or one inside the indifference band), the rest
    # by cost
    assert step.plan.ranking[0] == step.plan.index
    assert np.all(np.diff(costs[1:]) >= 0)
    band = planner.optimizer.config.indifference
    assert costs[0] <= np.nanmin(costs) * (1 + band) + 1e-9
    plain = Planner(PhysicsTestDoublePredictor(), RouteTracker(route(hill_at=s_now + 1500)),
                    optimizer=OptimizerConfig(indifference=0.0))
    p0 = plain.step(0.0, st, 22.0, v_target=22.0).plan
    c0 = p0.costs[p0.ranking]
    assert np.all(np.diff(c0) >= 0) and p0.ranking[0] == p0.index
    assert step.plan.info["anchors"] >= 1  # the hill was seen
    fuel = step.predictions[:, :, 2].sum(axis=1)
    assert fuel.max() > fuel.min() * 1.01  # the candidates really differ in fuel


def test_cold_start_plans_from_few_points():
    st = filled_store(n=5)
    plan = Planner(PhysicsTestDoublePredictor(), RouteTracker(route())).plan(0.0, st, 22.0)
    assert plan.info["tier"] == int(Tier.PADDED) and plan.is_finite()


class Boom:
    def predict(self, samples, latest, futures):
        raise RuntimeError("session crashed")


class NaNs:
    def predict(self, samples, latest, futures):
        return np.full((futures.shape[0], L_F, 3), np.nan, np.float32)


class WrongShape:
    def predict(self, samples, latest, futures):
        return np.zeros((3, L_F, 3), np.float32)


@pytest.mark.parametrize(("predictor", "match"), [
    (Boom(), "predictor failed: RuntimeError"), (NaNs(), "NaN"), (WrongShape(), "shape")])
def test_predictor_failures_are_planning_errors(predictor, match):
    planner = Planner(predictor, RouteTracker(route()))
    with pytest.raises(PlanningError, match=match):
        planner.plan(0.0, filled_store(300), 22.0)
    assert planner.failures == 1


def test_route_and_history_failures():
    pred = PhysicsTestDoublePredictor()
    with pytest.raises(PlanningError, match="off the route"):
        Planner(pred, RouteTracker(route(), offset_m=1e6)).plan(0.0, filled_store(300), 22.0)
    with pytest.raises(PlanningError, match="no route"):
        Planner(pred, None).plan(0.0, filled_store(300), 22.0)
    with pytest.raises(PlanningError, match="no primitive"):
        Planner(pred, RouteTracker(route())).plan(0.0, PrimitiveStore(), 22.0)
    valid = np.ones(300, bool)
    valid[-3] = False
    with pytest.raises(InsufficientHistory):
        Planner(pred, RouteTracker(route())).plan(0.0, filled_store(300, valid), 22.0)
    # near the end: flat extension by default, an error when not allowed
    short = route(length=300 * 50.0 + 1000.0)
    p = Planner(pred, RouteTracker(short)).plan(0.0, filled_store(300), 22.0)
    assert p.info["route_state"] == "near_end"
    strict = Planner(pred, RouteTracker(short),
                     config=PlanStepConfig(allow_partial_lookahead=False))
    with pytest.raises(PlanningError, match="past the end"):
        strict.plan(0.0, filled_store(300), 22.0)


def test_bench_plan_reports_test_double():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    figures = run(parser.parse_args(["--candidates", "100", "--iterations", "5",
                                     "--warmup", "1", "--test-double"]))
    assert figures["predictor"] == "test-double" and figures["candidates"] == 100
    assert 0 < figures["p50_ms"] <= figures["p99_ms"]


def test_bench_plan_with_seeds_times_the_prepared_and_the_cold_step():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    figures = run(parser.parse_args(["--candidates", "64", "--iterations", "6",
                                     "--warmup", "1", "--test-double", "--seeds"]))
    assert int(figures["seeds"]) >= 3
    assert figures["prepare_p50_ms"] > 0 and figures["seeds_dp_p50_ms"] > 0
    assert 0 < figures["cold_p50_ms"] <= figures["cold_p99_ms"]
    plain = run(parser.parse_args(["--candidates", "64", "--iterations", "3",
                                   "--warmup", "0", "--test-double"]))
    assert plain["prepare_p50_ms"] == 0.0  # no seeds: nothing to prepare


def test_bench_plan_can_time_the_gateways_own_planner_and_its_settings():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    base = ["--candidates", "36", "--iterations", "3", "--warmup", "0", "--test-double"]
    gw = run(parser.parse_args([*base, "--gateway"]))
    assert gw["planner"] == "gateway configuration" and int(gw["seeds"]) >= 3
    assert gw["candidates"] == 36 and gw["prepare_p50_ms"] > 0  # its seeds are prepared
    # the deployed planner process's onnxruntime threads (planner.predictor_threads)
    assert gw["threads"] == 1
    two = run(parser.parse_args([*base, "--gateway", "--set", "planner.predictor_threads=2"]))
    assert two["threads"] == 2
    assert run(parser.parse_args([*base, "--gateway", "--threads", "3"]))["threads"] == 3
    cruise = run(parser.parse_args([*base, "--gateway", "--set", 'planner.arrival="cruise"',
                                    "--set", "planner.arrival_price=1"]))
    assert "planner.arrival" in str(cruise["planner"]) and cruise["p50_ms"] > 0
    bare = run(parser.parse_args(base))
    assert str(bare["planner"]).startswith("bare") and bare["seeds"] == 0
    assert bare["threads"] == 2  # the bare planner: both cores, as before
    from gateway.errors import ConfigError

    with pytest.raises(ConfigError, match="--gateway"):
        run(parser.parse_args([*base, "--set", "planner.x=4"]))
    with pytest.raises(ConfigError, match="--threads"):
        run(parser.parse_args([*base, "--threads", "0"]))
    with pytest.raises(ConfigError, match=r"planner\.arrival"):
        run(parser.parse_args([*base, "--gateway", "--set", 'planner.arrival="soon"']))


def test_bench_plan_with_shipped_model_measures_speedup_vs_naive():
    from gateway.plan.predict import default_model_dir

    if not (default_model_dir() / "full.onnx").is_file():
        pytest.skip("no shipped NVFormer in models/artifacts/nvformer")
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    figures = run(parser.parse_args(["--candidates", "100", "--iterations", "5",
                                     "--warmup", "1", "--naive-iterations", "3"]))
    assert str(figures["predictor"]).startswith("onnx:nvformer")
    assert figures["naive_p50_ms"] > 0 and figures["speedup_vs_naive"] > 1.0


def test_time_price_from_the_models_own_flat_road_fuel_curve():
    from gateway.plan.planner import flat_pair, predicted_time_price

    pair = flat_pair(22.0, 0.3)
    assert pair.shape == (2, L_F, 3) and pair[0, 0, 0] == pytest.approx(21.7)
    pred = np.zeros((2, L_F, 3))
    pred[0, :, 2] = 0.90 / L_F
    pred[1, :, 2] = 0.93 / L_F  # 0.03 L more for 0.6 m/s faster over 3 km
    assert predicted_time_price(pred, 22.0, 0.3) == pytest.approx(0.05 * 22.0 ** 2 / 3000.0)
    pred[1, :, 2] = 0.80 / L_F  # a model that says faster is cheaper: no negative price
    assert predicted_time_price(pred, 22.0, 0.3) == 0.0
    st = filled_store()
    tr = RouteTracker(route())
    plain = Planner(PhysicsTestDoublePredictor(), tr).plan(0.0, st, 22.0, v_target=22.0)
    auto = Planner(PhysicsTestDoublePredictor(), tr,
                   config=PlanStepConfig(time_price_auto=True)).plan(0.0, st, 22.0,
                                                                     v_target=22.0)
    assert "time_price" not in plain.info
    assert 0.0 < auto.info["time_price"] < 0.05
    assert auto.n_candidates == plain.n_candidates  # the flat pair is not a candidate
