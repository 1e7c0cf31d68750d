"""The world a trip drives in: seeded per-trip conditions with a spread scale K.

One module owns the world. :func:`draw_conditions` draws a :class:`TripConditions` from
public figures (sources in ``docs/virtual_truck.md`` and ``../shared/docs/WORLD-FACTS.md``):

* rolling resistance: the tyre set's EU label class for C3 tyres, B-E (4.1-8.0 kg/t,
  label value at 25 °C), +0.7 % per °C below 25 °C (cold rubber), tread wear (up to -9 %),
  wet stretches of the route x 1.10-1.20;
* air: density ``p / (R T)`` from the trip's ambient temperature and barometric pressure
  (site altitude 0-600 m, weather +/- 1 kPa), falling with the road's altitude;
* wind: a per-trip mean speed (Rayleigh, i.e. Weibull k = 2, mean 3.1 m/s), a direction
  that drifts slowly along the route (random walk), gusts (15 % turbulence, 200 m
  correlation); drag uses the air speed along the truck, yaw raises Cd by 3 % per degree
  (up to 15°: wind-averaged Cd about +15 %);
* trailer type (box, curtain-sider, tanker, container/flatbed) and its CdA (5.2-7.5 m^2);
* auxiliaries 3-7 % of the fuel (x 0.65-1.5 of the series' 4.4 kW), varying within a trip;
* engine: fuel-map scale +/- 3 % per engine; the ECU's fuel-rate report (LFE1) biased per
  truck by -5 ... +7 %;
* gross mass 15-49 t from a long-haul payload mix (empty runs, volume loads, heavy loads),
  the ECU's own mass estimate (8.5 % mean absolute error), ambient temperature and
  barometric pressure (what CVW and AMB carry).

K scales every spread but the mass: ``K = 0`` is exactly what the PCC assumes (nominal
box-trailer CdA, nominal c_rr, standard air, still air, the series' auxiliaries and map;
:meth:`TripConditions.apply` returns the truck unchanged but its mass and
:meth:`TripConditions.along` returns None, so the plant runs today's arithmetic); ``K = 1``
the figures above (the default); ``K = 2`` harsh. Multiplicative quantities scale in log
space (factor ** K), additive ones linearly (nominal + K x deviation).

Truck-level draws (tyres, wear, engine, ECU bias, usual trailer) come from ``truck_seed``,
trip-level ones (load, weather, wind, wet road, auxiliaries, mass estimate) from
``trip_seed``: a fleet truck keeps its tyres and engine from trip to trip.
"""

from __future__ import annotations

import math
import random
from array import array
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol

import numpy as np

from gateway.errors import ConfigError
from replay.truck.params import FuelMap, TruckParams

R_AIR = 287.05  # [J/(kg K)]
NOMINAL_AMBIENT_C = 15.0
NOMINAL_CRR = 0.006  # what the PCC's spec sheet says (label ~5.6 kg/t at 25 °C, at 15 °C)
NOMINAL_CDA_M2 = 5.8  # box trailer, the PCC's spec sheet
NOMINAL_AIR_DENSITY = 1.188  # the series' standard air (15 °C, 98.26 kPa)
NOMINAL_BARO_KPA = NOMINAL_AIR_DENSITY * R_AIR * (NOMINAL_AMBIENT_C + 273.15) / 1000.0
CRR_PER_C = 0.007  # +0.7 % per °C below 25 °C
LABEL_TEMP_C = 25.0
SCALE_HEIGHT_M = 8434.0
GRID_M = 10.0  # resolution of the along-route tables

# EU label classes for C3 tyres [kg/t] and how often a long-haul fleet buys them
TYRE_CLASSES: dict[str, tuple[float, float]] = {
    "B": (4.1, 5.0), "C": (5.1, 6.0), "D": (6.1, 7.0), "E": (7.1, 8.0)}
TYRE_WEIGHTS: tuple[float, ...] = (0.30, 0.35, 0.25, 0.10)
# trailer types: (CdA [m^2], share of a long-haul fleet)
TRAILERS: dict[str, tuple[float, float]] = {
    "box": (5.8, 0.40), "curtain_sider": (6.3, 0.35), "tanker": (5.4, 0.10),
    "container_flatbed": (7.0, 0.15)}
