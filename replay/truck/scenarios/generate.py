"""Generate the 15 evaluation scenarios (committed CSV files) and their index.

Run once (the output is committed; re-running reproduces it byte for byte)::

    python -m replay.truck.scenarios.generate   # writes replay/truck/scenarios/*.{csv,json}
    python -m replay.truck.scenarios.generate --out DIR  # somewhere else

Each scenario is about 10 km (the paper's 15 scenarios total 875 km over 6 target speeds,
about 9.7 km each). Most are drawn from grade templates (segment length, grade %) that are
smoothed into vertical curves; two mixed ones come from the seeded terrain generator.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from replay.truck.roads import RoadProfile, Terrain, generate_terrain, smooth_box

log = logging.getLogger(__name__)

HERE = Path(__file__).resolve().parent
STEP_M = 10.0
CURVE_M = 300.0
ALT0 = 200.0

# name -> (description, [(segment length m, grade %), ...]) ; totals are 10 km
TEMPLATES: dict[str, tuple[str, list[tuple[float, float]]]] = {
    "flat": (
        "flat road with imperceptible +/-0.2 % waves",
        [(2500, 0.2), (2500, -0.2), (2500, 0.15), (2500, -0.15)],
    ),
    "uphill_gentle": ("steady 1.5-2 % climb", [(1000, 0.0), (4000, 1.5), (4000, 2.0), (1000, 0.0)]),
    "uphill_steep": ("4-5 % climb of 5 km", [(1500, 0.0), (2000, 4.0), (3000, 5.0), (3500, 0.5)]),
    "downhill_gentle": (
        "steady 1.5-2 % descent",
        [(1000, 0.0), (4000, -1.5), (4000, -2.0), (1000, 0.0)],
    ),
    "downhill_steep": (
        "4-5 % descent of 5 km",
        [(1500, 0.0), (2000, -4.0), (3000, -5.0), (3500, -0.5)],
    ),
    "crest": ("one hill: 3 % up, 3 % down", [(1000, 0.0), (4000, 3.0), (4000, -3.0), (1000, 0.0)]),
    "dip": ("one valley: 3 % down, 3 % up", [(1000, 0.0), (4000, -3.0), (4000, 3.0), (1000, 0.0)]),
    "undulating_short": (
        "short rolling hills, +/-2 % every 700 m",
        [(500, 0.0)] + [(700, 2.0 if i % 2 == 0 else -2.0) for i in range(13)] + [(400, 0.0)],
    ),
    "undulating_long": (
        "long rolling hills, +/-2.5 % every 2 km",
        [(1000, 2.5), (2000, -2.5), (2000, 2.5), (2000, -2.5), (2000, 2.5), (1000, -2.5)],
    ),
    "long_climb": (
        "10 km of 2.5-3.5 % climbing",
        [(500, 0.0), (3000, 2.5), (3500, 3.5), (3000, 2.5)],
    ),
    "long_descent": (
        "10 km of 2.5-3.5 % descending",
        [(500, 0.0), (3000, -2.5), (3500, -3.5), (3000, -2.5)],
    ),
    "double_crest": (
        "two hills of 2 km at 3.5 %",
        [(1000, 0.0), (2000, 3.5), (2000, -3.5), (1000, 0.0), (2000, 3.5), (2000, -3.5)],
    ),
    "step_climb": (
        "climb in steps: 3 % ramps between flat shelves",
        [(1000, 0.0), (1500, 3.0), (1500, 0.0), (1500, 3.0), (1500, 0.0), (1500, 3.0), (1500, 0.0)],
    ),
}
# name -> (description, seed, stretches)
GENERATED: dict[str, tuple[str, int, list[tuple[str, float]]]] = {
    "mixed_hilly": ("generated hilly terrain", 1510, [("hilly", 10_000.0)]),
    "mixed_mountain": (
        "generated mountain then plain",
        1502,
        [("mountainous", 6_000.0), ("plain", 4_000.0)],
    ),
}
NAMES: tuple[str, ...] = (*TEMPLATES, *GENERATED)


def from_template(name: str, segments: Sequence[tuple[float, float]]) -> RoadProfile:
    grade = np.concatenate([np.full(round(L / STEP_M), g / 100.0) for L, g in segments])
    grade = np.append(grade, grade[-1])
    w = round(CURVE_M / STEP_M)
    grade = smooth_box(smooth_box(grade, w), w)
    return RoadProfile.from_grade(STEP_M, grade, ALT0, name=name)


def build(name: str) -> tuple[RoadProfile, str]:
    if name in TEMPLATES:
        desc, segs = TEMPLATES[name]
        return from_template(name, segs), desc
    desc, seed, stretches = GENERATED[name]
    parts = [(Terrain[k.upper()], L) for k, L in stretches]
    road = generate_terrain(
        10_000.0, seed, parts, step_m=STEP_M, altitude0=ALT0, curve_m=CURVE_M, name=name
    )
    return road, desc


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=HERE, help="output folder (default: package)")
    args = p.parse_args(argv)
    index = []
    for name in NAMES:
        road, desc = build(name)
        road.to_csv(args.out / f"{name}.csv", precision=3)
        index.append(
            {
                "name": name,
                "file": f"{name}.csv",
                "description": desc,
                "length_m": round(road.length, 1),
                "climb_m": round(road.total_climb(), 1),
                "descent_m": round(road.total_descent(), 1),
                "max_grade_pct": round(100 * road.max_abs_grade(), 2),
            }
        )
    (args.out / "index.json").write_text(json.dumps({"scenarios": index}, indent=1) + "\n")
    print(f"wrote {len(index)} scenarios to {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
