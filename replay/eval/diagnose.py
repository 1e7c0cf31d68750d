"""Where the planner loses: regret decomposition at states of real closed-loop drives.

``npc diagnose planner`` drives NPC (the shipped NVFormer) in the closed loop over the
evaluation roads, keeps every ``every``-th 50 m planning state of the measured part (the
stored history, the latest 40 points, the x^2 candidates, the speed and the target) and
asks, at each:

- **true cost** of every candidate: the plant's own driveline (``replay.eval.truth``, the
  oracle's model of the virtual truck at 50 m stages) gives its fuel; cost = w1 fuel +
  the planner's time price x duration (``planner.cost = "time"``, the default; the
  paper's w2 |mean v - v_t| with ``--set planner.cost="paper"``) + the fuel value of the
  kinetic energy missing below the target at the end, as the optimizer prices it.
  Candidates that need more than full load somewhere are *infeasible* (no true cost);
- **model regret** (per model): true cost of the model's pick minus that of the truly
  best feasible candidate, with the optimizer's indifference band (``pick``) and as the
  plain arg-min of the model's costs (``argmin``); the truth's own pick through the band
  gives the **band regret**. Percentages are of the group's mean best cost (a single
  state's best can be near zero on a descent);
- **family gap**: the truly best candidate minus the best 3 km plan of a DP with the true
  model from the same speed (``gateway.plan.pcc.plan_pcc`` on ``TrueDriveline``, no
  smoothness penalty), priced the same way: what the candidate family costs. The DP
  searches what candidates may drive (``bound_config``): up to ``planner.over_mps`` (the
  seeds' ``planner.dp_over_mps`` where larger) above the target (beyond it the truck's
  downhill speed control brakes, which the 50 m model does not know, so a wider DP would
  bound profiles nobody can drive), down to
  ``BOUND_MARGIN_MPS`` inside the supervisor's window below it (a plan at the window's
  edge disengages at the first tracking error), and any torque between the drag curve
  and full load (no smallest fired torque: the candidates have none). Split into
  **lines alone** (the sampled straight lines without the physics seeds) and **seeds
  knowing the truck** (the lines plus the seeds the same seed DP draws with the truck's
  true physics instead of the spec sheet: what calibrating the seed model could buy at
  most);
- **tracking gap**: how the truck's realised speed and fuel over the next 50 m depart
  from what the driven pick said (true physics), and how often the pick was infeasible;
- **ranking quality**: Spearman and Kendall correlation of predicted and true costs over
  the feasible candidates, top-1 and top-5 hit rates (the truly best candidate is the
  model's best / among its 5 best).

The drives are Table II's: its evaluation trucks in their trip conditions
(``--world K``, default 1); the true physics is that truck's in those conditions (wind and
wet stretches are not in the 50 m model, so the truth is approximate there).

Averages per road type of the 3 km ahead (climb, crest, descent, undulating, flat) and
over all states. The true cost is the quasi-static 50 m model of the plant, not a 10 ms
rollout per candidate (that would take hours): the tracking gap is the check on it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gateway.features import DS
from gateway.plan.optimize import Optimizer, OptimizerConfig
from gateway.plan.pcc import WINDOW_MARGIN_MPS
from gateway.plan.planner import flat_pair, predicted_time_price
from replay.eval.oracle import TrueDriveline
from replay.eval.truth import TruthPredictor, start_speeds

log = logging.getLogger(__name__)

MODELS: tuple[str, ...] = ("nvformer", "lstm", "transformer")
ROAD_TYPES: tuple[str, ...] = ("climb", "crest", "descent", "undulating", "flat")
# the speed price: what going faster costs on a flat road by the model, over what it
# costs by the truck's true physics, at each state (the price of time each implies from
# constant speeds v_t -/+ SPEED_PRICE_DV over the look-ahead; 1 = the truth; below 1
# the model thinks speed cheap and picks faster candidates)
SPEED_PRICE_DV = 0.5
TERMINAL_G_PER_KWH = 200.0  # what kinetic energy left below the target costs to make again
# the family gap's DP: grid speeds over its window (a grid path alternates firing and
# coasting where a smooth profile fires a little: a coarse grid bounds from above, and
# the gap converges from below as the grid gets finer; docs/EVALUATION.md)
BOUND_SPEEDS = 241
# and how far inside the supervisor's window it stays below the target [m/s]: the
# planners' margin (a plan at the window's edge disengages at the first tracking error)
BOUND_MARGIN_MPS = WINDOW_MARGIN_MPS


@dataclass(frozen=True, slots=True)
class DiagnoseSpec:
    """One road's drive and the states kept from it (a pure function of this spec)."""

    road: str
    road_index: int
    v_target: float
    distance_m: float = 3_000.0  # measured part driven after the approach
    every: int = 4  # keep every n-th planning state
    approach_m: float | None = None  # None: Table II's approach
    models_root: str | None = None  # nvformer/, lstm/, transformer/ (None: the shipped)
    world_k: float = 1.0  # trip conditions as Table II's (``npc eval --world``)
    # gateway configuration overrides (dotted keys, as ``npc run --set``), e.g.
    # planner.cost="paper" for the paper's cost
    overrides: tuple[tuple[str, Any], ...] = ()
    bound_margin_mps: float = BOUND_MARGIN_MPS  # the family gap's DP (``bound_config``)