CDA_RANGE_M2 = (5.2, 7.5)
WIND_MEAN_MPS = 3.1
WIND_WEIBULL_K = 2.0
GUST_INTENSITY = 0.15
GUST_LENGTH_M = 200.0
WIND_DRIFT_DEG_PER_SQRT_KM = 15.0
AUX_FACTOR_RANGE = (0.65, 1.5)  # x 4.4 kW: 3-7 % of the fuel
AUX_SWING = 0.25  # within-trip variation (fan, compressor cycles), relative
FUEL_MAP_SCALE_PCT = 3.0
ECU_FUEL_BIAS_RANGE = (-0.05, 0.07)
MASS_ERROR_PCT = 8.5
GROSS_RANGE_KG = (15_000.0, 49_000.0)


class _Road(Protocol):
    @property
    def length(self) -> float: ...

    def altitude_at(self, s: float) -> float: ...


@dataclass(frozen=True, slots=True)
class TripConditions:
    """One trip's world. Factors are against the series' nominal values (1.0 = nominal);
    absolute figures are for reports. ``ecu_*`` is what the truck's ECUs report."""

    k: float
    truck_seed: int
    trip_seed: int
    tyre_class: str
    tyre_label_kg_per_t: float
    tread_wear_factor: float
    ambient_c: float
    baro_kpa: float
    air_density: float
    wind_mean_mps: float
    wind_dir_deg: float  # where the wind blows from, against the truck's heading
    wet_share: float  # share of the route that is wet
    wet_factor: float
    trailer: str
    cda_m2: float
    aux_factor: float
    fuel_map_scale: float
    ecu_fuel_bias: float  # LFE1 reports true fuel rate x (1 + bias)
    gross_mass_kg: float | None = None
    ecu_mass_kg: float | None = None  # the ECU's estimate (CVW, SPN 1760)
    mass_error_pct: float = MASS_ERROR_PCT
    aux_swing: float = 0.0  # within-trip auxiliary variation, relative (K x 0.25)

    # --- factors the plant applies ------------------------------------------------------
    @property
    def c_rr_factor(self) -> float:
        """Dry-road c_rr against the nominal (label, temperature, wear), at this K."""
        temp = 1.0 + CRR_PER_C * (LABEL_TEMP_C - self.ambient_c)
        return self.tyre_label_kg_per_t / 1000.0 * temp * self.tread_wear_factor / NOMINAL_CRR

    @property
    def cda_factor(self) -> float:
        return self.cda_m2 / NOMINAL_CDA_M2

    @property
    def air_factor(self) -> float:
        return self.air_density / NOMINAL_AIR_DENSITY

    def apply(self, params: TruckParams) -> TruckParams:
        """The truck of this trip: the static conditions on ``params`` (loaded to
        ``gross_mass_kg`` when drawn). K = 0: ``params`` itself but the mass."""
        p = params if self.gross_mass_kg is None else params.with_gross_mass(self.gross_mass_kg)
        if self.k == 0.0:
            return p
        fm = p.engine.fuel_map
        k_fuel = self.fuel_map_scale
        fuel_map = FuelMap(fm.speeds, fm.torques,
                           tuple(tuple(g * k_fuel for g in row) for row in fm.gph))
        return replace(
            p, engine=replace(p.engine, fuel_map=fuel_map),
            c_rr=p.c_rr * self.c_rr_factor, cda_m2=p.cda_m2 * self.cda_factor,
            air_density=p.air_density * self.air_factor,
            aux_power_kw=p.aux_power_kw * self.aux_factor,
            meta={**p.meta, "world_k": self.k, "trip_seed": self.trip_seed},
        )

    def along(self, road: _Road) -> TripWorld | None:
        """What varies along the route (wet stretches, wind, gusts, altitude's air,
        auxiliaries), tabulated for the plant; None at K = 0 (nothing varies)."""
        if self.k == 0.0:
            return None
        return TripWorld.build(self, road)

    # --- what the ECUs broadcast (CVW, AMB, LFE1) ---------------------------------------
    def ecu_values(self) -> dict[str, float | None]:
        """The trip's values as the truck's ECUs report them: gross combination weight
        estimate (CVW, PGN 65136) [kg], ambient air temperature and barometric pressure
        (AMB, PGN 65269) [°C, kPa], and the LFE1 fuel-rate scale."""
        return {"cvw_gross_mass_kg": self.ecu_mass_kg, "amb_ambient_c": self.ambient_c,
                "amb_baro_kpa": self.baro_kpa, "lfe1_fuel_rate_scale": 1.0 + self.ecu_fuel_bias}

    def ecu_config(self, base: Any) -> Any:
        """``base`` (a ``replay.truck.ecus.nodes.EcuConfig``) with this trip's ECU values."""
        return replace(base, fuel_rate_scale=1.0 + self.ecu_fuel_bias,
                       gross_mass_estimate_kg=self.ecu_mass_kg, ambient_c=self.ambient_c,
                       baro_kpa=self.baro_kpa)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update({"c_rr_factor": self.c_rr_factor, "cda_factor": self.cda_factor,
                  "air_factor": self.air_factor,
                  "c_rr_dry": NOMINAL_CRR * self.c_rr_factor})
        return d


