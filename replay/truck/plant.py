"""The virtual truck's plant: engine + clutch + AMT + driveline + vehicle on a road.

Public API (stable; ``replay.truck.ecus.nodes``, ``replay.truck.cli`` and
``replay.truck.fleet`` build on it)::

    params = TruckParams.default(mass_kg=40000)      # or vecto.load_vecto_truck(dir, mass)
    plant = Plant(params, road, v0=0.0, s0=0.0)      # road: slope_at(s), altitude_at(s), length
    state = plant.step(dt, EngineDemand.cruise(35.0), brake=0.0, retarder=0.0)
    state = plant.step(dt, 40.0)                     # a float is an accelerator-pedal demand %

``step`` advances the plant by ``dt`` seconds and returns a new :class:`PlantState`
(the state at the end of the step). ``EngineDemand`` carries the driver / cruise
demand and a TSC1 override that already won arbitration (see ``replay.truck.ecus.nodes``); the
engine resolves it (:meth:`replay.truck.engine.Engine.resolve`). Physics per step:
torque build-up (first order), fuel cut on zero demand (motoring on the drag curve),
idle governor with the clutch open, clutch slip at launch, traction interruption while
shifting, gear and axle losses, auxiliaries, rotating inertias as equivalent mass,
rolling + air + grade resistance, service brake and retarder. :attr:`Plant.energy`
books every joule (fuel, engine, losses, resistances, kinetic) for balance checks.

Roads are any object with ``slope_at(s) -> rad``, ``altitude_at(s) -> m`` and
``length``; ones that accept numpy arrays are tabulated on a 1 m grid for speed.
:class:`GradeRoad` is a constant-grade road for tests and quick runs.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Protocol

import numpy as np

from gateway.errors import ConfigError
from gateway.j1939.tsc1_types import OverrideMode
from replay.truck.dynamics import Dynamics, integrate, wind_drag
from replay.truck.engine import DemandSource, Engine, EngineDemand, TorqueMode
from replay.truck.gearbox import Gearbox
from replay.truck.params import G, TruckParams

if TYPE_CHECKING:
    from replay.truck.world import TripWorld

__all__ = [
    "DemandSource",
    "EnergyLedger",
    "EngineDemand",
    "GradeRoad",
    "Plant",
    "PlantState",
    "Road",
    "TorqueMode",
    "TruckParams",
]

RPM_TO_RAD = math.pi / 30.0
V_START = 2.0  # [m/s] below this, with the clutch open, the AMT preselects the start gear


class Road(Protocol):
    """What the plant needs from a road (``replay.truck.roads.RoadProfile`` is one)."""

    @property
    def length(self) -> float: ...

    def slope_at(self, s: float) -> float: ...

    def altitude_at(self, s: float) -> float: ...


@dataclass(frozen=True, slots=True)
class GradeRoad:
    """A straight road of constant grade (rise over run), e.g. ``GradeRoad(0.0)`` flat."""

    grade: float = 0.0
    length: float = 1.0e7
    altitude0: float = 0.0

    def slope_at(self, s: float) -> float:
        return math.atan(self.grade)

    def altitude_at(self, s: float) -> float:
        return self.altitude0 + self.grade * s


@dataclass(frozen=True, slots=True)
class PlantState:
    """The truck at one instant, in the units the bus reports them (SI + rpm + %)."""

    t: float = 0.0  # [s]
    s: float = 0.0  # distance travelled [m]
    v: float = 0.0  # [m/s]
    a: float = 0.0  # [m/s^2] mean over the last step
    gear: int = 0  # gear engaged, 0 = neutral (during a shift)
    selected_gear: int = 0  # gear the AMT is in or shifting to
    gear_ratio: float = 0.0  # ratio of ``selected_gear``
    engine_rpm: float = 0.0  # during the step (the operating point of torque and fuel)
    torque_nm: float = 0.0  # actual engine brake torque (negative when motoring)
    torque_pct: float = 0.0  # the same in % of reference torque (SPN 513)
    demand_pct: float = 0.0  # driver's demand engine torque % (SPN 512)
    engine_load_pct: float = 0.0  # percent load at current speed (SPN 92)
    torque_mode: int = 0  # SPN 899 (replay.truck.engine.TorqueMode)
    controlling_sa: int = 0x00  # SA of the device in control (TSC1 winner)
    fuel_rate_lph: float = 0.0
    fuel_l: float = 0.0  # cumulative [L]
    altitude_m: float = 0.0
    slope_rad: float = 0.0
    brake: float = 0.0  # service brake 0..1
    retarder: float = 0.0  # retarder 0..1
    retarder_torque_pct: float = 0.0  # retarder braking force, % of its maximum
    shifting: bool = False
    clutch_engaged: bool = False
    clutch_pressed: bool = False
    accel_pedal_pct: float = 0.0  # pedal position when the pedal is the source
    cruise_active: bool = False

    def as_dict(self) -> dict[str, float | int | bool]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(slots=True)
class EnergyLedger:
    """Cumulative energies [J] since the plant started."""

    fuel: float = 0.0  # fuel mass x lower heating value
    engine: float = 0.0  # engine brake work (signed)
    engine_positive: float = 0.0
    aux: float = 0.0
    gear_loss: float = 0.0
    axle_loss: float = 0.0
    clutch_loss: float = 0.0
    wheel: float = 0.0  # traction work at the wheels (signed)
    air: float = 0.0
    rolling: float = 0.0
    grade: float = 0.0  # potential energy gained
    brake: float = 0.0
    retarder: float = 0.0
    kinetic: float = 0.0  # change of kinetic energy incl. rotating parts
    hold: float = 0.0  # absorbed when a stop clamps the speed at 0 (brakes holding)
    engine_inertia: float = 0.0  # engine's own kinetic energy change while declutched

    def engine_side_residual(self) -> float:
        """engine work - (aux + gear + axle + clutch losses + wheel work)."""
        return self.engine - (
            self.aux + self.gear_loss + self.axle_loss + self.clutch_loss + self.wheel
            + self.engine_inertia
        )

    def wheel_side_residual(self) -> float:
        """wheel work - (air + rolling + grade + brake + retarder + kinetic)."""
        return self.wheel - (
            self.air + self.rolling + self.grade + self.brake + self.retarder + self.kinetic
            + self.hold
        )


class _SampledRoad:
    """A vectorised road tabulated on a regular grid, read with scalar interpolation."""

    __slots__ = ("_alt", "_inv", "_n", "_slope", "road", "step")

    def __init__(self, road: Road, step: float) -> None:
        self.road = road
        self.step = step
        self._inv = 1.0 / step
        n = math.ceil(float(road.length) / step) + 2
        grid = np.arange(n, dtype=np.float64) * step
        self._slope = array("d", np.asarray(road.slope_at(grid), dtype=np.float64).ravel())
        self._alt = array("d", np.asarray(road.altitude_at(grid), dtype=np.float64).ravel())
        if len(self._slope) != n or len(self._alt) != n:
            raise ConfigError("road slope_at/altitude_at must return one value per point")
        self._n = n - 1

    def slope_at(self, s: float) -> float:
        x = s * self._inv
        i = int(x)
        if i < 0 or i >= self._n:
            return float(self.road.slope_at(s))
        a = self._slope[i]
        return a + (self._slope[i + 1] - a) * (x - i)

    def altitude_at(self, s: float) -> float:
        x = s * self._inv
        i = int(x)
        if i < 0 or i >= self._n:
            return float(self.road.altitude_at(s))
        a = self._alt[i]
        return a + (self._alt[i + 1] - a) * (x - i)


def _fast_road(road: Road, step: float) -> Road | _SampledRoad:
    if isinstance(road, GradeRoad) or step <= 0.0:
        return road
    try:
        length = float(road.length)
        if not math.isfinite(length) or length <= 0.0 or length / step > 5e6:
            return road
        return _SampledRoad(road, step)
    except (TypeError, ValueError):  # a scalar-only road
        return road


class Plant:
    """Time-domain truck model. Not thread-safe; one instance per simulated truck."""

    def __init__(
        self,
        params: TruckParams,
        road: Road,
        *,
        v0: float = 0.0,
        s0: float = 0.0,
        gear0: int | None = None,
        road_sample_m: float = 1.0,
        world: TripWorld | None = None,
    ) -> None:
        if v0 < 0.0 or not math.isfinite(v0):
            raise ConfigError(f"initial speed must be >= 0 m/s, got {v0}")
        self.params = params
        self.road = road
        self._road = _fast_road(road, road_sample_m)
        self.dyn = Dynamics(params)
        self.engine = Engine(params.engine)
        self.gearbox = Gearbox(params)
        self.energy = EnergyLedger()
        self.t = 0.0
        self.s = float(s0)
        self.v = float(v0)
        self.fuel_l = 0.0
        self._p_aux = params.aux_power_kw * 1000.0
        self._p_aux_base = self._p_aux
        # the trip's conditions along the route (wet road, wind, air, auxiliaries);
        # None: still, dry, standard air (``replay.truck.world``)
        self.world = world
        self._lhv_j_per_g = params.fuel_lhv_mj_per_kg * 1000.0
        self._rho = params.fuel_density_kg_m3
        self._ref = params.engine.reference_torque_nm
        self._idle = params.engine.idle_rpm
        slope = self._road.slope_at(self.s)
        if gear0 is None:
            gear0 = self.gearbox.start_gear(self.dyn.m, slope)
            if v0 > V_START:  # rolling start: the economic gear for the speed
                gear0 = self._gear_for_speed(v0)
        self.gearbox.gear = gear0
        self.gearbox.from_gear = gear0
        rpm = self.gearbox.rpm_in_gear(v0, gear0)
        self.locked = rpm >= self._idle
        self.rpm = rpm if self.locked else self._idle
        self.state = self._make_state(
            0.0, EngineDemand(), 0.0, 0.0, False, 0.0, 0.0, int(TorqueMode.LOW_IDLE), 0.0, slope
        )

    # --- helpers ------------------------------------------------------------------
    def _gear_for_speed(self, v: float) -> int:
        gb = self.gearbox
        best = 1
        for g in range(1, self.params.gearbox.n_gears + 1):
            if gb.rpm_in_gear(v, g) >= self.params.gearbox.n_low_base_rpm + 100.0:
                best = g
        return best

    def _make_state(
        self, a: float, d: EngineDemand, brake: float, retarder: float, clutch_pressed: bool,
        torque_nm: float, fuel_gph: float, mode: int, driver_nm: float, slope: float,
        retarder_force_n: float = 0.0, step_rpm: float | None = None,
    ) -> PlantState:
        gb = self.gearbox
        shifting = gb.shift_left_s > 0.0
        rpm = self.rpm if step_rpm is None else step_rpm
        full = self.engine.limits(rpm)[1]
        sel = gb.gear
        return PlantState(
            t=self.t,
            s=self.s,
            v=self.v,
            a=a,
            gear=0 if shifting else sel,
            selected_gear=sel,
            gear_ratio=self.params.gearbox.ratios[sel - 1],
            engine_rpm=rpm,
            torque_nm=torque_nm,
            torque_pct=100.0 * torque_nm / self._ref,
            demand_pct=100.0 * driver_nm / self._ref if driver_nm > 0.0 else 0.0,
            engine_load_pct=max(0.0, 100.0 * torque_nm / full) if full > 0 else 0.0,
            torque_mode=mode,
            controlling_sa=d.controlling_sa,
            fuel_rate_lph=fuel_gph / self._rho,
            fuel_l=self.fuel_l,
            altitude_m=self._road.altitude_at(self.s),
            slope_rad=slope,
            brake=brake,
            retarder=retarder,
            retarder_torque_pct=(
                100.0 * retarder_force_n / self.dyn.ret_f if self.dyn.ret_f > 0.0 else 0.0
            ),
            shifting=shifting,
            clutch_engaged=self.locked and not shifting,
            clutch_pressed=clutch_pressed,
            accel_pedal_pct=d.driver_pct if d.source == DemandSource.PEDAL else 0.0,
            cruise_active=d.source == DemandSource.CRUISE,
        )

    def road_force(self, v: float | None = None) -> float:
        """Steady resistance [N] at the present position (for controllers)."""
        return self.dyn.road_force(self.v if v is None else v, self._road.slope_at(self.s))

    # --- the step -----------------------------------------------------------------
    def step(
        self,
        dt: float,
        demand: EngineDemand | float = 0.0,
        *,
        brake: float = 0.0,
        retarder: float = 0.0,
        clutch_pressed: bool = False,
    ) -> PlantState:
        """Advance by ``dt`` [s]. ``demand``: an :class:`EngineDemand`, or a float
        accelerator-pedal demand [% of reference torque]. ``brake``/``retarder``: 0..1.

        The steps: clutch and gear state, engine (resolve the demand, deliver torque and
        fuel in the present clutch state), driveline (torque at the wheel and its losses),
        longitudinal forces and the integrator, then the energy ledger and the new state.
        """
        if not dt > 0.0:
            raise ConfigError(f"time step must be > 0 s, got {dt}")
        if not isinstance(demand, EngineDemand):
            demand = EngineDemand.pedal(float(demand))
        brake = 0.0 if brake < 0.0 else (1.0 if brake > 1.0 else float(brake))
        retarder = 0.0 if retarder < 0.0 else (1.0 if retarder > 1.0 else float(retarder))
        v = self.v
        slope = self._road.slope_at(self.s)
        if self.world is not None:
            self._p_aux = self._p_aux_base * self.world.aux[self.world.index(self.s)]
        self.gearbox.advance(dt)
        n_wheel = self._settle_gear(v, slope)
        target, mode, driver_nm = self.engine.resolve(
            demand, max(n_wheel if self.locked else max(self.rpm, self._idle), self._idle), dt
        )
        n_wheel, shifting = self._clutch_and_shift(
            v, slope, n_wheel, demand, target, driver_nm, clutch_pressed
        )
        e = self._engine_step(dt, v, n_wheel, target, mode, shifting, clutch_pressed)
        rpm, t_e, fuel, mode = e[0], e[1], e[2], e[3]
        t_wheel, gear_loss_w, axle_loss_w = self._driveline(v, e[4], e[5], shifting,
                                                            clutch_pressed)
        f = self._forces(v, slope, t_wheel, brake, retarder)
        m_eq = self.dyn.equivalent_mass(e[7])
        v_new, ds = integrate(v, dt, m_eq, f[5], f[6])
        self._book(dt, v, v_new, ds, m_eq, e, f, gear_loss_w, axle_loss_w)
        self.fuel_l += fuel / self._rho * dt / 3600.0
        self.t += dt
        self.s += ds
        a = (v_new - v) / dt
        self.v = v_new
        if self.locked and not shifting:
            self.rpm = max(self._idle, self.gearbox.rpm_in_gear(v_new, self.gearbox.gear))
        else:
            self.rpm = rpm
        self.state = self._make_state(
            a, demand, brake, retarder, clutch_pressed, t_e, fuel, mode, driver_nm, slope,
            f[4], rpm,
        )
        return self.state

    def _settle_gear(self, v: float, slope: float) -> float:
        """Gearbox input speed [rpm] at ``v``; with the clutch open and no shift running,
        first the launch gear (standing) or the gear that keeps the engine above idle."""
        gb = self.gearbox
        n_wheel = gb.rpm_in_gear(v, gb.gear)
        if gb.shift_left_s > 0.0 or self.locked:
            return n_wheel
        if v < V_START:
            gb.gear = gb.start_gear(self.dyn.m, slope)
        elif n_wheel < self._idle:
            gb.gear = self._gear_for_speed(v)
        else:
            return n_wheel
        gb.from_gear = gb.gear
        return gb.rpm_in_gear(v, gb.gear)

    def _clutch_and_shift(
        self, v: float, slope: float, n_wheel: float, demand: EngineDemand, target: float,
        driver_nm: float, clutch_pressed: bool,
    ) -> tuple[float, bool]:
        """Open the clutch where the engine would stall or is not asked for torque near
        idle; choose the gear while driving with the clutch closed. -> (n_wheel, shifting)"""
        gb = self.gearbox
        idle = self._idle
        shifting = gb.shift_left_s > 0.0
        if clutch_pressed or (
            self.locked
            and (n_wheel < idle - 5.0 or (not target > 0.0 and n_wheel < idle + 40.0))
        ):
            self.locked = False
        if not self.locked or shifting or clutch_pressed:
            return n_wheel, shifting
        # the shift map reads the torque the engine is asked for: the driver's / cruise
        # demand (capped by the engine's limits), or, while a TSC1 controls the engine's
        # torque (torque control, torque limit), that request -- a cruise control that is
        # overridden does not drive the gear choice (an ACC or PCC slowing the truck must
        # not cause downshifts). Under speed control (a governed engine speed) the
        # driver's demand, as before.
        ov = demand.override
        if ov == OverrideMode.NO_OVERRIDE:
            drv = min(driver_nm, target)
        elif ov == OverrideMode.SPEED_CONTROL:
            drv = driver_nm
        else:
            drv = target
        g = gb.select(v, drv, self.dyn.road_force(v, slope), self.engine.actual_nm)
        if g != gb.gear:
            gb.begin_shift(g)
            return gb.rpm_in_gear(v, g), True
        return n_wheel, shifting

    def _engine_step(
        self, dt: float, v: float, n_wheel: float, target: float, mode: int, shifting: bool,
        clutch_pressed: bool,
    ) -> _EngineStep:
        """Engine speed, torque and fuel in the clutch state of this step: shifting
        (synchronising), locked (driving), slipping (launch) or idling."""
        p = self.params
        eng = self.engine
        gb = self.gearbox
        idle = self._idle
        p_aux = self._p_aux
        if shifting:
            # clutch open, the engine synchronises to the new gear under transmission control
            # (torque ramp-down, open, synchronise, close -- within the shift time): the
            # engine carries the auxiliaries and its own inertia, nothing else
            frac = 1.0 - gb.shift_left_s / p.gearbox.shift_time_s
            n_from = gb.rpm_in_gear(v, gb.from_gear)
            rpm = max(idle, n_from + (n_wheel - n_from) * frac)
            t_sync = p.engine.inertia_kgm2 * (rpm - self.rpm) * RPM_TO_RAD / dt
            t_e, fuel = eng.force(p_aux / (rpm * RPM_TO_RAD) + t_sync, rpm)
            self.locked = True  # re-engages when the shift ends
            return rpm, t_e, fuel, int(TorqueMode.TRANSMISSION), 0.0, n_wheel, 0.0, None
        if self.locked:
            rpm = max(n_wheel, idle - 5.0)
            t_e, fuel = eng.deliver(target, rpm, dt)
            overall = p.gearbox.ratios[gb.gear - 1] * p.gearbox.axle_ratio
            return rpm, t_e, fuel, mode, t_e - p_aux / (rpm * RPM_TO_RAD), n_wheel, 0.0, overall
        if target > 0.0 and not clutch_pressed:
            # launch: the clutch slips while the engine holds a launch speed
            n_launch = gb.launch_rpm(max(target, 0.0), max(self.rpm, idle))
            rpm = max(n_launch, n_wheel)
            t_e, fuel = eng.deliver(target, rpm, dt)
            t_in = max(0.0, t_e - p_aux / (rpm * RPM_TO_RAD))
            if n_wheel >= rpm - 1.0:
                self.locked = True
            return rpm, t_e, fuel, mode, t_in, n_wheel, t_in * (rpm - n_wheel) * RPM_TO_RAD, None
        t_e, fuel = eng.idle(p_aux / (idle * RPM_TO_RAD), dt)
        mode = mode if target > 0.0 else int(TorqueMode.LOW_IDLE)
        return idle, t_e, fuel, mode, 0.0, n_wheel, 0.0, None

    def _driveline(
        self, v: float, t_in: float, n_in: float, shifting: bool, clutch_pressed: bool
    ) -> tuple[float, float, float]:
        """Torque ``t_in`` [Nm] into the gearbox at ``n_in`` [rpm] -> (torque at the wheels
        [Nm], gearbox loss [W], axle loss [W])."""
        if not (v > 0.0 or t_in > 0.0):
            return 0.0, 0.0, 0.0
        p = self.params
        i_a = p.gearbox.axle_ratio
        if shifting or (not self.locked and t_in <= 0.0) or clutch_pressed:
            n_ax = v * i_a / p.wheel_radius_m / RPM_TO_RAD
            l_a = p.gearbox.axle_loss.loss(n_ax, 0.0) if v > 0.0 else 0.0
            return -i_a * l_a, 0.0, l_a * n_ax * RPM_TO_RAD
        gear = self.gearbox.gear
        i_g = p.gearbox.ratios[gear - 1]
        l_g = p.gearbox.losses[gear - 1].loss(n_in, t_in)
        t_gb = i_g * (t_in - l_g)
        n_ax = n_in / i_g
        l_a = p.gearbox.axle_loss.loss(n_ax, t_gb)
        return i_a * (t_gb - l_a), l_g * n_in * RPM_TO_RAD, l_a * n_ax * RPM_TO_RAD

    def _forces(
        self, v: float, slope: float, t_wheel: float, brake: float, retarder: float
    ) -> _Forces:
        """Longitudinal forces [N] but the air drag's implicit part (the integrator takes
        that exactly), and that part's coefficient: in still air ``dyn.k_air``, with the
        trip's world the wet road's rolling resistance and the wind (whose constant part
        joins the other forces: ``replay.truck.dynamics.wind_drag``)."""
        dyn = self.dyn
        m = dyn.m
        c_rr = self.params.c_rr
        k_air = dyn.k_air
        f_wind = 0.0
        w = self.world
        if w is not None:
            i = w.index(self.s)
            c_rr *= w.crr[i]
            k_air, f_wind = wind_drag(k_air * w.k_air[i], v, w.head[i], w.cross[i])
        f_roll = m * G * c_rr * math.cos(slope) if v > 0.0 else 0.0
        f_grade = m * G * math.sin(slope)
        f_trac = t_wheel / self.params.wheel_radius_m
        f_brake = dyn.brake_force(brake)
        f_ret = dyn.retarder_force(v, retarder)
        if v > 0.0:
            f_other = f_trac - f_roll - f_grade - f_brake - f_ret
        else:  # standstill: the brakes hold up to their force, no rolling backwards
            push = f_trac - f_grade
            f_other = push - f_brake if push > f_brake else min(push, 0.0)
        if w is not None:
            f_other -= f_wind
        return f_trac, f_roll, f_grade, f_brake, f_ret, f_other, k_air, f_wind

    def _book(
        self, dt: float, v: float, v_new: float, ds: float, m_eq: float, e: _EngineStep,
        f: _Forces, gear_loss_w: float, axle_loss_w: float,
    ) -> None:
        """The energy ledger of one step."""
        led = self.energy
        rpm, t_e, fuel, _, _, _, clutch_loss_w, overall = e
        f_trac, f_roll, f_grade, f_brake, f_ret, f_other, k_air, f_wind = f
        omega_e = rpm * RPM_TO_RAD
        if overall is None:  # declutched: the engine's inertia is not in m_eq
            w_prev = self.rpm * RPM_TO_RAD
            j_e = self.params.engine.inertia_kgm2
            led.engine_inertia += 0.5 * j_e * (omega_e * omega_e - w_prev * w_prev)
        led.fuel += fuel / 3600.0 * dt * self._lhv_j_per_g
        w_e = t_e * omega_e * dt
        led.engine += w_e
        if w_e > 0.0:
            led.engine_positive += w_e
        led.aux += self._p_aux * dt
        led.gear_loss += gear_loss_w * dt
        led.axle_loss += axle_loss_w * dt
        led.clutch_loss += clutch_loss_w * dt
        led.wheel += f_trac * ds
        f_air = k_air * v * v_new  # the implicit part; the wind's constant part is f_wind
        if v_new > 0.0 or v > 0.0:
            # when the speed was clamped at 0 the ledger books the stop to the brakes
            led.air += (f_air + f_wind) * ds
            led.rolling += f_roll * ds
            led.grade += f_grade * ds
            led.retarder += f_ret * ds
            ke = 0.5 * m_eq * (v_new * v_new - v * v)
            led.kinetic += ke
            led.brake += f_brake * ds
            # a clamped stop (speed would go below 0): the rest is held by the brakes
            led.hold += (f_other - f_air) * ds - ke


# What the engine did in one step: engine speed [rpm], torque [Nm], fuel flow [g/h], SPN 899
# torque mode, torque into the gearbox [Nm], gearbox input speed [rpm], slip loss of a
# launch [W], gear x axle ratio with the clutch closed (else None). Plain tuples: the
# plant steps every 10 ms of simulated time, and a tuple is the cheapest record.
_EngineStep = tuple[float, float, float, int, float, float, float, float | None]
# Longitudinal forces of one step [N] (air drag is the integrator's): traction, rolling,
# grade, brake, retarder, and their sum as the integrator takes it (standstill hold and the
# wind's constant part applied); then the drag's implicit coefficient [N s^2/m^2] and the
# wind's constant drag [N] (0 in still air).
_Forces = tuple[float, float, float, float, float, float, float, float]
