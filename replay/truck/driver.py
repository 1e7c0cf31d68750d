"""Driver models: a VECTO-style cycle follower and a human highway driver.

:class:`CycleDriver` follows a distance-based target-speed cycle (``.vdri``): it
accelerates with the cruise PI, looks ahead for lower target speeds and stops, coasts
(fuel cut) when coasting reaches the lower speed in time (VECTO's look-ahead coasting),
brakes at a planned deceleration otherwise, and waits out the stop times.

:class:`Driver` is a human on the highway for fleet history: a chosen set speed with a
slow random drift, stretches on the pedal instead of cruise (noisier, with a different
gain), coasting before descents and at random, traffic slow-downs, the road's speed
limit, and brake / clutch pedal events on request. Everything random comes from one
seed, so the same seed gives the same trip.
"""

from __future__ import annotations

import bisect
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from replay.truck.cruise import KMH, Controller, CruiseController, DriverCommand
from replay.truck.params import G, TruckParams
from replay.truck.plant import PlantState
from replay.truck.vecto import DrivingCycle


def _coast_decel(params: TruckParams, state: PlantState) -> float:
    """Deceleration [m/s^2] when coasting in the present gear with fuel cut (estimate)."""
    m = params.gross_mass_kg
    k_air = 0.5 * params.air_density * params.cda_m2
    v, slope = state.v, state.slope_rad
    ratio = state.gear_ratio * params.gearbox.axle_ratio if state.clutch_engaged else 0.0
    drag_nm = -params.engine.drag(max(state.engine_rpm, params.engine.idle_rpm))
    f = (
        m * G * (params.c_rr * math.cos(slope) + math.sin(slope))
        + k_air * v * v
        + drag_nm * ratio / params.wheel_radius_m
    )
    return f / m


class _Mode(IntEnum):
    CRUISE = 0
    COAST = 1
    BRAKE = 2


class CycleDriver(Controller):
    """Follow a VECTO driving cycle: target speeds per distance and stops."""

    def __init__(
        self,
        params: TruckParams,
        cycle: DrivingCycle,
        *,
        brake_decel: float = 0.5,
        overspeed_kmh: float = 5.0,
    ) -> None:
        self.params = params
        s = np.asarray(cycle.s, dtype=np.float64) - float(cycle.s[0])
        v = np.asarray(cycle.v_kmh, dtype=np.float64) * KMH
        change = np.concatenate([[0], np.flatnonzero(np.diff(v)) + 1])
        self.seg_s = [float(x) for x in s[change]]
        self.seg_v = [float(x) for x in v[change]]
        stops = np.flatnonzero(cycle.stop_s > 0)
        self.stop_s = [float(s[i]) for i in stops]
        self.stop_t = [float(cycle.stop_s[i]) for i in stops]
        self.brake_decel = brake_decel
        self.cc = CruiseController(
            self.seg_v[0] if self.seg_v[0] > 0 else 1.0,
            mass_kg=params.gross_mass_kg,
            retarder_overspeed_mps=overspeed_kmh * KMH,
            brake_overspeed_mps=(overspeed_kmh + 3.0) * KMH,
        )
        self._next_stop = 0
        self._wait_until: float | None = None
        self._mode = _Mode.CRUISE

    def _target(self, s: float) -> tuple[int, float]:
        i = bisect.bisect_right(self.seg_s, s) - 1
        i = max(i, 0)
        if self.seg_v[i] <= 0.0 and i + 1 < len(self.seg_v):  # a stop row: go on afterwards
            return i, self.seg_v[i + 1]
        return i, self.seg_v[i]

    def command(self, state: PlantState, dt: float) -> DriverCommand:
        s, v, t = state.s, state.v, state.t
        i, v_t = self._target(s)
        # --- stops ------------------------------------------------------------------
        if self._wait_until is not None:
            if t < self._wait_until:
                return DriverCommand(brake=1.0, set_speed_mps=0.0)
            self._wait_until = None
            self._next_stop += 1
            self.cc.reset(0.0)
        stop_s = self.stop_s[self._next_stop] if self._next_stop < len(self.stop_s) else None
        if stop_s is not None and stop_s - s < 8.0 and v < 0.3:
            self._wait_until = t + self.stop_t[self._next_stop]
            return DriverCommand(brake=1.0, set_speed_mps=0.0)
        if stop_s is not None and -8.0 < stop_s - s < 30.0 and v < 4.0:
            # the last metres: brake along sqrt(2 a d) down to the stop line
            d = stop_s - s
            v_ref = math.sqrt(2.0 * self.brake_decel * max(d - 0.5, 0.0))
            if v > v_ref or d < 0.5:
                return DriverCommand(brake=min(1.0, 0.05 + (v - v_ref)), set_speed_mps=0.0)
        if stop_s is not None and s > stop_s + 8.0:  # passed (should not happen)
            self._next_stop += 1
        # --- look ahead for lower speeds ---------------------------------------------
        horizon = v * v / (2.0 * 0.05) + 20.0
        a_need = 0.0
        j = i + 1
        while j < len(self.seg_s) and self.seg_s[j] - s < horizon:
            vj = self.seg_v[j]
            if vj < v:
                d = max(self.seg_s[j] - s, 1.0)
                a_need = max(a_need, (v * v - vj * vj) / (2.0 * d))
            j += 1
        if stop_s is not None and stop_s - s < horizon:
            d = max(stop_s - s - 2.0, 0.5)
            a_need = max(a_need, v * v / (2.0 * d))
            if stop_s - s < 30.0:  # creep up to the stop line
                v_t = min(v_t, 2.0)
        a_coast = _coast_decel(self.params, state)
        if a_need >= self.brake_decel:
            self._mode = _Mode.BRAKE
            extra = max(0.0, a_need - a_coast)
            brake = min(1.0, extra / self.params.max_brake_decel)
            return DriverCommand(brake=brake, set_speed_mps=v_t)
        if a_need > 0.0 and a_coast > 0.02 and a_need >= 0.9 * a_coast:
            self._mode = _Mode.COAST
            return DriverCommand(set_speed_mps=v_t)
        if self._mode != _Mode.CRUISE:
            self.cc.reset(state.torque_pct)
            self._mode = _Mode.CRUISE
        self.cc.set_speed_mps = v_t
        cmd = self.cc.command(state, dt)
        cmd.cruise_active = False  # the driver's pedal, modelled by the same PI
        return cmd