# --- drawing -------------------------------------------------------------------------------


def draw_gross_mass(rng: random.Random, empty_kg: float = 15_100.0) -> float:
    """Gross mass [kg] of a long-haul trip: 12 % empty runs (0-1.5 t payload), 48 %
    volume-limited loads (payload about 12 +/- 4.5 t), 40 % heavy loads (22 +/- 4 t),
    within 15-49 t. Mean about 30 t (the paper's fleet: 17.7-51.85 t, mean 28.2 t)."""
    u = rng.random()
    if u < 0.12:
        payload = rng.uniform(0.0, 1500.0)
    elif u < 0.60:
        payload = rng.gauss(12_000.0, 4_500.0)
    else:
        payload = rng.gauss(22_000.0, 4_000.0)
    lo, hi = GROSS_RANGE_KG
    floor = max(lo, empty_kg)  # an empty run weighs what the truck weighs
    gross = round(min(max(empty_kg + max(payload, 0.0), floor), hi), -1)
    return gross if gross >= floor else gross + 10.0  # rounded to 10 kg, never below it


def ecu_mass_estimate(true_mass_kg: float, error_pct: float, seed: int) -> float:
    """The ECU's mass estimate: off by ``error_pct`` % x U(0.5, 1.5), random sign (a mean
    absolute error of ``error_pct`` %; the paper measured 8.5 %)."""
    from gateway.plan.pcc import estimate_mass

    return estimate_mass(true_mass_kg, error_pct, seed=seed)


def _log_scaled(x: float, k: float) -> float:
    return math.exp(k * math.log(x))


def _truck_draws(rng: random.Random) -> dict[str, Any]:
    cls = rng.choices(tuple(TYRE_CLASSES), TYRE_WEIGHTS)[0]
    lo, hi = TYRE_CLASSES[cls]
    trailer = rng.choices(tuple(TRAILERS), tuple(w for _, w in TRAILERS.values()))[0]
    return {
        "tyre_class": cls, "label": rng.uniform(lo, hi),
        "wear": 1.0 - 0.06 * rng.uniform(0.0, 1.5),  # -6 % at half tread
        "trailer": trailer, "cda": TRAILERS[trailer][0] * (1.0 + rng.uniform(-0.04, 0.04)),
        "fuel": 1.0 + rng.uniform(-1.0, 1.0) * FUEL_MAP_SCALE_PCT / 100.0,
        "bias": rng.uniform(*ECU_FUEL_BIAS_RANGE),
    }


