"""Longitudinal vehicle dynamics: resistances, brakes, rotating inertia, integrator.

The speed update is semi-implicit Euler with the air drag linearised about the old
speed (``F_air ~ k v_old v_new``), which is unconditionally stable for the drag term;
distance advances with the mean of old and new speed, which makes the work of the net
force over a step equal the change in kinetic energy exactly (the energy ledger
relies on it).
"""

from __future__ import annotations

import math

from replay.truck.params import G, TruckParams


class Dynamics:
    """Precomputed constants of one truck; cheap scalar force functions."""

    __slots__ = ("k_air", "m", "m_rot_engine", "m_rot_wheels", "p", "ret_f", "ret_p")

    def __init__(self, p: TruckParams) -> None:
        self.p = p
        self.m = p.gross_mass_kg
        self.k_air = 0.5 * p.air_density * p.cda_m2
        r2 = p.wheel_radius_m**2
        self.m_rot_wheels = p.wheel_inertia_kgm2 / r2
        # engine inertia seen at the wheels per (overall ratio)^2
        self.m_rot_engine = p.engine.inertia_kgm2 / r2
        self.ret_f = p.retarder_max_force_n
        self.ret_p = p.retarder_max_power_kw * 1000.0

    def equivalent_mass(self, overall_ratio: float | None) -> float:
        """Mass plus rotating inertias; ``overall_ratio`` None when the clutch is open."""
        m = self.m + self.m_rot_wheels
        if overall_ratio is not None:
            m += self.m_rot_engine * overall_ratio * overall_ratio
        return m

    def road_force(self, v: float, slope: float) -> float:
        """Rolling + air + grade resistance [N] at steady speed ``v``."""
        return self.m * G * (self.p.c_rr * math.cos(slope) + math.sin(slope)) + self.k_air * v * v

    def retarder_force(self, v: float, frac: float) -> float:
        """Retarder braking force [N] at ``frac`` (0..1): force- then power-limited,
        fading out below 3 m/s."""
        if frac <= 0.0 or v <= 0.0:
            return 0.0
        f = self.ret_f if v * self.ret_f <= self.ret_p else self.ret_p / v
        if v < 3.0:
            f *= v / 3.0
        return f * min(frac, 1.0)

    def brake_force(self, frac: float) -> float:
        return self.m * self.p.max_brake_decel * min(max(frac, 0.0), 1.0)


def integrate(
    v: float, dt: float, m_eq: float, force_n: float, k_air: float
) -> tuple[float, float]:
    """One semi-implicit step: (new speed, distance travelled). ``force_n`` is every
    force except air drag; the vehicle does not roll backwards (hill hold)."""
    v_new = (m_eq * v + dt * force_n) / (m_eq + dt * k_air * v)
    if v_new < 0.0:
        v_new = 0.0
    return v_new, 0.5 * (v + v_new) * dt


YAW_CD_PER_DEG = 0.03  # Cd rise per degree of yaw (wind-averaged Cd about +15 %)
YAW_CD_MAX_DEG = 15.0  # beyond this the rise is held (a coarse model of stall)


def wind_drag(k_air: float, v: float, head: float, cross: float) -> tuple[float, float]:
    """Air drag with wind in the integrator's form ``F = k_lin * v * v_new + f_wind``.

    The drag uses the air speed along the truck ``u = v + head`` (``F = k |u| u``,
    linearised about the old speed like the still-air drag), its coefficient raised by
    the yaw angle ``atan(|cross| / |u|)``. -> (k_lin, f_wind [N])."""
    u = v + head
    k = k_air
    if cross != 0.0:
        yaw = math.degrees(math.atan2(abs(cross), abs(u)))
        k *= 1.0 + YAW_CD_PER_DEG * (yaw if yaw < YAW_CD_MAX_DEG else YAW_CD_MAX_DEG)
    a = k * abs(u)
    return (a / v if v > 1e-3 else 0.0), a * head
