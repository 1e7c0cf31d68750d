"""The 15 evaluation scenarios (about 10 km each) and the built-in demo route.

The CSV files next to this module are generated once by ``python -m
replay.truck.scenarios.generate`` and committed; ``index.json`` lists them with a description
and statistics. ``load_scenario(name)`` returns a :class:`replay.truck.roads.RoadProfile`.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np

from gateway.errors import ConfigError
from replay.truck.roads import RoadProfile, load_csv

HERE = Path(__file__).resolve().parent
DEMO = "demo"


@cache
def index() -> tuple[dict[str, object], ...]:
    """The scenario index (name, file, description, length_m, climb_m, ...)."""
    data = json.loads((HERE / "index.json").read_text())
    return tuple(data["scenarios"])


def scenario_names() -> tuple[str, ...]:
    return tuple(str(e["name"]) for e in index())


def demo_route(length_m: float = 10_000.0, step_m: float = 10.0) -> RoadProfile:
    """A built-in hilly 10 km route: a 3 % hill, a valley and rolling waves (analytic)."""
    s = np.arange(0.0, length_m + step_m / 2, step_m)
    x = s / length_m
    z = (
        35.0 * np.exp(-(((x - 0.25) / 0.09) ** 2))
        - 25.0 * np.exp(-(((x - 0.55) / 0.08) ** 2))
        + 6.0 * np.sin(2 * np.pi * (x - 0.7) * 6.0) * np.clip((x - 0.7) / 0.04, 0.0, 1.0)
        + 200.0
    )
    return RoadProfile.from_altitude(s, z, name=DEMO)


# the approach: varied grades (so the gateway's past sampler finds different working
# conditions), net zero climb, 12 km, ending on the flat
APPROACH_SEGMENTS: tuple[tuple[float, float], ...] = (
    (500, 0.0), (1500, 1.5), (1000, -1.0), (1500, 2.5), (1500, -2.5), (1000, 1.0),
    (1500, -1.5), (1500, 3.0), (1500, -3.0), (500, 0.0),
)


def approach_road() -> RoadProfile:
    """The 12 km stretch an evaluation drives before its scenario (see ``replay.eval.table2``)."""
    from replay.truck.scenarios.generate import from_template

    return from_template("approach", APPROACH_SEGMENTS)


def load_scenario(name: str) -> RoadProfile:
    """A scenario by name (see ``scenario_names()``), or ``"demo"`` for the demo route."""
    if name == DEMO:
        return demo_route()
    for entry in index():
        if entry["name"] == name:
            return load_csv(HERE / str(entry["file"]), name=name)
    raise ConfigError(f"unknown scenario {name!r}; known: {', '.join((*scenario_names(), DEMO))}")
