"""Supervisor and limits, in the style of opendbc's safety tests.

Every limit is swept at and beyond its boundary; a hypothesis test drives random input
streams (pedals, brakes, stale frames, foreign controllers, NaN plans and commands)
and checks that no emitted TSC1 ever violates a limit and that every disengage
condition ends the override (mode 00 frame, then silence) within 100 ms.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from gateway.control.limits import LimitConfig, Limits
from gateway.control.supervisor import (
    Reason,
    Supervisor,
    SupervisorConfig,
    SupervisorEvent,
    SupState,
)
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.plan.types import Plan, PlanCost
from gateway.state import Value, VehicleState

OWN = 0x27
DT = 0.01


def make_plan(t=0.0, v=22.0, v_target=22.0, nan=False) -> Plan:
    n = 60
    vv = np.full(n, np.nan if nan else v)
    return Plan(t, 0.0, v, 50.0 * np.arange(1, n + 1), vv, np.full(n, 40.0),
                np.full(n, 1150.0), np.full(n, 0.02), v_target, 0, PlanCost(1, 1, 0, 1, v),
                np.zeros(1, int), np.zeros(1), 1)


def fresh_state(t: float, **kw) -> VehicleState:
    s = VehicleState()
    vals = dict(brake=0, clutch=0, park=0, pedal=0.0, cruise=1, rpm=1150.0, torque=40.0,
                demand=40.0, v=22.0, ctrl=0x00)
    vals.update(kw)
    s.brake_switch = Value(vals["brake"], t)
    s.clutch_switch = Value(vals["clutch"], t)
    s.parking_brake = Value(vals["park"], t)
    s.cruise_active = Value(vals["cruise"], t)
    s.wheel_speed_mps = Value(vals["v"], t)
    s.accel_pedal_pct = Value(vals["pedal"], t)
    s.engine_speed_rpm = Value(vals["rpm"], t)
    s.actual_torque_pct = Value(vals["torque"], t)
    s.drivers_demand_torque_pct = Value(vals["demand"], t)
    s.controlling_sa = Value(vals["ctrl"], t)
    s.t = t
    return s


def cmd(torque=40.0, mode=OverrideMode.TORQUE_CONTROL, speed=None) -> Tsc1Command:
    return Tsc1Command(mode, speed_rpm=speed, torque_pct=torque)


def engaged(config: SupervisorConfig | None = None, limits: LimitConfig | None = None,
            t0: float = 0.0) -> tuple[Supervisor, float]:
    sup = Supervisor(config or SupervisorConfig(reengage_after_s=0.05, own_sa=OWN), limits)
    sup.on_plan(t0, make_plan(t0))
    t = t0
    while sup.state is not SupState.ENGAGED:
        sup.filter(t, fresh_state(t), cmd())
        t += DT
        assert t < t0 + 5
    return sup, t


def run_until(sup, t, n, state_fn, command):
    outs = []
    for _ in range(n):
        sup.on_plan(t, make_plan(t))
        outs.append(sup.filter(t, state_fn(t), command))
        t += DT
    return outs, t


# --- limits, swept ---------------------------------------------------------------------
@pytest.mark.parametrize("req", [-125.0, -0.001, 0.0, 0.001, 50.0, 99.999, 100.0, 100.001,
                                 125.0])
def test_torque_range_sweep(req):
    lim = LimitConfig()
    sup, t = engaged()
    outs, _ = run_until(sup, t, 200, fresh_state, cmd(req))
    last = outs[-1]
    assert last.mode is OverrideMode.TORQUE_CONTROL
    assert last.torque_pct == pytest.approx(min(lim.max_torque_pct, max(lim.min_torque_pct,
                                                                          req)))
    assert all(lim.min_torque_pct <= o.torque_pct <= lim.max_torque_pct for o in outs)


@pytest.mark.parametrize("k", [0.0, 0.5, 1.0, 1.001, 2.0, 50.0])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_torque_rate_sweep(k, sign):
    lim = LimitConfig()
    sup, t = engaged()
    outs, t = run_until(sup, t, 5, fresh_state, cmd(40.0))
    ref = outs[-1].torque_pct
    req = ref + sign * k * lim.max_torque_rate_pct_per_10ms
    (out,), _ = run_until(sup, t, 1, fresh_state, cmd(req))
    step = out.torque_pct - ref
    allowed = lim.max_torque_rate_pct_per_10ms
    assert abs(step) <= allowed + 1e-9
    assert step == pytest.approx(sign * min(k, 1.0) * allowed)


def test_rate_scales_with_real_time_between_slots():
    lims = Limits()
    ref = 40.0
    for dt in (0.0, 0.005, 0.01, 0.02, 0.1):
        out = lims.apply(cmd(100.0), ref, None, dt)
        assert out.torque_pct == pytest.approx(ref + 2.0 * dt / 0.01)
        assert lims.violations(out, ref, None, dt) == []
        bad = replace(out, torque_pct=out.torque_pct + 0.01)
        assert lims.violations(bad, ref, None, dt)


@pytest.mark.parametrize("req", [0.0, 599.9, 600.0, 1200.0, 1900.0, 1900.1, 8000.0])
@pytest.mark.parametrize("mode", [OverrideMode.SPEED_CONTROL, OverrideMode.SPEED_TORQUE_LIMIT])
def test_speed_range_and_rate_sweep(req, mode):
    lim = LimitConfig()
    sup, t = engaged()
    outs, _ = run_until(sup, t, 400, fresh_state, cmd(40.0, mode, req))
    speeds = [o.speed_rpm for o in outs]
    assert all(lim.min_speed_rpm <= s <= lim.max_speed_rpm for s in speeds)
    assert np.max(np.abs(np.diff(speeds))) <= lim.max_speed_rate_rpm_per_10ms + 1e-9
    assert speeds[-1] == pytest.approx(min(lim.max_speed_rpm, max(lim.min_speed_rpm, req)))
    if mode is OverrideMode.SPEED_CONTROL:
        assert outs[-1].torque_pct is None


def test_limit_config_validation():
    with pytest.raises(ValueError):
        LimitConfig(min_torque_pct=50.0, max_torque_pct=10.0)
    with pytest.raises(ValueError):
        LimitConfig(max_torque_rate_pct_per_10ms=0.0)
    with pytest.raises(ValueError):
        SupervisorConfig(release_frames=0)


# --- disengage conditions, each at and beyond its boundary ----------------------------
def disengage_check(sup: Supervisor, t: float, state: VehicleState, c: Tsc1Command | None,
                    expect: Reason | None):
    out = sup.filter(t, state, c)
    if expect is None:
        assert out is not None and out.mode is not OverrideMode.NO_OVERRIDE
        assert sup.state is SupState.ENGAGED
        return
    assert out == Tsc1Command.release()
    ev = [e for e in sup.events if e.to_state is SupState.RELEASING][-1]
    assert ev.reason is expect and ev.t == t
    # release_frames mode-00 frames in total, then silence
    n = 1
    for k in range(1, 10):
        o = sup.filter(t + k * DT, state, c)
        if o is None:
            break
        assert o.mode is OverrideMode.NO_OVERRIDE
        n += 1
    assert n == sup.config.release_frames and sup.state is SupState.DISENGAGED


CASES = [
    ("brake", dict(brake=1), Reason.BRAKE),
    ("brake n/a", dict(brake=None), Reason.BRAKE_UNKNOWN),
    ("brake error", dict(brake=2), Reason.BRAKE_UNKNOWN),
    ("clutch", dict(clutch=1), Reason.CLUTCH),
    ("clutch n/a ok", dict(clutch=None), None),
    ("parking brake", dict(park=1), Reason.PARKING_BRAKE),
    ("cruise off", dict(cruise=0), Reason.CRUISE_OFF),
    ("cruise n/a", dict(cruise=None), Reason.CRUISE_OFF),
    ("pedal at threshold", dict(pedal=5.0, demand=90.0), None),
    ("pedal above, demand within margin", dict(pedal=5.1, demand=45.0), None),
    ("pedal above, demand past plan", dict(pedal=5.1, demand=45.1), Reason.ACCEL_OVERRIDE),
    ("pedal hard", dict(pedal=30.1, demand=0.0), Reason.ACCEL_OVERRIDE),
    ("pedal at hard threshold", dict(pedal=30.0, demand=40.0), None),
    ("controller: ours", dict(ctrl=OWN), None),
    ("controller: engine", dict(ctrl=0x00), None),
    ("controller: none 0xFF", dict(ctrl=0xFF), None),
    ("controller: null 0xFE", dict(ctrl=0xFE), None),
    ("controller: foreign", dict(ctrl=0x11), Reason.FOREIGN_CONTROLLER),
    ("speed at window floor", dict(v=19.0), None),
    ("speed below window", dict(v=18.99), Reason.SPEED_WINDOW),
    ("speed at window top", dict(v=25.0), None),
    ("speed above window", dict(v=25.01), Reason.SPEED_WINDOW),
    ("engine speed n/a", dict(rpm=None), Reason.EEC1_STALE),
    ("wheel speed n/a", dict(v=None), Reason.CCVS1_STALE),
    ("wheel speed NaN", dict(v=math.nan), Reason.CCVS1_STALE),
    ("brake NaN", dict(brake=math.nan), Reason.BRAKE_UNKNOWN),
    ("controller NaN", dict(ctrl=math.nan), None),
    ("pedal NaN", dict(pedal=math.nan), None),
]


@pytest.mark.parametrize(("name", "kw", "reason"), CASES, ids=[c[0] for c in CASES])
def test_state_conditions(name, kw, reason):
    sup, t = engaged()
    sup.on_plan(t, make_plan(t))
    disengage_check(sup, t, fresh_state(t, **kw), cmd(40.0), reason)


@pytest.mark.parametrize(("age", "reason"), [(0.1, None), (0.1001, Reason.EEC1_STALE)])
def test_eec1_stale_boundary(age, reason):
    sup, t = engaged()
    s = fresh_state(t)
    s.engine_speed_rpm = Value(1150.0, t - age)
    disengage_check(sup, t, s, cmd(), reason)


@pytest.mark.parametrize(("sa", "age", "reason"), [
    (0x0B, 0.0, Reason.FOREIGN_CONTROLLER),  # the brake controller's address (tsc1.log)
    (0x0B, 0.1, Reason.FOREIGN_CONTROLLER),  # foreign_tsc1_s after its latest frame
    (0x0B, 0.1001, None),  # silent past foreign_tsc1_s: the engine dropped it
    (OWN, 0.0, None),  # ours
    (0x03, 0.0, None),  # the transmission: cooperative (shifts)
    (0x00, 0.0, Reason.FOREIGN_CONTROLLER),  # "from the engine" to itself: not ours
])
def test_foreign_tsc1_boundary(sa, age, reason):
    """A TSC1 override request to the engine from an address neither ours nor
    cooperative disengages within its frame, for foreign_tsc1_s after the latest one."""
    sup, t = engaged()
    s = fresh_state(t)
    s.tsc1_override_t[sa] = t - age
    disengage_check(sup, t, s, cmd(), reason)
    if reason is not None:
        assert sup.events[-2].detail == f"TSC1 from SA 0x{sa:02X}"


def test_foreign_tsc1_seen_while_eec1_names_the_shifting_transmission():
    """EEC1 SPN 1483 names the transmission while the AMT shifts (cooperative, no
    disengage): a foreign TSC1 in that time is still seen, from its first frame."""
    sup, t = engaged()
    s = fresh_state(t, ctrl=0x03)
    assert sup.conditions(t, s, cmd()) == []
    s.tsc1_override_t[0x2A] = t
    assert sup.conditions(t, s, cmd()) == [(Reason.FOREIGN_CONTROLLER, "TSC1 from SA 0x2A")]


def test_foreign_tsc1_after_our_address_moved():
    """After a lost address claim "us" is the address held now: the old one's TSC1
    (the peer's) is foreign, the new one's is ours."""
    sup, t = engaged()
    sup.own_sa = 0x80
    s = fresh_state(t, ctrl=0x80)
    s.tsc1_override_t[0x80] = t
    assert sup.conditions(t, s, cmd()) == []
    s.tsc1_override_t[OWN] = t
    assert sup.conditions(t, s, cmd()) == [(Reason.FOREIGN_CONTROLLER, "TSC1 from SA 0x27")]


def test_foreign_tsc1_config_check():
    with pytest.raises(ValueError, match="timeouts"):
        SupervisorConfig(foreign_tsc1_s=-0.01)


@pytest.mark.parametrize(("age", "reason"), [(0.25, None), (0.2501, Reason.CCVS1_STALE)])
def test_ccvs1_stale_boundary(age, reason):
    sup, t = engaged()
    s = fresh_state(t)
    s.wheel_speed_mps = Value(22.0, t - age)
    disengage_check(sup, t, s, cmd(), reason)


@pytest.mark.parametrize(("age", "reason"), [(5.0, None), (5.001, Reason.PLAN_TIMEOUT)])
def test_plan_timeout_boundary(age, reason):
    sup, t = engaged()
    sup.on_plan(t - age, make_plan(t - age))
    disengage_check(sup, t, fresh_state(t), cmd(), reason)


def test_plan_failure_nan_plan_and_bad_commands():
    for setup, c, reason in (
        (lambda s, t: s.on_plan_error(t, "predictor failed"), cmd(), Reason.PLAN_FAILED),
        (lambda s, t: s.on_plan(t, make_plan(t, nan=True)), cmd(), Reason.PLAN_NAN),
        (lambda s, t: None, cmd(math.nan), Reason.COMMAND_INVALID),
        (lambda s, t: None, cmd(40.0, OverrideMode.SPEED_CONTROL, math.inf),
         Reason.COMMAND_INVALID),
        (lambda s, t: None, None, Reason.COMMAND_INVALID),
        (lambda s, t: None, Tsc1Command.release(), Reason.CONTROLLER_RELEASE),
    ):
        sup, t = engaged()
        setup(sup, t)
        disengage_check(sup, t, fresh_state(t), c, reason)


def test_no_plan_never_engages():
    sup = Supervisor(SupervisorConfig(reengage_after_s=0.0))
    for k in range(100):
        assert sup.filter(k * DT, fresh_state(k * DT), cmd()) is None
    assert sup.last_reasons == (Reason.NO_PLAN,)


def test_reengage_only_after_clear_time_and_bumpless():
    cfg = SupervisorConfig(reengage_after_s=2.0, own_sa=OWN)
    sup = Supervisor(cfg)
    t = 0.0
    sup.on_plan(t, make_plan(t))
    outs = []
    while t < 5.0:
        sup.on_plan(t, make_plan(t))
        brake = 1 if 1.0 <= t < 1.02 else 0  # a 20 ms blip resets the clear timer
        outs.append((t, sup.filter(t, fresh_state(t, brake=brake, torque=10.0), cmd(80.0))))
        t = round(t + DT, 10)
    first = next(tt for tt, o in outs if o is not None)
    assert first == pytest.approx(1.02 + 2.0, abs=DT + 1e-9)
    o = dict(outs)[first]
    assert o.torque_pct == pytest.approx(10.0)  # starts from the engine's actual torque
    evs = sup.drain_events()
    assert [(e.from_state, e.to_state, e.reason) for e in evs] == [
        (SupState.DISENGAGED, SupState.ENGAGED, Reason.CONDITIONS_CLEAR)]
    assert evs[0].as_record()["reason"] == "conditions_clear" and not sup.events


def test_events_recorded_with_callback():
    got: list[SupervisorEvent] = []
    sup = Supervisor(SupervisorConfig(reengage_after_s=0.0, release_frames=3), on_event=got.append)
    sup.on_plan(0.0, make_plan())
    sup.filter(0.0, fresh_state(0.0), cmd())
    for k in range(1, 5):
        sup.filter(k * DT, fresh_state(k * DT, brake=1), cmd())
    assert [(e.from_state, e.to_state, e.reason) for e in got] == [
        (SupState.DISENGAGED, SupState.ENGAGED, Reason.CONDITIONS_CLEAR),
        (SupState.ENGAGED, SupState.RELEASING, Reason.BRAKE),
        (SupState.RELEASING, SupState.DISENGAGED, Reason.RELEASED)]
    assert got[2].t == pytest.approx(0.03)


def test_force_disengage():
    sup, t = engaged()
    assert sup.force_disengage(t, Reason.PLAN_FAILED, "shutdown") == Tsc1Command.release()
    assert sup.state is SupState.RELEASING


def test_config_from_gateway_config():
    gc = pytest.importorskip("gateway.service.config")
    cfg = SupervisorConfig.from_gateway(gc.GatewayConfig())
    assert cfg.own_sa == gc.GatewayConfig().identity.source_address
    assert LimitConfig.from_gateway(gc.GatewayConfig().limits).max_torque_pct == 100.0


# --- random input streams ------------------------------------------------------------
EVENTS = ("none",) * 150 + (
    "brake_toggle", "brake_na", "pedal_hard", "pedal_soft", "pedal_off", "cruise_toggle",
    "foreign_toggle", "eec1_burst", "ccvs1_burst", "plan_error", "plan_nan", "plan_good",
    "cmd_nan", "cmd_none", "cmd_release", "mode_speed", "mode_limit", "mode_torque",
    "speed_change", "eec1_late", "tsc1_on", "tsc1_end", "tsc1_silent",
)
SPEEDS = (22.0, 22.5, 21.0, 18.99, 19.0, 25.0, 25.01, 26.0)
STEP = st.tuples(st.sampled_from(EVENTS), st.floats(-150.0, 150.0),
                 st.integers(0, len(SPEEDS) - 1))


class _World:
    """What a random stream drives: the driver's pedals and switches, the ECUs' frames
    (with dropouts and late frames), foreign controllers, the planner's outcomes and the
    commands the controller hands the supervisor."""

    def __init__(self, sup: Supervisor) -> None:
        self.sup = sup
        self.last_eec1 = self.last_ccvs1 = -math.inf
        self.plan_ok, self.plan_t = True, 0.0
        self.brake: int | None = 0
        self.pedal, self.cruise, self.ctrl, self.v = 0.0, 1, OWN, 22.0
        self.mode, self.cmd_kind = OverrideMode.TORQUE_CONTROL, "ok"
        self.eec1_drop = self.ccvs1_drop = 0
        # a foreign TSC1 sender (SA 0x2A): "on" sends every step, "end" sent mode 00
        # (its entry gone), "silent" stopped without it (its entry ages)
        self.tsc1 = "off"

    def apply(self, ev: str, tq: float, vi: int, t: float) -> None:
        """One event of the stream at ``t``."""
        if ev == "brake_toggle":
            self.brake = 1 if self.brake != 1 else 0
        elif ev == "brake_na":
            self.brake = None
        elif ev in ("pedal_hard", "pedal_soft", "pedal_off"):
            self.pedal = {"pedal_hard": 50.0, "pedal_soft": 8.0, "pedal_off": 0.0}[ev]
        elif ev == "cruise_toggle":
            self.cruise = 1 - self.cruise
        elif ev == "foreign_toggle":
            self.ctrl = 0x11 if self.ctrl == OWN else OWN
        elif ev == "eec1_burst":
            self.eec1_drop = 5 + int(abs(tq)) % 20
        elif ev == "ccvs1_burst":
            self.ccvs1_drop = 5 + int(abs(tq)) % 40
        elif ev == "plan_error":
            self.sup.on_plan_error(t, "boom")
            self.plan_ok = False
        elif ev == "plan_nan":
            self.sup.on_plan(t, make_plan(t, nan=True))
            self.plan_ok = False
        elif ev == "plan_good":
            self.sup.on_plan(t, make_plan(t))
            self.plan_ok, self.plan_t = True, t
        elif ev in ("cmd_nan", "cmd_none", "cmd_release"):
            self.cmd_kind = ev
        elif ev.startswith("mode_"):
            self.cmd_kind = "ok"
            self.mode = {"mode_speed": OverrideMode.SPEED_CONTROL,
                         "mode_limit": OverrideMode.SPEED_TORQUE_LIMIT,
                         "mode_torque": OverrideMode.TORQUE_CONTROL}[ev]
        elif ev == "speed_change":
            self.v = SPEEDS[vi]
        elif ev in ("tsc1_on", "tsc1_end", "tsc1_silent"):
            self.tsc1 = ev[5:]

    def broadcast(self, vs: VehicleState, k: int, t: float, ev: str) -> None:
        """Step ``k``'s frames into ``vs``: EEC1 every step (unless dropped or late),
        CCVS1 every 10th (unless dropped), the pedal always."""
        if self.eec1_drop > 0:
            self.eec1_drop -= 1
        else:
            self.last_eec1 = t
            late = ev == "eec1_late"
            vs.engine_speed_rpm = Value(1150.0, t - 0.2 if late else t)
            vs.actual_torque_pct = Value(35.0, t)
            vs.drivers_demand_torque_pct = Value(60.0 if self.pedal else 30.0, t)
            vs.controlling_sa = Value(self.ctrl, t)
            if late:
                self.last_eec1 = t - 0.2
        if k % 10 == 0:
            if self.ccvs1_drop > 0:
                self.ccvs1_drop -= 10
            else:
                self.last_ccvs1 = t
                vs.wheel_speed_mps = Value(self.v, t)
                vs.brake_switch = Value(self.brake, t)
                vs.clutch_switch = Value(0, t)
                vs.cruise_active = Value(self.cruise, t)
        vs.accel_pedal_pct = Value(self.pedal, t)
        if self.tsc1 == "on":
            vs.tsc1_override_t[0x2A] = t
        elif self.tsc1 == "end":
            vs.tsc1_override_t.pop(0x2A, None)

    def command(self, tq: float) -> Tsc1Command | None:
        """The controller's command of this step (NaN, none, release or in the mode)."""
        torque = math.nan if self.cmd_kind == "cmd_nan" else tq
        if self.cmd_kind == "cmd_none":
            return None
        if self.cmd_kind == "cmd_release":
            return Tsc1Command.release()
        mode = self.mode
        return Tsc1Command(
            mode, speed_rpm=None if mode is OverrideMode.TORQUE_CONTROL else 1100 + 5 * tq,
            torque_pct=None if mode is OverrideMode.SPEED_CONTROL else torque)


def _disengage_condition(w: _World, vs: VehicleState, command: Tsc1Command | None, t: float,
                         cfg: SupervisorConfig) -> bool:
    """An independent oracle of the disengage conditions."""
    vv = vs.wheel_speed_mps.value
    ours = command.torque_pct if command is not None else None
    dd = vs.drivers_demand_torque_pct.value
    pedal = w.pedal
    return (
        vs.brake_switch.value != 0
        or vs.cruise_active.value != 1
        or (pedal > 5.0 and (pedal > 30.0 or ours is None or dd is None
                             or not math.isfinite(ours) or dd > ours + 5.0))
        or t - w.last_eec1 > cfg.eec1_stale_s
        or t - w.last_ccvs1 > cfg.ccvs1_stale_s
        or vs.controlling_sa.value not in (OWN, 0x00, 0xFE, 0xFF, None)
        or t - vs.tsc1_override_t.get(0x2A, -math.inf) <= cfg.foreign_tsc1_s
        or not w.plan_ok or t - w.plan_t > cfg.plan_timeout_s
        or command is None or command.mode is OverrideMode.NO_OVERRIDE
        or not w.sup._cmd_finite(command)
        or vv is None or not (19.0 <= vv <= 25.0)
    )


class _Properties:
    """The three properties, checked on every frame the supervisor lets out:
    1. no emitted TSC1 ever violates a limit; 2. every disengage condition ends the
    override within 100 ms; 3. control never just goes silent (mode 00 frames first,
    at most ``release_frames`` of them)."""

    def __init__(self, limits: Limits, release_frames: int) -> None:
        self.limits = limits
        self.release_frames = release_frames
        self.ref_t = self.ref_s = self.prev_ctrl_t = None
        self.last_fields: tuple = (None, None)
        self.prev_out: Tsc1Command | None = None
        self.cond_since: float | None = None
        self.released_in_row = self.n_ctrl = 0

    def check(self, k: int, t: float, vs: VehicleState, out: Tsc1Command | None,
              engaged_before: bool, cond: bool, sup: Supervisor) -> None:
        self.cond_since = (self.cond_since if self.cond_since is not None else t) if cond else None
        if out is not None and out.mode is not OverrideMode.NO_OVERRIDE:
            self._check_control(k, t, vs, out, engaged_before, sup)
        else:
            self._check_release(k, out)
        self.prev_out = out

    def _check_control(self, k: int, t: float, vs: VehicleState, out: Tsc1Command,
                       engaged_before: bool, sup: Supervisor) -> None:
        self.n_ctrl += 1
        # 1. rates apply between frames carrying the value; a value that (re)appears
        # (engage, mode change) ramps from the engine's actual value
        had = (None, None) if not engaged_before else self.last_fields
        if had[0] is None:
            self.ref_t = self.limits.clamp_torque(vs.actual_torque_pct.value)
        if had[1] is None:
            self.ref_s = self.limits.clamp_speed(vs.engine_speed_rpm.value)
        dt = 0.0 if not engaged_before else t - self.prev_ctrl_t
        assert self.limits.violations(out, self.ref_t, self.ref_s, dt) == [], (k, out)
        if out.torque_pct is not None:
            self.ref_t = out.torque_pct
        if out.speed_rpm is not None:
            self.ref_s = out.speed_rpm
        self.prev_ctrl_t = t
        self.last_fields = (out.torque_pct, out.speed_rpm)
        # 2.
        assert self.cond_since is None or t - self.cond_since < 0.1, (k, sup.last_reasons)
        self.released_in_row = 0

    def _check_release(self, k: int, out: Tsc1Command | None) -> None:
        # 3.
        if self.prev_out is not None and self.prev_out.mode is not OverrideMode.NO_OVERRIDE:
            assert out == Tsc1Command.release(), k
        if out is not None:
            self.released_in_row += 1
            assert self.released_in_row <= self.release_frames
        else:
            self.released_in_row = 0


@settings(max_examples=200, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(STEP, min_size=30, max_size=400), st.integers(1, 3))
def test_random_streams_never_violate_limits_and_always_release(steps, release_frames):
    cfg = SupervisorConfig(reengage_after_s=0.05, own_sa=OWN, release_frames=release_frames)
    lim = LimitConfig()
    sup = Supervisor(cfg, lim)
    vs = VehicleState()
    sup.on_plan(0.0, make_plan(0.0))
    world = _World(sup)
    props = _Properties(Limits(lim), release_frames)
    for k, (ev, tq, vi) in enumerate(steps):
        t = k * DT
        world.apply(ev, tq, vi, t)
        world.broadcast(vs, k, t, ev)
        command = world.command(tq)
        engaged_before = sup.state is SupState.ENGAGED
        out = sup.filter(t, vs, command)
        cond = _disengage_condition(world, vs, command, t, cfg)
        props.check(k, t, vs, out, engaged_before, cond, sup)
    event("engaged" if props.n_ctrl else "never engaged")


KINDS = ("brake", "brake_na", "clutch", "park", "pedal", "cruise_off", "cruise_na",
         "eec1_lost", "ccvs1_lost", "foreign", "plan_error", "plan_nan", "cmd_nan",
         "cmd_none", "slow", "fast", "rpm_na")


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=15, deadline=None, derandomize=True)
@given(st.integers(20, 150), st.integers(1, 120), st.floats(0.0, 45.0), st.integers(1, 3))
@example(onset_k=50, dur_k=100, torque=10.0, nrel=2)
@example(onset_k=40, dur_k=9, torque=40.0, nrel=1)
def test_each_condition_ends_override_within_100ms(kind, onset_k, dur_k, torque, nrel):
    """Engaged and clean, then one condition from onset for a while, then clean again."""
    cfg = SupervisorConfig(reengage_after_s=0.3, own_sa=OWN, release_frames=nrel)
    sup = Supervisor(cfg)
    VehicleState()
    t_on, t_off = onset_k * DT, (onset_k + dur_k) * DT
    first_release = last_ctrl_in = None
    sup.on_plan(0.0, make_plan(0.0))
    plan_bad = kind in ("plan_error", "plan_nan")
    for k in range(onset_k + dur_k + 80):
        t = k * DT
        on = t_on <= t < t_off
        kw = {}
        if on:
            kw = {"brake": dict(brake=1), "brake_na": dict(brake=None),
                  "clutch": dict(clutch=1), "park": dict(park=1),
                  "pedal": dict(pedal=40.0), "cruise_off": dict(cruise=0),
                  "cruise_na": dict(cruise=None), "foreign": dict(ctrl=0x17),
                  "slow": dict(v=17.0), "fast": dict(v=27.0),
                  "rpm_na": dict(rpm=None)}.get(kind, {})
        s_now = fresh_state(t, **kw)
        if on and kind == "eec1_lost":
            s_now.engine_speed_rpm = Value(1150.0, t_on)
            s_now.actual_torque_pct = Value(40.0, t_on)
        if on and kind == "ccvs1_lost":
            s_now.wheel_speed_mps = Value(22.0, t_on)
            s_now.brake_switch = Value(0, t_on)
        if plan_bad and on and k == onset_k:
            if kind == "plan_error":
                sup.on_plan_error(t, "predictor failed")
            else:
                sup.on_plan(t, make_plan(t, nan=True))
        elif not (plan_bad and on):
            sup.on_plan(t, make_plan(t))
        c = cmd(torque)
        if on and kind == "cmd_nan":
            c = cmd(math.nan)
        if on and kind == "cmd_none":
            c = None
        was = sup.state
        out = sup.filter(t, s_now, c)
        is_ctrl = out is not None and out.mode is not OverrideMode.NO_OVERRIDE
        # the stale kinds become a condition only once the age passes the timeout
        timeout = {"eec1_lost": cfg.eec1_stale_s, "ccvs1_lost": cfg.ccvs1_stale_s
                   }.get(kind)
        t_cond = t_on + (timeout or 0.0)
        active = on and (timeout is None or t - t_on > timeout)
        if active and first_release is None and out == Tsc1Command.release():
            first_release = t
        if active:
            assert not is_ctrl or t - t_cond <= 0.1
            if is_ctrl:
                last_ctrl_in = t
        if (not on and t >= t_off and is_ctrl and was is not SupState.ENGAGED
                and first_release is not None):
            assert t - t_off >= cfg.reengage_after_s - 1e-9  # re-engage only after clear time
    engaged_at_onset = onset_k * DT > cfg.reengage_after_s + DT
    if engaged_at_onset and t_off - t_on > {"eec1_lost": 0.12, "ccvs1_lost": 0.27}.get(kind,
                                                                                         0.0):
        assert first_release is not None, kind
        assert first_release - t_cond <= 0.1
    assert last_ctrl_in is None or last_ctrl_in - t_cond <= 0.1


