"""Cruise control: PI on speed producing a torque demand, downhill overspeed limit.

The controller engages bumplessly (its integrator starts from the torque in force),
winds its integrator only while the demand is not saturated, tracks the engine's
actual torque while an external TSC1 overrides it (tracking anti-windup: its demand is
not what the engine delivers, so it must not integrate the speed error it cannot
correct; SPN 512 then reads actual torque plus the proportional part), and above the set speed
plus ``retarder_overspeed_mps`` applies the retarder, above ``brake_overspeed_mps``
also the service brakes (constant-speed downhill control of a real truck).
"""

from __future__ import annotations

from dataclasses import dataclass

from replay.truck.engine import DemandSource, EngineDemand
from replay.truck.plant import PlantState

KMH = 1.0 / 3.6


@dataclass(slots=True)
class DriverCommand:
    """What the driver or cruise control does this step."""

    demand_pct: float = 0.0  # engine torque demand [% of reference], <= 0: no fuel
    brake: float = 0.0  # service brake 0..1
    retarder: float = 0.0  # 0..1
    clutch_pressed: bool = False
    cruise_active: bool = False
    set_speed_mps: float = 0.0

    def engine_demand(self) -> EngineDemand:
        src = DemandSource.CRUISE if self.cruise_active else DemandSource.PEDAL
        return EngineDemand(driver_pct=self.demand_pct, source=src)


class Controller:
    """Anything that drives the plant: ``command(state, dt) -> DriverCommand``."""

    def command(self, state: PlantState, dt: float) -> DriverCommand:  # pragma: no cover
        raise NotImplementedError


class CruiseController(Controller):
    """Speed PI with overspeed braking. Gains are per 40 t and scale with mass."""

    def __init__(
        self,
        set_speed_mps: float,
        *,
        mass_kg: float = 40000.0,
        kp: float = 60.0,  # [% per m/s] at 40 t
        ki: float = 6.0,  # [% per (m/s) s] at 40 t
        retarder_overspeed_mps: float = 5.0 * KMH,
        brake_overspeed_mps: float = 9.0 * KMH,
        max_demand_pct: float = 100.0,
    ) -> None:
        scale = mass_kg / 40000.0
        self.set_speed_mps = set_speed_mps
        self.kp = kp * scale
        self.ki = ki * scale
        self.retarder_overspeed_mps = retarder_overspeed_mps
        self.brake_overspeed_mps = brake_overspeed_mps
        self.max_demand_pct = max_demand_pct
        self._i: float | None = None

    def reset(self, torque_pct: float | None = None) -> None:
        """Disengage; the next command engages from ``torque_pct`` (or the state's)."""
        self._i = None if torque_pct is None else max(0.0, torque_pct)

    def track(self, torque_pct: float) -> None:
        """Overridden this step (a TSC1 controls the engine): the integrator follows the
        torque the engine delivers, so the demand stays consistent with it and taking
        over again is bumpless."""
        self._i = min(max(torque_pct, 0.0), self.max_demand_pct)

    def demand(self, v: float, torque_pct: float, dt: float) -> float:
        if self._i is None:
            self._i = max(0.0, torque_pct)
        err = self.set_speed_mps - v
        u = self._i + self.kp * err
        top = self.max_demand_pct
        if (0.0 < u < top) or (u >= top and err < 0.0) or (u <= 0.0 and err > 0.0):
            self._i = min(max(self._i + self.ki * err * dt, 0.0), top)
        return min(max(u, 0.0), top)

    def command(self, state: PlantState, dt: float) -> DriverCommand:
        v = state.v
        d = self.demand(v, state.torque_pct, dt)
        over = v - self.set_speed_mps
        ret = 0.0
        brake = 0.0
        if over > self.retarder_overspeed_mps:
            ret = min(1.0, (over - self.retarder_overspeed_mps) / (2.0 * KMH))
        if over > self.brake_overspeed_mps:
            brake = min(0.3, 0.05 * (over - self.brake_overspeed_mps) / KMH)
        return DriverCommand(
            demand_pct=d, brake=brake, retarder=ret, cruise_active=True,
            set_speed_mps=self.set_speed_mps,
        )