def _trip_draws(rng: random.Random) -> dict[str, Any]:
    ambient = min(max(rng.gauss(11.0, 9.0), -20.0), 35.0)  # central Europe, all seasons
    site_m = rng.uniform(0.0, 600.0)
    baro = 101.325 * (1.0 - 2.25577e-5 * site_m) ** 5.25588 + rng.gauss(0.0, 1.0)
    wind = rng.weibullvariate(WIND_MEAN_MPS / math.gamma(1.0 + 1.0 / WIND_WEIBULL_K),
                              WIND_WEIBULL_K)
    wet = rng.random() < 0.35
    return {
        "ambient": ambient, "baro": baro, "wind": wind, "dir": rng.uniform(0.0, 360.0),
        "wet_share": rng.uniform(0.1, 0.7) if wet else 0.0,
        "wet_factor": rng.uniform(1.10, 1.20), "aux": rng.uniform(*AUX_FACTOR_RANGE),
    }


def draw_conditions(k: float = 1.0, truck_seed: int = 0, trip_seed: int = 0, *,
                    gross_mass_kg: float | None = None, draw_mass: bool = False,
                    mass_error_pct: float = MASS_ERROR_PCT,
                    empty_mass_kg: float = 15_100.0) -> TripConditions:
    """A trip's conditions at spread scale ``k`` (>= 0). The mass: ``gross_mass_kg``
    when given, else drawn from the long-haul mix when ``draw_mass``, else left to the
    truck (None); the ECU's estimate of it is seeded by ``trip_seed``."""
    if not (math.isfinite(k) and k >= 0.0):
        raise ConfigError(f"world scale K must be >= 0, got {k}")
    tr = _truck_draws(random.Random(f"truck:{truck_seed}"))
    rng = random.Random(f"trip:{trip_seed}")
    tp = _trip_draws(rng)
    if gross_mass_kg is None and draw_mass:
        gross_mass_kg = draw_gross_mass(rng, empty_mass_kg)
    ambient = NOMINAL_AMBIENT_C + k * (tp["ambient"] - NOMINAL_AMBIENT_C)
    baro = NOMINAL_BARO_KPA + k * (tp["baro"] - NOMINAL_BARO_KPA)
    # the label and wear against the nominal, temperature as its own term (at 15 °C the
    # nominal c_rr is the label's x 1.07): each scaled by K
    nominal_label = NOMINAL_CRR * 1000.0 / (1.0 + CRR_PER_C * (LABEL_TEMP_C - NOMINAL_AMBIENT_C))
    label = nominal_label * _log_scaled(tr["label"] / nominal_label, k)
    rho = baro * 1000.0 / (R_AIR * (ambient + 273.15))
    est = None
    if gross_mass_kg is not None:
        est = ecu_mass_estimate(gross_mass_kg, mass_error_pct, seed=trip_seed)
    return TripConditions(
        k=float(k), truck_seed=int(truck_seed), trip_seed=int(trip_seed),
        tyre_class=tr["tyre_class"], tyre_label_kg_per_t=label,
        tread_wear_factor=_log_scaled(tr["wear"], k), ambient_c=ambient, baro_kpa=baro,
        air_density=NOMINAL_AIR_DENSITY if k == 0.0 else rho,
        wind_mean_mps=k * tp["wind"], wind_dir_deg=tp["dir"],
        wet_share=tp["wet_share"] if k > 0.0 else 0.0,
        wet_factor=1.0 + k * (tp["wet_factor"] - 1.0),
        trailer=tr["trailer"],
        cda_m2=NOMINAL_CDA_M2 * _log_scaled(tr["cda"] / NOMINAL_CDA_M2, k),
        aux_factor=max(0.2, 1.0 + k * (tp["aux"] - 1.0)),
        fuel_map_scale=1.0 + k * (tr["fuel"] - 1.0), ecu_fuel_bias=k * tr["bias"],
        gross_mass_kg=gross_mass_kg, ecu_mass_kg=est, mass_error_pct=mass_error_pct,
        aux_swing=k * AUX_SWING,
    )


# --- along the route ---------------------------------------------------------------------------