@dataclass(slots=True)
class _State:
    s: float
    v0: float
    v_target: float
    samples: np.ndarray
    latest: np.ndarray
    futures: np.ndarray
    pick: int
    n_sampled: int  # candidates before the physics seeds (all of them without seeds)
    realised_v: float = math.nan  # speed at the end of the next 50 m
    realised_f: float = math.nan  # fuel over the next 50 m [L]
    # the seed model's road load the drive's step planned with (planner.road_load), so
    # that the instrument's tie-break is that step's; None: the spec's
    road_load: Any = None
    # the seed model's shift rule the step planned with (planner.shift_fit); None: the
    # spec's
    shift: Any = None


class _Recorder:
    """A predictor that keeps the inputs of its last call."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.last: tuple[np.ndarray, np.ndarray] | None = None

    def predict(self, samples: np.ndarray, latest: np.ndarray, futures: np.ndarray
                ) -> np.ndarray:
        self.last = (np.array(samples), np.array(latest))
        return self.inner.predict(samples, latest, futures)


class _CapturingPlanner:
    """Plans with the core's own planner and keeps every ``every``-th planning state."""

    def __init__(self, inner: Any, every: int) -> None:
        self.inner = inner
        self.recorder = _Recorder(inner.predictor)
        inner.predictor = self.recorder
        self.every = max(1, every)
        self.calls = 0
        self.states: list[_State] = []
        self._prev: tuple[float, _State | None] | None = None

    @property
    def route(self) -> Any:
        return self.inner.route

    @route.setter
    def route(self, value: Any) -> None:
        self.inner.route = value

    def __getattr__(self, name: str) -> Any:  # steps, failures, ...
        return getattr(self.inner, name)

    def plan(self, t: float, store: Any = None, v_now: float | None = None, *,
             s_now: float | None = None, v_target: float | None = None,
             lookahead: Any = None, mass_kg: float | None = None) -> Any:
        step = self.inner.step(t, store, v_now, s_now=s_now, v_target=v_target,
                               lookahead=lookahead, mass_kg=mass_kg)
        assert self.recorder.last is not None
        samples, latest = self.recorder.last
        s = float(step.plan.s_start)
        if self._prev is not None and self._prev[1] is not None \
                and abs(s - self._prev[0] - DS) < 1e-6:
            self._prev[1].realised_v = float(latest[-1, 0])
            self._prev[1].realised_f = float(latest[-1, 5])
        kept: _State | None = None
        if self.calls % self.every == 0:
            fut = np.array(step.futures.futures)
            kept = _State(s, float(step.plan.v_start), float(step.plan.v_target), samples,
                          latest, fut, int(step.plan.index),
                          int(step.plan.info.get("n_sampled", fut.shape[0])),
                          road_load=_road_load_of(step.plan.info),
                          shift=_shift_of(step.plan.info))
            self.states.append(kept)
        self._prev = (s, kept)
        self.calls += 1
        return step.plan