@dataclass(frozen=True, slots=True)
class DriverProfile:
    """How one driver drives (drawn per driver from a seed by :meth:`random`)."""

    set_speed_kmh: float = 82.0
    speed_drift_kmh: float = 1.5  # std of the slow set-speed drift
    drift_time_s: float = 180.0  # correlation time of the drift
    pedal_share: float = 0.3  # fraction of time on the pedal instead of cruise
    pedal_gain: float = 1.3  # pedal PI gain relative to cruise
    pedal_noise_pct: float = 4.0  # std of foot jitter on the pedal [%]
    coast_per_km: float = 0.05  # random coasting episodes per km
    coast_before_descent: float = 0.5  # chance to coast when a descent is ahead
    slowdowns_per_100km: float = 3.0  # traffic slow-downs
    overspeed_kmh: float = 5.0  # allowed downhill before the retarder

    @staticmethod
    def random(seed: int) -> DriverProfile:
        r = random.Random(seed)
        return DriverProfile(
            set_speed_kmh=r.choice((78.0, 80.0, 82.0, 83.0, 85.0, 86.0, 88.0)) + r.uniform(-1, 1),
            speed_drift_kmh=r.uniform(0.5, 3.0),
            drift_time_s=r.uniform(60.0, 300.0),
            pedal_share=r.uniform(0.05, 0.6),
            pedal_gain=r.uniform(0.7, 2.0),
            pedal_noise_pct=r.uniform(1.0, 8.0),
            coast_per_km=r.uniform(0.0, 0.15),
            coast_before_descent=r.uniform(0.0, 0.9),
            slowdowns_per_100km=r.uniform(0.5, 8.0),
            overspeed_kmh=r.uniform(3.0, 8.0),
        )