def test_mode_change_ramps_new_value_from_actual():
    sup, t = engaged()
    run_until(sup, t, 20, fresh_state, cmd(40.0))  # torque only
    (out,), _ = run_until(sup, t + 0.2, 1, lambda tt: fresh_state(tt, rpm=1300.0),
                          cmd(40.0, OverrideMode.SPEED_TORQUE_LIMIT, 1900.0))
    assert out.speed_rpm == pytest.approx(1300.0 + 20.0)  # from the actual engine speed
    assert out.torque_pct == pytest.approx(40.0)  # torque continues from the last frame


# --- the brake-system signals (issue 20): each new reason at and beyond its boundary ----
def brake_state(t: float, age: float = 0.0, **kw) -> VehicleState:
    """``fresh_state`` plus EBC1 / ERC1 / DM1 / ETC1 values, ``age`` seconds old."""
    s = fresh_state(t)
    fields = dict(ebs="ebs_brake_switch", pedal_b="brake_pedal_pct", abs_="abs_active",
                  eng_brake="engine_retarder_selection_pct", ret="retarder_torque_pct",
                  ret_sel="retarder_selection_pct", red="red_stop_lamp",
                  amber="amber_warning_lamp", shift="shift_in_process")
    for k, v in kw.items():
        setattr(s, fields[k], Value(v, t - age, 0x0B))
    return s


