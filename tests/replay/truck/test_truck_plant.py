"""The virtual truck's plant: published figures, energy balance, engine behaviour,
TSC1 primitives, shift logic, cruise and driver models, determinism."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from gateway.errors import ConfigError, InputFormatError
from gateway.j1939.tsc1_types import OverrideMode
from replay.truck.cruise import KMH, CruiseController, DriverCommand
from replay.truck.driver import Driver, DriverProfile
from replay.truck.engine import EngineDemand, TorqueMode
from replay.truck.params import TruckParams, truck_from_dict
from replay.truck.plant import GradeRoad, Plant
from replay.truck.simulate import simulate


@dataclass(frozen=True)
class StepRoad:
    """Flat, then a constant grade from ``start`` on (scalar-only road)."""

    grade: float
    start: float
    length: float = 1.0e6

    def slope_at(self, s: float) -> float:
        if not isinstance(s, float | int):
            raise TypeError("scalar road")
        return math.atan(self.grade) if s >= self.start else 0.0

    def altitude_at(self, s: float) -> float:
        if not isinstance(s, float | int):
            raise TypeError("scalar road")
        return self.grade * max(0.0, s - self.start)


@pytest.fixture(scope="module")
def truck() -> TruckParams:
    return TruckParams.default(40000.0)


# --- parameters -----------------------------------------------------------------------


def test_default_truck_matches_published_figures(truck: TruckParams) -> None:
    e = truck.engine
    assert e.idle_rpm == 560.0
    assert e.displacement_l == pytest.approx(12.7)
    for n in (1000.0, 1200.0, 1400.0):
        assert e.full_load(n) == pytest.approx(2300.0)
    p_kw, at = e.max_power_kw()
    assert 340.0 <= p_kw <= 360.0 and 1650.0 <= at <= 1850.0
    assert e.full_load(1800.0) * 1800 * math.pi / 30 / 1000 == pytest.approx(350.0, abs=8.0)
    assert -155.0 <= e.drag(560.0) <= -145.0 and -325.0 <= e.drag(2100.0) <= -315.0
    grid = [(n, t) for n in range(800, 2000, 50) for t in range(200, 2300, 50)]
    bsfc, n_best, t_best = min((e.bsfc_g_per_kwh(n, t), n, t) for n, t in grid)
    assert 181.0 <= bsfc <= 185.0
    assert 1100 <= n_best <= 1300 and 1300 <= t_best <= 1600
    gb = truck.gearbox
    assert gb.ratios == (14.93, 11.64, 9.02, 7.04, 5.64, 4.40, 3.39, 2.65, 2.05, 1.60, 1.28, 1.00)
    assert gb.axle_ratio == 2.59 and truck.wheel_radius_m == 0.488
    assert 5.3 <= truck.cda_m2 <= 6.3 and 0.0055 <= truck.c_rr <= 0.0065
    assert truck.gross_mass_kg == pytest.approx(40000.0)
    assert 7100.0 <= truck.tractor_mass_kg <= 8200.0 and truck.trailer_mass_kg == 7500.0


def test_masses_and_errors(truck: TruckParams) -> None:
    light = truck.with_gross_mass(18500.0)
    assert light.payload_kg == pytest.approx(18500.0 - truck.empty_mass_kg)
    with pytest.raises(ConfigError):
        truck.with_gross_mass(10000.0)
    with pytest.raises(InputFormatError):
        truck_from_dict({"engine": {}}, "broken")


def test_json_round_trip(truck: TruckParams) -> None:
    again = truck_from_dict(truck.to_dict())
    fm, fm2 = truck.engine.fuel_map, again.engine.fuel_map
    assert fm2(1234.0, 987.0) == pytest.approx(fm(1234.0, 987.0))
    assert again.gearbox == truck.gearbox and again.cda_m2 == truck.cda_m2


def test_vary_is_seeded_and_bounded(truck: TruckParams) -> None:
    a, b, c = truck.vary(1, 3.0), truck.vary(1, 3.0), truck.vary(2, 3.0)
    assert a.cda_m2 == b.cda_m2 and a.c_rr == b.c_rr
    assert (a.cda_m2, a.c_rr) != (c.cda_m2, c.c_rr)
    for v in (a, c):
        assert abs(v.cda_m2 / truck.cda_m2 - 1.0) <= 0.03 + 1e-12
        assert abs(v.c_rr / truck.c_rr - 1.0) <= 0.03 + 1e-12
        assert v.gross_mass_kg == pytest.approx(truck.gross_mass_kg, rel=0.01)


# --- steady cruise, energy ------------------------------------------------------------------


def _cruise(truck: TruckParams, kmh: float, dist: float = 6000.0, road: object = None):
    road = road or GradeRoad(0.0)
    cc = CruiseController(kmh * KMH, mass_kg=truck.gross_mass_kg)
    return simulate(truck, road, cc, dist, v0=kmh * KMH)


def test_flat_cruise_fuel_and_engine_speed(truck: TruckParams) -> None:
    tr = _cruise(truck, 80.0)
    sel = tr.s > 1000.0
    i0 = int(np.argmax(sel))
    l100 = (tr.fuel_l[-1] - tr.fuel_l[i0]) / (tr.s[-1] - tr.s[i0]) * 1e5
    assert 29.0 <= l100 <= 33.0
    assert np.all(tr.gear[sel] == 12)
    assert 1110.0 <= np.mean(tr.engine_rpm[sel]) <= 1200.0
    assert np.max(np.abs(tr.v[sel] - 80.0 * KMH)) < 0.5
    light = _cruise(truck.with_gross_mass(20000.0), 80.0)
    l100_light = (light.fuel_l[-1] - light.fuel_l[i0]) / (light.s[-1] - light.s[i0]) * 1e5
    assert l100_light < 0.85 * l100


def test_steady_fuel_rate_matches_independent_calculation(truck: TruckParams) -> None:
    """Fuel rate at steady 80 km/h from road load -> driveline -> map, by hand."""
    tr = _cruise(truck, 80.0, 4000.0)
    v = float(np.mean(tr.v[-200:]))
    f_road = truck.c_rr * truck.gross_mass_kg * 9.81 + 0.5 * truck.air_density * truck.cda_m2 * v**2
    gb = truck.gearbox
    n = truck.engine_rpm_at(v, 12)
    t_axle_in = f_road * truck.wheel_radius_m / gb.axle_ratio
    ax = gb.axle_loss
    t_gb_out = (t_axle_in + ax.c0_nm + ax.c1_nm_per_rpm * n) / (1.0 - ax.k_pos)
    g12 = gb.losses[11]
    t_fly = (t_gb_out + g12.c0_nm + g12.c1_nm_per_rpm * n) / (1.0 - g12.k_pos)
    t_eng = t_fly + truck.aux_power_kw * 1000.0 / (n * math.pi / 30.0)
    expect = truck.gph_to_lph(truck.engine.fuel_map(n, t_eng))
    assert np.mean(tr.fuel_rate_lph[-200:]) == pytest.approx(expect, rel=0.02)
    assert np.mean(tr.torque_nm[-200:]) == pytest.approx(t_eng, rel=0.02)


def test_energy_balance_over_a_mixed_trip(truck: TruckParams) -> None:
    """Launch, climb, descent with retarder, stop: every joule is accounted for."""
    road = StepRoad(-0.03, 2500.0)
    plant = Plant(truck, road)
    cc = CruiseController(80 * KMH, mass_kg=truck.gross_mass_kg, retarder_overspeed_mps=2 * KMH)
    st = plant.state
    while st.s < 5000.0:
        cmd = cc.command(st, 0.1)
        st = plant.step(0.1, cmd.engine_demand(), brake=cmd.brake, retarder=cmd.retarder)
    while st.v > 0.0:
        st = plant.step(0.1, 0.0, brake=0.4)
    led = plant.energy
    assert led.retarder > 1e6 and led.brake > 1e5 and led.grade < 0.0
    # engine work = auxiliaries + driveline and clutch losses + work at the wheels
    assert abs(led.engine_side_residual()) < 0.01 * led.engine_positive
    # wheel work = resistances + brakes + kinetic energy change
    assert abs(led.wheel_side_residual()) < 1e-6 * led.engine_positive
    assert abs(led.kinetic + led.engine_inertia) < 2e4  # at rest (idling) at both ends
    # fuel energy x brake efficiency = engine work; a diesel's efficiency is 38-47 %
    eta = led.engine_positive / led.fuel
    assert 0.38 <= eta <= 0.47
    assert st.fuel_l * truck.fuel_density_kg_m3 * truck.fuel_lhv_mj_per_kg * 1e3 == pytest.approx(
        led.fuel, rel=1e-9
    )


# --- engine behaviour -------------------------------------------------------------------------


def _plant_at(truck: TruckParams, kmh: float) -> Plant:
    plant = Plant(truck, GradeRoad(0.0), v0=kmh * KMH)
    for _ in range(30):
        plant.step(0.1, 30.0)
    return plant


def test_torque_build_up_is_first_order(truck: TruckParams) -> None:
    plant = _plant_at(truck, 80.0)
    t0 = plant.state.torque_nm
    target = 0.6 * truck.engine.reference_torque_nm
    tau = truck.engine.torque_time_constant_s
    assert 0.1 <= tau <= 0.3
    torques = [plant.step(0.01, 60.0).torque_nm for _ in range(100)]
    frac = (torques[round(tau / 0.01) - 1] - t0) / (target - t0)
    assert frac == pytest.approx(1.0 - math.exp(-1.0), abs=0.03)
    assert torques[-1] == pytest.approx(target, rel=0.01)
    assert all(b >= a for a, b in itertools.pairwise(torques))


def test_fuel_cut_at_zero_demand(truck: TruckParams) -> None:
    plant = _plant_at(truck, 80.0)
    for _ in range(20):
        st = plant.step(0.1, 0.0)
    assert st.fuel_rate_lph == 0.0
    assert st.torque_nm == pytest.approx(truck.engine.drag(st.engine_rpm), abs=1.0)
    assert st.torque_pct < 0.0 and st.torque_mode == TorqueMode.LOW_IDLE
    assert st.a < 0.0 and st.clutch_engaged


def test_idle_at_standstill(truck: TruckParams) -> None:
    plant = Plant(truck, GradeRoad(0.0))
    for _ in range(50):
        st = plant.step(0.1, 0.0)
    assert st.v == 0.0 and st.s == 0.0 and not st.clutch_engaged
    assert st.engine_rpm == truck.engine.idle_rpm
    aux_nm = truck.aux_power_kw * 1000 / (560 * math.pi / 30)
    assert st.fuel_rate_lph == pytest.approx(
        truck.gph_to_lph(truck.engine.fuel_map(560.0, aux_nm)), rel=0.01
    )
    assert 1.0 < st.fuel_rate_lph < 3.0


def test_clutch_pedal_opens_the_driveline(truck: TruckParams) -> None:
    plant = _plant_at(truck, 60.0)
    for _ in range(10):
        st = plant.step(0.1, 50.0, clutch_pressed=True)
    assert not st.clutch_engaged and st.engine_rpm == truck.engine.idle_rpm
    assert st.a < 0.0 and st.clutch_pressed
    for _ in range(10):
        st = plant.step(0.1, 50.0)
    assert st.clutch_engaged and st.torque_nm > 500.0


def test_tsc1_speed_control_torque_control_and_limit(truck: TruckParams) -> None:
    plant = _plant_at(truck, 80.0)
    d = EngineDemand(driver_pct=35.0, override=OverrideMode.SPEED_CONTROL, speed_rpm=1250.0,
                     override_mode_code=int(TorqueMode.REMOTE), controlling_sa=0x2A)
    for _ in range(900):
        st = plant.step(0.1, d)
    assert st.engine_rpm == pytest.approx(1250.0, abs=10.0)
    assert st.torque_mode == TorqueMode.REMOTE and st.controlling_sa == 0x2A
    d = EngineDemand(driver_pct=35.0, override=OverrideMode.TORQUE_CONTROL, torque_pct=20.0)
    for _ in range(20):
        st = plant.step(0.1, d)
    assert st.torque_pct == pytest.approx(20.0, abs=0.5)
    assert st.demand_pct == pytest.approx(35.0)  # the driver's demand is still reported
    d = EngineDemand(driver_pct=80.0, override=OverrideMode.SPEED_TORQUE_LIMIT, torque_pct=30.0)
    for _ in range(20):
        st = plant.step(0.1, d)
    assert st.torque_pct == pytest.approx(30.0, abs=0.5) and st.torque_mode == TorqueMode.OTHER
    d = EngineDemand(driver_pct=20.0, override=OverrideMode.SPEED_TORQUE_LIMIT, torque_pct=30.0)
    for _ in range(20):
        st = plant.step(0.1, d)
    assert st.torque_pct == pytest.approx(20.0, abs=0.5) and st.torque_mode == TorqueMode.PEDAL
    d = EngineDemand(driver_pct=20.0, override=OverrideMode.TORQUE_CONTROL, torque_pct=0.0)
    for _ in range(20):
        st = plant.step(0.1, d)
    assert st.fuel_rate_lph == 0.0  # a zero-torque request cuts fuel


# --- shift logic ------------------------------------------------------------------------------


def test_launch_and_upshifts_full_throttle(truck: TruckParams) -> None:
    plant = Plant(truck, GradeRoad(0.0))
    gears, shifting, rpm = [], [], []
    for _ in range(1200):
        st = plant.step(0.1, 100.0 if plant.v < 80 * KMH else 40.0)
        gears.append(st.selected_gear)
        shifting.append(st.shifting)
        rpm.append(st.engine_rpm)
    g = np.array(gears)
    assert np.all(np.diff(g) >= 0)  # no downshift while accelerating on the flat
    assert g[-1] == 12
    assert 1 <= g[0] <= 4
    assert max(rpm) <= truck.gearbox.n_up_max_rpm + 20
    # every shift interrupts traction for the shift time
    n_shifts = int(np.count_nonzero(np.diff(g)))
    assert sum(shifting) * 0.1 == pytest.approx(n_shifts * truck.gearbox.shift_time_s, abs=0.25)


def test_no_hunting_at_cruise_and_downshift_on_climb(truck: TruckParams) -> None:
    road = StepRoad(0.04, 3000.0)
    tr = _cruise(truck, 80.0, 9000.0, road)
    flat = tr.s < 3000.0
    assert np.all(tr.selected_gear[flat & (tr.s > 200)] == 12)
    climb = tr.s > 3000.0
    g = tr.selected_gear[climb]
    assert g.min() <= 10  # it downshifts on a 4 % climb at 40 t
    changes = np.flatnonzero(np.diff(g))
    assert len(changes) <= 6
    steps = np.diff(g)[changes]
    assert np.all(steps < 0)  # only downshifts while the climb goes on: no hunting
    late = tr.s > 7000.0
    assert np.ptp(tr.selected_gear[late]) == 0  # settled in one gear
    assert 1100.0 <= np.mean(tr.engine_rpm[late]) <= 1900.0


# --- cruise downhill, driver ----------------------------------------------------------------


def test_cruise_holds_downhill_overspeed_with_retarder(truck: TruckParams) -> None:
    road = StepRoad(-0.05, 500.0)
    tr = _cruise(truck, 80.0, 5000.0, road)
    down = tr.s > 1500.0
    assert np.max(tr.v[down]) < (80.0 + 5.0 + 4.0) * KMH
    assert np.mean(tr.retarder[down]) > 0.1
    assert np.all(tr.fuel_rate_lph[tr.s > 2000.0] == 0.0)


def _drive(truck: TruckParams, seed: int, events: bool = False):
    prof = DriverProfile.random(seed)
    drv = Driver(truck, prof, seed, slope_ahead=lambda s: 0.0)
    if events:
        drv.request_brake(120.0, 4.0, 0.3)
        drv.request_clutch(200.0, 3.0)
    return simulate(truck, GradeRoad(0.0), drv, 8000.0), prof


def test_driver_is_deterministic_by_seed_and_varies(truck: TruckParams) -> None:
    a, pa = _drive(truck, 7)
    b, _ = _drive(truck, 7)
    c, pc = _drive(truck, 8)
    assert pa == DriverProfile.random(7) and pa != pc
    assert np.array_equal(a.v, b.v) and np.array_equal(a.fuel_l, b.fuel_l)
    n = min(len(a), len(c))
    assert not np.array_equal(a.v[:n], c.v[:n])
    cruise = a.s > 3000.0
    assert np.mean(a.v[cruise]) == pytest.approx(pa.set_speed_kmh * KMH, abs=4.0 * KMH)


def test_driver_pedal_events_on_request(truck: TruckParams) -> None:
    tr, _ = _drive(truck, 3, events=True)
    t = tr.t
    braking = (t > 121.0) & (t < 123.9)
    assert np.all(tr.brake[braking] > 0.0) and np.all(tr.cruise_active[braking] == 0)
    assert np.all(tr.a[braking] < 0.0)
    clutch = (t > 200.5) & (t < 202.9)
    assert np.all(tr.clutch_pressed[clutch] == 1) and np.all(tr.clutch_engaged[clutch] == 0)
    assert np.all(tr.brake[(t > 130.0) & (t < 199.0)] == 0.0)


def test_driver_command_demand_and_bad_step(truck: TruckParams) -> None:
    cmd = DriverCommand(demand_pct=12.0, cruise_active=True)
    assert cmd.engine_demand().driver_pct == 12.0
    plant = Plant(truck, GradeRoad(0.0))
    with pytest.raises(ConfigError):
        plant.step(0.0, 10.0)
    with pytest.raises(ConfigError):
        Plant(truck, GradeRoad(0.0), v0=-1.0)


def test_random_inputs_keep_the_plant_physical(truck: TruckParams) -> None:
    """Any mix of demands, TSC1 modes, brakes and clutch: finite, no reversing, no stall."""
    import random

    r = random.Random(11)
    plant = Plant(truck.with_gross_mass(30000.0), StepRoad(0.03, 800.0))
    d = EngineDemand()
    brake = retarder = 0.0
    clutch = False
    for k in range(4000):
        if k % 40 == 0:
            d = EngineDemand(
                driver_pct=r.choice([0.0, 10.0, 50.0, 100.0, -5.0]),
                override=r.choice(list(OverrideMode)),
                speed_rpm=r.choice([None, 600.0, 1200.0, 2500.0]),
                torque_pct=r.choice([None, -10.0, 0.0, 30.0, 120.0]),
            )
            brake = r.choice([0.0, 0.0, 0.0, 0.3, 1.0])
            retarder = r.choice([0.0, 0.0, 1.0])
            clutch = r.random() < 0.1
        st = plant.step(0.1, d, brake=brake, retarder=retarder, clutch_pressed=clutch)
        vals = (st.v, st.engine_rpm, st.torque_nm, st.fuel_rate_lph, st.s, st.a)
        assert all(math.isfinite(x) for x in vals)
        assert st.v >= 0.0 and st.fuel_rate_lph >= 0.0
        assert truck.engine.idle_rpm - 10.0 <= st.engine_rpm <= truck.engine.max_rpm + 150.0
        drag, full = plant.engine.limits(st.engine_rpm)
        assert drag - 1e-6 <= st.torque_nm <= full + 1e-6 or st.shifting
    assert abs(plant.energy.wheel_side_residual()) < 1e-6 * plant.energy.engine_positive


def test_driver_coasts_and_slows_down_for_traffic(truck: TruckParams) -> None:
    prof = DriverProfile(coast_per_km=2.0, slowdowns_per_100km=40.0, pedal_share=0.0)
    drv = Driver(truck, prof, 5)
    tr = simulate(truck, GradeRoad(0.0), drv, 30000.0, v0=80 * KMH)
    moving = tr.s > 1000.0
    coasting = moving & (tr.demand_pct == 0.0) & (tr.brake == 0.0) & ~tr.shifting.astype(bool)
    assert coasting.sum() * 0.1 > 30.0  # some coasting (fuel cut) on a flat road
    assert np.min(tr.v[moving]) < 72.0 * KMH  # at least one traffic slow-down
    assert np.max(tr.v) < (prof.set_speed_kmh + 8.0) * KMH


def test_simulate_trace_contract(truck: TruckParams) -> None:
    cc = CruiseController(60 * KMH, mass_kg=truck.gross_mass_kg)
    tr = simulate(truck, GradeRoad(0.01), cc, 1500.0)
    assert tr.s[0] == 0.0 and tr.s[-1] >= 1500.0 and tr.v[0] == 0.0
    assert np.all(np.diff(tr.t) > 0) and np.all(np.diff(tr.s) >= 0)
    assert np.all(np.diff(tr.fuel_l) >= 0)
    assert tr.altitude_m[-1] == pytest.approx(0.01 * tr.s[-1])
    assert np.all(tr.set_speed_mps[1:] == pytest.approx(60 * KMH))
    assert np.all(tr.gear[tr.shifting == 1] == 0)
    assert np.all(tr.clutch_engaged[tr.shifting == 1] == 0) and tr.shifting.sum() > 0
    sm = tr.summary()
    for key in ("fuel_l_per_100km", "fuel_l", "distance_m", "duration_s", "mean_speed_mps",
                "realtime_factor"):
        assert key in sm and math.isfinite(sm[key])
    with pytest.raises(ConfigError):
        simulate(truck, GradeRoad(0.0), cc, 0.0)
    short = simulate(truck, GradeRoad(0.0), cc, 1e6, max_time_s=10.0)
    assert short.duration_s == pytest.approx(10.0, abs=0.15)