class TripWorld:
    """The trip's conditions along the route on a 10 m grid, read by the plant each step:
    c_rr multiplier (wet stretches), air-drag constant ``0.5 rho(s) CdA`` as a multiplier
    of the truck's own (altitude), head- and crosswind [m/s] (positive headwind blows
    against the truck), auxiliary power multiplier. Beyond the table: its last value."""

    __slots__ = ("_n", "aux", "cond", "cross", "crr", "head", "k_air")

    def __init__(self, cond: TripConditions, crr: np.ndarray, k_air: np.ndarray,
                 head: np.ndarray, cross: np.ndarray, aux: np.ndarray) -> None:
        self.cond = cond
        self.crr = array("d", crr)
        self.k_air = array("d", k_air)
        self.head = array("d", head)
        self.cross = array("d", cross)
        self.aux = array("d", aux)
        self._n = len(self.crr) - 1

    def index(self, s: float) -> int:
        i = int(s * (1.0 / GRID_M))
        return 0 if i < 0 else (i if i < self._n else self._n)

    @staticmethod
    def build(cond: TripConditions, road: _Road) -> TripWorld:
        length = float(road.length)
        if not (math.isfinite(length) and length > 0.0) or length > 5e7:
            length = 2.0e6  # unbounded test roads: 2,000 km of world
        n = int(length / GRID_M) + 2
        s = np.arange(n) * GRID_M
        rng = np.random.default_rng(cond.trip_seed + 7_919)
        wet = _wet_mask(rng, n, cond.wet_share)
        crr = np.where(wet, cond.wet_factor, 1.0)
        try:
            z = np.asarray([road.altitude_at(float(x)) for x in s[:: 10]], dtype=np.float64)
            z = np.interp(s, s[:: 10], z)
        except (TypeError, ValueError):
            z = np.zeros(n)
        k_air = np.exp(-cond.k * (z - z[0]) / SCALE_HEIGHT_M)
        head, cross = _wind(rng, n, cond)
        aux = _aux(rng, n, cond.aux_swing)
        return TripWorld(cond, crr, k_air, head, cross, aux)


def _wet_mask(rng: np.random.Generator, n: int, share: float) -> np.ndarray:
    """Wet stretches covering about ``share`` of the route, 2-15 km each."""
    wet = np.zeros(n, dtype=bool)
    if share <= 0.0:
        return wet
    covered = 0
    while covered < share * n:
        length = int(rng.uniform(2_000.0, 15_000.0) / GRID_M)
        start = int(rng.uniform(0, n))
        wet[start:start + length] = True
        covered = int(wet.sum())
        if covered >= n:
            break
    return wet


def _ar1(rng: np.random.Generator, n: int, corr_m: float) -> np.ndarray:
    """Unit-variance AR(1) noise on the grid with correlation length ``corr_m``."""
    a = math.exp(-GRID_M / corr_m)
    e = rng.standard_normal(n) * math.sqrt(1.0 - a * a)
    out = np.empty(n)
    x = rng.standard_normal()
    for i in range(n):  # a plain loop: once per trip, about 1 us per 10 m
        x = a * x + e[i]
        out[i] = x
    return out


def _wind(rng: np.random.Generator, n: int, cond: TripConditions) -> tuple[np.ndarray, np.ndarray]:
    drift = np.cumsum(rng.standard_normal(n)) * (
        WIND_DRIFT_DEG_PER_SQRT_KM * math.sqrt(GRID_M / 1000.0))
    direction = np.radians(cond.wind_dir_deg + drift)
    gust_h = _ar1(rng, n, GUST_LENGTH_M) * GUST_INTENSITY * cond.wind_mean_mps
    gust_c = _ar1(rng, n, GUST_LENGTH_M) * GUST_INTENSITY * cond.wind_mean_mps
    u = cond.wind_mean_mps
    return u * np.cos(direction) + gust_h, u * np.sin(direction) + gust_c


def _aux(rng: np.random.Generator, n: int, swing: float) -> np.ndarray:
    """Auxiliary power multiplier: steps every 0.5-3 km (compressor, fan, A/C cycling)."""
    out = np.ones(n)
    i = 0
    while i < n:
        length = int(rng.uniform(500.0, 3_000.0) / GRID_M)
        out[i:i + length] = max(0.3, 1.0 + swing * rng.uniform(-1.0, 1.0))
        i += length
    return out
