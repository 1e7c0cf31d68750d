"""VECTO readers on our own invented fixture, and on ../shared/data/vecto when present."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.errors import InputFormatError
from replay.truck.driver import CycleDriver
from replay.truck.simulate import simulate
from replay.truck.vecto import (
    fit_gear_loss,
    load_vecto_truck,
    read_json,
    read_vdri,
    read_vfld,
    read_vmap,
    read_vtlm,
    vecto_rolling_resistance,
)

MINI = Path(__file__).resolve().parents[2] / "fixtures" / "vecto_mini"


def test_json_with_bom_and_errors(tmp_path: Path) -> None:
    assert (MINI / "mini.vveh").read_bytes().startswith(b"\xef\xbb\xbf")
    body = read_json(MINI / "mini.vveh")
    assert body["CdA"] == 4.5
    bad = tmp_path / "bad.vveh"
    bad.write_text("\ufeff{not json", encoding="utf-8")
    with pytest.raises(InputFormatError, match="not JSON"):
        read_json(bad)
    with pytest.raises(InputFormatError, match="cannot read"):
        read_json(tmp_path / "missing.vveh")


def test_curves_maps_and_loss_fit() -> None:
    full, drag, pt1 = read_vfld(MINI / "mini.vfld")
    assert full(1000.0) == 1200.0 and full(800.0) == pytest.approx(1000.0)
    assert drag(2200.0) == -220.0 and pt1 == 0.5
    pts = read_vmap(MINI / "mini.vmap")
    n_lines = len((MINI / "mini.vmap").read_text(encoding="utf-8-sig").splitlines())
    assert pts.shape[1] == 3 and len(pts) == n_lines - 1
    model, rms = fit_gear_loss(read_vtlm(MINI / "gear.vtlm"))
    assert rms < 1e-6
    assert model.c0_nm == pytest.approx(5.0) and model.c1_nm_per_rpm == pytest.approx(0.002)
    assert model.k_pos == pytest.approx(0.02) and model.k_neg == pytest.approx(0.02)


def test_mini_truck_parameters() -> None:
    t = load_vecto_truck(MINI)
    assert t.gross_mass_kg == pytest.approx(12000.0)  # curb + loading, rigid: no trailer
    assert t.trailer_mass_kg == 0.0
    assert t.cda_m2 == 4.5 and t.wheel_radius_m == pytest.approx(0.45)
    assert t.gearbox.ratios == (6.0, 4.0, 2.7, 1.8, 1.3, 1.0) and t.gearbox.axle_ratio == 3.5
    assert t.gearbox.shift_time_s == 0.8 and t.gearbox.torque_reserve == pytest.approx(0.15)
    assert t.engine.idle_rpm == 600.0 and t.engine.reference_torque_nm == 1200.0
    assert t.engine.inertia_kgm2 == 3.0 and t.engine.displacement_l == pytest.approx(7.7)
    # fuel map: the grid reproduces every map point, 0 at the drag curve
    for n, tq, g in read_vmap(MINI / "mini.vmap"):
        assert t.engine.fuel_map(n, tq) == pytest.approx(g, abs=0.05)
    assert t.engine.fuel_map(1000.0, -120.0) == 0.0
    # RRC: load-dependent, exactly the ISO value at Fz_ISO per wheel
    assert 0.0070 < t.c_rr < 0.0075
    axles = read_json(MINI / "mini.vveh")["AxleConfig"]["Axles"]
    m_iso = 30000.0 / 9.81 / 0.4 * 2  # front axle at Fz_ISO per wheel
    rr_light = vecto_rolling_resistance(axles, 8000.0, trailer=False)
    assert rr_light > vecto_rolling_resistance(axles, m_iso, trailer=False)
    heavier = load_vecto_truck(MINI / "mini.vecto", mass_kg=16000.0)
    assert heavier.payload_kg == pytest.approx(16000.0 - 9000.0)


def test_vdri_reader_altitude_and_road(tmp_path: Path) -> None:
    c = read_vdri(MINI / "mini.vdri")
    assert c.length == 3000.0 and len(c.s) == 3001
    alt = c.altitude()
    assert alt[1000] == pytest.approx(10.0) and alt[2000] == pytest.approx(-10.0)
    assert alt[-1] == pytest.approx(-10.0 + 0.5 / 100 * 1000)
    road = c.road()
    assert road.slope_at(500.0) == pytest.approx(np.arctan(0.01))
    assert road.altitude_at(1500.0) == pytest.approx(0.0)
    assert np.allclose(road.slope_at(np.array([10.0, 1500.0])), np.arctan([0.01, -0.02]))
    assert list(np.flatnonzero(c.stop_s)) == [0, 1500]
    bad = tmp_path / "bad.vdri"
    bad.write_text("<s>,<v>,<grad>,<stop>\n0,10,0,0\n0,10,0,0\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match="increase"):
        read_vdri(bad)
    bad.write_text("<s>,<v>,<grad>,<stop>\n0,10,x,0\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match=":2"):
        read_vdri(bad)


def test_mini_truck_drives_its_cycle_with_stops() -> None:
    t = load_vecto_truck(MINI)
    c = read_vdri(MINI / "mini.vdri")
    tr = simulate(t, c.road(), CycleDriver(t, c), c.length, max_time_s=1200.0)
    assert tr.s[-1] >= c.length
    near_stop = np.abs(tr.s - 1500.0) < 10.0
    stopped = near_stop & (tr.v == 0.0)
    assert stopped.sum() * 0.1 >= 3.0  # waited its stop time at 1500 m
    assert np.max(tr.v) < (50.0 + 5.0 + 4.0) / 3.6
    assert 5.0 < tr.summary()["fuel_l_per_100km"] < 60.0


def test_generic_vecto_truck(vecto_dir: Path) -> None:
    t = load_vecto_truck(vecto_dir, 40000.0)
    assert t.gearbox.n_gears == 12 and t.gearbox.axle_ratio == 2.59
    assert t.gearbox.ratios[0] == 14.93 and t.gearbox.ratios[-1] == 1.0
    assert max(t.engine.full_load.y) == 2300.0 and t.engine.idle_rpm == 560.0
    assert t.cda_m2 == pytest.approx(6.2985) and t.wheel_radius_m == pytest.approx(0.4882675)
    assert 0.0055 <= t.c_rr <= 0.0065
    assert t.tractor_mass_kg == 7100.0 and t.trailer_mass_kg == 7500.0
    for name, rms in t.meta["loss_fit_rms_nm"].items():
        assert rms < 3.0, name
    assert t.engine.fuel_map(1200.0, 1400.0) == pytest.approx(32431.0, abs=1.0)


@pytest.mark.slow
def test_generic_truck_long_haul_within_10_percent_of_vecto(vecto_dir: Path) -> None:
    c = read_vdri(vecto_dir / "Long_Haul.vdri")
    assert 107_000 < c.length < 109_000
    t = load_vecto_truck(vecto_dir, 40000.0)
    tr = simulate(t, c.road(), CycleDriver(t, c), c.length)
    sm = tr.summary()
    assert sm["fuel_l_per_100km"] == pytest.approx(40.7, rel=0.10)
    assert 70.0 <= sm["mean_speed_mps"] * 3.6 <= 78.0
