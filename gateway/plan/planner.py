"""One 50 m planning step: store -> past sampler -> latest 40 -> future sampler ->
predictor -> optimizer -> ``Plan``.

Pure: time is an argument; the predictor is injected (``gateway.plan.predict.OnnxPredictor``
on the vehicle, a test double in tests). Every failure is a ``PlanningError`` (which the
supervisor turns into a disengage).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from gateway.features import DS, L_F
from gateway.plan.futures import FutureConfig, FutureSampler, FutureSet
from gateway.plan.optimize import Optimizer, OptimizerConfig
from gateway.plan.predictor import Predictor
from gateway.plan.road import LookAhead, RouteState, RouteTracker
from gateway.plan.sampling import PastSampler, SamplerConfig, latest_window
from gateway.plan.store import History, PrimitiveStore
from gateway.plan.types import Plan, PlanningError

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class PlanStepConfig:
    v_target: float = 22.0  # default target speed [m/s]
    allow_partial_lookahead: bool = True  # near the route's end: plan on a flat extension
    # price time by the model's own flat-road fuel curve at the target each step (two
    # constant-speed flat futures at v_t -/+ time_price_dv ride along in the batch): the
    # price at which holding v_t on a flat road is optimal, lambda = v_t^2 dF/dv / D
    time_price_auto: bool = False
    time_price_dv: float = 0.3  # [m/s]


def flat_pair(v_target: float, dv: float, l_f: int = L_F) -> np.ndarray:
    """(2, l_f, 3) constant speeds v_t - dv and v_t + dv on a flat road."""
    out = np.zeros((2, l_f, 3), dtype=np.float32)
    out[0, :, 0] = max(v_target - dv, 0.1)
    out[1, :, 0] = v_target + dv
    return out


def flat_time_price(pred_pair: np.ndarray, v_target: float, dv: float, ds: float = DS
                    ) -> float:
    """Price of time [L/s] from the predicted fuel of ``flat_pair``: the marginal fuel of
    going faster over the look-ahead per second saved, clipped to [0, 0.05]."""
    f_lo, f_hi = (float(np.sum(pred_pair[k, :, 2])) for k in (0, 1))
    distance = pred_pair.shape[1] * ds
    lam = (f_hi - f_lo) / (2.0 * dv) * v_target * v_target / distance
    return float(np.clip(lam, 0.0, 0.05)) if np.isfinite(lam) else 0.0


@dataclass(frozen=True, slots=True)
class PlanStep:
    """A plan and what it was made from (for recording and benchmarks)."""

    plan: Plan
    futures: FutureSet
    predictions: np.ndarray


class Planner:
    def __init__(self, predictor: Predictor, route: RouteTracker | None = None, *,
                 config: PlanStepConfig | None = None,
                 sampler: SamplerConfig | None = None, futures: FutureConfig | None = None,
                 optimizer: OptimizerConfig | None = None) -> None:
        self.predictor = predictor
        self.route = route
        self.config = config or PlanStepConfig()
        self.past = PastSampler(sampler)
        self.future_sampler = FutureSampler(futures)
        self.optimizer = Optimizer(optimizer)
        self.steps = 0
        self.failures = 0

    def plan(self, t: float, store: PrimitiveStore | History, v_now: float | None = None, *,
             s_now: float | None = None, v_target: float | None = None,
             lookahead: LookAhead | None = None) -> Plan:
        return self.step(t, store, v_now, s_now=s_now, v_target=v_target,
                         lookahead=lookahead).plan

    def step(self, t: float, store: PrimitiveStore | History, v_now: float | None = None, *,
             s_now: float | None = None, v_target: float | None = None,
             lookahead: LookAhead | None = None) -> PlanStep:
        try:
            return self._step(t, store, v_now, s_now, v_target, lookahead)
        except PlanningError:
            self.failures += 1
            raise

    def _step(self, t: float, store: PrimitiveStore | History, v_now: float | None,
              s_now: float | None, v_target: float | None,
              lookahead: LookAhead | None) -> PlanStep:
        self.steps += 1
        if s_now is None:
            if isinstance(store, PrimitiveStore):
                s_now = store.s_last
            else:
                s_now = float(store.s_end[-1]) if len(store) else None
            if s_now is None:
                raise PlanningError("no primitive yet: nothing to plan from")
        vt = self.config.v_target if v_target is None else float(v_target)
        if not np.isfinite(vt):
            raise PlanningError(f"target speed is not finite: {vt}")
        samples = self.past.sample(store, s_now)
        latest = latest_window(store, s_now)
        v0 = float(latest[-1, 0]) if v_now is None else float(v_now)
        if not np.isfinite(v0):
            raise PlanningError(f"current speed is not finite: {v0}")
        la = lookahead
        if la is None:
            if self.route is None:
                raise PlanningError("no route and no look-ahead given")
            la = self.route.lookahead(s_now)
        if la.state is RouteState.NEAR_END and not self.config.allow_partial_lookahead:
            raise PlanningError("look-ahead runs past the end of the route")
        if la.state not in (RouteState.ON_ROUTE, RouteState.NEAR_END):
            raise PlanningError(f"vehicle is off the route ({la.state.value}, "
                                f"s = {la.s_route:.0f} m)")
        fs = self.future_sampler.sample(v0, vt, la)
        futures = fs.futures
        c = self.config
        if c.time_price_auto:
            futures = np.concatenate([futures, flat_pair(vt, c.time_price_dv, L_F)])
        try:
            pred = self.predictor.predict(samples.samples, latest, futures)
        except PlanningError:
            raise
        except Exception as exc:  # a model failure must become a disengage, not a crash
            raise PlanningError(f"predictor failed: {type(exc).__name__}: {exc}") from exc
        pred = np.asarray(pred)
        n = futures.shape[0]
        if pred.shape != (n, L_F, 3):
            raise PlanningError(f"predictor returned shape {pred.shape}, expected "
                                f"({n}, {L_F}, 3)")
        lam = None
        if c.time_price_auto:
            lam = flat_time_price(pred[-2:], vt, c.time_price_dv)
            pred = pred[:-2]
        plan = self.optimizer.optimize(t, fs.futures, pred, vt, s_start=s_now, v_start=v0,
                                       time_price=lam)
        if lam is not None:
            plan.info["time_price"] = lam
        plan.info.update({"tier": int(samples.tier), "anchors": int(fs.anchors.shape[0]),
                          "route_state": la.state.value, "s_route": float(la.s_route)})
        return PlanStep(plan, fs, pred)
