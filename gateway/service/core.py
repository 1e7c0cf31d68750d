"""The pure gateway chain: frames in, TSC1 frames out, time always an argument.

``GatewayCore`` wires the parts of the pipeline together exactly as the vehicle runs
them; the live runtime (``gateway.service.runtime``), the in-process closed loop
(``replay.eval.closed_loop``) and the replay regression all drive this one class:

* ``on_frame(t, arbitration_id, data)``: decode (``FrameDecoder`` updates the
  ``VehicleState``), address claim, distance accumulator -> primitive store; every
  completed 50 m primitive makes a planning request (``plan_due``).
* ``plan(t)`` (or, split for a worker thread, ``take_plan_request`` -> ``compute_plan``
  -> ``install_plan``): one planning step (samplers, predictor, optimizer); the result
  (a ``Plan`` or the ``PlanningError``) goes to the supervisor and the controller.
* ``tick(t)`` every 10 ms: controller -> supervisor -> encoded TSC1 frame (counter and
  checksum included) or ``None`` (silence).
* ``shutdown(t)``: the frames that hand control back (override mode 00).

Safety on a hostile or unusual bus: no TSC1 frame leaves from an address we do not hold
or before the J1939-81 wait of 250 ms after claiming it (``may_send_tsc1`` is also the
live sender's last check); the supervisor takes the address the claimer holds *now* as
"us" in EEC1 SPN 1483; every address change is a ``/gateway/address`` record and a
warning in the log (when, from, to, why); bus-health supervision
(``gateway.service.bus_health``) disengages with reason ``bus_flood``.

Everything the gateway decides is also an output for the recording (``drain_outputs``):
primitives, plans, planning failures, supervisor events. A core built without a
predictor or route is *passive*: it decodes, accumulates and records, never sends TSC1,
and ``passive_reason`` says why.

All input times are rounded to whole nanoseconds (the recording's resolution), so a
recorded drive replayed through a fresh core reproduces the same plans and frames bit
for bit.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gateway.control.controller import Controller, ControllerConfig
from gateway.control.limits import LimitConfig
from gateway.control.supervisor import (
    Reason,
    Supervisor,
    SupervisorConfig,
    SupervisorEvent,
    SupState,
)
from gateway.errors import EncodeError
from gateway.features import DS, L_F, L_H
from gateway.j1939 import pgns
from gateway.j1939.address_claim import CLAIM_WAIT_S, AddressClaimer, Name
from gateway.j1939.decode import DecodedMessage, FrameDecoder
from gateway.j1939.ids import GLOBAL_ADDRESS
from gateway.j1939.trust import TrustConfig
from gateway.j1939.tsc1 import Tsc1Counter, encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.plan.accumulate import DistanceAccumulator, Primitive
from gateway.plan.futures import FutureConfig
from gateway.plan.optimize import OptimizerConfig
from gateway.plan.planner import Planner, PlanStepConfig
from gateway.plan.predictor import Predictor
from gateway.plan.road import LookAhead, Route, RouteTracker
from gateway.plan.store import History, PrimitiveStore
from gateway.plan.types import Plan, PlanningError
from gateway.service.bus_health import BusHealth
from gateway.service.config import GatewayConfig

log = logging.getLogger(__name__)

TxFrame = tuple[int, bytes]

TOPIC_PRIMITIVE = "/gateway/primitive"
# CVW arrives every few seconds at most (on request or slow broadcast); a value older than
# this is no longer the truck's load. Outside the range it is not a laden truck's weight.
BUS_MASS_MAX_AGE_S = 30.0
BUS_MASS_RANGE_KG = (10_000.0, 60_000.0)

TOPIC_PLAN = "/gateway/plan"
TOPIC_PLAN_ERROR = "/gateway/plan_error"
TOPIC_SUPERVISOR = "/gateway/supervisor"
TOPIC_STATUS = "/gateway/status"
TOPIC_ADDRESS = "/gateway/address"

_SCHEMA = "https://json-schema.org/draft/2020-12/schema"


def _obj_schema(title: str, props: dict[str, Any], required: tuple[str, ...]) -> dict[str, Any]:
    return {"$schema": _SCHEMA, "title": title, "type": "object", "properties": props,
            "required": list(required)}


_NUM = {"type": ["number", "null"]}
_ARR = {"type": "array", "items": _NUM}
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    TOPIC_PRIMITIVE: ("npc.gateway.Primitive", _obj_schema(
        "npc.gateway.Primitive",
        {k: _NUM for k in ("t", "s_end", "t_end", "v", "a", "theta", "T", "S", "f",
                           "duration")} | {"valid": {"type": "boolean"},
                                           "flags": {"type": "integer"}},
        ("t", "s_end", "v", "valid"))),
    TOPIC_PLAN: ("npc.gateway.Plan", _obj_schema(
        "npc.gateway.Plan",
        {"t": _NUM, "s_start": _NUM, "v_start": _NUM, "v_target": _NUM,
         "index": {"type": "integer"}, "n_candidates": {"type": "integer"},
         "cost": {"type": "object", "additionalProperties": _NUM},
         "s": _ARR, "v": _ARR, "T": _ARR, "S": _ARR, "f": _ARR,
         "ranking_head": {"type": "array", "items": {"type": "integer"}},
         "info": {"type": "object"}, "t_request": _NUM, "compute_s": _NUM},
        ("t", "s_start", "v", "T", "f"))),
    TOPIC_PLAN_ERROR: ("npc.gateway.PlanError", _obj_schema(
        "npc.gateway.PlanError", {"t": _NUM, "t_request": _NUM, "error": {"type": "string"}},
        ("t", "error"))),
    TOPIC_SUPERVISOR: ("npc.gateway.SupervisorEvent", _obj_schema(
        "npc.gateway.SupervisorEvent",
        {"t": _NUM, "from": {"type": "string"}, "to": {"type": "string"},
         "reason": {"type": "string"}, "detail": {"type": "string"}},
        ("t", "from", "to", "reason"))),
    TOPIC_ADDRESS: ("npc.gateway.AddressChange", _obj_schema(
        "npc.gateway.AddressChange",
        {"t": _NUM, "from": {"type": ["integer", "null"]}, "to": {"type": ["integer", "null"]},
         "state": {"type": "string"}, "reason": {"type": "string"}},
        ("t", "from", "to", "reason"))),
    TOPIC_STATUS: ("npc.gateway.Status", _obj_schema(
        "npc.gateway.Status", {"t": _NUM, "engaged": {"type": "boolean"},
                               "state": {"type": "string"}},
        ("t", "engaged", "state"))),
}


def to_ns(t: float) -> int:
    """Seconds -> integer nanoseconds (the same rounding as the MCAP recorder)."""
    whole = int(t)
    return whole * 1_000_000_000 + round((t - whole) * 1e9)


def quantize(t: float) -> float:
    """``t`` on the recording's nanosecond grid (what a replay reads back)."""
    return to_ns(t) / 1_000_000_000


