"""The on-vehicle route: altitude profile, position along it and the 3 km look-ahead.

A ``Route`` is an altitude profile ``z(s)`` (metres over route distance, strictly
increasing ``s``) and optionally a speed limit per node (a step function: the limit of
the last node at or before ``s``). Slope is ``atan(dz/ds)`` with ``dz/ds`` from
``numpy.gradient`` at the nodes, linearly interpolated between them.

A ``RouteTracker`` maps the accumulator's trip distance to the route distance with an
offset (``route_s = offset + trip_s``), set at the route start or from the odometer
(VDHR) and, for planning, returns a ``LookAhead``: altitude at the 61 points
``0, 50, ..., 3000 m`` ahead and slope and speed limit at the 60 end points. Off the
route (before its start, past its end) the state says so; near the end the look-ahead
is extended flat (altitude held, slope 0) and marked incomplete.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from gateway.errors import InputFormatError
from gateway.features import DS, L_F


class RouteState(Enum):
    ON_ROUTE = "on_route"  # the whole look-ahead lies on the route
    NEAR_END = "near_end"  # on the route, but the look-ahead runs past its end
    PAST_END = "past_end"  # beyond the last point of the route
    BEFORE_START = "before_start"  # before the first point of the route


@dataclass(frozen=True)
class Route:
    s: np.ndarray  # route distance of the nodes [m], strictly increasing
    z: np.ndarray  # altitude [m]
    speed_limit: np.ndarray | None = None  # [m/s] per node (step function), None = none
    name: str = ""

    def __post_init__(self) -> None:
        s = np.asarray(self.s, dtype=np.float64).reshape(-1)
        z = np.asarray(self.z, dtype=np.float64).reshape(-1)
        if s.size < 2 or s.shape != z.shape:
            raise InputFormatError(f"route {self.name!r}: need >= 2 points of (s, z) of equal "
                                   f"length, got {s.size} and {z.size}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(z))):
            raise InputFormatError(f"route {self.name!r}: s and z must be finite")
        if np.any(np.diff(s) <= 0):
            raise InputFormatError(f"route {self.name!r}: s must be strictly increasing")
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "_grad", np.gradient(z, s))
        if self.speed_limit is not None:
            lim = np.asarray(self.speed_limit, dtype=np.float64).reshape(-1)
            if lim.shape != s.shape or np.any(~(lim > 0)):
                raise InputFormatError(f"route {self.name!r}: speed limits must be > 0, one "
                                       "per point")
            object.__setattr__(self, "speed_limit", lim)

    # -- constructors --------------------------------------------------------------------
    @staticmethod
    def from_arrays(s, z, speed_limit=None, name: str = "") -> Route:
        return Route(np.asarray(s), np.asarray(z), None if speed_limit is None
                     else np.asarray(speed_limit), name)

    @staticmethod
    def from_grade(s, grade_pct, z0: float = 0.0, name: str = "") -> Route:
        """From a grade profile (percent per node, like VECTO cycles): z = z0 + cumsum."""
        s = np.asarray(s, dtype=np.float64)
        g = np.asarray(grade_pct, dtype=np.float64) / 100.0
        z = z0 + np.concatenate(([0.0], np.cumsum(g[:-1] * np.diff(s))))
        return Route(s, z, None, name)

    @staticmethod
    def from_csv(path: str | Path) -> Route:
        """CSV with a header ``s,z`` or ``s,altitude`` and optionally ``speed_limit`` [m/s]."""
        path = Path(path)
        try:
            with path.open(newline="", encoding="utf-8") as fh:
                reader = csv.DictReader(fh)
                fields = [f.strip() for f in (reader.fieldnames or [])]
                rows = list(reader)
        except OSError as exc:
            raise InputFormatError(f"route file {path}: {exc}") from exc
        z_key = "z" if "z" in fields else "altitude" if "altitude" in fields else None
        if "s" not in fields or z_key is None:
            raise InputFormatError(f"route file {path}: expected columns s and z (or "
                                   f"altitude), got {fields}")
        try:
            s = [float(r["s"]) for r in rows]
            z = [float(r[z_key]) for r in rows]
            lim = ([float(r["speed_limit"]) for r in rows] if "speed_limit" in fields
                   else None)
        except (TypeError, ValueError) as exc:
            raise InputFormatError(f"route file {path}: non-numeric value ({exc})") from exc
        return Route.from_arrays(s, z, lim, name=path.stem)

    # -- queries -------------------------------------------------------------------------
    @property
    def start(self) -> float:
        return float(self.s[0])

    @property
    def end(self) -> float:
        return float(self.s[-1])

    @property
    def length(self) -> float:
        return self.end - self.start

    def altitude(self, s):
        return np.interp(s, self.s, self.z)

    def slope(self, s):
        """Slope [rad] at route distance ``s`` (scalar or array)."""
        return np.arctan(np.interp(s, self.s, self._grad))  # type: ignore[attr-defined]

    def limit(self, s) -> np.ndarray:
        """Speed limit [m/s] at ``s`` (inf where the route has none)."""
        s = np.asarray(s, dtype=np.float64)
        if self.speed_limit is None:
            return np.full(s.shape, np.inf)
        idx = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self.s.size - 1)
        return self.speed_limit[idx]


@dataclass(frozen=True, slots=True)
class RoutePosition:
    s: float  # route distance [m]
    state: RouteState


@dataclass(frozen=True, slots=True)
class LookAhead:
    """The road ahead at planning resolution."""

    state: RouteState
    s_route: float  # route distance of the vehicle [m]
    s: np.ndarray  # (n + 1,) distance ahead 0, ds, ..., n ds [m]
    z: np.ndarray  # (n + 1,) altitude at those points [m]
    theta: np.ndarray  # (n,) slope [rad] at the end points ds .. n ds
    v_limit: np.ndarray  # (n,) speed limit [m/s] at the end points (inf = none)
    n_on_route: int  # end points that lie on the route (the rest extended flat)

    @property
    def complete(self) -> bool:
        return self.n_on_route == self.theta.shape[0]

    def head(self, n: int) -> LookAhead:
        """The first ``n`` end points: what a planner that plans over ``n`` uses of a
        look-ahead drawn longer for another's tail (itself when it is no longer)."""
        if n >= self.theta.shape[0]:
            return self
        n_on = min(self.n_on_route, n)
        state = self.state
        if state in (RouteState.ON_ROUTE, RouteState.NEAR_END):
            state = RouteState.ON_ROUTE if n_on == n else RouteState.NEAR_END
        return LookAhead(state, self.s_route, self.s[:n + 1], self.z[:n + 1],
                         self.theta[:n], self.v_limit[:n], n_on)


