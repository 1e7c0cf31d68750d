"""Fleet history: the paper-like spec, tiny-mode determinism by seed, npz/MCAP parity,
and series the pipeline's batch accumulator can turn into primitives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.errors import ConfigError
from gateway.j1939.decode import FrameDecoder
from gateway.plan.accumulate import accumulate_arrays
from replay.mcap.replay import replay_frames
from replay.truck.fleet import (
    accumulator_rows,
    build_route,
    generate,
    iter_trips,
    load_manifest,
    paper_fleet,
    reverse_road,
    road_slope_fn,
    tiny_fleet,
    trip_road,
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fleet") / "a"
    generate(tiny_fleet(seed=3), out, workers=2, mcap="excerpt", excerpt_s=60.0)
    return out


def test_paper_spec_matches_the_data_set() -> None:
    spec = paper_fleet(0)
    assert len(spec.trips) == 26 and len(spec.routes) == 4 and len(spec.truck_seeds) == 4
    assert spec.total_distance_m > 20_000_000
    assert all(600_000 <= r.length_m <= 850_000 for r in spec.routes)
    masses = [t.gross_mass_kg for t in spec.trips]
    assert min(masses) >= 18_500 and max(masses) <= 36_000
    assert 26_000 < np.mean(masses) < 30_500  # the paper: average 28.2 t
    assert len({t.truck_id for t in spec.trips}) == 4
    assert len({(t.truck_id, t.route) for t in spec.trips}) > 4  # trucks share routes
    assert len({t.driver_id for t in spec.trips}) >= 5
    assert paper_fleet(0) == spec and paper_fleet(1) != spec


def test_route_has_mountainous_and_plain_parts() -> None:
    road = build_route(paper_fleet(0).route("route_a"))
    assert road.length == pytest.approx(850_000)
    north, south = road.section(0, 300_000), road.section(420_000, 850_000)
    assert north.total_climb() / 300 > 4 * south.total_climb() / 430  # climb per km
    assert north.max_abs_grade() > 0.04 and south.max_abs_grade() < 0.015
    assert road.speed_limit is not None and road.speed_limit.min() < 85 / 3.6
    back = reverse_road(road)
    assert back.altitude_at(0.0) == pytest.approx(road.altitude_at(road.length))
    assert back.slope_at(1000.0) == pytest.approx(-road.slope_at(road.length - 1000.0), abs=1e-6)


def test_manifest(tiny: Path) -> None:
    m = load_manifest(tiny)
    assert m["totals"]["trips"] == 3 and len(m["trips"]) == 3
    for e in m["trips"]:
        assert e["distance_m"] == pytest.approx(4000, abs=30)
        assert 15 < e["fuel_l_per_100km"] < 80
        assert {"npz", "mcap"} <= set(e["files"]) and (tiny / e["files"]["npz"]).exists()
        assert e["truck"]["name"].startswith("default~") and e["driver"]["set_speed_kmh"] > 70
    assert {e["gross_mass_kg"] for e in m["trips"]} == {36_000.0, 18_500.0, 28_000.0}


def test_series_rates_and_quantisation(tiny: Path) -> None:
    _, a = next(iter_trips(tiny))
    for key, period in (
        ("eec1_t", 0.02),
        ("eec2_t", 0.05),
        ("lfe1_t", 0.1),
        ("ccvs1_t", 0.1),
        ("etc2_t", 0.1),
        ("vds_t", 0.1),
        ("vdhr_t", 1.0),
    ):
        assert np.allclose(np.diff(a[key]), period), key
    assert np.allclose(
        a["eec1_engine_speed_rpm"] / 0.125, np.round(a["eec1_engine_speed_rpm"] / 0.125)
    )
    kmh = a["ccvs1_wheel_speed_mps"] * 3.6 * 256
    assert np.allclose(kmh, np.round(kmh), atol=1e-6)
    assert np.allclose(a["eec1_actual_torque_pct"] * 8, np.round(a["eec1_actual_torque_pct"] * 8))
    # the decoded distance follows the ground truth
    v = np.interp(a["truth_t"], a["ccvs1_t"], a["ccvs1_wheel_speed_mps"])
    assert np.trapezoid(v, a["truth_t"]) == pytest.approx(a["truth_s"][-1], rel=0.01)


def test_tiny_deterministic_by_seed(tiny: Path, tmp_path: Path) -> None:
    generate(tiny_fleet(seed=3), tmp_path / "b", workers=1, mcap="none", trips=[1])
    generate(tiny_fleet(seed=4), tmp_path / "c", workers=1, mcap="none", trips=[1])
    a = dict(np.load(tiny / "trip_01.npz"))
    b = dict(np.load(tmp_path / "b" / "trip_01.npz"))
    c = dict(np.load(tmp_path / "c" / "trip_01.npz"))
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not np.array_equal(a["road_altitude"], c["road_altitude"])


def test_mcap_excerpt_decodes_to_the_series(tiny: Path) -> None:
    """Parity: the frames in the MCAP decode (gateway FrameDecoder) to the npz samples."""
    entry, a = next(iter_trips(tiny))
    dec = FrameDecoder()
    got: dict[str, list[tuple[float, float | None]]] = {"EEC1": [], "CCVS1": [], "LFE1": []}
    n = 0
    for msg in replay_frames(tiny / entry["files"]["mcap"]):
        n += 1
        d = dec.decode(msg.timestamp, msg.arbitration_id, bytes(msg.data))
        if d is None:
            continue
        if d.name == "EEC1":
            got["EEC1"].append((d.t, d.signals["EngineSpeed"]))
        elif d.name == "CCVS1" and d.sa == 0:
            got["CCVS1"].append((d.t, d.signals["WheelBasedVehicleSpeed"]))
        elif d.name == "LFE1":
            got["LFE1"].append((d.t, d.signals["EngineFuelRate"]))
    assert n == entry["files"]["mcap_frames"] and dec.counts.unknown_pgn == 0
    assert dec.counts.rejected_total() == 0
    for name, key, conv in (
        ("EEC1", "eec1_engine_speed_rpm", 1.0),
        ("CCVS1", "ccvs1_wheel_speed_mps", 3.6),
        ("LFE1", "lfe1_fuel_rate_lph", 1.0),
    ):
        t = np.array([x[0] for x in got[name]])
        vals = np.array([x[1] for x in got[name]], dtype=float)
        ref_t = a[key.split("_")[0] + "_t"]
        k = len(t)
        assert k > 100
        np.testing.assert_allclose(t, ref_t[:k], atol=1e-6)
        np.testing.assert_allclose(vals, a[key][:k] * conv, rtol=0, atol=1e-9)
    # address claims and EC1 by BAM are in the log too, as the rig sends them
    assert dec.state.reference_torque_nm.value == 2300.0
    assert dec.counts.reassembled_decoded >= 10
    # the decoder's state carries the actual torque = SPN 513 + 4154 as in the series
    assert dec.state.actual_torque_pct.value == pytest.approx(
        a["eec1_actual_torque_pct"][len(got["EEC1"]) - 1]
    )


def test_batch_accumulator_builds_primitives(tiny: Path) -> None:
    entry, a = next(iter_trips(tiny))
    prims = accumulate_arrays(**accumulator_rows(a), road=road_slope_fn(a))
    assert len(prims) == pytest.approx(entry["distance_m"] / 50, abs=3)
    m = prims.matrix()
    valid = prims.valid
    assert valid.mean() > 0.9
    f_total = float(m[valid, 5].sum())
    assert f_total == pytest.approx(entry["fuel_l"], rel=0.1)


def test_split_fleet_same_km_more_trips() -> None:
    """--split 2: twice the trips, each half a route, every leg and direction driven."""
    base, split = paper_fleet(0), paper_fleet(0, split=2)
    assert split.name == "paper-x2" and len(split.trips) == 52
    assert split.total_distance_m == pytest.approx(
        sum(r.length_m for r in base.routes) * 13 / 2)
    assert split.total_distance_m > 20_000_000
    legs = {(t.route, t.reverse, t.start_m) for t in split.trips}
    assert len(legs) == 16  # 4 routes x 2 directions x 2 legs
    assert all(t.distance_m == split.route(t.route).length_m / 2 for t in split.trips)
    assert paper_fleet(0, split=1) == base  # split 1 is the paper fleet, unchanged
    with pytest.raises(ConfigError):
        paper_fleet(0, split=0)


def test_trip_leg_road_starts_mid_route() -> None:
    spec = paper_fleet(0, split=2)
    trip = next(t for t in spec.trips if t.start_m > 0 and t.reverse)
    full = reverse_road(build_route(spec.route(trip.route)))
    leg = trip_road(spec, trip)
    assert leg.length == pytest.approx(full.length - trip.start_m)
    for s in (0.0, 1234.0, 100_000.0):
        assert leg.altitude_at(s) == pytest.approx(full.altitude_at(trip.start_m + s))


def test_world_fleet_spec() -> None:
    from replay.truck.fleet import STYLES, world_fleet

    spec = world_fleet(0)
    assert len(spec.trips) >= 150 and spec.total_distance_m >= 20_000_000.0
    assert len({t.truck_id for t in spec.trips}) >= 35
    masses = [t.gross_mass_kg for t in spec.trips]
    assert min(masses) >= 15_000.0 and max(masses) <= 49_000.0 and max(masses) > 40_000.0
    assert {t.style for t in spec.trips} == set(STYLES)
    assert len({t.seed for t in spec.trips}) == len(spec.trips)
    for t in spec.trips:
        assert t.start_m >= 0.0 and t.start_m + t.distance_m < spec.route(t.route).length_m
    assert world_fleet(0) == spec and world_fleet(1) != spec


def test_world_fleet_loads_sit_on_each_trucks_own_empty_mass() -> None:
    """A sibling's tractor is up to 3 % heavier than the series': an empty run of that
    truck must still weigh at least its empty mass (the first full run stopped at trip
    ~114 on 15,180 kg against 15,186 kg)."""
    from replay.truck.fleet import _truck, world_fleet

    for seed in (0, 1, 2):
        spec = world_fleet(seed)
        for trip in spec.trips:
            assert _truck(spec, trip).gross_mass_kg == pytest.approx(trip.gross_mass_kg)


def test_a_trip_whose_load_cannot_be_built_fails_before_any_simulation(tmp_path: Path) -> None:
    from dataclasses import replace

    spec = tiny_fleet(0)
    bad = replace(spec, trips=(*spec.trips[:1], replace(spec.trips[1], gross_mass_kg=9_000.0)))
    with pytest.raises(ConfigError, match="trip 1: gross mass 9000 kg is below the empty"):
        generate(bad, tmp_path, workers=1, mcap="none")
    assert not list(tmp_path.glob("*.npz"))  # nothing simulated


def test_drawn_gross_mass_never_rounds_below_the_empty_mass() -> None:
    import random

    from replay.truck.world import draw_gross_mass

    rng = random.Random(5)
    for empty in (15_184.0, 15_186.0, 14_655.0, 15_555.5):
        assert min(draw_gross_mass(rng, empty) for _ in range(2000)) >= empty


def test_world_fleet_small_run(tmp_path: Path) -> None:
    from replay.truck.fleet import world_fleet

    spec = world_fleet(2, 1.0, trips=2, leg_km=(2.0, 2.5))
    res = generate(spec, tmp_path, workers=1, mcap="none")
    m = load_manifest(tmp_path)
    assert m["world_k"] == 1.0 and sum(m["controller_mix"].values()) == 2
    assert {k: v["trips"] for k, v in m["by_style"].items()} == m["controller_mix"]
    assert sum(v["km"] for v in m["by_style"].values()) == pytest.approx(
        m["totals"]["distance_m"] / 1000.0)
    lo, hi = m["totals"]["gross_mass_range_kg"]
    assert lo <= m["totals"]["mean_gross_mass_kg"] <= hi
    for entry in m["trips"]:
        w = entry["world"]
        assert w["k"] == 1.0 and w["gross_mass_kg"] == entry["gross_mass_kg"]
        assert entry["style"] in m["controller_mix"]
        a = dict(np.load(tmp_path / entry["files"]["npz"]))
        # the fleet data carry the ECU's fuel figure; the manifest's fuel is the truth
        burnt = a["truth_fuel_l"][-1] - a["truth_fuel_l"][0]
        reported = np.trapezoid(a["lfe1_fuel_rate_lph"], a["lfe1_t"]) / 3600.0
        assert reported / burnt == pytest.approx(1.0 + w["ecu_fuel_bias"], abs=0.03)
    assert len(res.trips) == 2
