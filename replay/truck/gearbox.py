"""12-speed AMT: shift strategy (load- and grade-dependent shift speeds, hysteresis,
skip shifts, torque reserve) and the shift state machine (traction interruption).

The strategy is economy-oriented like a long-haul AMT: it runs the highest gear whose
engine speed stays above a load-dependent lowest economic speed (``n_low`` from
``n_low_base_rpm`` at zero load to ``n_low_full_rpm`` at full load) and that can carry
the present road load (rolling + air + grade, as an AMT estimates from mass and grade)
with ``torque_reserve`` to spare. Upshifts need ``n_low + hysteresis`` in the new gear,
downshifts happen below ``n_low - hysteresis``; a shift is followed by ``shift_hold_s``
before a shift in the opposite direction, so the gearbox does not hunt.
"""

from __future__ import annotations

import math

from replay.truck.params import G, TruckParams

RAD_S_PER_RPM = math.pi / 30.0


class Gearbox:
    """Gear state: engaged gear, shift in progress, time since the last shift."""

    __slots__ = (
        "_axle",
        "_eta",
        "_idle",
        "_k_rpm",
        "_ratios",
        "from_gear",
        "gear",
        "last_dir",
        "p",
        "shift_left_s",
        "since_shift_s",
        "truck",
    )

    def __init__(self, truck: TruckParams, gear: int = 1) -> None:
        self.truck = truck
        self.p = truck.gearbox
        self._ratios = self.p.ratios
        self._axle = self.p.axle_ratio
        self._idle = truck.engine.idle_rpm
        self._k_rpm = self._axle / truck.wheel_radius_m / RAD_S_PER_RPM  # rpm per (m/s) / i_g
        self._eta = 0.95  # efficiency the strategy assumes for road-load torque
        self.gear = gear
        self.from_gear = gear
        self.shift_left_s = 0.0
        self.since_shift_s = 1e9
        self.last_dir = 0  # +1 after an upshift, -1 after a downshift

    @property
    def shifting(self) -> bool:
        return self.shift_left_s > 0.0

    def rpm_in_gear(self, v_mps: float, gear: int) -> float:
        return v_mps * self._ratios[gear - 1] * self._k_rpm

    def start_gear(self, mass_kg: float, slope_rad: float) -> int:
        """Highest of gears 1-4 that starts with 0.6 m/s^2 and 20 % torque reserve."""
        t = self.truck
        need = mass_kg * (0.6 + G * (math.sin(slope_rad) + t.c_rr))
        t_avail = 0.8 * t.engine.full_load(1000.0) * 0.93 / t.wheel_radius_m
        best = 1
        for g in range(1, min(4, self.p.n_gears) + 1):
            if t_avail * self._ratios[g - 1] * self._axle >= need:
                best = g
        return best

    def begin_shift(self, new_gear: int) -> None:
        self.last_dir = 1 if new_gear > self.gear else -1
        self.from_gear = self.gear
        self.gear = new_gear
        self.shift_left_s = self.p.shift_time_s
        self.since_shift_s = 0.0

    def advance(self, dt: float) -> None:
        self.since_shift_s += dt
        if self.shift_left_s > 0.0:
            left = self.shift_left_s - dt
            self.shift_left_s = left if left > 1e-9 else 0.0

    def launch_rpm(self, demand_nm: float, rpm: float) -> float:
        """Engine speed held while the clutch slips at launch: the lowest economic
        speed for the demanded load (so the locked clutch is not followed by a
        downshift)."""
        full = self.truck.engine.full_load(rpm)
        return max(self._idle + 50.0, self._n_low(demand_nm / full if full > 0 else 1.0) + 10.0)

    def _n_low(self, load: float) -> float:
        p = self.p
        load = 0.0 if load < 0.0 else (1.0 if load > 1.0 else load)
        return p.n_low_base_rpm + (p.n_low_full_rpm - p.n_low_base_rpm) * load

    def select(
        self, v_mps: float, demand_nm: float, road_force_n: float, actual_nm: float = 0.0
    ) -> int:
        """The gear the strategy wants now (== current gear when no shift is due).

        ``demand_nm`` is the driver's / cruise demand torque (SPN 512: what a shift map
        reads, like pedal position), ``actual_nm`` the engine's actual torque (an
        external TSC1 may differ from the driver), ``road_force_n`` the present rolling
        + air + grade resistance. Upshifts need the next gear to carry the larger of
        demand and actual torque; at full actual load the engine may lug down to
        ``n_low_base_rpm + 100`` before a downshift.
        """
        p = self.p
        eng = self.truck.engine
        cur = self.gear
        n_gears = p.n_gears
        n_cur = self.rpm_in_gear(v_mps, cur)
        full_cur = eng.full_load(n_cur)
        d = demand_nm if demand_nm > 0.0 else 0.0
        if d > full_cur:
            d = full_cur
        load_cur = d / full_cur if full_cur > 0 else 1.0
        d_up = max(d, min(actual_nm, full_cur))
        p_dem = d_up * n_cur  # demand power ~ torque x rpm (units cancel in the ratio below)
        # anti-hunting: no reversal of direction within shift_hold_s, and at least one
        # shift time between two shifts in the same direction
        since = self.since_shift_s
        hold_up = since < (p.shift_hold_s if self.last_dir < 0 else p.shift_time_s + 0.5)
        hold_down = since < (p.shift_hold_s if self.last_dir > 0 else p.shift_time_s + 0.5)
        hyst = p.shift_hysteresis_rpm
        r = self.truck.wheel_radius_m
        k_road = road_force_n * r / (self._axle * self._eta) if road_force_n > 0 else 0.0

        # forced upshift at high engine speed
        if n_cur > p.n_up_max_rpm and cur < n_gears:
            return cur + 1
        if n_cur < self._idle + 30.0 and cur > 1:  # stalling: go down regardless of hold
            return self._best_down(v_mps, p_dem, k_road)
        # economy upshift, possibly skipping gears
        for g in range(min(cur + p.max_skip, n_gears), cur, -1):
            if hold_up:
                break
            n_g = self.rpm_in_gear(v_mps, g)
            if n_g > p.n_up_max_rpm - 150.0 or n_g < self._idle + 150.0:
                continue
            full_g = eng.full_load(n_g)
            load_g = p_dem / (n_g * full_g)
            if n_g < self._n_low(load_g) + hyst:
                continue
            if k_road / self._ratios[g - 1] > (1.0 - p.torque_reserve) * full_g:
                continue
            return g
        # performance downshift: at full demand the present gear cannot hold the speed
        # against the road load, and the next gear down gives clearly more tractive force
        if (
            not hold_down
            and cur > 1
            and load_cur >= 0.9
            and k_road / self._ratios[cur - 1] > full_cur
        ):
            n_g = self.rpm_in_gear(v_mps, cur - 1)
            if (
                n_g <= p.n_up_max_rpm - 200.0
                and eng.full_load(n_g) * self._ratios[cur - 2]
                > 1.05 * full_cur * self._ratios[cur - 1]
            ):
                return cur - 1
        # downshift below the economic speed (also when lugging up a climb)
        lugging = actual_nm >= 0.95 * full_cur and n_cur < p.n_low_base_rpm + 100.0
        if not hold_down and cur > 1 and (n_cur < self._n_low(load_cur) - hyst or lugging):
            return self._best_down(v_mps, max(p_dem, d * n_cur), k_road)
        return cur

    def _best_down(self, v_mps: float, p_dem: float, k_road: float) -> int:
        p = self.p
        eng = self.truck.engine
        cur = self.gear
        for g in range(cur - 1, 0, -1):
            n_g = self.rpm_in_gear(v_mps, g)
            if n_g > p.n_up_max_rpm - 100.0:
                return g + 1  # the next gear down would overspeed: stop above it
            full_g = eng.full_load(n_g)
            load_g = p_dem / (n_g * full_g) if n_g > 0 else 1.0
            if n_g >= self._n_low(load_g) and k_road / self._ratios[g - 1] <= full_g:
                return g
        return 1