class RouteTracker:
    """Where the vehicle is on a route, from the accumulator's trip distance."""

    def __init__(self, route: Route, offset_m: float = 0.0) -> None:
        self.route = route
        self.offset_m = float(offset_m)  # route_s = offset_m + trip_s

    @staticmethod
    def from_odometer(route: Route, odometer_at_route_start_m: float, odometer_now_m: float,
                      trip_s_now: float = 0.0) -> RouteTracker:
        """The odometer (VDHR) read at the route's start and now, and the trip distance now."""
        travelled = odometer_now_m - odometer_at_route_start_m
        return RouteTracker(route, route.start + travelled - trip_s_now)

    def route_s(self, trip_s):
        return self.offset_m + trip_s

    def slope_at_trip(self, trip_s):
        """Road slope at trip distance (a ``RoadFn`` for the accumulator)."""
        return self.route.slope(self.route_s(trip_s))

    def position(self, trip_s: float) -> RoutePosition:
        s = self.offset_m + float(trip_s)
        if s < self.route.start:
            return RoutePosition(s, RouteState.BEFORE_START)
        if s > self.route.end:
            return RoutePosition(s, RouteState.PAST_END)
        return RoutePosition(s, RouteState.ON_ROUTE)

    def lookahead(self, trip_s: float, n: int = L_F, ds: float = DS) -> LookAhead:
        pos = self.position(trip_s)
        rel = np.arange(n + 1, dtype=np.float64) * ds
        pts = pos.s + rel
        if pos.state is not RouteState.ON_ROUTE:
            nan = np.full(n + 1, np.nan)
            return LookAhead(pos.state, pos.s, rel, nan, nan[1:].copy(), np.full(n, np.inf), 0)
        r = self.route
        on = pts[1:] <= r.end
        n_on = int(np.count_nonzero(on))
        z = r.altitude(np.minimum(pts, r.end))
        theta = np.where(on, r.slope(pts[1:]), 0.0)
        lim = r.limit(np.minimum(pts[1:], r.end))
        state = RouteState.ON_ROUTE if n_on == n else RouteState.NEAR_END
        return LookAhead(state, pos.s, rel, z, theta, lim, n_on)
