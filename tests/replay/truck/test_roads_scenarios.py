"""The 15 committed evaluation scenarios, the demo route, and their generator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.errors import ConfigError
from replay.truck.scenarios import HERE, demo_route, load_scenario, scenario_names
from replay.truck.scenarios import generate as gen


def test_fifteen_scenarios_of_about_10_km() -> None:
    names = scenario_names()
    assert len(names) == 15 and len(set(names)) == 15
    for name in names:
        road = load_scenario(name)
        assert 9_000 <= road.length <= 11_000, name
        assert road.max_abs_grade() <= 0.061, name


def test_scenarios_have_their_shapes() -> None:
    assert load_scenario("flat").max_abs_grade() < 0.003
    up = load_scenario("uphill_steep")
    assert up.altitude[-1] - up.altitude[0] > 150
    down = load_scenario("long_descent")
    assert down.altitude[-1] - down.altitude[0] < -250
    crest = load_scenario("crest")
    assert 3_000 < crest.s[np.argmax(crest.altitude)] < 7_000
    dip = load_scenario("dip")
    assert 3_000 < dip.s[np.argmin(dip.altitude)] < 7_000


def test_committed_files_match_generator(tmp_path: Path) -> None:
    gen.main(["--out", str(tmp_path)])
    for name in scenario_names():
        assert (tmp_path / f"{name}.csv").read_bytes() == (HERE / f"{name}.csv").read_bytes()
    assert (tmp_path / "index.json").read_text() == (HERE / "index.json").read_text()


def test_demo_and_unknown() -> None:
    demo = demo_route()
    assert demo.length == pytest.approx(10_000) and demo.total_climb() > 40
    assert load_scenario("demo").length == demo.length
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("nope")
