"""Fuel-saving optimizer: cost, ranking, ties, NaN handling."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.features import L_F
from gateway.plan.optimize import Optimizer, OptimizerConfig
from gateway.plan.types import PlanningError


def make(n=4, v=22.0, fuel=0.02):
    fut = np.zeros((n, L_F, 3), np.float32)
    fut[:, :, 0] = v
    pred = np.zeros((n, L_F, 3), np.float32)
    pred[:, :, 0] = 40.0
    pred[:, :, 1] = 1150.0
    pred[:, :, 2] = fuel
    return fut, pred


def test_cost_formula_and_plan_contents():
    fut, pred = make(3)
    fut[1, :, 0] = 21.0  # 1 m/s slow: +0.1
    pred[2, :, 2] = 0.019  # 60 * 0.001 L less fuel: -0.06
    plan = Optimizer().optimize(5.0, fut, pred, 22.0, s_start=1000.0, v_start=21.5)
    assert plan.index == 2 and list(plan.ranking) == [2, 0, 1]
    assert plan.cost.fuel_l == pytest.approx(60 * 0.019, rel=1e-6)
    assert plan.cost.speed == pytest.approx(0.0)
    assert plan.cost.total == pytest.approx(1.0 * 60 * 0.019)
    np.testing.assert_allclose(plan.costs, [1.2, 1.2 + 0.1, 1.14], rtol=1e-5)
    np.testing.assert_allclose(plan.s, 1000.0 + 50.0 * np.arange(1, 61))
    assert plan.v.shape == plan.T.shape == plan.S.shape == plan.f.shape == (L_F,)
    assert plan.v_start == 21.5 and plan.t == 5.0 and plan.n_candidates == 3
    assert plan.is_finite()
    rec = plan.as_record()
    assert rec["index"] == 2 and len(rec["v"]) == L_F


def test_weights_configurable():
    fut, pred = make(2)
    fut[0, :, 0] = 20.0  # 2 m/s slow
    pred[0, :, 2] = 0.015  # but 0.3 L less fuel
    assert Optimizer().optimize(0, fut, pred, 22.0, 0.0).index == 0
    heavy_speed = Optimizer(OptimizerConfig(w1=1.0, w2=1.0))
    assert heavy_speed.optimize(0, fut, pred, 22.0, 0.0).index == 1


def test_ties_prefer_closest_to_target_then_lowest_index():
    fut, pred = make(4)
    # candidates 1 and 3: same total cost as 0/2 but closer to target... construct exact ties
    pred[:, :, 2] = 0.0
    fut[0, :, 0] = 23.0  # |dev| = 1
    fut[1, :, 0] = 21.0  # |dev| = 1
    fut[2, :, 0] = 22.0  # |dev| = 0 -> best
    fut[3, :, 0] = 22.0  # identical to 2 -> lower index wins
    plan = Optimizer().optimize(0, fut, pred, 22.0, 0.0)
    assert plan.index == 2 and list(plan.ranking) == [2, 3, 0, 1]
    # exact total-cost tie with different deviation: fuel compensates the speed term
    fut2, pred2 = make(2)
    fut2[0, :, 0] = 23.0  # w2 * 1 m/s = 0.5
    pred2[:, :, 2] = 0.0
    pred2[1, 0, 2] = 0.5  # w1 * 0.5 L = 0.5 (exact in binary)
    p2 = Optimizer(OptimizerConfig(w1=1.0, w2=0.5)).optimize(0, fut2, pred2, 22.0, 0.0)
    assert p2.costs[0] == p2.costs[1]
    assert p2.index == 1  # equal cost: the one closer to the target


def test_nan_candidates_excluded():
    fut, pred = make(4)
    pred[0, 5, 2] = np.nan  # would be the cheapest otherwise
    pred[0, :, 2] = -1.0
    pred[0, 5, 2] = np.nan
    fut[1, 3, 0] = np.inf
    pred[2, :, 0] = np.nan  # NaN torque also excludes
    plan = Optimizer().optimize(0, fut, pred, 22.0, 0.0)
    assert plan.index == 3 and list(plan.ranking) == [3]
    assert np.isnan(plan.costs[:3]).all() and plan.info["n_valid"] == 1


def test_all_nan_and_bad_shapes_raise():
    fut, pred = make(3)
    pred[:] = np.nan
    with pytest.raises(PlanningError, match="all 3"):
        Optimizer().optimize(0, fut, pred, 22.0, 0.0)
    with pytest.raises(PlanningError):
        Optimizer().optimize(0, fut, pred[:2], 22.0, 0.0)
    with pytest.raises(PlanningError):
        Optimizer().optimize(0, fut[:0], pred[:0], 22.0, 0.0)
    with pytest.raises(PlanningError):
        Optimizer().optimize(0, *make(2), float("nan"), 0.0)
    with pytest.raises(ValueError):
        OptimizerConfig(w1=-1.0)


def test_indifference_band_prefers_the_candidate_nearest_the_target():
    fut, pred = make(3, fuel=0.02)  # 1.2 L each over the horizon
    fut[0, :30, 0], fut[0, 30:, 0] = 22.5, 21.5  # right mean speed, 0.5 m/s off point by point
    pred[0, :, 2] = 0.0199  # 0.5 % cheaper: inside a 2 % band
    fut[2, :, 0] = 22.0
    pred[2, :, 2] = 0.0201
    plan = Optimizer(OptimizerConfig(indifference=0.02)).optimize(0, fut, pred, 22.0, 0.0)
    assert plan.index == 1  # holds the target exactly, 0.5 % dearer than the arg-min
    assert plan.ranking[0] == 1 and sorted(plan.ranking.tolist()) == [0, 1, 2]
    assert plan.cost.total == pytest.approx(plan.costs[1])
    # the rest of the ranking stays by cost
    assert list(plan.ranking[1:]) == [0, 2]
    # no band: the plain arg-min
    assert Optimizer(OptimizerConfig(indifference=0.0)).optimize(
        0, fut, pred, 22.0, 0.0).index == 0
    # a saving larger than the band is taken
    pred[0, :, 2] = 0.019  # 5 % cheaper
    assert Optimizer(OptimizerConfig(indifference=0.02)).optimize(
        0, fut, pred, 22.0, 0.0).index == 0


def test_indifference_validated():
    with pytest.raises(ValueError, match="indifference"):
        OptimizerConfig(indifference=-0.1)
    with pytest.raises(ValueError, match="indifference"):
        OptimizerConfig(indifference=1.0)


def test_time_price_replaces_the_mean_speed_term():
    from gateway.plan.optimize import durations

    n, l_f = 2, 60
    fut = np.zeros((n, l_f, 3))
    fut[0, :, 0] = 20.0  # slow and frugal
    fut[1, :, 0] = 22.0  # fast and thirsty
    fut[:, 0, 1] = 0.0  # both start at their speed
    fut[1, 0, 1] = (22.0 ** 2 - 20.0 ** 2) / (2 * 50.0)  # the fast one starts at 20 m/s too
    dur = durations(fut)
    assert dur[0] == pytest.approx(3000.0 / 20.0)
    assert 3000.0 / 22.0 < dur[1] < 3000.0 / 21.0
    pred = np.zeros((n, l_f, 3))
    pred[0, :, 2] = 0.7 / l_f
    pred[1, :, 2] = 0.8 / l_f
    cheap_time = Optimizer(OptimizerConfig(time_price=0.0005, indifference=0.0))
    dear_time = Optimizer(OptimizerConfig(time_price=0.02, indifference=0.0))
    assert cheap_time.optimize(0, fut, pred, 22.0, 0.0).index == 0
    assert dear_time.optimize(0, fut, pred, 22.0, 0.0).index == 1
    total = dear_time.costs(fut, pred, 22.0)[0]
    assert total == pytest.approx([0.7 + 0.02 * dur[0], 0.8 + 0.02 * dur[1]])
    with pytest.raises(ValueError):
        OptimizerConfig(time_price=-0.001)
