"""Road profiles: access, loaders (CSV, .vdri), generator determinism and realism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.errors import InputFormatError
from replay.truck.roads import (
    MAX_GRADE,
    RoadProfile,
    Terrain,
    generate_terrain,
    load_csv,
    load_road,
    load_vdri,
)
from tests.conftest import shared_path


def test_from_altitude_slope_and_altitude_vectorised() -> None:
    s = np.array([0.0, 100.0, 200.0, 300.0])
    road = RoadProfile.from_altitude(s, [0.0, 2.0, 4.0, 4.0])
    assert road.length == 300.0
    assert road.altitude_at(50.0) == pytest.approx(1.0)
    assert road.slope_at(50.0) == pytest.approx(np.arctan(0.02))
    out = road.slope_at(np.array([10.0, 150.0, 1e6]))
    assert isinstance(out, np.ndarray) and out.shape == (3,)
    assert out[2] == 0.0  # flat beyond the end
    assert road.altitude_at(-5.0) == 0.0 and road.altitude_at(1e6) == 4.0
    assert road.total_climb() == pytest.approx(4.0)


def test_from_grade_running_sum() -> None:
    road = RoadProfile.from_grade(1.0, [0.01] * 101)
    assert road.altitude_at(100.0) == pytest.approx(1.0)
    assert road.grade_at(50.0) == pytest.approx(0.01)


def test_bad_profiles_raise() -> None:
    with pytest.raises(InputFormatError):
        RoadProfile.from_altitude([0, 0, 1], [0, 1, 2])
    with pytest.raises(InputFormatError):
        RoadProfile.from_altitude([0, 1], [0, float("nan")])


def test_csv_round_trip_with_speed_limit(tmp_path: Path) -> None:
    s = np.arange(0, 1001, 10.0)
    road = RoadProfile.from_altitude(s, 5 * np.sin(s / 200), np.full(s.size, 80 / 3.6), name="x")
    path = tmp_path / "r.csv"
    road.to_csv(path)
    back = load_csv(path)
    np.testing.assert_allclose(back.altitude, road.altitude, atol=1e-3)
    assert back.speed_limit_at(500.0) == pytest.approx(80 / 3.6)
    assert load_road(path).length == road.length


def test_csv_errors(tmp_path: Path) -> None:
    p = tmp_path / "bad.csv"
    p.write_text("x,y\n1,2\n")
    with pytest.raises(InputFormatError, match="header"):
        load_csv(p)
    p.write_text("s,altitude\n0,1\n10,abc\n")
    with pytest.raises(InputFormatError, match="non-numeric"):
        load_csv(p)
    with pytest.raises(InputFormatError):
        load_road(tmp_path / "road.txt")


def test_vdri_fixture(tmp_path: Path) -> None:
    p = tmp_path / "c.vdri"
    rows = ["<s>,<v>,<grad>,<stop>"] + [f"{i},{60 if i < 100 else 80},2.0,0" for i in range(201)]
    p.write_text("\n".join(rows) + "\n")
    road = load_vdri(p)
    assert road.length == 200.0
    assert road.altitude_at(200.0) == pytest.approx(4.0)  # 2 % x 200 m
    assert road.slope_at(10.0) == pytest.approx(np.arctan(0.02))
    assert road.speed_limit_at(150.0) == pytest.approx(80 / 3.6)


def test_vecto_long_haul() -> None:
    road = load_vdri(shared_path("vecto", "Long_Haul.vdri"))
    assert 108_000 < road.length < 108_300
    assert road.max_abs_grade() < 0.07
    assert 300 < road.total_climb() < 2000


def test_generator_deterministic_by_seed() -> None:
    a = generate_terrain(50_000, seed=7)
    b = generate_terrain(50_000, seed=7)
    c = generate_terrain(50_000, seed=8)
    np.testing.assert_array_equal(a.altitude, b.altitude)
    assert not np.array_equal(a.altitude, c.altitude)


def test_generator_realistic() -> None:
    road = generate_terrain(
        200_000, seed=3, stretches=[(Terrain.MOUNTAINOUS, 100_000), (Terrain.PLAIN, 100_000)]
    )
    assert road.length == pytest.approx(200_000)
    assert road.max_abs_grade() <= MAX_GRADE + 1e-12
    mountain = road.section(0, 100_000)
    plain = road.section(110_000, 200_000)
    assert mountain.max_abs_grade() > 0.035
    assert plain.max_abs_grade() < 0.015
    assert mountain.total_climb() > 2 * plain.total_climb()
    # smooth vertical curves: K = ds / d(grade %) of at least 40 m per % (highway design)
    assert np.abs(np.diff(road.grade)).max() * 100 < 10.0 / 40.0
    # hills of 0.5-5 km: distance between sign changes of the grade
    sign = np.sign(mountain.grade)
    changes = np.nonzero(np.diff(sign))[0] * 10.0
    gaps = np.diff(changes)
    assert np.median(gaps) > 500 and np.median(gaps) < 8000


def test_then_continues_the_altitude() -> None:
    from replay.truck.scenarios import approach_road, load_scenario

    a = approach_road()
    assert a.length == 12_000.0 and a.altitude[0] == pytest.approx(a.altitude[-1], abs=1e-6)
    crest = load_scenario("crest")
    both = a.then(crest)
    assert both.length == pytest.approx(a.length + crest.length)
    assert both.altitude_at(a.length) == pytest.approx(a.altitude[-1])
    for x in (500.0, 5_000.0, 9_900.0):
        assert both.altitude_at(a.length + x) - both.altitude_at(a.length) == pytest.approx(
            crest.altitude_at(x) - crest.altitude[0])
        assert both.grade_at(a.length + x) == pytest.approx(crest.grade_at(x))
    assert both.speed_limit is None and both.name == "approach+crest"
