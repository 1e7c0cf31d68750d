"""The planner instrument: ranking statistics, road types, regret, and one real road."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.features import DS, L_F
from gateway.plan.optimize import OptimizerConfig
from replay.eval import diagnose as dg
from replay.eval.truth import TruthPredictor
from replay.truck.params import TruckParams


def test_rank_correlations_match_textbook_values():
    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    b = np.array([2.0, 1.0, 4.0, 3.0, 5.0])
    assert dg.spearman(a, b) == pytest.approx(0.8)
    assert dg.kendall(a, b) == pytest.approx(0.6)
    assert dg.spearman(a, np.exp(a)) == pytest.approx(1.0)
    assert dg.kendall(a, -a) == pytest.approx(-1.0)
    assert list(dg.ranks(np.array([3.0, 1.0, 3.0]))) == [1.5, 0.0, 1.5]


@pytest.mark.parametrize(("grades", "kind"), [
    (np.zeros(L_F), "flat"),
    (np.full(L_F, 0.01), "climb"),
    (np.full(L_F, -0.01), "descent"),
    (np.concatenate([np.full(30, 0.02), np.full(30, -0.02)]), "crest"),
    (np.tile([0.006, 0.006, -0.006, -0.006], 15), "undulating"),
])
def test_road_types(grades, kind):
    assert dg.road_type(np.arctan(grades)) == kind


def test_model_figures_of_a_perfect_and_a_reversed_model():
    true = np.array([3.0, 1.0, 2.0, 5.0, 4.0, 6.0])
    ok = np.ones(6, bool)
    perfect = dg.model_figures(true.copy(), 1, true, ok)
    assert perfect["regret_pick"] == 0.0 and perfect["top1"] == 1.0
    assert perfect["spearman"] == pytest.approx(1.0) and perfect["kendall"] == pytest.approx(1.0)
    rev = dg.model_figures(-true, 5, true, ok)
    assert rev["regret_pick"] == pytest.approx(5.0) and rev["regret_argmin"] == pytest.approx(5.0)
    assert rev["spearman"] == pytest.approx(-1.0) and rev["top1"] == 0.0 and rev["top5"] == 0.0
    ok[1] = False  # the truly best is infeasible: the best feasible one counts
    picked_infeasible = dg.model_figures(true.copy(), 1, true, ok)
    assert picked_infeasible["infeasible_pick"] == 1.0
    assert math.isnan(picked_infeasible["regret_pick"])
    assert math.isnan(picked_infeasible["regret_argmin"])  # the model cannot know either
    assert picked_infeasible["top1"] == 1.0  # among the feasible ones it ranks right


def test_true_cost_prices_speed_error_and_the_speed_left_below_target():
    cost = dg.TrueCost(TruthPredictor(TruckParams.default(40_000.0)), OptimizerConfig())
    v = np.full(L_F, 22.0)
    theta = np.zeros(L_F)
    on = dg.profile_futures(22.0, v, theta)
    slow_end = dg.profile_futures(22.0, np.linspace(22.0, 21.0, L_F), theta)
    c_on, ok_on = cost.of(on, 22.0)
    c_off, _ = cost.of(on, 21.0)  # the same drive against a lower target
    c_slow, _ = cost.of(slow_end, 22.0)
    assert ok_on[0] and c_off[0] == pytest.approx(c_on[0] + 0.1 * 1.0)
    fuel_slow = TruthPredictor(TruckParams.default(40_000.0)).answer(slow_end).predictions
    # the slow end is charged the fuel value of the kinetic energy it left behind
    assert c_slow[0] > float(fuel_slow[0, :, 2].sum()) + 0.1 * abs(slow_end[0, :, 0].mean() - 22)
    assert on[0, 1, 1] == 0.0 and slow_end[0, 1, 1] < 0.0 and DS == 50.0


def test_one_road_gives_the_figures_of_every_state():
    rows = dg.run_road(dg.DiagnoseSpec("uphill_gentle", 13, 21.0, distance_m=800.0, every=2,
                                       approach_m=0.0))
    assert len(rows) >= 5
    r = rows[-2]
    assert r["road_type"] in dg.ROAD_TYPES and r["candidates"] >= 100
    for m in dg.MODELS:
        assert r[f"{m}.regret_pick"] >= -1e-12 or math.isnan(r[f"{m}.regret_pick"])
        assert -1.0 <= r[f"{m}.spearman"] <= 1.0
    assert math.isfinite(r["family_gap"]) and "track_dv" in r  # the next 50 m were seen
    for row in rows:  # the whole family, and the lines with the truth's seeds, contain the lines
        assert row["family_gap"] <= row["lines_gap"] + 1e-12
        assert row["truth_seeds_gap"] <= row["lines_gap"] + 1e-12
    d = dg.aggregate(rows)
    assert d.states == len(rows) and "all" in d.groups
    assert "| all |" in dg.markdown(d) and "speed price" in dg.markdown(d)
    assert "lines alone" in dg.markdown(d) and "seeds knowing the truck" in dg.markdown(d)
    # the gateway's default fits the seed model's shift rule; 800 m are too few points
    # for a fit, so the states planned with the spec sheet's rule
    assert r["shift_base_rpm"] == 900.0 and "fitted shift rule" in dg.markdown(d)
    for m in dg.MODELS:
        assert math.isfinite(d.groups["all"][f"{m}.speed_price"])


def test_speed_price_is_one_for_the_truth_and_follows_a_model_s_fuel_slope():
    """The speed price compares what going faster costs on a flat road by a model with
    what it costs by the truck's physics."""
    truth = TruthPredictor(TruckParams.default())

    class Scaled:  # the truth's fuel x k: its price of time x k
        def __init__(self, k: float) -> None:
            self.k = k

        def predict(self, samples, latest, futures):
            out = np.array(truth.predict(samples, latest, futures), dtype=np.float64)
            out[:, :, 2] *= self.k
            return out

    class FlatFuel:  # the same fuel whatever the speed: speed looks free
        def predict(self, samples, latest, futures):
            out = np.array(truth.predict(samples, latest, futures), dtype=np.float64)
            out[:, :, 2] = 1e-3
            return out

    args = (None, None, 22.0, 60)
    assert dg.speed_price(truth, truth, *args) == pytest.approx(1.0)
    assert dg.speed_price(Scaled(0.5), truth, *args) == pytest.approx(0.5)
    assert dg.speed_price(FlatFuel(), truth, *args) == 0.0