BRAKE_CASES = [
    ("EBC1 brake switch pressed", dict(ebs=1), Reason.BRAKE),
    ("EBC1 brake switch released", dict(ebs=0), None),
    ("EBC1 brake switch error", dict(ebs=2), None),
    ("EBC1 pedal at threshold", dict(pedal_b=2.0), None),
    ("EBC1 pedal above threshold", dict(pedal_b=2.4), Reason.BRAKE),
    ("EBC1 pedal n/a", dict(pedal_b=None), None),
    ("ABS active", dict(abs_=1), Reason.ABS_ACTIVE),
    ("ABS passive", dict(abs_=0), None),
    ("ABS error", dict(abs_=2), None),
    ("ABS NaN", dict(abs_=math.nan), None),
    ("retarder torque 0", dict(ret=0.0), None),
    ("retarder torque below threshold", dict(ret=-0.99), None),
    ("retarder torque at threshold", dict(ret=-1.0), Reason.RETARDER_ACTIVE),
    ("retarder torque positive", dict(ret=1.0), Reason.RETARDER_ACTIVE),
    ("retarder torque full", dict(ret=-125.0), Reason.RETARDER_ACTIVE),
    ("retarder selection 0", dict(ret_sel=0.0), None),
    ("retarder selection above 0", dict(ret_sel=0.4), Reason.RETARDER_ACTIVE),
    ("engine brake selected", dict(eng_brake=0.4), Reason.RETARDER_ACTIVE),
    ("engine brake off", dict(eng_brake=0.0), None),
    ("red stop lamp on", dict(red=1), Reason.RED_STOP_LAMP),
    ("red stop lamp off", dict(red=0), None),
    ("red stop lamp n/a", dict(red=None), None),
    ("amber lamp only", dict(amber=1), None),
    ("shifting is a hold, no release", dict(shift=1), None),
]


