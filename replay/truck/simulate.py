"""The fast driving function: a controller drives a plant over a road; numpy traces.

``simulate(params, road, controller, distance_m, dt=0.1)`` runs the scalar plant in a
tight loop (no bus, no frames) and returns a :class:`Trace` of the plant state at
every step. This is what the acceptance figures and the fleet generator use; the bus
path (``replay.truck.ecus.nodes``) steps the same :class:`~replay.truck.plant.Plant`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from operator import attrgetter
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from gateway.errors import ConfigError
from replay.truck.cruise import Controller
from replay.truck.params import TruckParams
from replay.truck.plant import EnergyLedger, Plant, PlantState, Road

if TYPE_CHECKING:
    from replay.truck.world import TripWorld

TRACE_FIELDS: tuple[str, ...] = (
    "t", "s", "v", "a", "gear", "selected_gear", "engine_rpm", "torque_nm", "torque_pct",
    "demand_pct", "engine_load_pct", "torque_mode", "fuel_rate_lph", "fuel_l", "altitude_m",
    "slope_rad", "brake", "retarder", "shifting", "clutch_engaged", "clutch_pressed",
    "accel_pedal_pct", "cruise_active", "set_speed_mps",
)


@dataclass
class Trace:
    """Per-step plant states as arrays (``arrays[name]``; also attributes)."""

    arrays: dict[str, NDArray[np.float64]]
    energy: EnergyLedger
    params: TruckParams
    wall_s: float
    cpu_s: float = 0.0  # process CPU time of the loop (robust on a shared machine)
    meta: dict[str, object] = field(default_factory=dict)

    def __getattr__(self, name: str) -> NDArray[np.float64]:
        try:
            return self.__dict__["arrays"][name]
        except KeyError:
            raise AttributeError(name) from None

    @property
    def distance_m(self) -> float:
        return float(self.arrays["s"][-1] - self.arrays["s"][0]) if len(self) else 0.0

    @property
    def duration_s(self) -> float:
        return float(self.arrays["t"][-1]) if len(self) else 0.0

    @property
    def fuel_total_l(self) -> float:
        return float(self.arrays["fuel_l"][-1]) if len(self) else 0.0

    def __len__(self) -> int:
        return len(self.arrays["t"])

    def summary(self) -> dict[str, float]:
        d = self.distance_m
        dur = self.duration_s
        return {
            "fuel_l": self.fuel_total_l,
            "fuel_l_per_100km": self.fuel_total_l / d * 1e5 if d > 0 else math.nan,
            "distance_m": d,
            "duration_s": dur,
            "mean_speed_mps": d / dur if dur > 0 else 0.0,
            "realtime_factor": dur / self.wall_s if self.wall_s > 0 else math.inf,
            "cpu_realtime_factor": dur / self.cpu_s if self.cpu_s > 0 else math.inf,
            "gross_mass_kg": self.params.gross_mass_kg,
        }


def simulate(
    params: TruckParams,
    road: Road,
    controller: Controller,
    distance_m: float,
    dt: float = 0.1,
    *,
    v0: float = 0.0,
    s0: float = 0.0,
    max_time_s: float | None = None,
    plant: Plant | None = None,
    world: TripWorld | None = None,
) -> Trace:
    """Drive ``distance_m`` metres (or until ``max_time_s``, default distance at
    3 m/s mean plus one hour). Returns the trace with one row per step (the first
    row is the initial state)."""
    if not distance_m > 0.0:
        raise ConfigError(f"distance must be > 0 m, got {distance_m}")
    if not dt > 0.0:
        raise ConfigError(f"time step must be > 0 s, got {dt}")
    plant = plant or Plant(params, road, v0=v0, s0=s0, world=world)
    if max_time_s is None:
        max_time_s = distance_m / 3.0 + 3600.0
    n_max = int(max_time_s / dt) + 2
    state_fields = [k for k in TRACE_FIELDS if k != "set_speed_mps"]
    get_row = attrgetter(*state_fields)
    rows: list[tuple[float, ...]] = []
    set_speeds: list[float] = []
    add_row = rows.append
    set_speed = set_speeds.append
    s_end = plant.s + distance_m
    state: PlantState = plant.state
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    set_v = 0.0
    for _ in range(n_max):
        add_row(get_row(state))
        set_speed(set_v)
        if state.s >= s_end:
            break
        cmd = controller.command(state, dt)
        set_v = cmd.set_speed_mps
        state = plant.step(
            dt, cmd.engine_demand(), brake=cmd.brake, retarder=cmd.retarder,
            clutch_pressed=cmd.clutch_pressed,
        )
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    table = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(state_fields))
    arrays = {k: table[:, i].copy() for i, k in enumerate(state_fields)}
    arrays["set_speed_mps"] = np.asarray(set_speeds, dtype=np.float64)
    return Trace(arrays=arrays, energy=plant.energy, params=params, wall_s=wall, cpu_s=cpu)
