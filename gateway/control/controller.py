"""Controller: follows the plan's speed between planning steps, producing TSC1 requests.

The plan is indexed by trip distance. The reference speed is the plan's speed line
(``v_start`` at ``s_start``, then ``plan.v`` at ``plan.s``), read ``preview_s`` ahead of
the vehicle; the feed-forward torque is the plan's predicted mean torque of the
segment the vehicle is in. ``T = T_ff + kp e + ki int(e)`` with ``e = v_ref - v``
(anti-windup: the integral is clamped and frozen while saturated or coasting).

* Coasting: where the plan's torque is at or below ``coast_threshold_pct`` and the
  vehicle is not more than ``coast_band_mps`` below the reference, the request is 0 %
  (zero indicated torque: the truck coasts on engine drag).
* Overspeed guard: a truck's downhill speed control brakes with its retarder above its
  cruise set speed (SPN 86, else the plan's target) + ``overspeed_mps``, and the
  supervisor hands back when it does. Above that less ``guard_margin_mps`` (not below
  the set speed) the request is cut by ``guard_pct_per_mps`` per m/s and the integral
  may not grow, so following a plan at its ceiling (a PI overshoot after a lag wound the
  integral up) never pushes the truck into it; gravity alone still can, at 0 %.
* Strategy ``TORQUE``: TSC1 torque control (mode 10). ``LIMIT``: speed/torque limit
  (mode 11) -- the torque as a limit and a speed limit of the engine speed that
  corresponds to ``v_ref + speed_limit_margin_mps``; ``AUTO``: the limit mode where it
  fits, i.e. while the driver's/cruise demand torque is at least our torque (limiting
  is enough), torque control otherwise.
* Smooth at plan changes: feed-forward and reference are blended from the old plan to
  the new one over ``blend_s`` and the request is rate limited (``torque_rate_pct_per_s``,
  below the supervisor's hard limit so that the supervisor rarely has to clamp).

Position: ``step(..., s=trip_s)`` when the accumulator's distance is at hand;
otherwise the controller dead-reckons from the plan's start with the wheel speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.plan.types import Plan
from gateway.state import VehicleState


class ControlStrategy(Enum):
    TORQUE = "torque"
    LIMIT = "limit"
    AUTO = "auto"


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    kp_pct_per_mps: float = 10.0
    ki_pct_per_m: float = 1.5  # % per (m/s * s)
    i_limit_pct: float = 25.0
    preview_s: float = 1.0
    blend_s: float = 2.0
    torque_rate_pct_per_s: float = 150.0
    coast_threshold_pct: float = 0.5
    coast_band_mps: float = 0.5
    min_torque_pct: float = 0.0
    max_torque_pct: float = 100.0
    strategy: ControlStrategy = ControlStrategy.TORQUE
    speed_limit_margin_mps: float = 1.0
    # the truck's downhill speed control brakes above its set speed + this [m/s] (5 km/h;
    # gateway planner.cruise_overspeed_mps); None = no overspeed guard
    overspeed_mps: float | None = 5.0 / 3.6
    guard_margin_mps: float = 0.15  # the guard starts this far below that threshold
    guard_pct_per_mps: float = 150.0  # torque cut per m/s above the guard's start [%]

    def __post_init__(self) -> None:
        if self.overspeed_mps is not None and not (
                math.isfinite(self.overspeed_mps) and self.overspeed_mps >= 0
                and self.guard_margin_mps >= 0 and self.guard_pct_per_mps >= 0):
            raise ValueError(
                "overspeed guard: expected overspeed_mps >= 0, guard_margin_mps >= 0 and "
                f"guard_pct_per_mps >= 0, got {self.overspeed_mps}, "
                f"{self.guard_margin_mps}, {self.guard_pct_per_mps}")


def _ff_torque(plan: Plan, s: float) -> float:
    u = int(np.searchsorted(plan.s, s, side="left"))
    return float(plan.T[min(max(u, 0), plan.T.shape[0] - 1)])


class Controller:
    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        self.reset()

    def reset(self) -> None:
        self._plan: Plan | None = None
        self._old: Plan | None = None
        self._t_change = -math.inf
        self._t: float | None = None
        self._s: float | None = None
        self._integral = 0.0
        self._last_torque: float | None = None
        self.v_ref = math.nan
        self.torque_ff = math.nan
        self.coasting = False
        self.guard_cut_pct = 0.0

    def position(self) -> float | None:
        return self._s

    def step(self, t: float, state: VehicleState, plan: Plan | None, *,
             s: float | None = None, engaged: bool | None = None) -> Tsc1Command:
        """The request for this 10 ms slot.

        ``engaged=False`` (the supervisor is not passing our requests): the integrator
        is held at zero and the rate limiter tracks the engine's actual torque, so that
        engaging later is bumpless and without wind-up.
        """
        c = self.config
        t = float(t)
        v = state.wheel_speed_mps.value
        if plan is None or v is None or not math.isfinite(v):
            self.reset()
            return Tsc1Command.release()
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        if plan is not self._plan:
            if self._plan is not None:
                self._old, self._t_change = self._plan, t
            self._plan = plan
            if s is None:
                self._s = plan.s_start + v * max(0.0, t - plan.t)
        if s is not None:
            self._s = float(s)
        elif self._s is not None:
            self._s += v * dt
        pos = self._s if self._s is not None else plan.s_start
        ahead = pos + v * c.preview_s
        v_ref, ff = plan.speed_at(ahead), _ff_torque(plan, pos)
        w = 1.0 if c.blend_s <= 0 else min(1.0, (t - self._t_change) / c.blend_s)
        if self._old is not None and w < 1.0:
            v_ref = (1 - w) * self._old.speed_at(ahead) + w * v_ref
            ff = (1 - w) * _ff_torque(self._old, pos) + w * ff
        elif w >= 1.0:
            self._old = None
        err = v_ref - v
        self.v_ref, self.torque_ff = v_ref, ff
        self.coasting = ff <= c.coast_threshold_pct and err <= c.coast_band_mps
        over = self._over_guard(state, plan, v)
        self.guard_cut_pct = c.guard_pct_per_mps * over
        if self.coasting:
            target = 0.0
        else:
            i_new = self._integral + err * dt
            lim = c.i_limit_pct / c.ki_pct_per_m if c.ki_pct_per_m > 0 else 0.0
            i_new = min(lim, max(-lim, i_new))
            if over > 0:  # above the guard's start the integral may only unwind
                i_new = min(i_new, self._integral)
            raw = ff + c.kp_pct_per_mps * err + c.ki_pct_per_m * i_new - self.guard_cut_pct
            pushing_up = raw >= c.max_torque_pct and err > 0
            pushing_down = raw <= c.min_torque_pct and err < 0
            if not (pushing_up or pushing_down):  # anti-windup
                self._integral = i_new
            target = (ff + c.kp_pct_per_mps * err + c.ki_pct_per_m * self._integral
                      - self.guard_cut_pct)
        target = min(c.max_torque_pct, max(c.min_torque_pct, target))
        if engaged is False:
            self._integral = 0.0
            self._last_torque = None
        if self._last_torque is None:  # bumpless start from the engine's actual torque
            actual = state.actual_torque_pct.value
            prev = target if actual is None or not math.isfinite(actual) else float(actual)
        else:
            prev = self._last_torque
        step = c.torque_rate_pct_per_s * dt
        torque = min(prev + step, max(prev - step, target))
        torque = min(c.max_torque_pct, max(c.min_torque_pct, torque))
        self._last_torque = torque
        return self._command(state, torque, v, v_ref)

    def _over_guard(self, state: VehicleState, plan: Plan, v: float) -> float:
        """How far [m/s] the speed is above the guard's start (0 below it or unguarded)."""
        c = self.config
        if c.overspeed_mps is None:
            return 0.0
        v_set = state.cruise_set_speed_mps.value
        if v_set is None or not math.isfinite(v_set) or v_set <= 0:
            v_set = plan.v_target
        return max(0.0, v - v_set - max(0.0, c.overspeed_mps - c.guard_margin_mps))

    def _command(self, state: VehicleState, torque: float, v: float, v_ref: float
                 ) -> Tsc1Command:
        c = self.config
        use_limit = c.strategy is ControlStrategy.LIMIT
        if c.strategy is ControlStrategy.AUTO:
            demand = state.drivers_demand_torque_pct.value
            use_limit = (demand is not None and math.isfinite(demand) and demand >= torque
                         and not self.coasting)
        if not use_limit:
            return Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=torque)
        rpm = state.engine_speed_rpm.value
        speed = None
        if rpm is not None and math.isfinite(rpm) and v > 1.0:
            speed = rpm * (v_ref + c.speed_limit_margin_mps) / v
        if speed is None:
            return Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=torque)
        return Tsc1Command(OverrideMode.SPEED_TORQUE_LIMIT, speed_rpm=speed, torque_pct=torque)