@pytest.mark.parametrize(("name", "kw", "reason"), BRAKE_CASES, ids=[c[0] for c in BRAKE_CASES])
def test_brake_system_conditions(name, kw, reason):
    sup, t = engaged()
    sup.on_plan(t, make_plan(t))
    disengage_check(sup, t, brake_state(t, **kw), cmd(40.0), reason)


@pytest.mark.parametrize(("kw", "reason"), [
    (dict(ebs=1), Reason.BRAKE), (dict(abs_=1), Reason.ABS_ACTIVE),
    (dict(ret=-20.0), Reason.RETARDER_ACTIVE), (dict(eng_brake=50.0), Reason.RETARDER_ACTIVE)])
@pytest.mark.parametrize(("age", "counts"), [(0.0, True), (0.3, True), (0.3001, False)])
def test_brake_system_values_count_while_fresh(kw, reason, age, counts):
    """EBC1/ERC1 (100 ms) count for 0.3 s: a truck without them is not disengaged by a
    value from long ago; the red stop lamp (DM1, 1 s) counts at any age."""
    sup, t = engaged()
    disengage_check(sup, t, brake_state(t, age=age, **kw), cmd(40.0), reason if counts else None)


@pytest.mark.parametrize("age", [0.0, 10.0])
def test_red_stop_lamp_counts_at_any_age(age):
    sup, t = engaged()
    disengage_check(sup, t, brake_state(t, age=age, red=1), cmd(40.0), Reason.RED_STOP_LAMP)