@dataclass(frozen=True, slots=True)
class Output:
    """One gateway output for the recording: JSON object on ``topic`` at time ``t``."""

    topic: str
    t: float
    obj: dict[str, Any]

    @property
    def schema_name(self) -> str:
        return SCHEMAS[self.topic][0]

    @property
    def schema(self) -> dict[str, Any]:
        return SCHEMAS[self.topic][1]


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """A snapshot of what one planning step needs (safe to hand to another thread)."""

    t: float
    s_now: float
    v_now: float | None
    v_target: float
    history: History
    seq: int
    lookahead: LookAhead | None = None  # the road ahead (None: the planner's own route)
    # the gross combination weight the truck's ECU reports (CVW), when fresh and plausible
    mass_kg: float | None = None
    # the road from the next planning point (ds on): what the planner may prepare once
    # this step's plan is out (prepare_next)
    lookahead_next: LookAhead | None = None


@dataclass(frozen=True, slots=True)
class PlanOutcome:
    request: PlanRequest
    plan: Plan | None
    error: str | None
    compute_s: float = 0.0


@dataclass(slots=True)
class CoreCounts:
    frames: int = 0
    decoded: int = 0
    primitives: int = 0
    plan_requests: int = 0
    plans: int = 0
    plan_failures: int = 0
    plans_superseded: int = 0  # a newer request was made while computing: result dropped
    tsc1_frames: int = 0
    release_frames: int = 0
    encode_errors: int = 0
    claim_frames: int = 0
    plan_restarts: int = 0  # plans started from the measured speed: it left the band
    address_changes: int = 0
    tsc1_withheld: int = 0  # TSC1 frames not sent: address not held or claim wait running
    # TSC1 override requests to the engine from an address neither ours nor cooperative
    tsc1_foreign: int = 0
    shift_holds: int = 0  # send slots with the controller held for a gear shift
    history_restarts: int = 0  # plans made from the valid run since the newest gap


