"""Trip conditions (replay.truck.world): each condition's effect on the plant's steady
fuel, in the expected direction and size; K = 0 is today's truck; the distributions."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from replay.truck.cruise import CruiseController
from replay.truck.ecus.nodes import EcuConfig
from replay.truck.params import G, TruckParams
from replay.truck.plant import GradeRoad
from replay.truck.roads import KMH
from replay.truck.signals import TraceArrays, decoded_series
from replay.truck.simulate import simulate
from replay.truck.world import (
    NOMINAL_CDA_M2,
    TripConditions,
    TripWorld,
    draw_conditions,
)

V = 80.0 * KMH
ROAD = GradeRoad(0.0, length=5_000.0)
N_GRID = 600


@pytest.fixture(scope="module")
def truck() -> TruckParams:
    return TruckParams.default(40_000.0)


def neutral(**kw: object) -> TripConditions:
    """Nominal conditions that still go through the world's code path (K = 1)."""
    return replace(draw_conditions(0.0, 1, 1), k=1.0, **kw)


def table(cond: TripConditions, *, head: float = 0.0, cross: float = 0.0,
          crr: float = 1.0, aux: float = 1.0) -> TripWorld:
    one = np.ones(N_GRID)
    return TripWorld(cond, crr * one, one, head * one, cross * one, aux * one)


def steady_fuel(params: TruckParams, world: TripWorld | None = None) -> float:
    """L/100 km at 80 km/h on the flat, from 1 km to 4 km."""
    cc = CruiseController(V, mass_kg=params.gross_mass_kg)
    tr = simulate(params, ROAD, cc, 4_000.0, v0=V, world=world)
    i0 = int(np.argmax(tr.s > 1_000.0))
    return float((tr.fuel_l[-1] - tr.fuel_l[i0]) / (tr.s[-1] - tr.s[i0]) * 1e5)


def road_power_w(p: TruckParams, extra_n: float = 0.0) -> float:
    """Engine power the flat road asks for at V (driveline 95 %, auxiliaries)."""
    f = p.gross_mass_kg * G * p.c_rr + 0.5 * p.air_density * p.cda_m2 * V * V + extra_n
    return f * V / 0.95 + p.aux_power_kw * 1000.0


@pytest.fixture(scope="module")
def base(truck: TruckParams) -> float:
    return steady_fuel(truck)


def check_size(base_l: float, fuel_l: float, truck: TruckParams, expected_power_w: float,
               lo: float = 0.6, hi: float = 1.3) -> None:
    """The fuel's relative change is ``lo``..``hi`` x the relative change of the engine's
    power (marginal fuel per kW is below the mean: friction fuel stays)."""
    p0 = road_power_w(truck)
    want = (expected_power_w - p0) / p0
    got = (fuel_l - base_l) / base_l
    assert math.copysign(1.0, got) == math.copysign(1.0, want), (got, want)
    assert lo * abs(want) <= abs(got) <= hi * abs(want), (got, want)


def test_neutral_world_is_todays_truck(truck: TruckParams, base: float) -> None:
    c = neutral()
    assert c.c_rr_factor == pytest.approx(1.0, abs=1e-12)
    assert steady_fuel(c.apply(truck), table(c)) == pytest.approx(base, rel=1e-9)


def test_k0_is_exactly_todays_truck(truck: TruckParams, base: float) -> None:
    c = draw_conditions(0.0, truck_seed=5, trip_seed=6)
    assert c.apply(truck) is truck and c.along(ROAD) is None
    assert (c.c_rr_factor, c.cda_factor, c.air_factor, c.aux_factor, c.fuel_map_scale,
            c.ecu_fuel_bias, c.wind_mean_mps, c.wet_share) == (
        pytest.approx(1.0, abs=1e-12), 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0)
    loaded = draw_conditions(0.0, 5, 6, gross_mass_kg=31_000.0)
    assert loaded.apply(truck) == truck.with_gross_mass(31_000.0)
    assert loaded.ecu_mass_kg != 31_000.0  # the mass estimate keeps its error at K = 0


@pytest.mark.parametrize(("label", "sign"), [(7.6, 1.0), (4.5, -1.0)])
def test_tyre_class_rolling_resistance(truck: TruckParams, base: float, label: float,
                                       sign: float) -> None:
    c = neutral(tyre_label_kg_per_t=label, tyre_class="E" if sign > 0 else "B")
    p = c.apply(truck)
    assert math.copysign(1.0, p.c_rr - truck.c_rr) == sign
    check_size(base, steady_fuel(p, table(c)), truck, road_power_w(p))


