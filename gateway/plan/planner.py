"""One 50 m planning step: store -> past sampler -> latest 40 -> future sampler ->
predictor -> optimizer -> ``Plan``.

Pure: time is an argument; the predictor is injected (``gateway.plan.predict.OnnxPredictor``
on the vehicle, a test double in tests). Every failure is a ``PlanningError`` (which the
supervisor turns into a disengage).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from gateway.features import DS, L_F
from gateway.plan.arrival import CruiseArrival, CruiseReference
from gateway.plan.futures import FutureConfig, FutureSampler, FutureSet
from gateway.plan.optimize import Arrival, Optimizer, OptimizerConfig
from gateway.plan.pcc import PccVehicleModel
from gateway.plan.predictor import Predictor
from gateway.plan.road import LookAhead, RouteState, RouteTracker
from gateway.plan.roadload import RoadLoadSpec, RoadLoadTracker
from gateway.plan.sampling import PastSampler, SamplerConfig, latest_window
from gateway.plan.seeds import PhysicsSeeds
from gateway.plan.shiftfit import ShiftRuleTracker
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
    # add the physics seeds (gateway.plan.seeds: the spec-sheet DP's member profiles) to
    # the sampled candidates when the planner has a seed model; False = the paper's family
    physics_seeds: bool = True
    # "paper" (the optimizer's configured cost) or "time": fuel + a price of time, the
    # price at which holding v_t on a flat road is optimal in the seed model's physics
    # (gateway.plan.pcc.flat_time_price), or, without a seed model, the predictor's own
    # (time_price_auto, predicted_time_price)
    cost: str = "paper"
    # within the indifference band: "target" (the candidate nearest the target speed) or
    # "physics" (the one the seed model's physics finds cheapest, same cost)
    band_tiebreak: str = "target"
    # keep the trip on schedule: the price of time x clip(1 + late / schedule_tau_s,
    # schedule_clip), ``late`` the seconds the trip is behind its schedule (``arrival``) since
    # the schedule began (the first plan, a new target, or a gap in planning longer
    # than schedule_gap_s); the oracle's time budget as a receding horizon can keep it.
    # 0 = the flat-road price alone
    schedule_tau_s: float = 0.0
    schedule_clip: tuple[float, float] = (0.5, 2.0)
    schedule_gap_s: float = 20.0
    # what the schedule is: "target" (driving at the target speed) or "cruise" (the time
    # the truck's own cruise control would take at the target as its set speed:
    # gateway.plan.arrival, in the seed model's physics; needs the seeds and the route)
    arrival: str = "target"
    # cruise control's downhill speed control brakes above set + this [m/s] (5 km/h)
    arrival_overspeed_mps: float = 5.0 / 3.6
    # the schedule at the look-ahead's end, on every candidate's own time: each second a
    # candidate would leave the trip behind its schedule there costs this x the price of
    # time more (optimize.Arrival); 0 = off
    arrival_price: float = 0.0
    # the fuel the optimizer ranks by: (1 - w) x the predictor's + w x the seed model's
    # physics (the spec-sheet driveline at the bus's mass), point by point where the
    # physics can drive the candidate (the predictor's alone where it cannot); 0 = the
    # predictor's alone, 1 = the physics' alone (the seeds' model as the predictor).
    # The plan's torque and engine speed stay the predictor's; needs the seeds
    physics_weight: float = 0.0
    # the plan's torque and engine speed (the controller's feed-forward, and its cue to
    # coast at 0 %): "model" (the predictor's) or "physics" (the seed model's, where it
    # can drive the segment; the predictor's elsewhere); needs the seeds
    feedforward: str = "model"
    # fit the truck's mass, road load and pulling loss from this trip's past (gateway.
    # plan.roadload) and give them to the seed model (its seeds, feed-forward, tie-break
    # and price of time) instead of the spec sheet's at the bus's mass; needs the seeds
    road_load: bool = False
    # fit the seed model's shift rule to the gears the truck chose on this trip's past
    # (gateway.plan.shiftfit) every ``shift_refit_m`` of new points; needs the seeds
    shift_fit: bool = False
    shift_refit_m: float = 1000.0


def flat_pair(v_target: float, dv: float, l_f: int = L_F) -> np.ndarray:
    """(2, l_f, 3) constant speeds v_t - dv and v_t + dv on a flat road."""
    out = np.zeros((2, l_f, 3), dtype=np.float32)
    out[0, :, 0] = max(v_target - dv, 0.1)
    out[1, :, 0] = v_target + dv
    return out


def predicted_time_price(pred_pair: np.ndarray, v_target: float, dv: float, ds: float = DS
                    ) -> float:
    """Price of time [L/s] from the predicted fuel of ``flat_pair``: the marginal fuel of
    going faster over the look-ahead per second saved, clipped to [0, 0.05]."""
    f_lo, f_hi = (float(np.sum(pred_pair[k, :, 2])) for k in (0, 1))
    distance = pred_pair.shape[1] * ds
    lam = (f_hi - f_lo) / (2.0 * dv) * v_target * v_target / distance
    return float(np.clip(lam, 0.0, 0.05)) if np.isfinite(lam) else 0.0


class Schedule:
    """How far the trip is behind its schedule, as a factor on the price of time:
    ``clip(1 + late_s / tau_s, *clip)``. The schedule is driving at the target, or, with
    a ``reference`` (:class:`~gateway.plan.arrival.CruiseArrival`), the time the truck's
    own cruise control would take over the same road. It (re)starts at the first call,
    when the target changes, when time runs backwards and after a gap in planning longer
    than ``gap_s`` (control was elsewhere: the driver's time is not the planner's debt).
    Time and distance are arguments (bus time, trip distance): pure and replayable."""

    def __init__(self, tau_s: float, clip: tuple[float, float] = (0.5, 2.0),
                 gap_s: float = 20.0, reference: CruiseArrival | None = None) -> None:
        self.tau_s, self.clip, self.gap_s = float(tau_s), clip, float(gap_s)
        self.reference = reference
        self._start: tuple[float, float, float] | None = None  # t0, s0, v_target
        self._ref: CruiseReference | None = None
        self._last_t = -math.inf
        self.late_s = 0.0

    def factor(self, t: float, s: float, v_target: float, v_now: float | None = None,
               mass_kg: float | None = None) -> float:
        """``v_now`` and ``mass_kg`` start the reference (the truck's speed and mass at the
        schedule's start); without a reference they are unused."""
        st = self._start
        if st is None or abs(st[2] - v_target) > 1e-6 or t < self._last_t \
                or t - self._last_t > self.gap_s or v_target <= 0.0:
            self._start = st = (t, s, v_target)
            self._ref = None
            if self.reference is not None and v_target > 0.0:
                v0 = v_target if v_now is None or not v_now > 0.0 else v_now
                self._ref = self.reference.start(s, v0, v_target, mass_kg)
        self._last_t = t
        self.late_s = (t - st[0]) - self._due(s)
        if self.tau_s <= 0.0:
            return 1.0
        return float(np.clip(1.0 + self.late_s / self.tau_s, *self.clip))

    def _due(self, s: float) -> float:
        """Seconds the schedule allows from its start to trip distance ``s``."""
        assert self._start is not None
        if self._ref is None:
            return (s - self._start[1]) / max(self._start[2], 0.1)
        return self._ref.elapsed(s)

    def budget(self, s_from: float, s_to: float) -> float:
        """Seconds left to drive from ``s_from`` (where the last :meth:`factor` call was)
        to ``s_to`` and be on schedule there: the schedule's time between them less how
        late the trip already is."""
        if self._start is None:
            raise PlanningError("the schedule has not started (no factor call yet)")
        return self._due(s_to) - self._due(s_from) - self.late_s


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
                 optimizer: OptimizerConfig | None = None,
                 seeds: PhysicsSeeds | None = None) -> None:
        self.predictor = predictor
        self.seeds = seeds if (config is None or config.physics_seeds) else None
        self.route = route
        self.config = config or PlanStepConfig()
        self.past = PastSampler(sampler)
        self.future_sampler = FutureSampler(futures)
        self.optimizer = Optimizer(optimizer)
        self.steps = 0
        self.failures = 0
        c = self.config
        if c.arrival not in ("target", "cruise"):
            raise ValueError(f"arrival must be 'target' or 'cruise', got {c.arrival!r}")
        if not 0.0 <= c.physics_weight <= 1.0:
            raise ValueError(f"physics_weight must be in [0, 1], got {c.physics_weight}")
        if c.physics_weight > 0.0 and self.seeds is None:
            raise ValueError("physics_weight > 0 needs the physics seeds' model")
        if c.feedforward not in ("model", "physics"):
            raise ValueError(f"feedforward must be 'model' or 'physics', got "
                             f"{c.feedforward!r}")
        if c.feedforward == "physics" and self.seeds is None:
            raise ValueError("feedforward 'physics' needs the physics seeds' model")
        self.road_load: RoadLoadTracker | None = None
        if c.road_load:
            if self.seeds is None or not isinstance(self.seeds.model, PccVehicleModel):
                raise ValueError("road_load needs the physics seeds' spec-sheet model")
            self.road_load = RoadLoadTracker(RoadLoadSpec.of(self.seeds.model))
        self.shift: ShiftRuleTracker | None = None
        if c.shift_fit:
            if self.seeds is None or not isinstance(self.seeds.model, PccVehicleModel):
                raise ValueError("shift_fit needs the physics seeds' spec-sheet model")
            if not c.shift_refit_m > 0.0:
                raise ValueError(f"shift_refit_m must be > 0, got {c.shift_refit_m}")
            self.shift = ShiftRuleTracker(self.seeds.model)
        # the window the next shift fit reads (taken at a step's end, fitted by prepare or
        # by the next step, whichever comes first) and where the last one ended [m]
        self._shift_window: History | None = None
        self._shift_s: float | None = None
        arrival = None
        if c.arrival == "cruise":
            if self.seeds is None:
                raise ValueError("arrival 'cruise' needs the physics seeds' model")
            arrival = CruiseArrival(self.seeds.model_at, route, c.arrival_overspeed_mps)
        self.schedule = Schedule(c.schedule_tau_s, c.schedule_clip, c.schedule_gap_s,
                                 arrival)

    def plan(self, t: float, store: PrimitiveStore | History, v_now: float | None = None, *,
             s_now: float | None = None, v_target: float | None = None,
             lookahead: LookAhead | None = None, mass_kg: float | None = None) -> Plan:
        return self.step(t, store, v_now, s_now=s_now, v_target=v_target,
                         lookahead=lookahead, mass_kg=mass_kg).plan

    def step(self, t: float, store: PrimitiveStore | History, v_now: float | None = None, *,
             s_now: float | None = None, v_target: float | None = None,
             lookahead: LookAhead | None = None, mass_kg: float | None = None) -> PlanStep:
        """One planning step; ``mass_kg`` (the ECU's estimate from the bus, CVW) is the
        physics seeds' mass when given (else the configured one)."""
        try:
            return self._step(t, store, v_now, s_now, v_target, lookahead, mass_kg)
        except PlanningError:
            self.failures += 1
            raise

    def _step(self, t: float, store: PrimitiveStore | History, v_now: float | None,
              s_now: float | None, v_target: float | None,
              lookahead: LookAhead | None, mass_kg: float | None = None) -> PlanStep:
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
        la = la.head(L_F)  # a request drawn longer for a DP planner's tail
        if la.state is RouteState.NEAR_END and not self.config.allow_partial_lookahead:
            raise PlanningError("look-ahead runs past the end of the route")
        if la.state not in (RouteState.ON_ROUTE, RouteState.NEAR_END):
            raise PlanningError(f"vehicle is off the route ({la.state.value}, "
                                f"s = {la.s_route:.0f} m)")
        fs = self.future_sampler.sample(v0, vt, la)
        c = self.config
        # this step plans with the road load fitted to the history before it (the first
        # step with its own); its own history's fit is for the next step, so that a moved
        # model is what :meth:`prepare` solves, off the critical path
        if self.road_load is not None and self.road_load.fits == 0:
            self._fit_road_load(store, mass_kg)
        if self.shift is not None:
            if self._shift_s is None:  # the trip's first step: fit what there is now
                self._take_shift_window(store)
            self._fit_shift()
        n_sampled = fs.futures.shape[0]
        if self.seeds is not None:
            try:
                seeded = self.seeds.futures(v0, vt, la.theta, la.v_limit, mass_kg)
            except PlanningError as exc:
                raise PlanningError(f"physics seeds: {exc}") from exc
            fs = replace(fs, futures=np.concatenate([fs.futures, seeded]))
        futures = fs.futures
        probe = c.time_price_auto or (c.cost == "time" and self.seeds is None)
        if probe:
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
        if probe:
            lam = predicted_time_price(pred[-2:], vt, c.time_price_dv)
            pred = pred[:-2]
        elif c.cost == "time" and self.seeds is not None:
            lam = self.price_of_time(vt, mass_kg)
        arrival = None
        if lam is not None and (c.schedule_tau_s > 0.0 or c.arrival_price > 0.0):
            factor = self.schedule.factor(float(t), float(s_now), vt, v0, mass_kg)
            lam *= factor
            if c.arrival_price > 0.0:
                s_end = float(s_now) + L_F * self.optimizer.config.ds
                arrival = Arrival(self.schedule.budget(float(s_now), s_end),
                                  c.arrival_price * lam)
        seed_mass = None if self.seeds is None else float(self.seeds.model_at(mass_kg).mass_kg)
        ranked = pred
        if c.physics_weight > 0.0 and self.seeds is not None:
            ranked = self.blend_fuel(fs.futures, pred, v0, c.physics_weight, mass_kg)
        second = None
        if c.band_tiebreak == "physics" and self.seeds is not None:
            # computed by the optimizer for the band's few candidates only
            second = partial(self._band_physics_costs, fs.futures, v0, vt, lam, mass_kg,
                             arrival)
        plan = self.optimizer.optimize(t, fs.futures, ranked, vt, s_start=s_now, v_start=v0,
                                       time_price=lam, terminal_mass_kg=seed_mass,
                                       tiebreak=second, arrival=arrival)
        if c.feedforward == "physics" and self.seeds is not None:
            plan = self.physics_feedforward(plan, fs.futures[plan.index], mass_kg)
        if seed_mass is not None:
            plan.info["mass_kg"] = seed_mass
        if self.seeds is not None and self.seeds.road_load is not None:
            plan.info["c_rr"] = self.seeds.road_load.c_rr
            plan.info["fired_loss_n"] = self.seeds.road_load.fired_loss_n
        if lam is not None:
            plan.info["time_price"] = lam
            if c.schedule_tau_s > 0.0 or arrival is not None:
                plan.info["late_s"] = self.schedule.late_s
            if arrival is not None:
                plan.info["arrival_budget_s"] = arrival.budget_s
        if self.road_load is not None:
            self._fit_road_load(store, mass_kg)
        if self.shift is not None:
            r = self.shift.rule
            plan.info.update({"shift_base_rpm": r.n_low_base_rpm,
                              "shift_full_rpm": r.n_low_full_rpm,
                              "shift_reserve": r.econ_reserve})
            if self._shift_s is None or s_now - self._shift_s >= c.shift_refit_m:
                self._take_shift_window(store)
        plan.info.update({"n_sampled": n_sampled, "seed": int(plan.index >= n_sampled),
                          "tier": int(samples.tier), "anchors": int(fs.anchors.shape[0]),
                          "route_state": la.state.value, "s_route": float(la.s_route)})
        return PlanStep(plan, fs, pred)

    def _fit_road_load(self, store: PrimitiveStore | History, mass_kg: float | None) -> None:
        """Fit the road load to ``store``'s newest points and give it to the seed model."""
        assert self.road_load is not None and self.seeds is not None
        n = self.road_load.config.window_points + 1
        hist = store.arrays(n) if isinstance(store, PrimitiveStore) else store
        self.seeds.road_load = self.road_load.update(hist, mass_kg)

    def _take_shift_window(self, store: PrimitiveStore | History) -> None:
        """Keep ``store``'s newest points for the next shift fit (:meth:`_fit_shift`)."""
        assert self.shift is not None
        n = self.shift.config.window_points
        if isinstance(store, PrimitiveStore):
            hist = store.arrays(n)
        else:
            hist = History(store.data[-n:], store.s_end[-n:], store.valid[-n:])
        if len(hist):
            self._shift_window = hist
            self._shift_s = float(hist.s_end[-1])

    def _fit_shift(self) -> None:
        """Fit the kept window (if any) and give the rule to the seed model."""
        if self.shift is None or self._shift_window is None or self.seeds is None:
            return
        hist, self._shift_window = self._shift_window, None
        self.seeds.set_shift(self.shift.update(hist))

    def prepare(self, lookahead: LookAhead, v_target: float, v_next: float,
                mass_kg: float | None = None) -> bool:
        """Work for the next step that does not need its measurements, done while the
        truck drives there: the physics seeds' DP on ``lookahead`` (the road from the next
        planning point; ``v_next`` the speed expected there). The next :meth:`step` on
        that look-ahead then only rolls it out; on any other it solves as usual, with the
        same result either way. False when there is nothing to prepare."""
        if self.seeds is None or lookahead.state not in (RouteState.ON_ROUTE,
                                                         RouteState.NEAR_END):
            return False
        if not (np.isfinite(v_target) and np.isfinite(v_next)):
            return False
        self._fit_shift()  # before the DP, so that it solves the model the step will use
        self.seeds.prepare(float(v_next), float(v_target), lookahead.head(L_F).theta,
                           mass_kg)
        return True

    def physics_predictions(self, futures: np.ndarray, v0: float, mass_kg: float | None
                            ) -> np.ndarray:
        """(n, l_f, 3) the seed model's engine torque [%], engine speed [rpm] and fuel [L]
        per segment of every candidate, the predictor's channels (NaN where its driveline
        cannot drive the segment: more than full load, or the brake)."""
        assert self.seeds is not None
        model = self.seeds.model_at(mass_kg)
        fut = np.asarray(futures, dtype=np.float64)
        v = fut[:, :, 0]
        prev = np.concatenate([np.full((v.shape[0], 1), float(v0)), v[:, :-1]], axis=1)
        tr = model.transitions(prev, v, fut[:, :, 2], self.optimizer.config.ds)
        out = np.stack([100.0 * tr.torque_nm / model.reference_torque_nm, tr.rpm,
                        tr.fuel_l], axis=-1)
        return np.where(tr.feasible[:, :, None], out, np.nan)

    def physics_fuel(self, futures: np.ndarray, v0: float, mass_kg: float | None
                     ) -> np.ndarray:
        """(n, l_f) the seed model's fuel [L] per segment (:meth:`physics_predictions`)."""
        return self.physics_predictions(futures, v0, mass_kg)[:, :, 2]

    def blend_fuel(self, futures: np.ndarray, pred: np.ndarray, v0: float, weight: float,
                   mass_kg: float | None) -> np.ndarray:
        """``pred`` (a copy) with its fuel (1 - weight) x its own + weight x
        :meth:`physics_fuel` where that is finite (torque and engine speed unchanged)."""
        phys = self.physics_fuel(futures, v0, mass_kg)
        out = np.array(pred, dtype=np.float64)
        own = out[:, :, 2]
        out[:, :, 2] = np.where(np.isfinite(phys), (1.0 - weight) * own + weight * phys, own)
        return out

    def physics_feedforward(self, plan: Plan, future: np.ndarray, mass_kg: float | None
                            ) -> Plan:
        """``plan`` with its torque and engine speed the seed model's on ``future`` (its
        (l_f, 3) candidate) where that model can drive the segment, its own elsewhere."""
        phys = self.physics_predictions(future[None], plan.v_start, mass_kg)[0]
        ok = np.isfinite(phys[:, 0])
        return replace(plan, T=np.where(ok, phys[:, 0], plan.T),
                       S=np.where(ok, phys[:, 1], plan.S))

    def physics_costs(self, futures: np.ndarray, v0: float, v_target: float,
                       lam: float | None, mass_kg: float | None,
                       arrival: Arrival | None = None) -> np.ndarray:
        """(n,) every candidate's cost with the seed model's fuel instead of the
        predictor's (the optimizer's own cost function)."""
        assert self.seeds is not None
        fut = np.asarray(futures, dtype=np.float64)
        phys = np.zeros_like(fut)
        phys[:, :, 2] = self.physics_fuel(fut, v0, mass_kg)
        return self.optimizer.costs(fut, phys, v_target, lam,
                                    float(self.seeds.model_at(mass_kg).mass_kg), arrival)[0]

    def _band_physics_costs(self, futures: np.ndarray, v0: float, v_target: float,
                            lam: float | None, mass_kg: float | None,
                            arrival: Arrival | None, band: np.ndarray) -> np.ndarray:
        """:meth:`physics_costs` of the candidates ``band`` (the optimizer's tie-break)."""
        return self.physics_costs(futures[band], v0, v_target, lam, mass_kg, arrival)

    def price_of_time(self, v_target: float, mass_kg: float | None = None) -> float:
        """The price of time [L/s] at ``v_target`` in the seed model (cost "time")."""
        assert self.seeds is not None
        return self.seeds.price(v_target, mass_kg)
