"""Safety supervisor: the last gate before any TSC1 frame leaves the gateway.

``Supervisor.filter(t, state, cmd)`` is called for every 10 ms send slot and returns
the frame to send (or ``None`` = send nothing). States:

* ``DISENGAGED``: silence. Once every condition below has been clear for
  ``reengage_after_s`` the next call engages (bumpless: rate limits start from the
  engine's actual torque/speed).
* ``ENGAGED``: the controller's request, clamped by ``gateway.control.limits``.
* ``RELEASING``: ``release_frames`` (>= 1) frames with override mode 00, then silence.

Disengage conditions (checked on every call, so the first release frame goes out in
the very slot in which a condition becomes visible: well inside 100 ms at a 10 ms
slot rate): brake pressed (or unknown, if ``require_brake_signal``), clutch pressed,
parking brake, accelerator pushed past the plan (pedal above ``pedal_override_pct``
with driver's demand torque above our request + margin, or pedal above
``pedal_hard_pct``), cruise control not active (or unknown), EEC1 or CCVS1 older than
their stale timeouts (ages from ``Value.t``), another device controlling the engine
(EEC1 SPN 1483 not ours, not the engine's, not 0xFE/0xFF; or a TSC1 override request
to the engine from an address neither ours nor cooperative within
``foreign_tsc1_s``, seen within a frame even while SPN 1483 names the shifting
transmission), no plan yet / plan failed /
plan older than ``plan_timeout_s`` / plan with NaN, a NaN or missing request, the
vehicle speed outside the window around the target; from the signals a controller on a
real truck must respect: the service brake from EBC1 as well as CCVS1 (EBS brake switch
SPN 1121 pressed or brake pedal SPN 521 above ``brake_pedal_pct``: either source is
enough), ABS active (EBC1 SPN 563), a retarder or engine brake at work (ERC1 actual
retarder torque SPN 520 beyond ``retarder_active_pct``, or a retarder selection SPN
1716 / engine retarder selection SPN 973 above zero), the red stop lamp of any ECU (DM1
SPN 623); EBC1 and ERC1 values count while younger than ``ebc1_stale_s`` /
``erc1_stale_s`` (a truck without them is not disengaged by their absence). Conditions
from outside the vehicle state (``extra``: bus flood, address lost) go through the same
gate. A shift in progress (ETC1 SPN 574) is no disengage reason but a hold: no torque
request above the engine's actual torque, which the transmission controls while it
shifts (the core also holds the controller's integrator). Every state change is a
``SupervisorEvent``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import Enum
from typing import Any

from gateway.control.limits import LimitConfig, Limits
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.plan.types import Plan
from gateway.state import VehicleState

NO_ADDRESS = (0xFE, 0xFF)


class SupState(Enum):
    DISENGAGED = "disengaged"
    ENGAGED = "engaged"
    RELEASING = "releasing"


class Reason(Enum):
    BRAKE = "brake"
    BRAKE_UNKNOWN = "brake_unknown"
    CLUTCH = "clutch"
    PARKING_BRAKE = "parking_brake"
    ACCEL_OVERRIDE = "accelerator_override"
    CRUISE_OFF = "cruise_off"
    EEC1_STALE = "eec1_stale"
    CCVS1_STALE = "ccvs1_stale"
    FOREIGN_CONTROLLER = "foreign_controller"
    NO_PLAN = "no_plan"
    PLAN_FAILED = "plan_failed"
    PLAN_TIMEOUT = "plan_timeout"
    PLAN_NAN = "plan_nan"
    COMMAND_INVALID = "command_invalid"
    CONTROLLER_RELEASE = "controller_release"
    SPEED_WINDOW = "speed_window"
    ABS_ACTIVE = "abs_active"
    RETARDER_ACTIVE = "retarder_active"
    RED_STOP_LAMP = "red_stop_lamp"
    BUS_FLOOD = "bus_flood"
    NO_ADDRESS = "no_address"  # not claimed yet, lost, or within 250 ms of a claim
    CONDITIONS_CLEAR = "conditions_clear"  # DISENGAGED -> ENGAGED
    RELEASED = "released"  # RELEASING -> DISENGAGED


@dataclass(frozen=True, slots=True)
class SupervisorEvent:
    t: float
    from_state: SupState
    to_state: SupState
    reason: Reason
    detail: str = ""

    def as_record(self) -> dict[str, Any]:
        return {"t": self.t, "from": self.from_state.value, "to": self.to_state.value,
                "reason": self.reason.value, "detail": self.detail}


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    own_sa: int = 0x27
    engine_sa: int = 0x00
    # Devices whose brief control is expected and does not disengage: the transmission
    # takes the engine by TSC1 for every gear shift, and the engine arbitrates by priority.
    cooperative_sas: tuple[int, ...] = (0x03,)
    v_target: float = 22.0  # used when no plan says otherwise [m/s]
    speed_window_mps: float = 3.0
    min_speed_mps: float = 15.0
    max_speed_mps: float = 25.0
    eec1_stale_s: float = 0.1  # EEC1 is sent every 10-20 ms
    ccvs1_stale_s: float = 0.25  # CCVS1 every 100 ms: 2.5 periods
    # a frame that reported the brake pressed disengages for this long whatever frames
    # come after it (the state keeps the newest frame only: a press followed within a
    # tick by a frame that says released, e.g. from a second sender on the cab
    # controller's address, would otherwise never be seen) [s]
    brake_hold_s: float = 0.1
    plan_timeout_s: float = 5.0  # ~2 planning steps at highway speed
    release_frames: int = 2
    reengage_after_s: float = 2.0
    pedal_override_pct: float = 5.0
    pedal_hard_pct: float = 30.0
    demand_margin_pct: float = 5.0
    require_brake_signal: bool = True
    require_clutch_signal: bool = False
    brake_pedal_pct: float = 2.0  # EBC1 brake pedal position above this = braking [%]
    retarder_active_pct: float = 1.0  # |ERC1 actual retarder torque| from this = active [%]
    ebc1_stale_s: float = 0.3  # EBC1 every 100 ms: older values are not used
    erc1_stale_s: float = 0.3  # ERC1 every 100 ms
    etc1_stale_s: float = 0.1  # ETC1 every 10 ms
    # a TSC1 override request to the engine from an address neither ours nor cooperative
    # counts as a foreign controller for this long after its latest frame (a controller
    # sends every 10 ms; engines drop a silent requester after a vendor timeout, one
    # documents 90 ms), or until that address sends mode 00 [s]
    foreign_tsc1_s: float = 0.1
    events_kept: int = 10_000

    def __post_init__(self) -> None:
        if self.release_frames < 1:
            raise ValueError("release_frames must be >= 1 (at least one mode-00 frame)")
        if not (self.eec1_stale_s > 0 and self.ccvs1_stale_s > 0 and self.plan_timeout_s > 0
                and self.reengage_after_s >= 0 and self.foreign_tsc1_s >= 0):
            raise ValueError(f"invalid SupervisorConfig timeouts: {self}")

    @staticmethod
    def from_gateway(config: Any) -> SupervisorConfig:
        """From ``gateway.service.config.GatewayConfig`` (identity, limits, planner sections)."""
        lim, p = config.limits, config.planner
        return SupervisorConfig(
            own_sa=int(config.identity.source_address), v_target=float(p.target_speed_mps),
            speed_window_mps=float(lim.speed_window_mps), min_speed_mps=float(
                lim.min_speed_mps), max_speed_mps=float(lim.max_speed_mps),
            eec1_stale_s=float(lim.stale_timeout_s),
            ccvs1_stale_s=max(float(lim.stale_timeout_s), 0.25),
            reengage_after_s=float(lim.reengage_after_s),
        )


def _num(v: float | None) -> float | None:
    """A finite number or None (N/A, error, NaN)."""
    return v if v is not None and math.isfinite(v) else None


def _is(v: float | None, x: int) -> bool:
    n = _num(v)
    return n is not None and int(n) == x


def _fresh(v: Any, t: float, max_age: float) -> float | None:
    """``v.value`` when finite and at most ``max_age`` old at ``t``, else None."""
    return _num(v.value) if t - v.t <= max_age else None


class Supervisor:
    def __init__(self, config: SupervisorConfig | None = None,
                 limits: LimitConfig | None = None,
                 on_event: Callable[[SupervisorEvent], None] | None = None) -> None:
        self.config = config or SupervisorConfig()
        self.limits = Limits(limits)
        self.on_event = on_event
        self.state = SupState.DISENGAGED
        self.events: deque[SupervisorEvent] = deque(maxlen=self.config.events_kept)
        self._clear_since: float | None = None
        self._releases_left = 0
        self._last_t: float | None = None
        self._ref_torque: float | None = None
        self._ref_speed: float | None = None
        self._sent_torque = self._sent_speed = False
        self._plan: Plan | None = None
        self._plan_t = -math.inf
        self._plan_error: str | None = None
        self.last_reasons: tuple[Reason, ...] = ()
        self.frames_sent = 0
        # the address we hold now (the claimer's, which changes when we lose a contest):
        # EEC1 SPN 1483 naming it is us, naming the configured one after a move is not
        self.own_sa: int | None = self.config.own_sa
        self.holds = 0  # send slots with the torque held for a shift in progress

    # -- plan status (from the planning step) -----------------------------------------
    def on_plan(self, t: float, plan: Plan) -> None:
        self._plan, self._plan_t, self._plan_error = plan, float(t), None

    def on_plan_error(self, t: float, error: BaseException | str) -> None:
        self._plan_error = str(error) or type(error).__name__
        self._plan_t = float(t)

    # -- the gate ---------------------------------------------------------------------
    def conditions(self, t: float, state: VehicleState, cmd: Tsc1Command | None
                   ) -> list[tuple[Reason, str]]:
        """Every disengage condition active at ``t`` (empty = clear to engage)."""
        c = self.config
        out: list[tuple[Reason, str]] = []
        brake = state.brake_switch.value
        ebs = _fresh(state.ebs_brake_switch, t, c.ebc1_stale_s)
        pedal_b = _fresh(state.brake_pedal_pct, t, c.ebc1_stale_s)
        if _is(brake, 1):
            out.append((Reason.BRAKE, ""))
        elif t - state.brake_pressed_t <= c.brake_hold_s:
            out.append((Reason.BRAKE, f"pressed {1e3 * (t - state.brake_pressed_t):.0f} ms "
                                      f"ago (now {brake})"))
        elif _is(ebs, 1) or (pedal_b is not None and pedal_b > c.brake_pedal_pct):
            out.append((Reason.BRAKE, f"EBC1: brake switch {ebs}, pedal {pedal_b} %"))
        elif c.require_brake_signal and not _is(brake, 0):
            out.append((Reason.BRAKE_UNKNOWN, f"brake switch = {brake}"))
        clutch = state.clutch_switch.value
        if _is(clutch, 1) or (c.require_clutch_signal and not _is(clutch, 0)):
            out.append((Reason.CLUTCH, f"clutch switch = {clutch}"))
        if _is(state.parking_brake.value, 1):
            out.append((Reason.PARKING_BRAKE, ""))
        pedal = _num(state.accel_pedal_pct.value)
        if pedal is not None and pedal > c.pedal_override_pct:
            demand = _num(state.drivers_demand_torque_pct.value)
            ours = _num(cmd.torque_pct) if cmd is not None else None
            if pedal > c.pedal_hard_pct or demand is None or ours is None or (
                    demand > ours + c.demand_margin_pct):
                out.append((Reason.ACCEL_OVERRIDE, f"pedal {pedal:.1f} %, demand {demand}"))
        if not _is(state.cruise_active.value, 1):
            out.append((Reason.CRUISE_OFF, f"cruise = {state.cruise_active.value}"))
        eec1_t = min(state.engine_speed_rpm.t, state.actual_torque_pct.t)
        if (t - eec1_t > c.eec1_stale_s or _num(state.engine_speed_rpm.value) is None
                or _num(state.actual_torque_pct.value) is None):
            out.append((Reason.EEC1_STALE, f"age {t - eec1_t:.3f} s"))
        ccvs1_t = min(state.wheel_speed_mps.t, state.brake_switch.t)
        v = _num(state.wheel_speed_mps.value)
        if t - ccvs1_t > c.ccvs1_stale_s or v is None:
            out.append((Reason.CCVS1_STALE, f"age {t - ccvs1_t:.3f} s"))
        ctrl = _num(state.controlling_sa.value)
        if ctrl is not None and int(ctrl) not in (self.own_sa, c.engine_sa, *c.cooperative_sas,
                                                  *NO_ADDRESS):
            out.append((Reason.FOREIGN_CONTROLLER, f"SA 0x{int(ctrl):02X}"))
        elif (sa := self.foreign_tsc1(t, state)) is not None:
            out.append((Reason.FOREIGN_CONTROLLER, f"TSC1 from SA 0x{sa:02X}"))
        out.extend(self._brake_system(t, state))
        plan = self._plan
        if self._plan_error is not None:
            out.append((Reason.PLAN_FAILED, self._plan_error))
        elif plan is None:
            out.append((Reason.NO_PLAN, ""))
        elif t - self._plan_t > c.plan_timeout_s:
            out.append((Reason.PLAN_TIMEOUT, f"plan age {t - self._plan_t:.2f} s"))
        elif not plan.is_finite():
            out.append((Reason.PLAN_NAN, ""))
        if cmd is None:
            out.append((Reason.COMMAND_INVALID, "no request"))
        elif cmd.mode is OverrideMode.NO_OVERRIDE:
            out.append((Reason.CONTROLLER_RELEASE, ""))
        elif not self._cmd_finite(cmd):
            out.append((Reason.COMMAND_INVALID, f"{cmd}"))
        if v is not None:
            vt = plan.v_target if plan is not None else c.v_target
            lo = max(c.min_speed_mps, vt - c.speed_window_mps)
            hi = min(c.max_speed_mps, vt + c.speed_window_mps)
            if not (lo <= v <= hi):
                out.append((Reason.SPEED_WINDOW, f"v {v:.2f} outside [{lo:.2f}, {hi:.2f}]"))
        return out

    def is_foreign(self, sa: int) -> bool:
        """``sa`` is neither the address we hold now nor a cooperative one (a TSC1 from
        it to the engine is another controller's)."""
        return sa != self.own_sa and sa not in self.config.cooperative_sas

    def foreign_tsc1(self, t: float, state: VehicleState) -> int | None:
        """A foreign address (:meth:`is_foreign`) whose TSC1 override request to the
        engine is at most ``foreign_tsc1_s`` old at ``t``: seen on the bus within a frame,
        whatever EEC1 SPN 1483 names (the transmission, while it shifts)."""
        since = t - self.config.foreign_tsc1_s
        for sa, t_sa in state.tsc1_override_t.items():
            if t_sa >= since and self.is_foreign(sa):
                return sa
        return None

    def _brake_system(self, t: float, state: VehicleState) -> list[tuple[Reason, str]]:
        """ABS active, retarder / engine brake at work, red stop lamp."""
        c = self.config
        out: list[tuple[Reason, str]] = []
        if _is(_fresh(state.abs_active, t, c.ebc1_stale_s), 1):
            out.append((Reason.ABS_ACTIVE, "EBC1 SPN 563"))
        ret = _fresh(state.retarder_torque_pct, t, c.erc1_stale_s)
        sel = _fresh(state.retarder_selection_pct, t, c.erc1_stale_s)
        eng = _fresh(state.engine_retarder_selection_pct, t, c.ebc1_stale_s)
        if ret is not None and abs(ret) >= c.retarder_active_pct:
            out.append((Reason.RETARDER_ACTIVE, f"retarder torque {ret:.0f} %"))
        elif (sel is not None and sel > 0.0) or (eng is not None and eng > 0.0):
            out.append((Reason.RETARDER_ACTIVE, f"selection {sel} %, engine brake {eng} %"))
        if _is(state.red_stop_lamp.value, 1):
            out.append((Reason.RED_STOP_LAMP, f"DM1 from SA {state.red_stop_lamp.sa}"))
        return out

    def shifting(self, t: float, state: VehicleState) -> bool:
        """A gear shift in progress (fresh ETC1 SPN 574 = 1): hold, do not push."""
        return _is(_fresh(state.shift_in_process, t, self.config.etc1_stale_s), 1)

    @staticmethod
    def _cmd_finite(cmd: Tsc1Command) -> bool:
        needs_t = cmd.mode in (OverrideMode.TORQUE_CONTROL, OverrideMode.SPEED_TORQUE_LIMIT)
        needs_s = cmd.mode in (OverrideMode.SPEED_CONTROL, OverrideMode.SPEED_TORQUE_LIMIT)
        t_ok = cmd.torque_pct is not None and math.isfinite(cmd.torque_pct)
        s_ok = cmd.speed_rpm is not None and math.isfinite(cmd.speed_rpm)
        return (t_ok or not needs_t) and (s_ok or not needs_s)

    def filter(self, t: float, state: VehicleState, cmd: Tsc1Command | None,
               extra: tuple[tuple[Reason, str], ...] = ()) -> Tsc1Command | None:
        """The frame for the slot at ``t``; ``extra``: conditions from outside the state
        (bus flood, address lost), handled like every other condition."""
        t = float(t)
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        active = [*extra, *self.conditions(t, state, cmd)] if extra else \
            self.conditions(t, state, cmd)
        self.last_reasons = tuple(r for r, _ in active)
        if self.state is SupState.ENGAGED:
            if active:
                reason, detail = active[0]
                return self._start_release(t, reason, detail)
            assert cmd is not None
            self._reseed(state, cmd)
            out = self.limits.apply(self._shift_hold(t, state, cmd), self._ref_torque,
                                    self._ref_speed, dt)
            return self._emit(out)
        if self.state is SupState.RELEASING:
            return self._release_frame(t)
        if active:
            self._clear_since = None
            return None
        if self._clear_since is None:
            self._clear_since = t
        if t - self._clear_since < self.config.reengage_after_s:
            return None
        self._transition(t, SupState.ENGAGED, Reason.CONDITIONS_CLEAR)
        self._sent_torque = self._sent_speed = False
        assert cmd is not None
        self._reseed(state, cmd)  # bumpless: from the engine's actual torque / speed
        return self._emit(self.limits.apply(cmd, self._ref_torque, self._ref_speed, 0.0))

    def force_disengage(self, t: float, reason: Reason, detail: str = "") -> Tsc1Command | None:
        """Start releasing now (e.g. at shutdown); returns the frame for this slot."""
        if self.state is SupState.ENGAGED:
            return self._start_release(float(t), reason, detail)
        if self.state is SupState.RELEASING:
            return self._release_frame(float(t))
        return None

    def drain_events(self) -> list[SupervisorEvent]:
        out = list(self.events)
        self.events.clear()
        return out

    # -- internals --------------------------------------------------------------------
    def _shift_hold(self, t: float, state: VehicleState, cmd: Tsc1Command) -> Tsc1Command:
        """While the transmission shifts: no torque request above the engine's actual
        torque (what the transmission lets through) and none above our last request."""
        if cmd.torque_pct is None or not self.shifting(t, state):
            return cmd
        caps = [x for x in (_num(state.actual_torque_pct.value), self._ref_torque)
                if x is not None]
        if not caps or cmd.torque_pct <= min(caps):
            return cmd
        self.holds += 1
        return replace(cmd, torque_pct=min(caps))

    def _reseed(self, state: VehicleState, cmd: Tsc1Command) -> None:
        """A value the previous frame did not carry ramps from the engine's actual one."""
        lim = self.limits
        if cmd.mode in (OverrideMode.TORQUE_CONTROL, OverrideMode.SPEED_TORQUE_LIMIT) and \
                not self._sent_torque:
            tq = _num(state.actual_torque_pct.value)
            self._ref_torque = lim.clamp_torque(tq if tq is not None else 0.0)
        if cmd.mode in (OverrideMode.SPEED_CONTROL, OverrideMode.SPEED_TORQUE_LIMIT) and \
                not self._sent_speed:
            sp = _num(state.engine_speed_rpm.value)
            self._ref_speed = lim.clamp_speed(sp) if sp is not None else None

    def _emit(self, cmd: Tsc1Command) -> Tsc1Command:
        self._sent_torque = cmd.torque_pct is not None
        self._sent_speed = cmd.speed_rpm is not None
        if self._sent_torque:
            self._ref_torque = cmd.torque_pct
        if self._sent_speed:
            self._ref_speed = cmd.speed_rpm
        self.frames_sent += 1
        return cmd

    def _start_release(self, t: float, reason: Reason, detail: str) -> Tsc1Command:
        self._transition(t, SupState.RELEASING, reason, detail)
        self._releases_left = self.config.release_frames
        self._clear_since = None
        return self._release_frame(t)

    def _release_frame(self, t: float) -> Tsc1Command:
        self._releases_left -= 1
        if self._releases_left <= 0:
            self._transition(t, SupState.DISENGAGED, Reason.RELEASED)
            self._ref_torque = self._ref_speed = None
            self._sent_torque = self._sent_speed = False
        self.frames_sent += 1
        return Tsc1Command.release()

    def _transition(self, t: float, to: SupState, reason: Reason, detail: str = "") -> None:
        ev = SupervisorEvent(t, self.state, to, reason, detail)
        self.state = to
        self.events.append(ev)
        if self.on_event is not None:
            self.on_event(ev)