def _road_load_of(info: dict[str, Any]) -> Any:
    """The road load a plan was made with (its info), None when the spec sheet's."""
    if "c_rr" not in info:
        return None
    from gateway.plan.roadload import RoadLoad

    return RoadLoad(float(info["mass_kg"]), float(info["c_rr"]),
                    float(info.get("fired_loss_n", 0.0)))


# the fitted shift rule's figures in a state's row (planner.shift_fit)
SHIFT_KEYS = ("shift_base_rpm", "shift_full_rpm", "shift_reserve")


def _shift_of(info: dict[str, Any]) -> Any:
    """The fitted shift rule a plan was made with (its info), None when the spec's."""
    if "shift_base_rpm" not in info:
        return None
    return tuple(float(info[k]) for k in SHIFT_KEYS)


# --- per-state figures -----------------------------------------------------------------------


def ranks(x: np.ndarray) -> np.ndarray:
    """Average ranks (ties share their mean rank), 0-based."""
    order = np.argsort(x, kind="mergesort")
    r = np.empty(x.shape[0])
    r[order] = np.arange(x.shape[0], dtype=np.float64)
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=r)
    return sums[inv] / counts[inv]


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = ranks(a), ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float((ra * ra).sum() * (rb * rb).sum()))
    return float((ra * rb).sum() / den) if den > 0 else math.nan


def kendall(a: np.ndarray, b: np.ndarray) -> float:
    """Kendall's tau-b (all pairs: fine for a few hundred candidates)."""
    da = np.sign(a[:, None] - a[None, :])
    db = np.sign(b[:, None] - b[None, :])
    iu = np.triu_indices(a.shape[0], 1)
    da, db = da[iu], db[iu]
    den = math.sqrt(float(np.count_nonzero(da)) * float(np.count_nonzero(db)))
    return float((da * db).sum() / den) if den > 0 else math.nan


def road_type(theta: np.ndarray, ds: float = DS) -> str:
    """The 3 km ahead as one of ``ROAD_TYPES`` (from its altitude profile)."""
    z = np.concatenate(([0.0], np.cumsum(ds * np.tan(theta))))
    if float(np.max(np.abs(np.tan(theta)))) < 0.005:
        return "flat"
    if float(z.max()) - max(z[0], z[-1]) > 8.0:
        return "crest"
    if z[-1] - z[0] > 15.0:
        return "climb"
    if z[-1] - z[0] < -15.0:
        return "descent"
    return "undulating"


class TrueCost:
    """The optimizer's cost of speed profiles under the plant's true physics."""

    def __init__(self, truth: TruthPredictor, opt: OptimizerConfig) -> None:
        self.truth = truth
        self.opt = opt
        self.c_ke = truth.model.fuel_per_joule_l(TERMINAL_G_PER_KWH)

    def of(self, futures: np.ndarray, v_target: float, time_price: float = 0.0
           ) -> tuple[np.ndarray, np.ndarray]:
        """-> (cost per candidate, feasible per candidate). With ``time_price`` > 0 the
        planner's time cost (fuel + lambda x duration), else the paper's."""
        from gateway.plan.optimize import durations

        ans = self.truth.answer(futures)
        fuel = ans.predictions[:, :, 2].sum(axis=1)
        v = futures[:, :, 0].astype(np.float64)
        short = np.maximum(v_target ** 2 - v[:, -1] ** 2, 0.0)
        term = self.c_ke * 0.5 * self.truth.model.mass_kg * short
        if time_price > 0.0:
            rest = time_price * durations(np.asarray(futures, np.float64), self.opt.ds)
        else:
            rest = self.opt.w2 * np.abs(v.mean(axis=1) - v_target)
        return self.opt.w1 * (fuel + term) + rest, ans.over_full_load == 0


