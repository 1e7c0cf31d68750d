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

from gateway.features import L_F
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
        try:
            pred = self.predictor.predict(samples.samples, latest, fs.futures)
        except PlanningError:
            raise
        except Exception as exc:  # a model failure must become a disengage, not a crash
            raise PlanningError(f"predictor failed: {type(exc).__name__}: {exc}") from exc
        pred = np.asarray(pred)
        n = fs.futures.shape[0]
        if pred.shape != (n, L_F, 3):
            raise PlanningError(f"predictor returned shape {pred.shape}, expected "
                                f"({n}, {L_F}, 3)")
        plan = self.optimizer.optimize(t, fs.futures, pred, vt, s_start=s_now, v_start=v0)
        plan.info.update({"tier": int(samples.tier), "anchors": int(fs.anchors.shape[0]),
                          "route_state": la.state.value, "s_route": float(la.s_route)})
        return PlanStep(plan, fs, pred)
