"""Windows from the fleet fast path equal those from the same trip's full J1939 MCAP.

The fast path (decoded-signal series -> ``accumulate_arrays``) and the recorded log
(MCAP frames -> ``FrameDecoder`` -> ``DistanceAccumulator``) must give the same
training windows within quantisation.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gateway.errors import InputFormatError

pytest.importorskip("replay.truck.fleet")

from models.dataset import (
    DatasetConfig,
    build_windows,
    load_windows,
    trips_from_fleet,
    trips_from_logs,
)
from replay.truck import fleet


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory) -> Path:
    base = fleet.tiny_fleet(0)
    km = 1000.0
    spec = replace(
        base,
        routes=(fleet.RouteSpec("parity_hills", 9 * km, 11, (("hilly", 9 * km),), "hilly", 0.0),),
        trips=(fleet.TripSpec(0, 0, "parity_hills", False, 30_000.0, 0, 1, 6.5 * km),),
    )
    out = tmp_path_factory.mktemp("fleet")
    fleet.generate(spec, out, workers=1, mcap="full")
    return out


def test_fast_path_equals_full_mcap(fleet_dir: Path) -> None:
    (fast,) = trips_from_fleet(fleet_dir)
    arrays = fleet.load_trip(fleet_dir / "trip_00.npz")
    (logged,) = trips_from_logs([fleet_dir / "trip_00.mcap"],
                                roads={"trip_00.mcap": fleet.road_slope_fn(arrays)})
    a, b = fast.prims, logged.prims
    n = min(len(a), len(b))
    assert n > 100 and abs(len(a) - len(b)) <= 1
    np.testing.assert_allclose(a.s_end[:n], b.s_end[:n])
    np.testing.assert_array_equal(a.valid[:n], b.valid[:n])
    # the trip's first segment starts at each path's first update (address claim frames
    # come before the first EEC1 in the log): compare from the second point on
    ma, mb = a.matrix()[1:n], b.matrix()[1:n]
    np.testing.assert_allclose(ma[:, 0], mb[:, 0], atol=0.05)  # v within 0.05 m/s
    np.testing.assert_allclose(ma[:, 2], mb[:, 2], atol=1e-9)  # same road
    np.testing.assert_allclose(ma[:, 3], mb[:, 3], atol=0.5)  # torque, 1/8 % steps
    np.testing.assert_allclose(ma[:, 4], mb[:, 4], atol=1.0)  # rpm, 1/8 rpm steps
    fuel_a, fuel_b = ma[:, 5].sum(), mb[:, 5].sum()
    assert abs(fuel_a - fuel_b) <= 0.01 * fuel_a

    cfg = DatasetConfig(stride=2, holdout_truck=None)
    wa = build_windows([fast], cfg)
    wb = build_windows([replace(logged, name=fast.name, truck=fast.truck)], cfg)
    assert len(wa) == len(wb) > 0
    np.testing.assert_array_equal(wa.start, wb.start)
    later = np.flatnonzero(wa.start > 0)  # windows that do not contain the first point
    assert later.size > 0
    for x, y in zip(wa.gather(later), wb.gather(later), strict=True):
        np.testing.assert_allclose(x[..., :3], y[..., :3], atol=0.05)
        np.testing.assert_allclose(x[..., 3], y[..., 3], atol=0.5)
        np.testing.assert_allclose(x[..., 4], y[..., 4], atol=1.0)


def test_fleet_directory_loads_and_caches(fleet_dir: Path) -> None:
    cfg = DatasetConfig(stride=2, holdout_truck=None)
    ws = load_windows(fleet_dir, cfg)
    assert len(ws) > 0 and ws.trips[0]["truck"] == "truck0"
    assert list(fleet_dir.glob(".npc-windows-*.npz"))
    assert load_windows(fleet_dir, cfg).digest() == ws.digest()


def test_the_manifest_gross_mass_is_checked(fleet_dir: Path, tmp_path: Path) -> None:
    """The fleet manifest's mass reaches the trip (the mass loss's target); a bad one is
    a clear error naming the trip, not a trip silently trained without its mass."""
    import json
    import shutil

    (fast,) = trips_from_fleet(fleet_dir)
    assert fast.info["gross_mass_kg"] == 30_000.0
    manifest = json.loads((fleet_dir / fleet.MANIFEST).read_text())
    manifest["trips"][0]["gross_mass_kg"] = "30 t"
    (tmp_path / fleet.MANIFEST).write_text(json.dumps(manifest))
    shutil.copy(fleet_dir / "trip_00.npz", tmp_path)
    name = manifest["trips"][0]["name"]
    with pytest.raises(InputFormatError, match=rf"manifest: {name}: gross_mass_kg must be"):
        trips_from_fleet(tmp_path)
