"""Engine: what the engine ECU does with a torque demand, and the torque it delivers.

:class:`EngineDemand` is what the engine control resolved this step from the driver /
cruise demand and an optional TSC1 override (the arbitration between TSC1 requesters,
their priority against the driver, and the TSC1 timeout live in ``replay.truck.ecus.nodes``).
:meth:`Engine.resolve` turns it into a target brake torque (speed governor, torque
limit, fuel cut at zero demand) and the J1939 engine torque mode (SPN 899);
:meth:`Engine.deliver` applies the first-order torque build-up, the full-load and drag
limits and returns the fuel flow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from gateway.j1939.tsc1_types import OverrideMode
from replay.truck.params import EngineParams

RPM_TO_RAD = math.pi / 30.0


class TorqueMode(IntEnum):
    """SPN 899 Engine Torque Mode (the subset a truck engine reports)."""

    LOW_IDLE = 0  # low idle governor / no request
    PEDAL = 1  # accelerator pedal / operator selection
    CRUISE = 2  # cruise control
    ROAD_SPEED_GOVERNOR = 4
    TRANSMISSION = 6  # transmission control (TSC1 from SA 0x03)
    TORQUE_LIMITING = 8
    HIGH_SPEED_GOVERNOR = 9
    BRAKING_SYSTEM = 10
    REMOTE = 11  # remote accelerator
    OTHER = 14
    NOT_AVAILABLE = 15


class DemandSource(IntEnum):
    """Who produced the driver-side demand (reported as the torque mode)."""

    PEDAL = 1
    CRUISE = 2


@dataclass(slots=True)
class EngineDemand:
    """The engine-side request for one step.

    ``driver_pct``: driver's or cruise controller's demand [% of reference torque];
    ``<= 0`` means no fuel (motoring on the drag curve). ``override`` with
    ``speed_rpm`` / ``torque_pct`` is the TSC1 request that won arbitration (already
    checked for timeout by the ECU); ``override_mode_code`` is the SPN 899 value to
    report while it is in force (6 for the transmission, 14 "other" by default);
    ``controlling_sa`` is reported in EEC1 SPN 1483.
    """

    driver_pct: float = 0.0
    source: DemandSource = DemandSource.PEDAL
    override: OverrideMode = OverrideMode.NO_OVERRIDE
    speed_rpm: float | None = None
    torque_pct: float | None = None
    override_mode_code: int = int(TorqueMode.OTHER)
    controlling_sa: int = 0x00

    @staticmethod
    def pedal(pct: float) -> EngineDemand:
        return EngineDemand(driver_pct=pct, source=DemandSource.PEDAL)

    @staticmethod
    def cruise(pct: float) -> EngineDemand:
        return EngineDemand(driver_pct=pct, source=DemandSource.CRUISE)


class Engine:
    """Engine torque state: actual torque with build-up lag, speed-governor integrator.

    Engine speed itself is imposed by the driveline (``Plant``); the engine reacts to
    it. ``kp``/``ki`` are the speed governor gains [Nm/rpm], [Nm/(rpm s)].
    """

    __slots__ = ("_gov_active", "_gov_i", "_lim", "_lim_rpm", "actual_nm", "ki", "kp", "p", "ref")

    def __init__(self, p: EngineParams, kp: float = 12.0, ki: float = 6.0) -> None:
        self.p = p
        self.ref = p.reference_torque_nm
        self.kp = kp
        self.ki = ki
        self.actual_nm = 0.0
        self._gov_i = 0.0
        self._gov_active = False
        self._lim_rpm = -1.0
        self._lim = (0.0, 0.0)

    def reset(self, torque_nm: float = 0.0) -> None:
        self.actual_nm = torque_nm
        self._gov_i = 0.0
        self._gov_active = False

    def limits(self, rpm: float) -> tuple[float, float]:
        """(drag torque, full-load torque) at ``rpm``, with the high-idle cut-off."""
        if rpm == self._lim_rpm:
            return self._lim
        p = self.p
        full = p.full_load(rpm)
        drag = p.drag(rpm)
        if rpm > p.max_rpm:  # high-speed governor: full load falls to drag over 50 rpm
            full = max(drag, full * (1.0 - (rpm - p.max_rpm) / 50.0))
        self._lim_rpm = rpm
        self._lim = (drag, full)
        return self._lim

    def resolve(self, demand: EngineDemand, rpm: float, dt: float) -> tuple[float, int, float]:
        """Target brake torque [Nm] (before lag), the SPN 899 mode, and the driver
        side demand [Nm] actually asked for (for SPN 512). A target at or below the
        drag curve means fuel cut."""
        drag, full = self.limits(rpm)
        driver_nm = demand.driver_pct * 0.01 * self.ref
        if demand.driver_pct <= 0.0:
            driver_target = drag
            mode = int(TorqueMode.LOW_IDLE)
        else:
            driver_target = min(driver_nm, full)
            mode = int(demand.source)
        ov = demand.override
        if ov == OverrideMode.NO_OVERRIDE:
            self._gov_active = False
            return driver_target, mode, driver_nm
        code = demand.override_mode_code
        if ov == OverrideMode.TORQUE_CONTROL:
            self._gov_active = False
            if demand.torque_pct is None:
                return driver_target, mode, driver_nm
            t = demand.torque_pct * 0.01 * self.ref
            return (drag if t <= 0.0 else min(t, full)), code, driver_nm
        if ov == OverrideMode.SPEED_CONTROL:
            if demand.speed_rpm is None:
                self._gov_active = False
                return driver_target, mode, driver_nm
            if not self._gov_active:  # bumpless take-over from the torque in force
                self._gov_i = self.actual_nm
                self._gov_active = True
            err = demand.speed_rpm - rpm
            i_new = self._gov_i + self.ki * err * dt
            t = i_new + self.kp * err
            if drag <= t <= full or (t > full and err < 0) or (t < drag and err > 0):
                self._gov_i = min(max(i_new, drag), full)  # conditional integration
            t = min(max(t, drag), full)
            return t, code, driver_nm
        # SPEED_TORQUE_LIMIT: the driver keeps control within both limits
        self._gov_active = False
        t = driver_target
        limited = False
        if demand.torque_pct is not None:
            lim = demand.torque_pct * 0.01 * self.ref
            lim = drag if lim <= 0.0 else lim
            if t > lim:
                t, limited = lim, True
        if demand.speed_rpm is not None and rpm > demand.speed_rpm:
            cap = drag + (full - drag) * max(0.0, 1.0 - (rpm - demand.speed_rpm) / 50.0)
            if t > cap:
                t, limited = cap, True
        return t, (code if limited else mode), driver_nm

    def deliver(self, target_nm: float, rpm: float, dt: float) -> tuple[float, float]:
        """Advance the torque build-up towards ``target_nm`` at ``rpm``; returns
        (actual brake torque [Nm], fuel flow [g/h]). Fuel is cut when the target is at
        the drag curve and the torque has decayed onto it."""
        drag, full = self.limits(rpm)
        tau = self.p.torque_time_constant_s
        k = 1.0 - math.exp(-dt / tau) if tau > 0.0 else 1.0
        t = self.actual_nm + (target_nm - self.actual_nm) * k
        t = min(max(t, drag), full)
        self.actual_nm = t
        fuel = 0.0 if t <= drag + 1e-9 else self.p.fuel_map(rpm, t)
        return t, fuel

    def force(self, torque_nm: float, rpm: float) -> tuple[float, float]:
        """Set the torque without lag (transmission-controlled speed synchronisation
        during a shift); returns (torque, fuel [g/h])."""
        drag, full = self.limits(rpm)
        t = min(max(torque_nm, drag), full)
        self.actual_nm = t
        fuel = 0.0 if t <= drag + 1e-9 else self.p.fuel_map(rpm, t)
        return t, fuel

    def idle(self, load_nm: float, dt: float) -> tuple[float, float]:
        """Clutch open: the idle governor holds idle speed against ``load_nm``
        (auxiliaries); returns (torque [Nm], fuel [g/h]) at idle."""
        return self.deliver(max(load_nm, 0.0), self.p.idle_rpm, dt)