def speed_price(predictor: Any, truth: Any, samples: np.ndarray, latest: np.ndarray,
                v_target: float, l_f: int) -> float:
    """The model's price of time on a flat road over the truth's (``SPEED_PRICE_DV``):
    1 = the truck's physics, < 1 = the model thinks speed cheaper than it is; NaN where
    the truth's price is zero."""
    pair = flat_pair(v_target, SPEED_PRICE_DV, l_f)
    lam_true = predicted_time_price(np.asarray(truth.predict(samples, latest, pair)),
                                    v_target, SPEED_PRICE_DV)
    lam = predicted_time_price(np.asarray(predictor.predict(samples, latest, pair)),
                               v_target, SPEED_PRICE_DV)
    return lam / lam_true if lam_true > 0.0 else math.nan


def profile_futures(v0: float, v: np.ndarray, theta: np.ndarray, ds: float = DS
                    ) -> np.ndarray:
    """(1, l_f, 3) a speed profile as a candidate: v, a = (v_k^2 - v_{k-1}^2)/(2 ds), theta."""
    vp = np.concatenate(([v0], v[:-1]))
    return np.stack([v, (v * v - vp * vp) / (2.0 * ds), theta], axis=-1)[None]


def model_figures(pred_cost: np.ndarray, pick: int, true_cost: np.ndarray,
                  feasible: np.ndarray) -> dict[str, float]:
    """Regret and ranking figures of one model's costs at one state."""
    ok = feasible & np.isfinite(pred_cost) & np.isfinite(true_cost)
    best_true = float(np.min(true_cost[ok]))
    idx = np.flatnonzero(ok)
    order = idx[np.argsort(pred_cost[ok], kind="mergesort")]
    arg = int(np.nanargmin(np.where(np.isfinite(pred_cost), pred_cost, np.inf)))
    best_idx = int(idx[np.argmin(true_cost[ok])])

    def regret(k: int) -> float:
        return float(true_cost[k]) - best_true if ok[k] else math.nan

    return {
        "regret_pick": regret(pick), "regret_argmin": regret(arg),
        "infeasible_pick": float(not feasible[pick]),
        "spearman": spearman(pred_cost[ok], true_cost[ok]),
        "kendall": kendall(pred_cost[ok], true_cost[ok]),
        "top1": float(order[0] == best_idx), "top5": float(best_idx in order[:5]),
    }


# --- one road --------------------------------------------------------------------------------


def gateway_config(spec: DiagnoseSpec, cond: Any, v_target: float) -> Any:
    """The gateway's configuration of the drive, as ``npc eval`` makes it: the overrides,
    the target, and the mass the truck's ECU reports (CVW) for the physics seeds."""
    from dataclasses import replace

    from gateway.service.config import load_config, with_target

    config = with_target(load_config(None, dict(spec.overrides)), v_target)
    return replace(config, planner=replace(
        config.planner, pcc_mass_kg=float(cond.ecu_values()["cvw_gross_mass_kg"])))


def _drive(spec: DiagnoseSpec, params: Any, cond: Any) -> list[_State]:
    """Drive NPC (NVFormer) over the road in the trip's conditions and keep its planning
    states (``params``: the truck as the conditions made it)."""
    from gateway.service.core import GatewayCore
    from replay.eval import table2
    from replay.eval.closed_loop import route_from_road, run_closed_loop
    from replay.truck.cruise import CruiseController
    from replay.truck.ecus.nodes import EcuConfig
    from replay.truck.rig import RigConfig, TruckRig

    approach = table2.APPROACH_M if spec.approach_m is None else float(spec.approach_m)
    scenario = table2.load_road(spec.road)
    road = table2.with_approach(scenario, approach)
    vt = float(spec.v_target)
    rig = TruckRig(params, road, CruiseController(vt, mass_kg=params.gross_mass_kg),
                   RigConfig(ecus=cond.ecu_config(EcuConfig())), v0=vt,
                   world=cond.along(road))
    config = gateway_config(spec, cond, vt)
    core = GatewayCore(config, table2._predictor("npc_nvformer", None, spec.models_root),
                       route_from_road(road))
    capture = _CapturingPlanner(core.planner, spec.every)
    core.planner = capture
    distance = min(spec.distance_m, scenario.length)
    run_closed_loop(rig, core, distance_m=approach + distance, plan_from_m=approach)
    return capture.states


