"""When the truck's own cruise control would arrive: a schedule NPC can keep instead of
driving at the target speed.

A truck's cruise control holds its set speed where the engine can, lets gravity carry
the speed above it on descents (it asks for no fuel) until its downhill speed control
brakes at set + ``overspeed_mps``, and falls below it on climbs at full load. So on a
hilly road it is faster than its set speed: a planner that keeps the set speed as its
mean arrives later than the cruise control it replaces. :class:`CruiseReference`
integrates that behaviour over the route in the seed model's physics (the spec sheet at
the ECU's mass), ``ds`` at a time and only as far as asked; ``elapsed(s)`` is the seconds
cruise control would take from the reference's start to trip distance ``s``. The
planner's :class:`~gateway.plan.planner.Schedule` prices time by how late the trip is
against it (``planner.arrival = "cruise"``).

Pure: distances, speeds and the road are arguments; nothing reads a clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gateway.features import DS
from gateway.plan.dp import DrivelineModel
from gateway.plan.road import RouteTracker
from gateway.plan.types import PlanningError

KMH = 1.0 / 3.6
# the speeds at the next point cruise control's step is chosen from: v0 + these [m/s]
# (0.025 m/s apart; 2.5 m/s covers coasting down a 10 % grade over 50 m at 15 m/s)
STEP_OFFSETS = np.linspace(-2.5, 2.5, 201)


def cruise_step(model: DrivelineModel, v0: float, theta: float, v_set: float, cap: float,
                ds: float = DS) -> float:
    """The speed [m/s] cruise control reaches ``ds`` on from ``v0`` on slope ``theta``:
    ``v_set`` where the engine can hold it, else the speed with no fuel (on a descent,
    gravity above the set speed) or at full load (a climb), never above ``cap`` (the
    downhill control's retarder holds it there)."""
    v1 = np.maximum(v0 + STEP_OFFSETS, 1.0)
    tr = model.transitions(np.full(v1.shape, v0), v1, np.full(v1.shape, theta), ds)
    ok = np.asarray(tr.feasible, dtype=bool)
    if not ok.any():
        return float(v1[0])
    coast = ok & (np.asarray(tr.fuel_l) <= 0.0)  # no fuel: on the drag curve or braking
    v_coast = float(v1[coast].max()) if coast.any() else float(v1[0])
    v_full = float(v1[ok].max())
    return float(min(min(max(v_set, v_coast), v_full), cap))


class CruiseReference:
    """Cruise control's trip from trip distance ``s0`` at speed ``v0`` with set speed
    ``v_set`` on ``route``, integrated lazily: :meth:`elapsed` extends it as far as asked.
    Past the route's end the road is taken as flat."""

    def __init__(self, model: DrivelineModel, route: RouteTracker, v_set: float, s0: float,
                 v0: float, overspeed_mps: float = 5.0 * KMH, ds: float = DS) -> None:
        if not (math.isfinite(v_set) and v_set > 0 and math.isfinite(v0) and v0 > 0
                and math.isfinite(s0)):
            raise PlanningError(f"cruise reference needs a finite start: v_set {v_set}, "
                                f"v0 {v0}, s0 {s0}")
        self.model, self.route, self.ds = model, route, float(ds)
        self.v_set, self.s0, self.overspeed = float(v_set), float(s0), float(overspeed_mps)
        self._t = [0.0]  # cumulative seconds at s0 + k ds
        self._v = [float(v0)]

    def _extend(self) -> None:
        k = len(self._t) - 1
        s_mid = self.s0 + (k + 0.5) * self.ds
        s_end = self.s0 + (k + 1) * self.ds
        r = self.route.route
        s_route = float(self.route.route_s(s_end))
        on = r.start <= s_route <= r.end
        theta = float(r.slope(s_route)) if on else 0.0
        cap = self.v_set + self.overspeed
        if on:
            cap = min(cap, float(r.limit(self.route.route_s(s_mid))))
        v0 = self._v[-1]
        v1 = cruise_step(self.model, v0, theta, self.v_set, max(cap, 1.0), self.ds)
        self._t.append(self._t[-1] + 2.0 * self.ds / (v0 + v1))
        self._v.append(v1)

    def elapsed(self, s: float) -> float:
        """Seconds cruise control takes from ``s0`` to trip distance ``s`` (0 before s0)."""
        x = (float(s) - self.s0) / self.ds
        if not math.isfinite(x):
            raise PlanningError(f"cruise reference asked for a non-finite distance {s}")
        if x <= 0.0:
            return 0.0
        k = int(x)
        while len(self._t) < k + 2:
            self._extend()
        f = x - k
        return self._t[k] + f * (self._t[k + 1] - self._t[k])

    def speed(self, s: float) -> float:
        """Cruise control's speed at trip distance ``s`` (after :meth:`elapsed` reached it)."""
        self.elapsed(s)
        k = max(0, min(int((float(s) - self.s0) / self.ds), len(self._v) - 1))
        return self._v[k]


class CruiseArrival:
    """Starts a :class:`CruiseReference` for a schedule: the model at the truck's mass
    (``model_at(mass_kg)``, the seed model's), the route, the downhill control's overspeed."""

    def __init__(self, model_at: Callable[[float | None], DrivelineModel],
                 route: RouteTracker | None, overspeed_mps: float = 5.0 * KMH,
                 ds: float = DS) -> None:
        self.model_at, self.route = model_at, route
        self.overspeed, self.ds = float(overspeed_mps), float(ds)

    def start(self, s0: float, v0: float, v_set: float, mass_kg: float | None
              ) -> CruiseReference:
        if self.route is None:
            raise PlanningError("planner.arrival 'cruise' needs the route (planner.route)")
        return CruiseReference(self.model_at(mass_kg), self.route, v_set, s0, v0,
                               self.overspeed, self.ds)