def test_cold_air_and_tyres_cost_fuel(truck: TruckParams, base: float) -> None:
    rho = 98.26e3 / (287.05 * (273.15 - 10.0))
    c = neutral(ambient_c=-10.0, air_density=rho)
    p = c.apply(truck)
    assert p.c_rr / truck.c_rr == pytest.approx((1 + 0.007 * 35) / (1 + 0.007 * 10), rel=1e-9)
    assert p.air_density / truck.air_density == pytest.approx(1.095, abs=0.005)
    check_size(base, steady_fuel(p, table(c)), truck, road_power_w(p))


def test_wet_road(truck: TruckParams, base: float) -> None:
    c = neutral(wet_share=1.0, wet_factor=1.15)
    fuel = steady_fuel(c.apply(truck), table(c, crr=1.15))
    check_size(base, fuel, truck, road_power_w(replace(truck, c_rr=truck.c_rr * 1.15)))


def test_tread_wear_lowers_fuel(truck: TruckParams, base: float) -> None:
    c = neutral(tread_wear_factor=0.94)
    p = c.apply(truck)
    check_size(base, steady_fuel(p, table(c)), truck, road_power_w(p))


def test_thin_air_lowers_fuel(truck: TruckParams, base: float) -> None:
    c = neutral(baro_kpa=90.0, air_density=90.0e3 / (287.05 * 288.15))
    p = c.apply(truck)
    check_size(base, steady_fuel(p, table(c)), truck, road_power_w(p))


@pytest.mark.parametrize("head", [4.0, -4.0])
def test_head_and_tail_wind(truck: TruckParams, base: float, head: float) -> None:
    c = neutral(wind_mean_mps=abs(head))
    k = 0.5 * truck.air_density * truck.cda_m2
    extra = k * ((V + head) ** 2 - V * V)
    check_size(base, steady_fuel(truck, table(c, head=head)), truck,
               road_power_w(truck, extra))


def test_crosswind_yaw_raises_drag(truck: TruckParams, base: float) -> None:
    c = neutral(wind_mean_mps=4.0, wind_dir_deg=90.0)
    yaw = math.degrees(math.atan2(4.0, V))
    k = 0.5 * truck.air_density * truck.cda_m2
    extra = k * V * V * 0.03 * yaw  # no headwind: only the yaw's Cd rise
    check_size(base, steady_fuel(truck, table(c, cross=4.0)), truck,
               road_power_w(truck, extra))


@pytest.mark.parametrize(("trailer", "cda"), [("container_flatbed", 7.0), ("tanker", 5.4)])
def test_trailer_cda(truck: TruckParams, base: float, trailer: str, cda: float) -> None:
    c = neutral(trailer=trailer, cda_m2=cda)
    p = c.apply(truck)
    assert p.cda_m2 == pytest.approx(truck.cda_m2 * cda / NOMINAL_CDA_M2)
    check_size(base, steady_fuel(p, table(c)), truck, road_power_w(p))


def test_auxiliaries(truck: TruckParams, base: float) -> None:
    c = neutral(aux_factor=1.5)
    p = c.apply(truck)
    check_size(base, steady_fuel(p, table(c)), truck, road_power_w(p))
    # within the trip: the table's multiplier acts like the static factor
    fuel = steady_fuel(truck, table(neutral(), aux=1.5))
    assert fuel == pytest.approx(steady_fuel(p, table(c)), rel=1e-3)


def test_fuel_map_scale(truck: TruckParams, base: float) -> None:
    c = neutral(fuel_map_scale=1.03)
    assert steady_fuel(c.apply(truck), table(c)) / base == pytest.approx(1.03, abs=0.002)


def test_gross_mass(truck: TruckParams, base: float) -> None:
    c = neutral(gross_mass_kg=49_000.0)
    p = c.apply(truck)
    assert p.gross_mass_kg == 49_000.0
    check_size(base, steady_fuel(p, table(c)), truck, road_power_w(p))