def _state_figures(st: _State, cost: TrueCost, opt: Optimizer, predictors: dict[str, Any],
                   dp_config: Any, bound_model: Any, lam: float = 0.0, planner: Any = None,
                   truth_seeds: Any = None) -> dict[str, Any]:
    """``lam``: the planner's price of time at this state (0: the paper's cost);
    ``planner``: the drive's planner, whose band tie-break the picks follow;
    ``truth_seeds``: the planner's seed DP with the truck's true physics (``PhysicsSeeds``
    on ``TrueDriveline``): the family it would draw if it knew the truck."""
    from dataclasses import replace

    from gateway.plan.pcc import plan_pcc

    fut = st.futures.astype(np.float64)
    theta = fut[0, :, 2]
    price = lam if lam > 0.0 else None
    c_true, feasible = cost.of(fut, st.v_target, lam)
    second = None
    weight = 0.0 if planner is None or planner.seeds is None \
        else float(planner.config.physics_weight)
    if planner is not None and planner.config.band_tiebreak == "physics" \
            and planner.seeds is not None:
        second = planner.physics_costs(fut, st.v0, st.v_target, price, None)
    row: dict[str, Any] = {"s": st.s, "v0": st.v0, "v_target": st.v_target,
                           "road_type": road_type(theta), "candidates": int(fut.shape[0]),
                           "feasible_share": float(feasible.mean())}
    if not feasible.any():
        row["skipped"] = "no feasible candidate"
        return row
    best = float(np.min(c_true[feasible]))
    row["best_true_cost"] = best
    truth_pred = cost.truth.answer(fut).predictions
    truth_pick = opt.optimize(0.0, fut, truth_pred, st.v_target, s_start=st.s,
                              time_price=price, tiebreak=second).index
    row["band_regret"] = float(c_true[truth_pick]) - best if feasible[truth_pick] else math.nan
    for name, pred in predictors.items():
        p = np.asarray(pred.predict(st.samples, st.latest, fut), dtype=np.float64)
        if weight > 0.0:  # the drive's planner ranks by the blended fuel
            p = planner.blend_fuel(fut, p, st.v0, weight, None)
        row[f"{name}.speed_price"] = speed_price(pred, cost.truth, st.samples, st.latest,
                                                 st.v_target, fut.shape[1])
        pc = opt.costs(fut, p, st.v_target, price)[0]
        pick = opt.optimize(0.0, fut, p, st.v_target, s_start=st.s, time_price=price,
                            tiebreak=second).index
        for k, x in model_figures(pc, pick, c_true, feasible).items():
            row[f"{name}.{k}"] = x
    v0 = float(start_speeds(fut[:1])[0])
    if lam > 0.0:
        dp_config = replace(dp_config, cost="time", time_price_l_per_s=lam)
    dp = plan_pcc(bound_model, dp_config, theta, v0, st.v_target)
    c_dp, dp_ok = cost.of(profile_futures(v0, np.asarray(dp.v), theta), st.v_target, lam)
    row["family_gap"] = best - float(c_dp[0])
    row["dp_feasible"] = bool(dp_ok[0])
    n_lines = st.n_sampled
    lines_ok = feasible[:n_lines]
    row["lines_gap"] = (float(np.min(c_true[:n_lines][lines_ok])) - float(c_dp[0])
                        if lines_ok.any() else math.nan)
    if truth_seeds is not None:
        # capped where the state's own candidates are (the road's limit, the window)
        cap = fut[:, :, 0].max(axis=0)
        ts = truth_seeds.futures(v0, st.v_target, theta, cap, None).astype(np.float64)
        c_ts, ok_ts = cost.of(ts, st.v_target, lam)
        both = np.concatenate([c_true[:n_lines][lines_ok], c_ts[ok_ts]])
        row["truth_seeds_gap"] = (float(np.min(both)) - float(c_dp[0]) if both.size
                                  else math.nan)
    # tracking: the driven pick (NVFormer's, at this state) against the next 50 m
    if math.isfinite(st.realised_v):
        row["track_dv"] = st.realised_v - float(fut[st.pick, 0, 0])
        row["track_fuel_ratio"] = st.realised_f / float(truth_pred[st.pick, 0, 2]) \
            if truth_pred[st.pick, 0, 2] > 1e-6 else math.nan
    row["driven_pick_infeasible"] = float(not feasible[st.pick])
    return row