def trust_from_config(config: GatewayConfig) -> TrustConfig:
    tr = config.trust
    return TrustConfig.from_mapping({
        "EEC1": tr.engine, "EEC2": tr.engine, "LFE1": tr.engine, "EC1": tr.engine,
        "ETC2": tr.transmission, "CCVS1": tr.vehicle_speed, "VDHR": tr.distance,
        "ETC1": tr.transmission, "EBC1": tr.brakes, "ERC1": tr.retarder,
        "EEC3": tr.engine, "ET1": tr.engine, "IC1": tr.engine,
    })


def name_from_config(config: GatewayConfig) -> Name:
    i = config.identity
    return Name(identity_number=i.name_identity, manufacturer_code=i.name_manufacturer,
                function=i.name_function, industry_group=i.name_industry_group,
                arbitrary_address_capable=i.arbitrary_address_capable)


def planner_from_config(config: GatewayConfig, predictor: Predictor,
                        tracker: RouteTracker | None) -> Planner:
    p, lim = config.planner, config.limits
    futures = FutureConfig(x=p.x, v_d=p.v_d, v_min=lim.min_speed_mps, v_max=lim.max_speed_mps,
                           window_mps=lim.speed_window_mps, over_mps=p.over_mps)
    seeds = None
    terminal_mass = 0.0
    c_ke = 0.0
    if p.physics_seeds:
        from gateway.plan.pcc import PccPlanner, PccVehicleModel
        from gateway.plan.seeds import PhysicsSeeds, SeedConfig

        model = PccVehicleModel(mass_kg=float(p.pcc_mass_kg))
        dp = replace(PccPlanner.from_gateway_config(config, None, model,
                                                    under_mps=float(p.seed_under_mps)).config,
                     grid_edges=bool(p.seed_grid_edges))
        spread = float(p.seed_mass_spread)
        seeds = PhysicsSeeds(model, SeedConfig(
            dp=dp, mass_factors=(1.0 - spread, 1.0 + spread) if spread > 0.0 else ()))
        terminal_mass = model.mass_kg  # the seeds end where their DP lets them
        c_ke = model.fuel_per_joule_l(dp.terminal_g_per_kwh)
    return Planner(predictor, tracker, config=PlanStepConfig(v_target=p.target_speed_mps,
                                                 time_price_auto=p.time_price_auto,
                                                 physics_seeds=p.physics_seeds,
                                                 cost=p.cost,
                                                 band_tiebreak=p.band_tiebreak,
                                                 schedule_tau_s=p.schedule_tau_s,
                                                 arrival=p.arrival,
                                                 arrival_overspeed_mps=p.cruise_overspeed_mps,
                                                 arrival_price=p.arrival_price,
                                                 physics_weight=p.physics_weight,
                                                 feedforward=p.feedforward,
                                                 road_load=p.road_load,
                                                 shift_fit=p.shift_fit),
                   futures=futures, optimizer=OptimizerConfig(w1=p.w_fuel, w2=p.w_speed,
                                                            time_price=p.time_price,
                                                            indifference=p.indifference,
                                                            terminal_mass_kg=terminal_mass,
                                                            terminal_l_per_j=c_ke),
                   seeds=seeds)


def supervisor_config(config: GatewayConfig) -> SupervisorConfig:
    return replace(SupervisorConfig.from_gateway(config),
                   plan_timeout_s=float(config.planner.max_plan_age_s))


def lookahead_points(config: GatewayConfig) -> int:
    """End points of the look-ahead a planning request carries: the plan's ``L_F`` and
    the PCC planner's tail beyond it (``planner.tail_m``; drawn whichever planner runs,
    since an evaluation hands the core its planner, and every other planner takes the
    first ``L_F``: ``LookAhead.head``). Its DP's own count is ``PccConfig.n_points``."""
    return L_F + round(float(config.planner.tail_m) / DS)


def compute_plan(planner: Any, req: PlanRequest, clock: Callable[[], float] | None = None
                 ) -> PlanOutcome:
    """One planning step for ``req`` (in this process or in a planner process)."""
    t0 = clock() if clock is not None else 0.0
    v_now = req.v_now if req.v_now is not None and math.isfinite(req.v_now) else None
    try:
        plan = planner.plan(req.t, req.history, v_now, s_now=req.s_now,
                            v_target=req.v_target, lookahead=req.lookahead,
                            mass_kg=req.mass_kg)
        if not plan.is_finite():
            raise PlanningError("plan has non-finite values")
        err = None
    except PlanningError as exc:
        plan, err = None, str(exc) or type(exc).__name__
    except Exception as exc:  # a planner bug must disengage, never crash the gateway
        log.exception("planning step failed")
        plan, err = None, f"planner error: {type(exc).__name__}: {exc}"
    dt = (clock() - t0) if clock is not None else 0.0
    return PlanOutcome(req, plan, err, dt)


