"""Fleet history for training, like the paper's data set.

The paper's data: 4 trucks of one series, 26 trips on 4 routes of about 600-850 km
(mountainous and plain parts), more than 20,000 km, loads 18.5-36 t (mean 28.2 t),
drivers of varied skill. :func:`paper_fleet` describes such a fleet from one seed:

- trucks: the default truck varied by a few % (``TruckParams.vary``: CdA, rolling
  resistance, auxiliaries, fuel-map scale, wheel radius, tractor mass);
- routes: generated terrain (``replay.truck.roads.generate_terrain``) with mountainous,
  hilly, rolling and plain stretches and speed-limit zones (roadworks, towns); trips
  drive a route either way;
- drivers: ``replay.truck.driver.DriverProfile.random`` (set speeds, speed drift, pedal
  vs cruise, coasting, traffic slow-downs).

Each trip is simulated once (``replay.truck.simulate.simulate``) and gives two outputs:
the fast path, decoded-signal series at the bus rates exactly as the gateway decodes them
(``replay.truck.signals``) saved as ``trip_NN.npz``, and optionally MCAP logs of the
J1939 frames carrying the same samples (an excerpt per trip by default; full logs are
large). ``manifest.json`` lists every trip (truck, parameters, load, route, driver,
distance, fuel, files). Trips run in parallel worker processes; every trip has its own
seeds, so results do not depend on scheduling or the number of workers.
"""

from __future__ import annotations

import json
import logging
import math
import random
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import ConfigError, InputFormatError
from replay.executors import ExecutorSpec, run_tasks
from replay.truck.roads import KMH, RoadProfile, Terrain, generate_terrain

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
FORMAT_VERSION = 1
DEFAULT_DATA_DIR = Path("data") / "fleet"
ROAD_STEP_M = 10.0
TRUTH_STEP_S = 1.0


@dataclass(frozen=True, slots=True)
class RouteSpec:
    name: str
    length_m: float
    seed: int
    stretches: tuple[tuple[str, float], ...]  # (terrain kind, length m), in order
    description: str = ""
    limit_zones_per_100km: float = 2.0


@dataclass(frozen=True, slots=True)
class TripSpec:
    trip_id: int
    truck_id: int
    route: str
    reverse: bool
    gross_mass_kg: float
    driver_id: int
    seed: int
    distance_m: float
    start_m: float = 0.0  # where on the (possibly reversed) route the trip starts
    style: str = "random"  # who drives (STYLES); "random": DriverProfile.random