def bound_config(config: Any, n_speeds: int = BOUND_SPEEDS,
                 margin_mps: float = BOUND_MARGIN_MPS) -> Any:
    """The family gap's DP (``gateway.plan.pcc.PccConfig``): the drivable speed window
    (``margin_mps`` inside the supervisor's ``limits.speed_window_mps`` below the target,
    ``planner.over_mps`` or ``planner.dp_over_mps``, the larger, above it, inside the
    absolute limits) on a fine grid that holds
    the window's edges, with no smoothness penalty and long moves: its plan bounds what
    any family of drivable candidates could reach."""
    from gateway.plan.pcc import PccConfig

    p, lim = config.planner, config.limits
    under = max(float(lim.speed_window_mps) - float(margin_mps), 0.1)
    return PccConfig(w1=p.w_fuel, w2=p.w_speed, accel_penalty=0.0,
                     under_mps=under, over_mps=max(float(p.over_mps), float(p.dp_over_mps)),
                     v_min=float(lim.min_speed_mps), v_max=float(lim.max_speed_mps),
                     n_speeds=n_speeds, n_multipliers=32, max_dv=1.5, grid_edges=True)


def run_road(spec: DiagnoseSpec) -> list[dict[str, Any]]:
    """The figures of every kept state of one road's drive (a pure function of ``spec``)."""
    from gateway.service.core import planner_from_config
    from replay.eval import table2

    base = table2.eval_truck(spec.road_index)
    cond = table2.eval_conditions(spec.road_index, base, spec.world_k)
    params = cond.apply(base)  # the truck in its trip's conditions: the truth
    states = _drive(spec, params, cond)
    config = gateway_config(spec, cond, float(spec.v_target))
    p = config.planner
    # the drive's own optimizer (band, terminal value) and price of time
    planner = planner_from_config(config, TruthPredictor(params), None)
    opt = planner.optimizer
    cost = TrueCost(TruthPredictor(params), opt.config)
    predictors = {m: table2._predictor(f"npc_{m}", None, spec.models_root) for m in MODELS
                  if table2.check_method(f"npc_{m}", None, spec.models_root) is None}
    dp_config = bound_config(config, margin_mps=spec.bound_margin_mps)
    # the bound's DP may ask for any torque the candidates may (no smallest fired torque)
    bound = TrueDriveline(params, fired_min_share=0.0)
    truth_seeds = None
    if planner.seeds is not None:
        from gateway.plan.seeds import PhysicsSeeds

        truth_seeds = PhysicsSeeds(cost.truth.model, planner.seeds.config)
    spec_rule = getattr(planner.seeds.model, "shift", None) if planner.seeds else None
    rows = []
    for st in states:
        # the price of time is the instrument's currency: the spec sheet's at the bus's
        # mass for every configuration, so that figures compare across them
        if planner.seeds is not None:
            planner.seeds.road_load = None
            if spec_rule is not None:
                planner.seeds.set_shift(spec_rule)
        lam = planner.price_of_time(st.v_target) \
            if p.cost == "time" and planner.seeds is not None else 0.0
        if planner.seeds is not None:  # the tie-break the drive's step made
            planner.seeds.road_load = st.road_load
            if st.shift is not None and spec_rule is not None:
                planner.seeds.set_shift(replace(spec_rule, n_low_base_rpm=st.shift[0],
                                                n_low_full_rpm=st.shift[1],
                                                econ_reserve=st.shift[2]))
        row = _state_figures(st, cost, opt, predictors, dp_config, bound, lam, planner,
                             truth_seeds)
        row["time_price"] = lam
        row.update({"road": spec.road, "road_index": spec.road_index,
                    "mass_kg": params.gross_mass_kg})
        if st.shift is not None:
            row.update(zip(SHIFT_KEYS, st.shift, strict=True))
        rows.append(row)
    return rows