def test_brake_from_either_source_and_ccvs1_first():
    sup, t = engaged()
    s = brake_state(t, ebs=1)
    s.brake_switch = Value(1, t)
    disengage_check(sup, t, s, cmd(40.0), Reason.BRAKE)
    ev = [e for e in sup.events if e.to_state is SupState.RELEASING][-1]
    assert ev.detail == ""  # CCVS1's brake switch named first (no EBC1 detail)


@pytest.mark.parametrize("req", [0.0, 30.0, 40.0, 40.001, 60.0, 100.0])
@pytest.mark.parametrize("actual", [10.0, 40.0, 80.0])
def test_shift_in_progress_holds_torque(req, actual):
    """While ETC1 says a shift is in progress no request exceeds the engine's actual
    torque (the transmission's limit) nor our last request; afterwards the rate limit
    ramps from there."""
    lim = LimitConfig()
    sup, t = engaged()
    outs, t = run_until(sup, t, 50, lambda tt: fresh_state(tt, torque=actual), cmd(40.0))
    last = outs[-1].torque_pct
    for _ in range(30):
        s = brake_state(t, shift=1)
        s.actual_torque_pct = Value(actual, t)
        out = sup.filter(t, s, cmd(req))
        assert out is not None and out.mode is OverrideMode.TORQUE_CONTROL
        assert out.torque_pct <= last + 1e-9  # never pushes while the gearbox shifts
        assert abs(out.torque_pct - last) <= lim.max_torque_rate_pct_per_10ms + 1e-9
        last = out.torque_pct
        t += DT
    assert sup.state is SupState.ENGAGED
    assert last == pytest.approx(min(req, actual, 40.0))  # settled at the cap (or below)
    assert (sup.holds > 0) == (req > min(actual, 40.0))
    stale = brake_state(t, age=0.1001, shift=1)  # ETC1 (10 ms) older than 100 ms: no hold
    before = sup.holds
    sup.filter(t, stale, cmd(req))
    assert sup.holds == before