def test_ecu_fuel_rate_bias_reports_not_burns(truck: TruckParams) -> None:
    c = neutral(ecu_fuel_bias=0.07)
    cc = CruiseController(V, mass_kg=truck.gross_mass_kg)
    tr = simulate(truck, ROAD, cc, 1_500.0, v0=V, world=table(c))
    arrays = TraceArrays.from_mapping(tr.arrays)
    plain = decoded_series(arrays, truck.gearbox.ratios, EcuConfig(noise=False), seed=1)
    biased = decoded_series(arrays, truck.gearbox.ratios,
                            c.ecu_config(EcuConfig(noise=False)), seed=1)
    ratio = biased["lfe1_fuel_rate_lph"].mean() / plain["lfe1_fuel_rate_lph"].mean()
    assert ratio == pytest.approx(1.07, abs=0.005)  # LFE1 resolution 0.05 L/h
    assert c.ecu_values()["lfe1_fuel_rate_scale"] == pytest.approx(1.07)


def test_ledger_balances_with_wind_and_wet_road(truck: TruckParams) -> None:
    c = draw_conditions(2.0, truck_seed=3, trip_seed=4)
    cc = CruiseController(V, mass_kg=truck.gross_mass_kg)
    w = table(c, head=3.0, cross=-2.5, crr=1.2, aux=1.3)
    tr = simulate(c.apply(truck), ROAD, cc, 3_000.0, v0=V, world=w)
    led = tr.energy
    assert abs(led.wheel_side_residual()) < 1e-6 * led.wheel
    assert abs(led.engine_side_residual()) < 1e-4 * led.engine_positive  # as in still air


def test_drawn_world_along_a_road() -> None:
    c = draw_conditions(1.0, truck_seed=2, trip_seed=9)
    road = GradeRoad(0.01, length=20_000.0)
    w = c.along(road)
    assert w is not None
    head, cross = np.asarray(w.head), np.asarray(w.cross)
    speed = np.hypot(head, cross)
    assert speed.mean() == pytest.approx(c.wind_mean_mps, rel=0.2, abs=0.3)
    k_air = np.asarray(w.k_air)
    assert k_air[-1] < k_air[0]  # 200 m higher: thinner air
    assert w.index(-5.0) == 0 and w.index(1e9) == len(w.crr) - 1


def test_distributions_at_k1() -> None:
    cs = [draw_conditions(1.0, truck_seed=i, trip_seed=10_000 + i, draw_mass=True)
          for i in range(600)]
    wind = np.array([c.wind_mean_mps for c in cs])
    assert 2.8 <= wind.mean() <= 3.4
    mass = np.array([c.gross_mass_kg for c in cs])
    assert mass.min() >= 15_000.0 and mass.max() <= 49_000.0
    assert 25_000.0 <= mass.mean() <= 33_000.0
    assert (mass < 17_000.0).mean() > 0.05  # empty runs
    est = np.array([c.ecu_mass_kg for c in cs])
    assert np.mean(np.abs(est / mass - 1.0)) == pytest.approx(0.085, abs=0.01)
    bias = np.array([c.ecu_fuel_bias for c in cs])
    assert bias.min() >= -0.05 and bias.max() <= 0.07
    cda = np.array([c.cda_m2 for c in cs])
    assert cda.min() >= 5.1 and cda.max() <= 7.5
    assert {c.trailer for c in cs} == {"box", "curtain_sider", "tanker", "container_flatbed"}
    assert {c.tyre_class for c in cs} == {"B", "C", "D", "E"}
    amb = np.array([c.ambient_c for c in cs])
    assert amb.min() >= -20.0 and amb.max() <= 35.0
    rho = np.array([c.air_density for c in cs])
    assert rho.min() >= 0.85 and rho.max() <= 1.45
    aux = np.array([c.aux_factor for c in cs])
    assert aux.min() >= 0.65 and aux.max() <= 1.5  # 4.4 kW x: 3-7 % of the fuel


def test_k_scales_the_spread() -> None:
    def spread(k: float) -> float:
        return float(np.std([draw_conditions(k, i, i).c_rr_factor for i in range(200)]))

    assert spread(0.0) < 1e-12 < spread(0.5) < spread(1.0) < spread(2.0)
    with pytest.raises(Exception, match="K must be"):
        draw_conditions(-1.0)


def test_truck_keeps_its_tyres_and_engine_between_trips() -> None:
    a, b = draw_conditions(1.0, 7, 100), draw_conditions(1.0, 7, 101)
    assert (a.tyre_class, a.tyre_label_kg_per_t, a.fuel_map_scale, a.ecu_fuel_bias) == (
        b.tyre_class, b.tyre_label_kg_per_t, b.fuel_map_scale, b.ecu_fuel_bias)
    assert a.ambient_c != b.ambient_c