# --- the table -------------------------------------------------------------------------------

FIGURES: tuple[str, ...] = ("regret_pick", "regret_argmin", "spearman", "kendall", "top1",
                            "top5", "infeasible_pick")


def _mean(rows: Sequence[dict[str, Any]], key: str) -> float:
    x = np.array([float(r[key]) for r in rows if key in r], dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else math.nan


@dataclass(slots=True)
class Diagnosis:
    """Averages per road type and over all states."""

    groups: dict[str, dict[str, float]] = field(default_factory=dict)
    models: tuple[str, ...] = ()
    states: int = 0

    def to_json(self) -> dict[str, Any]:
        return {"states": self.states, "models": list(self.models), "groups": self.groups}


def aggregate(rows: Sequence[dict[str, Any]]) -> Diagnosis:
    rows = [r for r in rows if "skipped" not in r]
    models = tuple(m for m in MODELS if any(f"{m}.regret_pick" in r for r in rows))
    out = Diagnosis(models=models, states=len(rows))
    for group in ("all", *ROAD_TYPES):
        rs = rows if group == "all" else [r for r in rows if r["road_type"] == group]
        if not rs:
            continue
        g: dict[str, float] = {"states": float(len(rs)),
                               "best_true_cost": _mean(rs, "best_true_cost")}
        for key in ("family_gap", "lines_gap", "truth_seeds_gap", "band_regret", "track_dv",
                    "track_fuel_ratio", "driven_pick_infeasible", "feasible_share"):
            g[key] = _mean(rs, key)
        for key in SHIFT_KEYS:
            if any(key in r for r in rs):
                g[key] = _mean(rs, key)
        g["track_abs_dv"] = float(np.nanmean([abs(r["track_dv"]) for r in rs
                                              if "track_dv" in r] or [math.nan]))
        for m in models:
            for f in FIGURES:
                g[f"{m}.{f}"] = _mean(rs, f"{m}.{f}")
            g[f"{m}.regret_pick_pct"] = 100.0 * g[f"{m}.regret_pick"] / g["best_true_cost"]
            # the median: robust to states whose true price is near zero
            prices = np.array([r.get(f"{m}.speed_price", math.nan) for r in rs])
            g[f"{m}.speed_price"] = (float(np.nanmedian(prices)) if np.isfinite(prices).any()
                                     else math.nan)
        # shares of the group's mean best cost (a state's own best can be ~0 downhill)
        for key in ("family_gap", "lines_gap", "truth_seeds_gap"):
            g[f"{key}_pct"] = 100.0 * g[key] / g["best_true_cost"]
        g["band_regret_pct"] = 100.0 * g["band_regret"] / g["best_true_cost"]
        out.groups[group] = g
    return out


def markdown(d: Diagnosis) -> str:
    """One table: a row per road type, model figures as ``NVFormer / LSTM / Transformer``."""
    names = " / ".join(d.models)
    head = ["group", "states", "best cost [L]", "family gap %", "lines alone %",
            "seeds knowing the truck %", "band regret %",
            f"model regret % ({names})", f"Spearman ({names})", f"Kendall ({names})",
            f"top-1 ({names})", f"top-5 ({names})", f"speed price ({names})",
            "track |dv| [m/s]", "track fuel ratio", "infeasible driven picks"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def per(g: dict[str, float], f: str, fmt: str) -> str:
        return " / ".join(fmt.format(g[f"{m}.{f}"]) for m in d.models)

    for name, g in d.groups.items():
        lines.append("| " + " | ".join([
            name, f"{g['states']:.0f}", f"{g['best_true_cost']:.3f}",
            f"{g['family_gap_pct']:.2f}", f"{g['lines_gap_pct']:.2f}",
            f"{g['truth_seeds_gap_pct']:.2f}", f"{g['band_regret_pct']:.2f}",
            per(g, "regret_pick_pct", "{:.2f}"), per(g, "spearman", "{:.2f}"),
            per(g, "kendall", "{:.2f}"), per(g, "top1", "{:.2f}"), per(g, "top5", "{:.2f}"),
            per(g, "speed_price", "{:.2f}"), f"{g['track_abs_dv']:.3f}",
            f"{g['track_fuel_ratio']:.3f}", f"{g['driven_pick_infeasible']:.2f}"]) + " |")
    a = d.groups.get("all", {})
    if SHIFT_KEYS[0] in a:
        from gateway.plan.dp import ShiftRule

        spec = ShiftRule()
        lines.append("")
        lines.append(f"Seed model's fitted shift rule (planner.shift_fit), mean over the states: "
                     f"n_low {a[SHIFT_KEYS[0]]:.0f} rpm at zero load, {a[SHIFT_KEYS[1]]:.0f} "
                     f"rpm at full load, torque reserve {100.0 * a[SHIFT_KEYS[2]]:.1f} % "
                     f"(spec sheet {spec.n_low_base_rpm:.0f} / {spec.n_low_full_rpm:.0f} rpm, "
                     f"{100.0 * spec.econ_reserve:.0f} %)")
    return "\n".join(lines)


def default_specs(roads: Sequence[str] | None = None, *, distance_m: float = 3_000.0,
                  every: int = 4, approach_m: float | None = None,
                  models_root: str | None = None, world_k: float = 1.0,
                  overrides: tuple[tuple[str, Any], ...] = (),
                  bound_margin_mps: float = BOUND_MARGIN_MPS) -> list[DiagnoseSpec]:
    """One drive per road, its target speed cycling through Table II's six."""
    from replay.eval import table2
    from replay.truck.scenarios import scenario_names

    names = list(scenario_names())
    chosen = names if roads is None else list(roads)
    return [DiagnoseSpec(r, names.index(r), table2.TARGETS[names.index(r) % len(table2.TARGETS)],
                         distance_m, every, approach_m, models_root, world_k, overrides,
                         bound_margin_mps)
            for r in chosen]


def run_all(specs: Sequence[DiagnoseSpec], jobs: int = 2, progress: bool = True,
            executor: Any = None) -> list[dict[str, Any]]:
    """Every road's states on ``executor`` (``replay.executors``; default: ``jobs`` local
    processes, this one when ``jobs`` is 1), in road order."""
    from tqdm import tqdm

    from replay.executors import ExecutorSpec, run_tasks

    done: dict[str, list[dict[str, Any]]] = {}
    bar = tqdm(total=len(specs), desc="npc diagnose", unit="road", disable=not progress,
               dynamic_ncols=True)
    where = executor or ExecutorSpec("local", max(1, jobs))
    try:
        for rows in run_tasks(run_road, specs, where, maxtasksperchild=4):
            if rows:
                done[rows[0]["road"]] = rows
            bar.update(1)
    finally:
        bar.close()
    return [r for spec in specs for r in done.get(spec.road, [])]


def write_outputs(out_dir: Any, rows: Sequence[dict[str, Any]], d: Diagnosis,
                  table: str) -> None:
    import csv
    import json
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for r in rows for k in r})
    with (out / "states.csv").open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    (out / "table.md").write_text(table + "\n", encoding="utf-8")
    (out / "summary.json").write_text(json.dumps(d.to_json(), indent=1), encoding="utf-8")