def prepare_next(planner: Any, outcome: PlanOutcome) -> bool:
    """After ``outcome`` is delivered: let the planner do the next step's work that needs
    no new measurement (``Planner.prepare``: the physics seeds' DP on the road from the
    next planning point). Never raises: a failure here only means the next step does
    that work itself. False when nothing was prepared."""
    req = outcome.request
    prep = getattr(planner, "prepare", None)
    if prep is None or req.lookahead_next is None or outcome.plan is None:
        return False
    try:
        v_next = outcome.plan.speed_at(req.s_now + DS)
        return bool(prep(req.lookahead_next, req.v_target, v_next, req.mass_kg))
    except Exception as exc:
        log.debug("preparing the next planning step failed: %s: %s", type(exc).__name__, exc)
        return False


class GatewayCore:
    """The gateway chain without clocks, threads or a bus (see the module docstring).

    The planner is the NPC ``Planner`` around ``predictor``, or whatever
    ``planner_factory(config, route_tracker)`` builds (e.g. the PCC baseline): anything
    with ``plan(t, history, v_now, *, s_now, v_target) -> Plan`` raising
    ``PlanningError`` and a writable ``route`` attribute.
    """

    def __init__(self, config: GatewayConfig, predictor: Predictor | None = None,
                 route: Route | None = None, *, passive_reason: str | None = None,
                 planner_factory: Callable[[GatewayConfig, RouteTracker | None], Any]
                 | None = None,
                 on_event: Callable[[SupervisorEvent], None] | None = None) -> None:
        self.config = config
        self.decoder = FrameDecoder(trust=trust_from_config(config))
        self.state = self.decoder.state
        self.claimer = AddressClaimer(name_from_config(config), config.identity.source_address)
        self.store = PrimitiveStore()
        self.route = route
        p = config.planner
        self.tracker: RouteTracker | None = None
        self._odometer_start = p.route_start_odometer_m if p.route_start_odometer_m >= 0 \
            else None
        if route is not None and self._odometer_start is None:
            self.tracker = RouteTracker(route, route.start + p.route_offset_m)
        self.accumulator = DistanceAccumulator(road=self._slope)
        reasons = []
        if passive_reason:
            reasons.append(passive_reason)
        if predictor is None and planner_factory is None and not passive_reason:
            reasons.append("no model loaded")
        if route is None and not passive_reason:
            reasons.append("no route loaded")
        self.passive_reason: str | None = "; ".join(reasons) or None
        self.predictor = predictor
        self.planner: Any = None
        if not self.passive_reason:
            self.planner = (planner_factory(config, self.tracker) if planner_factory is not None
                            else planner_from_config(config, predictor, self.tracker))
        self.controller = Controller(ControllerConfig(
            min_torque_pct=config.limits.min_torque_pct,
            max_torque_pct=config.limits.max_torque_pct,
            overspeed_mps=config.planner.cruise_overspeed_mps))
        self._outputs: list[Output] = []
        self._tx: list[TxFrame] = []
        self._user_on_event = on_event
        self.supervisor = Supervisor(supervisor_config(config),
                                     LimitConfig.from_gateway(config.limits),
                                     on_event=self._on_event)
        self.counter = Tsc1Counter()
        self.counts = CoreCounts()
        self.plan_current: Plan | None = None
        self.plan_t: float | None = None
        self.last_error: str | None = None
        self._plan_due: float | None = None
        self._request_seq = 0
        self._installed_seq = -1
        self.last_command: Tsc1Command | None = None
        self.last_sent: Tsc1Command | None = None
        self.started = False
        self.bus_ok = True
        self.bus_detail = ""
        self.bus_health = BusHealth()
        self._address: int | None = None  # the address of the last claim we made
        self.last_address_change: dict[str, Any] | None = None

    # -- properties -----------------------------------------------------------------------
    @property
    def passive(self) -> bool:
        return self.passive_reason is not None

    @property
    def engaged(self) -> bool:
        return self.supervisor.state is SupState.ENGAGED

    @property
    def plan_due(self) -> bool:
        return self._plan_due is not None and self.planner is not None

    @property
    def source_address(self) -> int | None:
        return self.claimer.address

    # -- start-up ----------------------------------------------------------------------------
    def start(self, t: float) -> list[TxFrame]:
        """Claim our address (J1939-81); returns the frames to send."""
        self.started = True
        t = quantize(t)
        frames = self.claimer.start(t)
        self.counts.claim_frames += len(frames)
        self._address = self.claimer.address
        log.info("claiming source address 0x%02X", self._address)
        return frames

    def drain_tx(self) -> list[TxFrame]:
        """Frames other than TSC1 to send now (address-claim answers, cannot-claim)."""
        out, self._tx = self._tx, []
        return out

    def drain_outputs(self) -> list[Output]:
        out, self._outputs = self._outputs, []
        return out

    # -- receive path ------------------------------------------------------------------------
    def on_frame(self, t: float, arbitration_id: int, data: bytes,
                 is_extended: bool = True) -> DecodedMessage | None:
        t = quantize(t)
        self.counts.frames += 1
        data = bytes(data)
        if self.started and is_extended and ((arbitration_id >> 16) & 0xFF) in (0xEA, 0xEE):
            replies = self.claimer.on_frame(t, arbitration_id, data)
            if replies:
                self.counts.claim_frames += len(replies)
                self._tx.extend(replies)
            if self.claimer.address != self._address:
                self._address_changed(t, arbitration_id & 0xFF)
        unknown = self.decoder.counts.unknown_pgn
        dm = self.decoder.decode(t, arbitration_id, data, is_extended)
        if is_extended:
            self.bus_health.on_frame(t, arbitration_id, self.decoder.counts.unknown_pgn == unknown)
        if dm is None:
            return None
        self.counts.decoded += 1
        st = self.state
        if (dm.pgn == pgns.CCVS1 and st.brake_switch.value == 1 and st.brake_switch.t == t) \
                or (dm.pgn == pgns.EBC1 and st.ebs_brake_switch.value == 1
                    and st.ebs_brake_switch.t == t):
            st.brake_pressed_t = t  # this frame said pressed (supervisor.brake_hold_s)
        if dm.pgn == pgns.TSC1 and dm.da in (self.supervisor.config.engine_sa, GLOBAL_ADDRESS):
            self._on_tsc1(t, dm.sa, data)
        if dm.pgn == pgns.VDHR and self.tracker is None and self._odometer_start is not None:
            self._place_on_route()
        for prim in self.accumulator.update(t, self.state):
            self._on_primitive(t, prim)
        return dm

    def _on_tsc1(self, t: float, sa: int, data: bytes) -> None:
        """A TSC1 to the engine from ``sa``: an override request (SPN 695 not 00) marks the
        address as controlling at ``t`` (``VehicleState.tsc1_override_t``, which the
        supervisor reads), mode 00 ends its control. Counted when from an address that is
        neither ours nor a cooperative one (the transmission's)."""
        controlling = self.state.tsc1_override_t
        if data[0] & 0x3 == OverrideMode.NO_OVERRIDE:
            controlling.pop(sa, None)
            return
        controlling[sa] = t
        if self.supervisor.is_foreign(sa):
            self.counts.tsc1_foreign += 1

    def on_error_frame(self, t: float) -> None:
        """A CAN error frame: counted by the decoder and the bus-health supervision."""
        t = quantize(t)
        self.counts.frames += 1
        self.decoder.counts.frames += 1
        self.decoder.counts.rejected["error_frame"] += 1
        self.bus_health.on_error_frame(t)

    def _address_changed(self, t: float, contender: int) -> None:
        """Our address moved (contest lost): recorded, logged, and the supervisor told."""
        old, new = self._address, self.claimer.address
        self._address = new
        self.counts.address_changes += 1
        winner = self.claimer.known_addresses().get(old) if old is not None else None
        why = (f"lost the claim for 0x{old:02X} to NAME 0x{winner.to_int():016X} "
               f"(from SA 0x{contender:02X})" if winner is not None and old is not None
               else f"address claim contest (from SA 0x{contender:02X})")
        where = (f"claiming 0x{new:02X}: no TSC1 for {CLAIM_WAIT_S * 1e3:.0f} ms"
                 if new is not None else "no free address: cannot claim, passive")
        rec = {"t": t, "from": old, "to": new, "state": self.claimer.state.value,
               "reason": f"{why}; {where}"}
        self.last_address_change = rec
        self._outputs.append(Output(TOPIC_ADDRESS, t, rec))
        log.warning("source address changed at t=%.3f: %s -> %s: %s", t,
                    "none" if old is None else f"0x{old:02X}",
                    "none" if new is None else f"0x{new:02X}", rec["reason"])

    def may_send_tsc1(self, sa: int, t: float) -> bool:
        """True when a TSC1 frame from ``sa`` may leave at ``t``: the address is ours and
        the J1939-81 wait after claiming it has passed (the live sender's last check)."""
        return self.claimer.address == sa and self.claimer.can_send(quantize(t))

    def _slope(self, trip_s):  # RoadFn for the accumulator
        tr = self.tracker
        if tr is None:
            return 0.0 * np.asarray(trip_s) if isinstance(trip_s, np.ndarray) else 0.0
        return tr.slope_at_trip(trip_s)

    def _place_on_route(self) -> None:
        odo = self.state.total_distance_m.value
        if odo is None or self.route is None or self._odometer_start is None:
            return
        self.tracker = RouteTracker.from_odometer(self.route, self._odometer_start, odo,
                                                  self.accumulator.s)
        if self.planner is not None:
            self.planner.route = self.tracker
        log.info("placed on route %s at %.0f m (odometer %.0f m)", self.route.name,
                 self.tracker.route_s(self.accumulator.s), odo)

    def _on_primitive(self, t: float, prim: Primitive) -> None:
        self.store.append(prim)
        self.counts.primitives += 1
        self._outputs.append(Output(TOPIC_PRIMITIVE, t, {
            "t": t, "s_end": prim.s_end, "t_end": prim.t_end, "v": prim.v, "a": prim.a,
            "theta": prim.theta, "T": prim.T, "S": prim.S, "f": prim.f,
            "valid": prim.valid, "flags": prim.flags, "duration": prim.duration}))
        if self.planner is not None:
            self._plan_due = t
            self.counts.plan_requests += 1

    # -- planning ----------------------------------------------------------------------------
    def take_plan_request(self) -> PlanRequest | None:
        """The pending planning request as a snapshot (None when nothing is due)."""
        if self._plan_due is None or self.planner is None:
            return None
        s_now = self.store.s_last
        if s_now is None:
            self._plan_due = None
            return None
        self._request_seq += 1
        la = la_next = None
        if self.tracker is not None:
            n = lookahead_points(self.config)
            la = self.tracker.lookahead(s_now, n)
            la_next = self.tracker.lookahead(s_now + DS, n)
        req = PlanRequest(self._plan_due, s_now, self._planning_speed(s_now),
                          self.config.planner.target_speed_mps, self._planning_history(),
                          self._request_seq, la, self.bus_mass_kg(self._plan_due), la_next)
        self._plan_due = None
        return req

    def bus_mass_kg(self, t: float) -> float | None:
        """The ECU's gross combination weight estimate (CVW, SPN 1760) when the
        configuration uses it (``planner.mass_from_bus``), it is at most
        :data:`BUS_MASS_MAX_AGE_S` old and within :data:`BUS_MASS_RANGE_KG`; else None
        (the planners keep the configured ``planner.pcc_mass_kg``)."""
        if not self.config.planner.mass_from_bus:
            return None
        v = self.state.gross_combination_weight_kg
        if v.value is None or not math.isfinite(v.value) or t - v.t > BUS_MASS_MAX_AGE_S:
            return None
        lo, hi = BUS_MASS_RANGE_KG
        return float(v.value) if lo <= v.value <= hi else None

    def _planning_speed(self, s_now: float) -> float | None:
        """The speed the next plan starts from: the current plan's speed at ``s_now``
        while engaged on it and the measured speed is within the continuity band
        (receding-horizon plans started from a lagging measurement would each postpone
        the catch-up: the lag must stay a tracking error the controller closes), else
        the measured speed."""
        v = self.state.wheel_speed_mps.value
        band = self.config.planner.continuity_band_mps
        plan = self.plan_current
        if (v is None or not math.isfinite(v) or band <= 0.0 or plan is None
                or self.supervisor.state is not SupState.ENGAGED
                or not plan.s_start <= s_now <= plan.s_end):
            return v
        v_plan = plan.speed_at(s_now)
        if abs(v_plan - v) > band:
            self.counts.plan_restarts += 1
            return v
        return v_plan

    def _planning_history(self) -> History:
        """The store's history, restarted after the newest invalid point while the valid
        run since then is shorter than one latest window (``L_H`` points).

        A gap (start-up, bus outage, standstill) leaves invalid points; the latest window
        must be contiguous valid data, so until ``L_H`` valid points exist again the
        planner sees only the run since the gap (front-padded by the sampler, its
        cold-start rule) instead of refusing to plan for 2 km. Afterwards: the full past.
        """
        h = self.store.arrays()
        bad = np.flatnonzero(~h.valid)
        if bad.size == 0:
            return h
        i = int(bad[-1])
        if len(h) - 1 - i >= L_H:
            return h
        self.counts.history_restarts += 1
        return History(h.data[i + 1:], h.s_end[i + 1:], h.valid[i + 1:])

    def compute_plan(self, req: PlanRequest, clock: Callable[[], float] | None = None
                     ) -> PlanOutcome:
        """Run one planning step for ``req`` with this core's planner (one thread at a
        time); ``clock`` (live runtime only) measures the compute time."""
        assert self.planner is not None
        return compute_plan(self.planner, req, clock)

    def install_plan(self, t: float, outcome: PlanOutcome) -> bool:
        """Swap the result in (at time ``t``); False when a newer result is installed."""
        t = quantize(t)
        req = outcome.request
        if req.seq <= self._installed_seq:
            self.counts.plans_superseded += 1
            return False
        self._installed_seq = req.seq
        if outcome.plan is not None:
            self.plan_current = outcome.plan
            self.plan_t = t
            self.last_error = None
            self.supervisor.on_plan(t, outcome.plan)
            self.counts.plans += 1
            rec = outcome.plan.as_record()
            rec["t_request"] = req.t
            rec["compute_s"] = outcome.compute_s
            self._outputs.append(Output(TOPIC_PLAN, t, rec))
        else:
            assert outcome.error is not None
            self.counts.plan_failures += 1
            self.last_error = outcome.error
            self.plan_current = None
            self.supervisor.on_plan_error(t, outcome.error)
            self._outputs.append(Output(TOPIC_PLAN_ERROR, t, {
                "t": t, "t_request": req.t, "error": outcome.error}))
        return True

    def plan(self, t: float) -> Plan | None:
        """Synchronous planning step (closed loop, replay): request, compute, install."""
        req = self.take_plan_request()
        if req is None:
            return None
        outcome = self.compute_plan(req)
        self.install_plan(t, outcome)
        self.prepare_next(outcome)
        return outcome.plan

    def prepare_next(self, outcome: PlanOutcome) -> bool:
        """:func:`prepare_next` with this core's planner (after the plan is installed)."""
        return self.planner is not None and prepare_next(self.planner, outcome)

    # -- send path -----------------------------------------------------------------------------
    def tick(self, t: float) -> TxFrame | None:
        """One 10 ms send slot: the TSC1 frame to send, or None (silence)."""
        t = quantize(t)
        if self.started:
            polled = self.claimer.poll(t)
            if polled:
                self.counts.claim_frames += len(polled)
                self._tx.extend(polled)
        if self.passive or not self.started:
            return None
        # while the supervisor does not pass our requests the controller holds its
        # integrator (no wind-up) and tracks the engine's torque (bumpless engage); so it
        # does while the transmission shifts
        sup = self.supervisor
        engaged = sup.state is SupState.ENGAGED
        if engaged and sup.shifting(t, self.state):
            engaged = False
            self.counts.shift_holds += 1
        cmd = self.controller.step(t, self.state, self.plan_current, s=self.accumulator.s,
                                   engaged=engaged)
        self.last_command = cmd
        sup.own_sa = self.claimer.address
        if not self.bus_ok:
            out = sup.force_disengage(t, Reason.COMMAND_INVALID,
                                      f"bus unhealthy: {self.bus_detail}")
        else:
            out = sup.filter(t, self.state, cmd, self._extra_conditions(t))
        return self._encode(out, t)

    def _extra_conditions(self, t: float) -> tuple[tuple[Reason, str], ...]:
        """Conditions outside the vehicle state: no address we may send from, bus flood."""
        extra: tuple[tuple[Reason, str], ...] = ()
        if not self.claimer.can_send(t):
            # no claimed address (yet, or lost): never engage; release if we were engaged
            sa = self.claimer.address
            extra = ((Reason.NO_ADDRESS, f"address claim {self.claimer.state.value}"
                      + ("" if sa is None else f" 0x{sa:02X}")),)
        if self.bus_health.poll(t):
            extra = (*extra, (Reason.BUS_FLOOD, self.bus_health.detail))
        return extra

    def _encode(self, out: Tsc1Command | None, t: float) -> TxFrame | None:
        if out is None:
            return None
        sa = self.claimer.address
        if sa is None or not self.claimer.can_send(t):
            # J1939-81: nothing but claims from an address we do not hold, or before
            # 250 ms have passed since claiming it (release frames included)
            self.counts.tsc1_withheld += 1
            return None
        try:
            frame = encode_tsc1(out, self.counter.next(), sa)
        except EncodeError as exc:
            self.counts.encode_errors += 1
            log.error("TSC1 not encodable (%s): %s", out, exc)
            return None
        self.last_sent = out
        self.counts.tsc1_frames += 1
        if out.mode is OverrideMode.NO_OVERRIDE:
            self.counts.release_frames += 1
        return frame

    def set_bus_healthy(self, t: float, ok: bool, detail: str = "") -> None:
        """The live runtime's view of the bus: disengaged (and silent) while unhealthy."""
        self.bus_ok = bool(ok)
        self.bus_detail = detail

    def shutdown(self, t: float) -> list[TxFrame]:
        """Hand control back: the release frames (override mode 00), at least one."""
        t = quantize(t)
        frames: list[TxFrame] = []
        if self.passive or self.claimer.address is None or not self.started:
            return frames  # a passive gateway never sends TSC1, not even at shutdown
        for _ in range(self.supervisor.config.release_frames + 1):
            out = self.supervisor.force_disengage(t, Reason.CONTROLLER_RELEASE, "shutdown")
            if out is None:
                break
            f = self._encode(out, t)
            if f is not None:
                frames.append(f)
        if not frames:  # not engaged: one mode-00 frame anyway, harmless and explicit
            f = self._encode(Tsc1Command.release(), t)
            if f is not None:
                frames.append(f)
        return frames

    # -- events and status ---------------------------------------------------------------------
    def _on_event(self, ev: SupervisorEvent) -> None:
        self._outputs.append(Output(TOPIC_SUPERVISOR, ev.t, ev.as_record()))
        if self._user_on_event is not None:
            self._user_on_event(ev)

    def why_not_engaged(self) -> str:
        if self.passive_reason:
            return f"passive: {self.passive_reason}"
        if self.engaged:
            return ""
        if not self.bus_ok:
            return f"bus unhealthy: {self.bus_detail}"
        if not self.claimer.can_send(self.state.t):
            return f"address claim {self.claimer.state.value}"
        if self.bus_health.flooded:
            return f"bus_flood: {self.bus_health.detail}"
        reasons = [r.value for r in self.supervisor.last_reasons]
        return ", ".join(reasons) if reasons else "waiting to re-engage"

    def status(self, t: float) -> dict[str, Any]:
        st = self.state
        v = st.wheel_speed_mps.value
        v_ref = self.controller.v_ref
        return {
            "t": t,
            "engaged": self.engaged,
            "state": self.supervisor.state.value,
            "why_not": self.why_not_engaged(),
            "plan_age_s": None if self.plan_t is None else t - self.plan_t,
            "v_mps": v,
            "v_ref_mps": v_ref if math.isfinite(v_ref) else None,
            "speed_error_mps": (v - v_ref) if v is not None and math.isfinite(v_ref) else None,
            "fuel_rate_lph": st.fuel_rate_lph.value,
            "torque_pct": st.actual_torque_pct.value,
            "request_torque_pct": None if self.last_sent is None else self.last_sent.torque_pct,
            "trip_m": self.accumulator.s,
            "frames": self.counts.frames,
            "tsc1_frames": self.counts.tsc1_frames,
            "plans": self.counts.plans,
            "plan_failures": self.counts.plan_failures,
            "last_plan_error": self.last_error,
            "address": self.claimer.address,
            "address_state": self.claimer.state.value,
            "address_changes": self.counts.address_changes,
            "last_address_change": self.last_address_change,
            "tsc1_withheld": self.counts.tsc1_withheld,
            "tsc1_foreign": self.counts.tsc1_foreign,
            "shift_holds": self.counts.shift_holds,
            **self.bus_health.status(),
            "decoder_rejected": self.decoder.counts.rejected_total(),
            "decoder_unknown_pgn": self.decoder.counts.unknown_pgn,
            "decoder_short_by_pgn": self.decoder.counts.as_dict()["short_by_pgn"],
            "accumulator_dropped": (self.accumulator.counts.dropped_out_of_order
                                    + self.accumulator.counts.dropped_bad_time),
            "invalid_primitives": self.accumulator.counts.invalid_primitives,
        }