class Driver(Controller):
    """A human highway driver (see module doc). ``slope_ahead(s)`` and
    ``speed_limit_at(s)`` (m/s or None) come from the road when it has them."""

    def __init__(
        self,
        params: TruckParams,
        profile: DriverProfile,
        seed: int,
        *,
        slope_ahead: Callable[[float], float] | None = None,
        speed_limit_at: Callable[[float], float | None] | None = None,
        set_speed_plan: Callable[[float, float, float], float] | None = None,
    ) -> None:
        self.params = params
        # ``(s, v, v_set) -> set speed``: a look-ahead cruise (``replay.truck.pcc_driver``)
        # re-planning every 50 m; the traffic slow-downs and pedal events still apply
        self.set_speed_plan = set_speed_plan
        self._plan_s = -1.0
        self._plan_v = 0.0
        self.profile = profile
        self.rng = random.Random(seed)
        self.slope_ahead = slope_ahead
        self.speed_limit_at = speed_limit_at
        self.cc = CruiseController(
            profile.set_speed_kmh * KMH,
            mass_kg=params.gross_mass_kg,
            retarder_overspeed_mps=profile.overspeed_kmh * KMH,
            brake_overspeed_mps=(profile.overspeed_kmh + 4.0) * KMH,
        )
        self._drift = 0.0
        self._noise = 0.0
        self._on_pedal = self.rng.random() < profile.pedal_share
        self._mode_left_s = self._draw_mode_time()
        self._coast_until_s = -1.0
        self._slow_until_t = -1.0
        self._slow_v = 0.0
        self._events: list[tuple[float, float, bool, float]] = []  # t0, t1, is_brake, value
        self._was_braking = False
        self._check_s = 0.0

    def _draw_mode_time(self) -> float:
        return self.rng.expovariate(1.0 / 300.0) + 30.0

    # --- requested pedal events --------------------------------------------------------
    def request_brake(self, t_start: float, duration_s: float, frac: float = 0.3) -> None:
        """Press the brake pedal from ``t_start`` for ``duration_s`` (cancels cruise)."""
        self._events.append((t_start, t_start + duration_s, True, frac))

    def request_clutch(self, t_start: float, duration_s: float) -> None:
        """Press the clutch pedal (AMT: opens the clutch) from ``t_start``."""
        self._events.append((t_start, t_start + duration_s, False, 1.0))

    def _active_events(self, t: float) -> tuple[float, bool]:
        brake = 0.0
        clutch = False
        for t0, t1, is_brake, val in self._events:
            if t0 <= t < t1:
                if is_brake:
                    brake = max(brake, val)
                else:
                    clutch = True
        return brake, clutch

    # --- the step ---------------------------------------------------------------------------
    def command(self, state: PlantState, dt: float) -> DriverCommand:
        p = self.profile
        r = self.rng
        t, s, v = state.t, state.s, state.v
        # slow set-speed drift (Ornstein-Uhlenbeck) and foot jitter
        a = dt / p.drift_time_s
        self._drift += -a * self._drift + p.speed_drift_kmh * math.sqrt(2.0 * a) * r.gauss(0, 1)
        b = dt / 2.0
        self._noise += -b * self._noise + p.pedal_noise_pct * math.sqrt(2.0 * b) * r.gauss(0, 1)
        self._mode_left_s -= dt
        if self._mode_left_s <= 0.0:
            self._on_pedal = r.random() < p.pedal_share
            self._mode_left_s = self._draw_mode_time()
        # decisions once per 50 m travelled
        if s >= self._check_s:
            self._check_s = s + 50.0
            if self._coast_until_s < s:
                if r.random() < p.coast_per_km * 0.05:
                    self._coast_until_s = s + r.uniform(150.0, 800.0)
                elif (
                    self.slope_ahead is not None
                    and self.slope_ahead(s + 400.0) < -0.015
                    and self.slope_ahead(s) > -0.005
                    and r.random() < p.coast_before_descent * 0.1
                ):
                    self._coast_until_s = s + r.uniform(200.0, 500.0)
            if t > self._slow_until_t and r.random() < p.slowdowns_per_100km * 5e-4:
                self._slow_until_t = t + r.uniform(30.0, 200.0)
                self._slow_v = r.uniform(40.0, 70.0) * KMH
        set_v = (p.set_speed_kmh + self._drift) * KMH
        if self.speed_limit_at is not None:
            lim = self.speed_limit_at(s)
            if lim is not None and lim > 0.0:
                set_v = min(set_v, lim)
        if self.set_speed_plan is not None:
            if s >= self._plan_s:
                self._plan_s = s + 50.0
                self._plan_v = self.set_speed_plan(s, v, set_v)
            set_v = self._plan_v
        slow = t < self._slow_until_t
        if slow:
            set_v = min(set_v, self._slow_v)
        brake_ev, clutch_ev = self._active_events(t)
        if brake_ev > 0.0:
            self._was_braking = True
            return DriverCommand(brake=brake_ev, clutch_pressed=clutch_ev, set_speed_mps=set_v)
        if self._was_braking:  # cruise resumes bumplessly after the pedal
            self._was_braking = False
            self.cc.reset(state.torque_pct)
        if slow and v > set_v + 2.0 * KMH:  # traffic ahead: brake gently
            return DriverCommand(
                brake=min(0.15, (v - set_v) * 0.05), clutch_pressed=clutch_ev, set_speed_mps=set_v
            )
        coasting = s < self._coast_until_s
        if coasting and v <= set_v - 8.0 * KMH:  # lost too much speed: the episode ends
            self._coast_until_s = s
            coasting = False
            self.cc.reset(0.0)
        self.cc.set_speed_mps = set_v
        cmd = self.cc.command(state, dt)
        if coasting:
            cmd.demand_pct = 0.0
            self.cc.reset(state.torque_pct if state.torque_pct > 0.0 else 0.0)
        elif self._on_pedal:
            cmd.demand_pct = min(100.0, max(0.0, cmd.demand_pct * p.pedal_gain + self._noise))
            cmd.cruise_active = False
        cmd.clutch_pressed = clutch_ev
        return cmd