@dataclass(frozen=True, slots=True)
class FleetSpec:
    name: str
    seed: int
    truck_seeds: tuple[int, ...]
    vary_pct: float
    routes: tuple[RouteSpec, ...]
    trips: tuple[TripSpec, ...]
    driver_seeds: tuple[int, ...]
    dt_s: float = 0.1
    world_k: float = 0.0  # spread scale of the trip conditions (replay.truck.world)

    @property
    def total_distance_m(self) -> float:
        return sum(t.distance_m for t in self.trips)

    def route(self, name: str) -> RouteSpec:
        for r in self.routes:
            if r.name == name:
                return r
        raise ConfigError(f"fleet {self.name!r} has no route {name!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ------------------------------------------------------------------------------- specs
def paper_fleet(seed: int = 0, split: int = 1) -> FleetSpec:
    """4 trucks, 4 routes of 680-850 km, 26 trips, > 20,000 km, loads 18.5-36 t.

    ``split`` N > 1: the same kilometres as 26 N trips of 1/N of a route each (trip k
    drives leg ``(k // 8) % N`` of its route, forwards or reversed), each with its own
    truck, load and driver: N times as many distinct trips (what a model that reads a
    trip's own past learns from) for the same data volume and training time.
    """
    if split < 1:
        raise ConfigError(f"fleet split must be >= 1, got {split}")
    routes = _paper_routes(seed)
    driver_seeds = tuple(seed * 1000 + 500 + k for k in range(8))
    trips = _paper_trips(routes, seed, split, len(driver_seeds))
    spec = FleetSpec(
        "paper" if split == 1 else f"paper-x{split}",
        seed,
        tuple(seed * 10 + k for k in range(4)),
        3.0,
        routes,
        trips,
        driver_seeds,
    )
    if spec.total_distance_m <= 20_000 * 1000.0:  # pragma: no cover - guards the constants
        raise ConfigError("paper fleet must exceed 20,000 km")
    return spec


def _paper_routes(seed: int) -> tuple[RouteSpec, ...]:
    """The paper fleet's four routes (terrain sections, lengths, seeds)."""
    km = 1000.0
    return (
        RouteSpec(
            "route_a",
            850 * km,
            seed * 100 + 1,
            (("mountainous", 300 * km), ("hilly", 120 * km), ("plain", 430 * km)),
            "mountainous north, plain south",
        ),
        RouteSpec(
            "route_b",
            810 * km,
            seed * 100 + 2,
            (
                ("hilly", 200 * km),
                ("mountainous", 180 * km),
                ("rolling", 200 * km),
                ("plain", 230 * km),
            ),
            "large altitude changes in the north, minor in the south",
        ),
        RouteSpec(
            "route_c",
            760 * km,
            seed * 100 + 3,
            (("rolling", 250 * km), ("hilly", 260 * km), ("rolling", 250 * km)),
            "rolling and hilly throughout",
        ),
        RouteSpec(
            "route_d",
            680 * km,
            seed * 100 + 4,
            (
                ("plain", 300 * km),
                ("rolling", 180 * km),
                ("mountainous", 120 * km),
                ("plain", 80 * km),
            ),
            "mostly plain with one mountain pass",
        ),
    )


def _paper_trips(routes: tuple[RouteSpec, ...], seed: int, split: int, n_drivers: int
                 ) -> tuple[TripSpec, ...]:
    """26 ``split`` trips round the routes: truck, direction, leg, load and driver each."""
    rng = random.Random(seed)
    trips = []
    for k in range(26 * split):
        route = routes[k % 4]
        leg_m = route.length_m / split
        mass = 18_500.0 + 17_500.0 * rng.betavariate(1.3, 1.0)
        trips.append(
            TripSpec(
                trip_id=k,
                truck_id=(k + k // 4) % 4,
                route=route.name,
                reverse=(k // 4) % 2 == 1,
                gross_mass_kg=round(mass, -1),
                driver_id=rng.randrange(n_drivers),
                seed=seed * 10_000 + 7_000 + k,
                distance_m=leg_m,
                start_m=(k // 8) % split * leg_m,
            )
        )
    return tuple(trips)


def tiny_fleet(seed: int = 0) -> FleetSpec:
    """3 short trips (4 km) on 2 short routes with 2 trucks: for tests and CI."""
    km = 1000.0
    routes = (
        RouteSpec("tiny_hills", 6 * km, seed * 100 + 11, (("hilly", 6 * km),), "hilly", 0.0),
        RouteSpec("tiny_plain", 6 * km, seed * 100 + 12, (("rolling", 6 * km),), "rolling", 0.0),
    )
    trips = (
        TripSpec(0, 0, "tiny_hills", False, 36_000.0, 0, seed * 10_000 + 1, 4 * km),
        TripSpec(1, 1, "tiny_plain", False, 18_500.0, 1, seed * 10_000 + 2, 4 * km),
        TripSpec(2, 0, "tiny_hills", True, 28_000.0, 1, seed * 10_000 + 3, 4 * km),
    )
    return FleetSpec(
        "tiny",
        seed,
        (seed * 10, seed * 10 + 1),
        3.0,
        routes,
        trips,
        (seed * 1000 + 1, seed * 1000 + 2),
    )


# who drives a world-fleet trip and how often (a real fleet's mix)
STYLES: dict[str, float] = {"cc": 0.25, "eco": 0.20, "normal": 0.25, "hurried": 0.10,
                            "predictive": 0.10, "pcc": 0.10}
WORLD_TRUCKS = 40
WORLD_TRIPS = 160
WORLD_LEG_KM = (110.0, 150.0)


def world_fleet(seed: int = 0, world_k: float = 1.0, trips: int = WORLD_TRIPS,
                leg_km: tuple[float, float] = WORLD_LEG_KM) -> FleetSpec:
    """A fleet a model can learn conditions from: ``trips`` legs of 110-150 km (about
    21,000 km for 160) on the paper fleet's four routes, 40 trucks of the series (each
    its own tyres, engine, ECU, usual trailer: ``replay.truck.world``), every trip its
    own load (the long-haul payload mix, 15-49 t), weather, wind, road state and driver,
    driven by the controller mix :data:`STYLES` (cruise control; eco, normal and hurried
    drivers; a predictive driver that coasts into every descent it sees; trucks whose
    cruise is the gateway's PCC, ``replay.truck.pcc_driver``)."""
    from replay.truck.params import TruckParams
    from replay.truck.world import draw_gross_mass

    base = paper_fleet(seed)
    truck_seeds = tuple(seed * 1_000 + 1_000 + i for i in range(WORLD_TRUCKS))
    vary_pct = 3.0
    # every truck's own empty mass (its tractor is varied): a load is payload on top of it
    empty = [TruckParams.default().vary(ts, vary_pct).empty_mass_kg for ts in truck_seeds]
    rng = random.Random(f"world-fleet:{seed}")
    styles, weights = tuple(STYLES), tuple(STYLES.values())
    out = []
    for k in range(trips):
        route = base.routes[k % len(base.routes)]
        dist = rng.uniform(*leg_km) * 1000.0
        truck_id = rng.randrange(WORLD_TRUCKS)
        out.append(TripSpec(
            trip_id=k, truck_id=truck_id, route=route.name,
            reverse=rng.random() < 0.5, gross_mass_kg=draw_gross_mass(rng, empty[truck_id]),
            driver_id=k, seed=seed * 100_000 + 20_000 + k, distance_m=dist,
            start_m=rng.uniform(0.0, route.length_m - dist - 1_000.0),
            style=rng.choices(styles, weights)[0]))
    return FleetSpec(
        "world" if world_k == 1.0 else f"world-k{world_k:g}", seed, truck_seeds, vary_pct,
        base.routes,
        tuple(out), tuple(seed * 100_000 + 50_000 + k for k in range(trips)), world_k=world_k)


def fleet_for_args(tiny: bool, paper: bool, seed: int, split: int, world_k: float
                   ) -> FleetSpec:
    """The fleet ``npc fleet`` generates: tiny, paper-like or the world fleet, at K."""
    if not (math.isfinite(world_k) and world_k >= 0.0):
        raise ConfigError(f"--world must be >= 0, got {world_k}")
    if tiny:
        return replace(tiny_fleet(seed), world_k=world_k)
    if paper:
        return replace(paper_fleet(seed, split), world_k=world_k)
    return world_fleet(seed, world_k)


def style_profile(style: str, seed: int) -> Any:
    """A driver of ``style`` (:data:`STYLES`, or "random"), drawn from ``seed``."""
    from replay.truck.driver import DriverProfile

    r = random.Random(f"{style}:{seed}")
    if style in ("random", "normal"):
        return DriverProfile.random(seed)
    if style == "cc":  # cruise control throughout, no coasting of one's own
        return DriverProfile(set_speed_kmh=r.uniform(79.0, 86.0), speed_drift_kmh=0.3,
                             pedal_share=0.0, coast_per_km=0.0, coast_before_descent=0.0,
                             slowdowns_per_100km=r.uniform(0.5, 4.0),
                             overspeed_kmh=r.uniform(3.0, 5.0))
    if style == "eco":
        return DriverProfile(set_speed_kmh=r.uniform(77.0, 82.0),
                             speed_drift_kmh=r.uniform(0.5, 1.5), pedal_share=r.uniform(0.05, 0.2),
                             pedal_gain=r.uniform(0.6, 1.0), pedal_noise_pct=r.uniform(1.0, 3.0),
                             coast_per_km=r.uniform(0.08, 0.15),
                             coast_before_descent=r.uniform(0.6, 0.9),
                             slowdowns_per_100km=r.uniform(0.5, 6.0),
                             overspeed_kmh=r.uniform(6.0, 8.0))
    if style == "hurried":
        return DriverProfile(set_speed_kmh=r.uniform(86.0, 89.5),
                             speed_drift_kmh=r.uniform(1.5, 3.0), pedal_share=r.uniform(0.4, 0.7),
                             pedal_gain=r.uniform(1.5, 2.2), pedal_noise_pct=r.uniform(4.0, 8.0),
                             coast_per_km=r.uniform(0.0, 0.03), coast_before_descent=0.1,
                             slowdowns_per_100km=r.uniform(2.0, 8.0),
                             overspeed_kmh=r.uniform(3.0, 4.0))
    if style == "pcc":  # cruise whose set speed the gateway's PCC plans (run_trip)
        return DriverProfile(set_speed_kmh=r.uniform(79.0, 86.0), speed_drift_kmh=0.3,
                             pedal_share=0.0, coast_per_km=0.0, coast_before_descent=0.0,
                             slowdowns_per_100km=r.uniform(0.5, 4.0), overspeed_kmh=6.0)
    if style == "predictive":  # cruise control that coasts into every descent it sees
        return DriverProfile(set_speed_kmh=r.uniform(80.0, 85.0), speed_drift_kmh=0.3,
                             pedal_share=0.0, coast_per_km=0.0, coast_before_descent=1.0,
                             slowdowns_per_100km=r.uniform(0.5, 4.0), overspeed_kmh=5.0)
    raise ConfigError(f"unknown driving style {style!r}; known: {', '.join(STYLES)}")


def trip_conditions(spec: FleetSpec, trip: TripSpec) -> Any:
    """The trip's world: the truck's tyres and engine from its seed, the rest from the
    trip's (``replay.truck.world.draw_conditions``)."""
    from replay.truck.world import draw_conditions

    return draw_conditions(spec.world_k, spec.truck_seeds[trip.truck_id], trip.seed,
                           gross_mass_kg=trip.gross_mass_kg)


# ------------------------------------------------------------------------------- roads
def build_route(spec: RouteSpec) -> RoadProfile:
    """The route's road, with speed-limit zones (90 km/h base; 60-80 km/h zones)."""
    stretches = [(Terrain[k.upper()], L) for k, L in spec.stretches]
    road = generate_terrain(spec.length_m, spec.seed, stretches, step_m=ROAD_STEP_M, name=spec.name)
    rng = np.random.default_rng(spec.seed + 99)
    limit = np.full(road.s.size, 90.0 * KMH)
    n_zones = rng.poisson(spec.limit_zones_per_100km * spec.length_m / 100_000.0)
    for _ in range(int(n_zones)):
        start = rng.uniform(0.05, 0.95) * spec.length_m
        length = rng.uniform(1_500.0, 6_000.0)
        v = rng.choice((60.0, 70.0, 80.0)) * KMH
        sel = (road.s >= start) & (road.s < start + length)
        limit[sel] = np.minimum(limit[sel], v)
    return RoadProfile(road.s, road.altitude, road.grade, limit, road.name, dict(road.meta))


def reverse_road(road: RoadProfile) -> RoadProfile:
    """The same road driven the other way."""
    s = road.length - road.s[::-1]
    v = None if road.speed_limit is None else road.speed_limit[::-1].copy()
    return RoadProfile(
        s, road.altitude[::-1].copy(), -road.grade[::-1], v, road.name + "_rev", dict(road.meta)
    )


def trip_road(spec: FleetSpec, trip: TripSpec) -> RoadProfile:
    road = build_route(spec.route(trip.route))
    road = reverse_road(road) if trip.reverse else road
    if trip.start_m > 0:  # a leg of the route (split fleets)
        road = road.section(trip.start_m, road.length, f"{road.name}@{trip.start_m / 1000:.0f}km")
    return road


# ------------------------------------------------------------------------------- running
@dataclass(slots=True)
class FleetResult:
    out_dir: Path
    manifest: dict[str, Any]
    wall_s: float
    trips: list[dict[str, Any]] = field(default_factory=list)

    @property
    def total_distance_m(self) -> float:
        return float(sum(t["distance_m"] for t in self.trips))


def trip_params(spec: FleetSpec, trip: TripSpec) -> Any:
    """The trip's truck as it drove: the series truck varied by its seed, its load and
    the trip's conditions applied (what :func:`run_trip` simulates)."""
    return trip_conditions(spec, trip).apply(_truck(spec, trip))


def spec_from_dict(d: Mapping[str, Any]) -> FleetSpec:
    """The :class:`FleetSpec` a manifest's ``"spec"`` holds (``FleetSpec.to_dict``)."""
    try:
        routes = tuple(RouteSpec(**{**r, "stretches": tuple(tuple(x) for x in r["stretches"])})
                       for r in d["routes"])
        trips = tuple(TripSpec(**t) for t in d["trips"])
        return FleetSpec(str(d["name"]), int(d["seed"]), tuple(d["truck_seeds"]),
                         float(d["vary_pct"]), routes, trips, tuple(d["driver_seeds"]),
                         float(d.get("dt_s", 0.1)), float(d.get("world_k", 0.0)))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputFormatError(f"fleet manifest: spec is not a fleet spec: "
                               f"{type(exc).__name__}: {exc}") from exc


def trip_name(trip: TripSpec) -> str:
    """A trip's file and manifest name."""
    return f"trip_{trip.trip_id:02d}"


def _truck(spec: FleetSpec, trip: TripSpec) -> Any:
    from replay.truck.params import TruckParams

    base = TruckParams.default()
    truck = base.vary(spec.truck_seeds[trip.truck_id], spec.vary_pct)
    return truck.with_gross_mass(trip.gross_mass_kg)


def run_trip(
    spec: FleetSpec,
    trip: TripSpec,
    out_dir: Path,
    mcap: str = "excerpt",
    excerpt_s: float = 300.0,
) -> dict[str, Any]:
    """Simulate one trip and write its outputs; returns its manifest entry."""
    from replay.truck.driver import Driver
    from replay.truck.ecus.nodes import EcuConfig
    from replay.truck.signals import TraceArrays, decoded_series
    from replay.truck.simulate import simulate

    wall0 = time.perf_counter()
    cond = trip_conditions(spec, trip)
    params = trip_params(spec, trip)
    road = trip_road(spec, trip)
    profile = style_profile(trip.style, spec.driver_seeds[trip.driver_id])
    pcc = None
    if trip.style == "pcc":  # what the gateway's PCC knows: road, CVW, spec sheet
        from replay.truck.pcc_driver import PccSetSpeed

        pcc = PccSetSpeed(road, cond.ecu_mass_kg)
    driver = Driver(
        params,
        profile,
        seed=trip.seed,
        slope_ahead=road.slope_at,
        speed_limit_at=road.speed_limit_fn(),
        set_speed_plan=pcc,
    )
    trace = simulate(params, road, driver, distance_m=trip.distance_m, dt=spec.dt_s,
                     world=cond.along(road))
    ecu_cfg = cond.ecu_config(EcuConfig(seed=trip.seed))
    series = decoded_series(
        TraceArrays.from_mapping(trace.arrays), params.gearbox.ratios, ecu_cfg, seed=trip.seed
    )
    name = trip_name(trip)
    files = _write_trip_files(spec, out_dir, name, series, trace.arrays, road, params, mcap,
                              excerpt_s)
    entry = _manifest_entry(trip, name, params, road, profile, trace.summary(), spec.dt_s)
    entry["world"] = cond.to_dict()
    if pcc is not None:
        entry["pcc_driver"] = {"plans": pcc.plans, "failures": pcc.failures,
                               "mass_kg": float(pcc.model.mass_kg)}
    entry["files"] = files
    entry["wall_s"] = time.perf_counter() - wall0
    return entry


def _truth(a: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The plant's own values on a TRUTH_STEP_S grid (what the trip really did)."""
    truth_t = np.arange(0.0, float(a["t"][-1]) + 1e-9, TRUTH_STEP_S)
    truth = {
        f"truth_{k}": np.interp(truth_t, a["t"], a[k])
        for k in ("s", "v", "fuel_l", "altitude_m", "slope_rad", "gear")
    }
    truth["truth_t"] = truth_t
    return truth


def _write_trip_files(spec: FleetSpec, out_dir: Path, name: str, series: dict[str, Any],
                      arrays: Mapping[str, np.ndarray], road: Any, params: Any, mcap: str,
                      excerpt_s: float) -> dict[str, Any]:
    """NAME.npz (series, truth, road) and, unless ``mcap`` is "none", NAME.mcap (the
    frames up to ``excerpt_s`` or all); the manifest's ``files`` entry."""
    from replay.truck.ecus.nodes import ec1_payload

    npz = out_dir / f"{name}.npz"
    np.savez_compressed(
        npz,
        **series,
        **_truth(arrays),
        road_s=road.s,
        road_altitude=road.altitude,
        road_grade=road.grade,
        road_speed_limit=road.speed_limit if road.speed_limit is not None else np.zeros(0),
    )
    files: dict[str, Any] = {"npz": npz.name}
    if mcap != "none":
        t_to = excerpt_s if mcap == "excerpt" else math.inf
        mcap_path = out_dir / f"{name}.mcap"
        frames = _write_mcap(
            mcap_path, series, t_to, {"trip": name, "fleet": spec.name}, ec1_payload(params)
        )
        files["mcap"] = mcap_path.name
        files["mcap_frames"] = frames
        files["mcap_until_s"] = None if math.isinf(t_to) else t_to
    return files


def _manifest_entry(trip: TripSpec, name: str, params: Any, road: Any, profile: Any,
                    summ: dict[str, Any], dt_s: float) -> dict[str, Any]:
    """What the manifest says of one trip: truck, load, route, driver, figures."""
    return {
        "trip_id": trip.trip_id,
        "name": name,
        "truck_id": trip.truck_id,
        "truck": {
            "name": params.name,
            "cda_m2": params.cda_m2,
            "c_rr": params.c_rr,
            "aux_power_kw": params.aux_power_kw,
            "wheel_radius_m": params.wheel_radius_m,
            "tractor_mass_kg": params.tractor_mass_kg,
            "meta": params.meta,
        },
        "gross_mass_kg": params.gross_mass_kg,
        "payload_kg": params.payload_kg,
        "route": trip.route,
        "reverse": trip.reverse,
        "road": road.name,
        "driver_id": trip.driver_id,
        "driver": asdict(profile),
        "style": trip.style,
        "seed": trip.seed,
        "distance_m": summ["distance_m"],
        "duration_s": summ["duration_s"],
        "fuel_l": summ["fuel_l"],
        "fuel_l_per_100km": summ["fuel_l_per_100km"],
        "mean_speed_mps": summ["mean_speed_mps"],
        "dt_s": dt_s,
    }


def _write_mcap(
    path: Path, series: dict[str, np.ndarray], t_to: float, meta: dict[str, str], ec1: bytes
) -> int:
    from replay.mcap.writer import RecordingWriter
    from replay.truck.ecus.frames import DBC_PATH
    from replay.truck.runners import _to_message
    from replay.truck.signals import frames_from_series

    w = RecordingWriter.create(path, metadata={"source": "npc fleet", **meta}, dbc_path=DBC_PATH)
    n = 0
    try:
        for f in frames_from_series(series, t_to=t_to, ec1=ec1):
            w.write_frame(_to_message(f), "rx")
            n += 1
    finally:
        w.close()
    return n


def _run_one(args: tuple[FleetSpec, TripSpec, Path, str, float]) -> dict[str, Any]:
    return run_trip(*args)


def generate(
    spec: FleetSpec,
    out_dir: Path | str = DEFAULT_DATA_DIR,
    *,
    workers: int = 2,
    mcap: str = "excerpt",
    excerpt_s: float = 300.0,
    trips: Sequence[int] | None = None,
    executor: ExecutorSpec | None = None,
) -> FleetResult:
    """Simulate the fleet's trips (all, or the ``trips`` ids) into ``out_dir``, on
    ``executor`` (default: ``workers`` local processes)."""
    if mcap not in ("none", "excerpt", "full"):
        raise ConfigError(f"mcap must be none, excerpt or full, got {mcap!r}")
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    todo = [t for t in spec.trips if trips is None or t.trip_id in trips]
    if not todo:
        raise ConfigError("no trips selected")
    for t in todo:  # every trip's truck and load before any simulation: a bad spec is
        try:        # an error now, not after minutes of other trips
            _truck(spec, t)
        except ConfigError as exc:
            raise ConfigError(f"trip {t.trip_id}: {exc}") from exc
    todo.sort(key=lambda t: -t.distance_m)  # longest first: better load balance
    jobs = [(spec, t, out, mcap, excerpt_s) for t in todo]
    wall0 = time.perf_counter()
    where = executor or ExecutorSpec("local", workers)
    if where.kind == "local" and len(jobs) == 1:
        where = ExecutorSpec("local", 1)
    # workers stop with this process, on SIGTERM too (replay.executors)
    results = list(run_tasks(_run_one, jobs, where, start_method="fork"))
    wall = time.perf_counter() - wall0
    results.sort(key=lambda r: r["trip_id"])
    dist = sum(r["distance_m"] for r in results)
    fuel = sum(r["fuel_l"] for r in results)
    manifest = {
        "format_version": FORMAT_VERSION,
        "fleet": spec.name,
        "seed": spec.seed,
        "spec": spec.to_dict(),
        "trips": results,
        "totals": {
            "trips": len(results),
            "distance_m": dist,
            "fuel_l": fuel,
            "fuel_l_per_100km": fuel / dist * 1e5 if dist > 0 else None,
            "duration_s": sum(r["duration_s"] for r in results),
            "mean_gross_mass_kg": float(np.mean([r["gross_mass_kg"] for r in results])),
            "gross_mass_range_kg": [min(r["gross_mass_kg"] for r in results),
                                    max(r["gross_mass_kg"] for r in results)],
            "pcc_plans": sum(r.get("pcc_driver", {}).get("plans", 0) for r in results),
            "pcc_failures": sum(r.get("pcc_driver", {}).get("failures", 0) for r in results),
        },
        "by_style": by_style(results),
        "generation": {"wall_s": wall, "workers": workers, "mcap": mcap, "excerpt_s": excerpt_s},
        "controller_mix": {s: sum(1 for r in results if r.get("style") == s)
                           for s in sorted({r.get("style") for r in results})},
        "world_k": spec.world_k,
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return FleetResult(out, manifest, wall, results)


def by_style(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per controller style: trips, km and CPU seconds of simulation (``wall_s`` of the
    trips, each in one worker): what each part of the mix costs to generate."""
    out: dict[str, dict[str, float]] = {}
    for r in results:
        row = out.setdefault(str(r.get("style")), {"trips": 0, "km": 0.0, "cpu_s": 0.0})
        row["trips"] += 1
        row["km"] += r["distance_m"] / 1000.0
        row["cpu_s"] += float(r.get("wall_s", 0.0))
    return dict(sorted(out.items()))


# ------------------------------------------------------------------------------- reading
def load_manifest(data_dir: Path | str = DEFAULT_DATA_DIR) -> dict[str, Any]:
    path = Path(data_dir) / MANIFEST
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputFormatError(f"cannot read fleet manifest {path}: {exc}") from exc
    if data.get("format_version") != FORMAT_VERSION:
        raise InputFormatError(f"{path}: unsupported fleet format {data.get('format_version')}")
    return data


def load_trip(path: Path | str) -> dict[str, np.ndarray]:
    """All arrays of one trip file (series, truth_*, road_*)."""
    try:
        with np.load(Path(path)) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputFormatError(f"cannot read fleet trip {path}: {exc}") from exc


def iter_trips(
    data_dir: Path | str = DEFAULT_DATA_DIR,
) -> Iterator[tuple[dict[str, Any], dict[str, np.ndarray]]]:
    """(manifest entry, arrays) for every trip of a generated fleet."""
    d = Path(data_dir)
    for entry in load_manifest(d)["trips"]:
        yield entry, load_trip(d / entry["files"]["npz"])


def accumulator_rows(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Update rows for ``gateway.plan.accumulate.accumulate_arrays`` from a trip's series:
    wheel speed (CCVS1), actual torque and engine speed (EEC1), fuel rate (LFE1)."""
    from gateway.plan.accumulate import SignalSeries, rows_from_signals

    return rows_from_signals(
        SignalSeries(arrays["ccvs1_t"], arrays["ccvs1_wheel_speed_mps"]),
        SignalSeries(arrays["eec1_t"], arrays["eec1_actual_torque_pct"]),
        SignalSeries(arrays["eec1_t"], arrays["eec1_engine_speed_rpm"]),
        SignalSeries(arrays["lfe1_t"], arrays["lfe1_fuel_rate_lph"]),
    )


def road_slope_fn(arrays: dict[str, np.ndarray]) -> Any:
    """The trip's road slope [rad] over trip distance (vectorised), for the accumulator."""
    s, g = arrays["road_s"], arrays["road_grade"]

    def slope(x: float | np.ndarray) -> float | np.ndarray:
        out = np.arctan(np.interp(x, s, g, left=0.0, right=0.0))
        return float(out) if np.ndim(out) == 0 else out

    return slope
