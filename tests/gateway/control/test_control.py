"""Controller: follows the plan's speed, feed-forward + PI, coasting, limit mode, smoothness."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.control.controller import Controller, ControllerConfig, ControlStrategy
from gateway.j1939.tsc1_types import OverrideMode
from gateway.plan.types import Plan, PlanCost
from gateway.state import Value, VehicleState

N = 60


def plan(v=22.0, T=35.0, s0=0.0, t=0.0, v_start=None) -> Plan:
    vv = np.full(N, v) if np.isscalar(v) else np.asarray(v, float)
    TT = np.full(N, T) if np.isscalar(T) else np.asarray(T, float)
    return Plan(t, s0, float(vv[0] if v_start is None else v_start),
                s0 + 50.0 * np.arange(1, N + 1), vv, TT, np.full(N, 1150.0),
                np.full(N, 0.02), 22.0, 0, PlanCost(0, 0, 0, 0, 22), np.zeros(1, int),
                np.zeros(1), 1)


def state(t, v, torque=30.0, rpm=1150.0, demand=None) -> VehicleState:
    s = VehicleState()
    s.wheel_speed_mps = Value(v, t)
    s.actual_torque_pct = Value(torque, t)
    s.engine_speed_rpm = Value(rpm, t)
    s.drivers_demand_torque_pct = Value(demand, t)
    return s


class Truck:
    """Point mass in top gear: T% -> wheel force; 0 % = engine drag."""

    def __init__(self, v=20.0, m=30000.0, grade=0.0):
        self.v, self.m, self.grade, self.s = v, m, grade, 0.0

    def step(self, torque_pct, dt):
        t_nm = (torque_pct if torque_pct > 0 else -6.0) / 100 * 2500
        f = t_nm * 2.59 * 0.95 / 0.488
        res = self.m * 9.81 * (0.006 + self.grade) + 0.5 * 1.188 * 6.0 * self.v ** 2
        self.v += (f - res) / self.m * dt
        self.s += self.v * dt


def test_follows_plan_speed_in_closed_loop():
    truck = Truck(v=20.0)
    ctl = Controller()
    p = plan(v=22.0, T=30.0)
    t = 0.0
    for _ in range(6000):  # 60 s
        cmd = ctl.step(t, state(t, truck.v), p, s=truck.s)
        assert cmd.mode is OverrideMode.TORQUE_CONTROL and 0.0 <= cmd.torque_pct <= 100.0
        truck.step(cmd.torque_pct, 0.01)
        t += 0.01
    assert truck.v == pytest.approx(22.0, abs=0.15)


def test_coasts_on_engine_drag_where_plan_torque_is_zero():
    ctl = Controller()
    p = plan(v=22.0, T=-5.0)
    cmds = [ctl.step(k * 0.01, state(k * 0.01, 22.2, torque=0.0), p, s=0.0) for k in range(50)]
    assert ctl.coasting
    assert all(c.torque_pct == 0.0 for c in cmds)
    # far below the reference: not coasting any more, torque comes back (rate limited)
    cmds = [ctl.step(0.5 + k * 0.01, state(0.5 + k * 0.01, 20.0), p, s=0.0) for k in range(100)]
    assert not ctl.coasting and cmds[-1].torque_pct > 10.0


def test_smooth_at_plan_changes():
    cfg = ControllerConfig()
    ctl = Controller(cfg)
    a, b = plan(T=20.0), plan(T=90.0, t=1.0)
    prev = None
    out = []
    for k in range(400):
        t = k * 0.01
        cmd = ctl.step(t, state(t, 22.0), a if t < 1.0 else b, s=100.0)
        if prev is not None:
            assert abs(cmd.torque_pct - prev) <= cfg.torque_rate_pct_per_s * 0.01 + 1e-9
        prev = cmd.torque_pct
        out.append(ctl.torque_ff)
    # feed-forward blended over blend_s, not switched
    k1 = 100 + int(cfg.blend_s / 2 / 0.01)
    assert out[99] == pytest.approx(20.0) and 40.0 < out[k1] < 70.0
    assert out[-1] == pytest.approx(90.0)


def test_bumpless_start_and_release_without_plan():
    ctl = Controller()
    c0 = ctl.step(0.0, state(0.0, 22.0, torque=12.0), plan(T=60.0), s=0.0)
    assert c0.torque_pct == pytest.approx(12.0)
    assert ctl.step(0.01, state(0.01, 22.0), None).mode is OverrideMode.NO_OVERRIDE
    assert ctl.step(0.02, state(0.02, None), plan()).mode is OverrideMode.NO_OVERRIDE


def test_dead_reckoning_and_feed_forward_by_distance():
    T = np.arange(N, dtype=float)  # torque = segment index
    p = plan(T=T, s0=1000.0, t=10.0)
    ctl = Controller(ControllerConfig(kp_pct_per_mps=0.0, ki_pct_per_m=0.0,
                                      torque_rate_pct_per_s=1e6))
    ctl.step(12.0, state(12.0, 20.0), p)  # 2 s after planning at 20 m/s -> 1040 m
    assert ctl.position() == pytest.approx(1040.0)
    assert ctl.torque_ff == 0.0  # in the first segment (1000, 1050]
    for k in range(1, 101):  # one more second
        ctl.step(12.0 + k * 0.01, state(12.0 + k * 0.01, 20.0), p)
    assert ctl.position() == pytest.approx(1060.0)
    assert ctl.torque_ff == 1.0
    ctl.step(14.0, state(14.0, 20.0), p, s=2010.0)  # accurate distance overrides
    assert ctl.torque_ff == 20.0


def test_reference_speed_reads_plan_ahead():
    v = np.linspace(22.0, 19.0, N)
    p = plan(v=v, v_start=22.0)
    ctl = Controller(ControllerConfig(preview_s=0.0))
    ctl.step(0.0, state(0.0, 22.0), p, s=1500.0)
    assert ctl.v_ref == pytest.approx(np.interp(1500.0, p.s, v))


def test_limit_and_auto_strategies():
    p = plan(T=40.0)
    lim = Controller(ControllerConfig(strategy=ControlStrategy.LIMIT))
    c = lim.step(0.0, state(0.0, 22.0, torque=40.0, rpm=1100.0), p, s=0.0)
    assert c.mode is OverrideMode.SPEED_TORQUE_LIMIT
    assert c.speed_rpm == pytest.approx(1100.0 * (lim.v_ref + 1.0) / 22.0)
    auto = Controller(ControllerConfig(strategy=ControlStrategy.AUTO))
    c = auto.step(0.0, state(0.0, 22.0, torque=40.0, demand=80.0), p, s=0.0)
    assert c.mode is OverrideMode.SPEED_TORQUE_LIMIT  # cruise asks for more: a limit suffices
    auto.reset()
    c = auto.step(0.0, state(0.0, 22.0, torque=40.0, demand=10.0), p, s=0.0)
    assert c.mode is OverrideMode.TORQUE_CONTROL


def test_no_windup_while_not_engaged():
    ctl = Controller()
    p = plan(v=22.0, T=30.0)
    for k in range(500):  # 5 s far below the reference, requests not passed on
        c = ctl.step(k * 0.01, state(k * 0.01, 18.0, torque=5.0), p, s=0.0, engaged=False)
    assert c.torque_pct == pytest.approx(5.0 + 1.5)  # one rate step from the actual torque
    c = ctl.step(5.0, state(5.0, 18.0, torque=5.0), p, s=0.0)
    assert c.torque_pct == pytest.approx(6.5 + 150.0 * 0.01)  # ramps on from there
    wound = Controller()
    for k in range(500):
        wound.step(k * 0.01, state(k * 0.01, 18.0, torque=5.0), p, s=0.0)
    assert wound._integral > ctl._integral  # without the flag the integrator winds up


def _climb_at_ceiling(ff: float, overspeed: float | None, set_speed: float | None
                      ) -> tuple[float, float, Controller]:
    """A 1 % climb at 40 t, a plan at the ceiling (target 22 + 1.3 m/s) whose feed-forward
    is ``ff`` (about 65 % holds it): (highest speed, final speed, controller)."""
    truck = Truck(v=21.0, m=40000.0, grade=0.01)
    ctl = Controller(ControllerConfig(overspeed_mps=overspeed))
    p = plan(v=23.3, T=ff)
    t, v_max = 0.0, 0.0
    for _ in range(12000):  # 120 s
        st = state(t, truck.v)
        st.cruise_set_speed_mps = Value(set_speed, t)
        cmd = ctl.step(t, st, p, s=truck.s)
        truck.step(cmd.torque_pct, 0.01)
        t += 0.01
        v_max = max(v_max, truck.v)
    return v_max, truck.v, ctl


@pytest.mark.parametrize("ff", [45.0, 60.0])
@pytest.mark.parametrize("set_speed", [22.0, None])  # None: no SPN 86, the plan's target
def test_overspeed_guard_keeps_the_truck_below_its_retarder_threshold(ff, set_speed):
    threshold = 22.0 + 5.0 / 3.6  # the truck's downhill control brakes above this
    v_max_free, _, _ = _climb_at_ceiling(ff, None, set_speed)
    assert v_max_free > threshold  # without the guard the PI overshoot runs into it
    v_max, v_end, ctl = _climb_at_ceiling(ff, 5.0 / 3.6, set_speed)
    assert v_max < threshold - 0.02
    assert v_end == pytest.approx(23.3, abs=0.1)  # and the plan is still followed
    assert ctl.guard_cut_pct > 0.0


def test_overspeed_guard_leaves_plans_below_it_alone():
    guard_start = 22.0 + 5.0 / 3.6 - ControllerConfig().guard_margin_mps
    runs, top = [], []
    for overspeed in (None, 5.0 / 3.6):
        truck = Truck(v=22.9)
        ctl = Controller(ControllerConfig(overspeed_mps=overspeed))
        p = plan(v=23.1, T=30.0)  # 0.14 m/s below where the guard starts
        out, v_max = [], 0.0
        for k in range(6000):
            t = k * 0.01
            st = state(t, truck.v)
            st.cruise_set_speed_mps = Value(22.0, t)
            out.append(ctl.step(t, st, p, s=truck.s).torque_pct)
            truck.step(out[-1], 0.01)
            v_max = max(v_max, truck.v)
        runs.append(out)
        top.append(v_max)
    assert guard_start - 0.1 < top[0] < guard_start  # close to it, never above
    assert runs[0] == runs[1]


def test_overspeed_guard_config_is_checked():
    for bad in ({"overspeed_mps": -0.1}, {"overspeed_mps": float("nan")},
                {"guard_margin_mps": -1.0}, {"guard_pct_per_mps": -5.0}):
        with pytest.raises(ValueError, match="overspeed guard"):
            ControllerConfig(**bad)
    ControllerConfig(overspeed_mps=0.0)  # the guard from the set speed on
    ControllerConfig(overspeed_mps=None, guard_pct_per_mps=-5.0)  # no guard: not checked