def test_the_family_gap_bound_searches_what_candidates_may_do_and_no_more():
    """Above planner.over_mps the truck's downhill control brakes (not in the 50 m model):
    the bound's window stops there; below, it reaches the supervisor's window."""
    from gateway.service.config import load_config

    config = load_config(None, {"planner.over_mps": 1.1, "planner.dp_over_mps": 1.1,
                                "limits.speed_window_mps": 2.5})
    cfg = dg.bound_config(config)
    assert cfg.window(21.0) == pytest.approx((21.0 - 2.5 + dg.BOUND_MARGIN_MPS, 22.1))
    # the seeds may ride higher than the sampled lines: the bound goes where they go
    lines_only = load_config(None, {"planner.over_mps": 1.1})
    assert dg.bound_config(lines_only).window(21.0)[1] == pytest.approx(22.3)
    assert dg.bound_config(config, margin_mps=0.0).window(21.0)[0] == pytest.approx(18.5)
    assert cfg.accel_penalty == 0.0 and cfg.max_dv >= 1.0
    assert cfg.window(24.5)[1] == pytest.approx(config.limits.max_speed_mps)


def test_the_bound_model_lets_through_the_small_fired_torques_candidates_ask_for():
    """On a gentle descent, holding the speed needs a little torque: below the planners'
    smallest fired torque a plan may not ask for it, but a candidate may, so the bound
    must."""
    from replay.eval.oracle import TrueDriveline

    params = TruckParams.default(40_000.0)
    v = np.array([22.0])
    planner_rule, bound = TrueDriveline(params), TrueDriveline(params, fired_min_share=0.0)
    # the grade at which holding 22 m/s needs about 1 % of the reference torque
    grades = np.linspace(-0.012, 0.0, 241)
    tr = bound.transitions(np.repeat(v, grades.size), np.repeat(v, grades.size),
                           np.arctan(grades), DS)
    small = (tr.torque_nm > 0.2e-2 * params.engine.reference_torque_nm) \
        & (tr.torque_nm < 1.5e-2 * params.engine.reference_torque_nm)
    assert small.any()
    th = np.arctan(grades[small])
    n = th.size
    ok_rule = planner_rule.transitions(np.repeat(v, n), np.repeat(v, n), th, DS).feasible
    ok_bound = bound.transitions(np.repeat(v, n), np.repeat(v, n), th, DS).feasible
    assert not ok_rule.any() and ok_bound.all()


def test_a_state_keeps_the_road_load_its_step_planned_with():
    """With ``planner.road_load`` the instrument's tie-break uses the seed model the
    drive's step used (its plan's info), else the spec sheet's."""
    assert dg._road_load_of({"mass_kg": 40_000.0}) is None
    rl = dg._road_load_of({"mass_kg": 31_000.0, "c_rr": 0.0071, "fired_loss_n": 120.0})
    assert (rl.mass_kg, rl.c_rr, rl.fired_loss_n) == (31_000.0, 0.0071, 120.0)


def test_a_state_keeps_the_shift_rule_its_step_planned_with():
    """With ``planner.shift_fit`` a state keeps its step's fitted rule (its plan's info)
    for the instrument's tie-break; the spec sheet's rule otherwise."""
    assert dg._shift_of({"mass_kg": 40_000.0}) is None
    assert dg._shift_of({"shift_base_rpm": 860.0, "shift_full_rpm": 1140.0,
                         "shift_reserve": 0.05}) == (860.0, 1140.0, 0.05)
