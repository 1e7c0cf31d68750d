"""Fleet trucks whose cruise set speed is the gateway's PCC (``replay.truck.pcc_driver``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from replay.truck.fleet import run_trip, style_profile, tiny_fleet
from replay.truck.pcc_driver import PccSetSpeed


class _Road:
    """A test road: ``altitude_at`` from a function of distance."""

    def __init__(self, altitude, length: float = 20_000.0) -> None:
        self._altitude = altitude
        self.length = length

    def altitude_at(self, s):
        return self._altitude(np.asarray(s, dtype=np.float64))


def test_flat_road_holds_the_set_speed() -> None:
    pcc = PccSetSpeed(_Road(lambda s: 0.0 * s), 30_000.0)
    assert pcc(0.0, 22.0, 22.0) == pytest.approx(22.0, abs=0.05)
    assert (pcc.plans, pcc.failures) == (1, 0)


def test_a_crest_ahead_lowers_the_set_speed() -> None:
    crest = _Road(lambda s: np.where(s < 1000.0, 0.03 * s, 30.0 - 0.03 * (s - 1000.0)))
    pcc = PccSetSpeed(crest, 30_000.0)
    assert pcc(0.0, 22.0, 22.0) < 21.8  # lets the speed sag before the crest


def test_the_mass_is_what_the_ecu_reports() -> None:
    """PCC's physics: the spec sheet with the ECU's mass (CVW), or the nominal mass."""
    assert PccSetSpeed(_Road(lambda s: 0.0 * s), 31_234.0).model.mass_kg == 31_234.0
    nominal = PccSetSpeed(_Road(lambda s: 0.0 * s), None).model.mass_kg
    assert nominal == pytest.approx(40_000.0)


def test_a_set_speed_outside_the_window_is_kept_and_counted() -> None:
    """Traffic slow-downs ask for 40-70 km/h: PCC's window has nothing there."""
    pcc = PccSetSpeed(_Road(lambda s: 0.0 * s), 30_000.0)
    assert pcc(0.0, 12.0, 12.0) == 12.0
    assert (pcc.plans, pcc.failures) == (0, 1)


def test_pcc_style_profile_is_plain_cruise() -> None:
    prof = style_profile("pcc", 3)
    assert prof.pedal_share == 0.0 and prof.coast_per_km == 0.0
    assert prof.coast_before_descent == 0.0


def test_a_pcc_driven_trip_plans_every_50_m_and_differs_from_cruise(tmp_path: Path) -> None:
    spec = tiny_fleet(0)
    base = spec.trips[0]  # tiny_hills: 4 km of hills
    entries = {}
    for style in ("cc", "pcc"):
        trip = replace(base, style=style)
        out = tmp_path / style
        out.mkdir()
        entries[style] = (run_trip(spec, trip, out, mcap="none"), out)
    pcc_entry = entries["pcc"][0]
    info = pcc_entry["pcc_driver"]
    assert info["failures"] == 0
    assert info["plans"] == pytest.approx(base.distance_m / 50.0, abs=3)
    assert info["mass_kg"] != pytest.approx(pcc_entry["gross_mass_kg"], abs=1.0)  # the ECU's
    assert "pcc_driver" not in entries["cc"][0]
    v = {k: dict(np.load(d / e["files"]["npz"]))["truth_v"] for k, (e, d) in entries.items()}
    n = min(v["cc"].size, v["pcc"].size)
    assert np.max(np.abs(v["pcc"][:n] - v["cc"][:n])) > 0.3  # the plan moved the speed