@pytest.mark.parametrize("reason", [Reason.BUS_FLOOD, Reason.NO_ADDRESS])
def test_extra_conditions_release_and_delay_reengage(reason):
    sup, t = engaged()
    out = sup.filter(t, fresh_state(t), cmd(), ((reason, "test"),))
    assert out == Tsc1Command.release()
    ev = [e for e in sup.events if e.to_state is SupState.RELEASING][-1]
    assert ev.reason is reason
    t += DT
    for _ in range(20):  # the condition persists: silence, and the clear timer never runs
        sup.on_plan(t, make_plan(t))
        o = sup.filter(t, fresh_state(t), cmd(), ((reason, "test"),))
        assert o is None or o.mode is OverrideMode.NO_OVERRIDE
        t += DT
    t_clear = t
    while sup.state is not SupState.ENGAGED:
        sup.on_plan(t, make_plan(t))
        sup.filter(t, fresh_state(t), cmd())
        t += DT
    assert t - DT - t_clear >= sup.config.reengage_after_s - 1e-9


def test_own_address_is_the_one_held_now():
    """Item 1: after a move to 0x80, EEC1 naming 0x80 is us; naming 0x27 is someone else."""
    sup, t = engaged()
    sup.own_sa = 0x80
    disengage_check(sup, t, fresh_state(t, ctrl=0x80), cmd(40.0), None)
    disengage_check(sup, t + DT, fresh_state(t + DT, ctrl=OWN), cmd(40.0),
                    Reason.FOREIGN_CONTROLLER)


@pytest.mark.parametrize("age", [0.0, 0.005, 0.05, 0.099, 0.1, 0.101, 0.5])
def test_a_brake_press_is_held_for_brake_hold_s_whatever_came_after(age):
    """The state says released (a later frame), but a frame said pressed ``age`` ago:
    within ``brake_hold_s`` that is a brake, after it not."""
    hold = SupervisorConfig().brake_hold_s
    t = 10.0
    s = fresh_state(t, brake=0)
    s.brake_pressed_t = t - age
    reasons = [r for r, _ in Supervisor(SupervisorConfig(own_sa=OWN)).conditions(t, s, cmd())]
    assert (Reason.BRAKE in reasons) is (age <= hold)
