"""Acceptance figures of the virtual truck (issue 4), measured, never hard-coded.

``python -m replay.truck.acceptance [--vecto DIR] [--json]`` prints:
- the default truck at 40 t and 20 t on a flat road at 80 km/h cruise: L/100 km and the
  engine speed in 12th (also at 85 km/h);
- the VECTO truck in DIR (default ``../shared/data/vecto``) on its ``Long_Haul.vdri`` at
  40.0, 33.9 and 14.6 t gross against VECTO's own results (40.7, 37.0, 26.3 L/100 km);
- the plant's speed (simulated seconds per wall second) in the fast path with a human
  driver on seeded terrain (the fleet generator's use).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from replay.truck.cruise import KMH, CruiseController
from replay.truck.driver import CycleDriver
from replay.truck.params import TruckParams
from replay.truck.plant import GradeRoad
from replay.truck.simulate import simulate
from replay.truck.vecto import load_vecto_truck, read_vdri

log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]
DEFAULT_VECTO_DIR = (ROOT / ".." / "shared" / "data" / "vecto").resolve()
VECTO_REFERENCE = {40000.0: 40.7, 33900.0: 37.0, 14600.0: 26.3}  # L/100 km, VECTO's results


def flat_cruise(params: TruckParams, speed_kmh: float = 80.0, distance_m: float = 20000.0
                ) -> dict[str, float]:
    """Cruise at ``speed_kmh`` on a flat road from a rolling start; figures after 2 km."""
    tr = simulate(
        params, GradeRoad(0.0), CruiseController(speed_kmh * KMH, mass_kg=params.gross_mass_kg),
        distance_m + 2000.0, v0=speed_kmh * KMH,
    )
    sel = tr.s >= 2000.0
    i0 = int(np.argmax(sel))
    fuel = float(tr.fuel_l[-1] - tr.fuel_l[i0])
    dist = float(tr.s[-1] - tr.s[i0])
    return {
        "mass_kg": params.gross_mass_kg,
        "speed_kmh": speed_kmh,
        "fuel_l_per_100km": fuel / dist * 1e5,
        "engine_rpm": float(np.mean(tr.engine_rpm[sel])),
        "gear": float(np.median(tr.gear[sel])),
        "torque_pct": float(np.mean(tr.torque_pct[sel])),
        "realtime_factor": tr.summary()["realtime_factor"],
    }


def vecto_long_haul(vecto_dir: Path, mass_kg: float) -> dict[str, float]:
    params = load_vecto_truck(vecto_dir, mass_kg)
    cycle = read_vdri(vecto_dir / "Long_Haul.vdri")
    tr = simulate(params, cycle.road(), CycleDriver(params, cycle), cycle.length)
    sm = tr.summary()
    ref = VECTO_REFERENCE.get(mass_kg)
    out = {
        "mass_kg": mass_kg,
        "fuel_l_per_100km": sm["fuel_l_per_100km"],
        "mean_speed_kmh": sm["mean_speed_mps"] * 3.6,
        "duration_s": sm["duration_s"],
        "realtime_factor": sm["realtime_factor"],
        "shifts": float(np.count_nonzero(np.diff(tr.selected_gear))),
    }
    if ref is not None:
        out["vecto_l_per_100km"] = ref
        out["deviation_pct"] = (sm["fuel_l_per_100km"] / ref - 1.0) * 100.0
    return out


def plant_speed(distance_m: float = 50000.0) -> dict[str, float]:
    """A human driver on 50 km of seeded hilly terrain: the fleet fast path's speed."""
    from replay.truck.driver import Driver, DriverProfile
    from replay.truck.roads import generate_terrain  # the road helper's generator

    road = generate_terrain(distance_m + 5000.0, seed=3)
    params = TruckParams.default(30000.0).vary(1)
    drv = Driver(params, DriverProfile.random(5), 5, slope_ahead=road.slope_at)
    tr = simulate(params, road, drv, distance_m)
    sm = tr.summary()
    return {
        "distance_m": sm["distance_m"],
        "realtime_factor": sm["realtime_factor"],
        "cpu_realtime_factor": sm["cpu_realtime_factor"],
        "fuel_l_per_100km": sm["fuel_l_per_100km"],
        "steps": float(len(tr)),
        "us_per_step": tr.wall_s / len(tr) * 1e6,
        "cpu_us_per_step": tr.cpu_s / len(tr) * 1e6,
    }


def figures(vecto_dir: Path | None = DEFAULT_VECTO_DIR) -> dict[str, Any]:
    res: dict[str, Any] = {
        "default_flat": [
            flat_cruise(TruckParams.default(40000.0), 80.0),
            flat_cruise(TruckParams.default(20000.0), 80.0),
            flat_cruise(TruckParams.default(40000.0), 85.0),
        ]
    }
    if vecto_dir is not None and (vecto_dir / "Long_Haul.vdri").exists():
        res["vecto_long_haul"] = [vecto_long_haul(vecto_dir, m) for m in VECTO_REFERENCE]
    else:
        res["vecto_long_haul"] = f"skipped: no VECTO data at {vecto_dir}"
    res["plant_speed"] = plant_speed()
    return res


def _print(res: dict[str, Any]) -> None:
    out = sys.stdout
    out.write("Default truck, flat road, cruise (figures after 2 km):\n")
    for r in res["default_flat"]:
        out.write(
            f"  {r['mass_kg'] / 1000:5.1f} t  {r['speed_kmh']:4.0f} km/h  "
            f"{r['fuel_l_per_100km']:5.1f} L/100km  gear {r['gear']:.0f}  "
            f"{r['engine_rpm']:6.0f} rpm  {r['torque_pct']:5.1f} %  "
            f"x{r['realtime_factor']:.0f} real time\n"
        )
    ps = res["plant_speed"]
    out.write(
        f"Fleet fast path (human driver, seeded hilly road, {ps['distance_m'] / 1000:.0f} km): "
        f"x{ps['realtime_factor']:.0f} real time (wall), x{ps['cpu_realtime_factor']:.0f} "
        f"per CPU second, {ps['cpu_us_per_step']:.1f} CPU us per 0.1 s step\n"
    )
    lh = res["vecto_long_haul"]
    if isinstance(lh, str):
        out.write(f"VECTO Long Haul: {lh}\n")
        return
    out.write("VECTO generic 40 t truck on Long_Haul.vdri:\n")
    for r in lh:
        out.write(
            f"  {r['mass_kg'] / 1000:5.1f} t  {r['fuel_l_per_100km']:5.1f} L/100km "
            f"(VECTO {r.get('vecto_l_per_100km', float('nan')):.1f}, "
            f"{r.get('deviation_pct', float('nan')):+.1f} %)  "
            f"mean {r['mean_speed_kmh']:.1f} km/h  {r['shifts']:.0f} shifts  "
            f"x{r['realtime_factor']:.0f} real time\n"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m replay.truck.acceptance", description=__doc__)
    ap.add_argument("--vecto", type=Path, default=DEFAULT_VECTO_DIR, help="VECTO data folder")
    ap.add_argument("--json", action="store_true", help="print one JSON line")
    args = ap.parse_args(argv)
    res = figures(args.vecto)
    if args.json:
        sys.stdout.write(json.dumps(res) + "\n")
    else:
        _print(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
