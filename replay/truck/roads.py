"""Road profiles: altitude and slope over distance, loaders and a seeded terrain generator.

A :class:`RoadProfile` is a distance grid ``s`` [m] (starting at 0, strictly increasing)
with the altitude [m] and grade [-, rise over run] at every node and, optionally, a
speed limit [m/s]. Between nodes altitude and grade are interpolated linearly; beyond
the ends the road continues flat at the end altitude (slope 0), so a truck that runs a
little past the end of a route sees a sensible road. All accessors take floats or numpy
arrays (vectorised).

Sources:
- CSV with a header ``s,altitude[,speed_limit]`` (m, m, km/h): :func:`load_csv`.
- VECTO driving cycles (``.vdri``: ``<s>,<v>,<grad>,<stop>`` per metre, grade in %):
  :func:`load_vdri` (altitude is the running sum of grade x step, the target speed
  becomes the speed limit).
- :func:`generate_terrain`: realistic highway terrain from a seed (grades up to about
  6 %, hills of 0.5-5 km, plain / rolling / hilly / mountainous stretches, smooth
  vertical curves).
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.errors import ConfigError, InputFormatError

FloatArray = NDArray[np.float64]

KMH = 1.0 / 3.6
MAX_GRADE = 0.06  # highway design limit used by the generator (about 6 %)


@dataclass(frozen=True, slots=True)
class RoadProfile:
    """Altitude, grade and optional speed limit on a distance grid."""

    s: FloatArray  # [m], s[0] == 0, strictly increasing
    altitude: FloatArray  # [m]
    grade: FloatArray  # [-] dz/ds at the nodes
    speed_limit: FloatArray | None = None  # [m/s] at the nodes, None when unknown
    name: str = "road"
    meta: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        s = np.asarray(self.s, dtype=np.float64)
        if s.ndim != 1 or s.size < 2:
            raise InputFormatError(f"road {self.name!r}: need at least 2 distance points")
        if not np.all(np.isfinite(s)) or np.any(np.diff(s) <= 0):
            raise InputFormatError(f"road {self.name!r}: distance must increase strictly")
        for label, arr in (("altitude", self.altitude), ("grade", self.grade)):
            a = np.asarray(arr)
            if a.shape != s.shape or not np.all(np.isfinite(a)):
                raise InputFormatError(f"road {self.name!r}: bad {label} column")
        if self.speed_limit is not None:
            v = np.asarray(self.speed_limit)
            if v.shape != s.shape or np.any(~np.isfinite(v)) or np.any(v < 0):
                raise InputFormatError(f"road {self.name!r}: bad speed limit column")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_altitude(
        cls,
        s: ArrayLike,
        altitude: ArrayLike,
        speed_limit: ArrayLike | None = None,
        name: str = "road",
        **meta: object,
    ) -> RoadProfile:
        """Profile from altitude samples; the grade is the (second-order) gradient."""
        s_arr = np.asarray(s, dtype=np.float64)
        z = np.asarray(altitude, dtype=np.float64)
        if s_arr.shape != z.shape or s_arr.ndim != 1 or s_arr.size < 2:
            raise InputFormatError(f"road {name!r}: s and altitude must be equal 1-D arrays")
        if np.any(np.diff(s_arr) <= 0):
            raise InputFormatError(f"road {name!r}: distance must increase strictly")
        grade = np.gradient(z, s_arr)
        s_arr = s_arr - s_arr[0]
        v = None if speed_limit is None else np.asarray(speed_limit, dtype=np.float64)
        return cls(s_arr, z, grade, v, name, dict(meta))

    @classmethod
    def from_grade(
        cls,
        step_m: float,
        grade: ArrayLike,
        altitude0: float = 0.0,
        speed_limit: ArrayLike | None = None,
        name: str = "road",
        **meta: object,
    ) -> RoadProfile:
        """Profile from a grade per step (a .vdri-like cycle): z = running sum of g x ds.

        ``grade[i]`` holds on the step from node i to node i+1; the altitude has one node
        per grade value (the last grade extends the last step).
        """
        g = np.asarray(grade, dtype=np.float64)
        if g.ndim != 1 or g.size < 2 or step_m <= 0:
            raise InputFormatError(f"road {name!r}: need >= 2 grade values and a step > 0")
        s = np.arange(g.size, dtype=np.float64) * step_m
        z = altitude0 + np.concatenate(([0.0], np.cumsum(g[:-1] * step_m)))
        v = None if speed_limit is None else np.asarray(speed_limit, dtype=np.float64)
        return cls(s, z, g, v, name, dict(meta))

    @classmethod
    def flat(cls, length_m: float = 10_000.0, altitude: float = 0.0) -> RoadProfile:
        if length_m <= 0:
            raise ConfigError(f"flat road length must be > 0, got {length_m}")
        s = np.array([0.0, float(length_m)])
        return cls(s, np.full(2, float(altitude)), np.zeros(2), None, "flat")

    # ------------------------------------------------------------------ access
    @property
    def length(self) -> float:
        return float(self.s[-1])

    def altitude_at(self, s: ArrayLike) -> FloatArray | float:
        """Altitude [m] at distance(s) s; flat beyond the ends."""
        out = np.interp(s, self.s, self.altitude)
        return float(out) if np.ndim(out) == 0 else out

    def grade_at(self, s: ArrayLike) -> FloatArray | float:
        """Grade dz/ds [-] at s (linear between nodes, 0 beyond the ends)."""
        out = np.interp(s, self.s, self.grade, left=0.0, right=0.0)
        return float(out) if np.ndim(out) == 0 else out

    def slope_at(self, s: ArrayLike) -> FloatArray | float:
        """Road slope angle theta [rad] = atan(grade) at s."""
        out = np.arctan(np.interp(s, self.s, self.grade, left=0.0, right=0.0))
        return float(out) if np.ndim(out) == 0 else out

    def speed_limit_at(self, s: ArrayLike) -> FloatArray | float | None:
        """Speed limit [m/s] at s (step-wise: the value of the node at or before s)."""
        if self.speed_limit is None:
            return None
        idx = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self.s.size - 1)
        out = self.speed_limit[idx]
        return float(out) if np.ndim(out) == 0 else out

    def speed_limit_fn(self) -> Callable[[float], float | None]:
        """A fast scalar ``s -> speed limit [m/s] or None`` (bisect over the limit's change
        points), for controllers that ask every step."""
        if self.speed_limit is None:
            return lambda s: None
        v = self.speed_limit
        change = np.concatenate(([0], np.flatnonzero(np.diff(v)) + 1))
        starts = [float(x) for x in self.s[change]]
        values = [float(x) for x in v[change]]

        def limit(s: float) -> float | None:
            i = bisect.bisect_right(starts, s) - 1
            return values[i if i >= 0 else 0]

        return limit

    def resample(self, step_m: float) -> RoadProfile:
        """The same road on a regular grid of ``step_m`` (altitude interpolated)."""
        if step_m <= 0:
            raise ConfigError(f"resample step must be > 0, got {step_m}")
        n = max(2, math.floor(self.length / step_m) + 1)
        s = np.arange(n, dtype=np.float64) * step_m
        if s[-1] < self.length - 1e-9:
            s = np.append(s, self.length)
        z = np.interp(s, self.s, self.altitude)
        g = np.interp(s, self.s, self.grade)
        v = None if self.speed_limit is None else np.asarray(self.speed_limit_at(s))
        return RoadProfile(s, z, g, v, self.name, dict(self.meta))

    def then(self, other: RoadProfile, name: str | None = None) -> RoadProfile:
        """This road followed by ``other`` (its altitude shifted to continue this one's
        end; speed limits kept only where both roads have them)."""
        s = np.concatenate((self.s, other.s[1:] + self.length))
        z = np.concatenate((self.altitude,
                            other.altitude[1:] - other.altitude[0] + self.altitude[-1]))
        g = np.concatenate((self.grade, other.grade[1:]))
        lim = (None if self.speed_limit is None or other.speed_limit is None
               else np.concatenate((self.speed_limit, other.speed_limit[1:])))
        return RoadProfile(s, z, g, lim, name or f"{self.name}+{other.name}",
                           {**self.meta, **other.meta})

    def section(self, start_m: float, end_m: float, name: str | None = None) -> RoadProfile:
        """The part between start and end, re-based to s = 0."""
        if not 0 <= start_m < end_m:
            raise ConfigError(f"bad road section {start_m}..{end_m}")
        inner = self.s[(self.s > start_m) & (self.s < end_m)]
        s = np.concatenate(([start_m], inner, [min(end_m, self.length)]))
        if s[-1] <= s[-2]:
            s = s[:-1]
        z = np.interp(s, self.s, self.altitude)
        g = np.interp(s, self.s, self.grade)
        v = None if self.speed_limit is None else np.asarray(self.speed_limit_at(s))
        return RoadProfile(s - start_m, z, g, v, name or self.name, dict(self.meta))

    # ------------------------------------------------------------------ statistics
    def total_climb(self) -> float:
        """Sum of positive altitude differences [m]."""
        return float(np.clip(np.diff(self.altitude), 0, None).sum())

    def total_descent(self) -> float:
        return float(np.clip(-np.diff(self.altitude), 0, None).sum())

    def max_abs_grade(self) -> float:
        return float(np.abs(self.grade).max())

    def to_csv(self, path: Path, precision: int = 3) -> None:
        """Write ``s,altitude[,speed_limit]`` (m, m, km/h) with a header."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            has_v = self.speed_limit is not None
            w.writerow(["s", "altitude", "speed_limit"] if has_v else ["s", "altitude"])
            fmt = f"{{:.{precision}f}}"
            for i in range(self.s.size):
                row = [f"{self.s[i]:.2f}", fmt.format(self.altitude[i])]
                if has_v:
                    assert self.speed_limit is not None
                    row.append(f"{self.speed_limit[i] / KMH:.1f}")
                w.writerow(row)


# ---------------------------------------------------------------------- loaders
def load_csv(path: Path | str, name: str | None = None) -> RoadProfile:
    """Read ``s,altitude[,speed_limit]`` (m, m, km/h); header required, '#' comments ok."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputFormatError(f"cannot read road file {path}: {exc}") from exc
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputFormatError(f"{path}: empty road file")
    header = [h.strip().lower() for h in lines[0].split(",")]
    if header[:2] != ["s", "altitude"]:
        raise InputFormatError(f"{path}: header must start with 's,altitude' (got {lines[0]!r})")
    has_v = len(header) > 2 and header[2] == "speed_limit"
    try:
        data = np.array(
            [[float(x) for x in ln.split(",")[: 3 if has_v else 2]] for ln in lines[1:]]
        )
    except ValueError as exc:
        raise InputFormatError(f"{path}: non-numeric value: {exc}") from exc
    if data.ndim != 2 or data.shape[0] < 2:
        raise InputFormatError(f"{path}: need at least 2 data rows")
    v = data[:, 2] * KMH if has_v else None
    return RoadProfile.from_altitude(
        data[:, 0], data[:, 1], v, name=name or path.stem, source=str(path)
    )


def load_vdri(path: Path | str, name: str | None = None) -> RoadProfile:
    """Read a VECTO distance-based cycle (``<s>,<v>,<grad>,<stop>``; grade in %)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputFormatError(f"cannot read cycle {path}: {exc}") from exc
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputFormatError(f"{path}: empty cycle")
    header = [h.strip().lower() for h in lines[0].split(",")]
    try:
        i_s, i_v, i_g = header.index("<s>"), header.index("<v>"), header.index("<grad>")
    except ValueError as exc:
        raise InputFormatError(
            f"{path}: a .vdri header needs <s>, <v> and <grad> (got {lines[0]!r})"
        ) from exc
    try:
        rows = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    except ValueError as exc:
        raise InputFormatError(f"{path}: non-numeric value: {exc}") from exc
    if rows.ndim != 2 or rows.shape[0] < 2:
        raise InputFormatError(f"{path}: need at least 2 cycle rows")
    s = rows[:, i_s]
    ds = np.diff(s)
    if np.any(ds <= 0):
        raise InputFormatError(f"{path}: distance column must increase strictly")
    grade = rows[:, i_g] / 100.0
    z = np.concatenate(([0.0], np.cumsum(grade[:-1] * ds)))
    v = rows[:, i_v] * KMH
    stops = rows[:, header.index("<stop>")] if "<stop>" in header else None
    meta: dict[str, object] = {"source": str(path)}
    if stops is not None:
        meta["stops_s"] = {float(s[i]): float(stops[i]) for i in np.nonzero(stops > 0)[0]}
    return RoadProfile(s - s[0], z, grade, v, name or path.stem, meta)


def load_road(path: Path | str) -> RoadProfile:
    """Load a road file by suffix: .vdri or .csv."""
    path = Path(path)
    if path.suffix.lower() == ".vdri":
        return load_vdri(path)
    if path.suffix.lower() == ".csv":
        return load_csv(path)
    raise InputFormatError(f"{path}: unknown road file type (expected .csv or .vdri)")


# ---------------------------------------------------------------------- generator
class Terrain(Enum):
    """Kinds of highway stretch: (max |grade|, hill length range [m], grade spread)."""

    PLAIN = (0.012, (1500.0, 5000.0), 0.004)
    ROLLING = (0.025, (700.0, 3000.0), 0.010)
    HILLY = (0.045, (600.0, 3500.0), 0.016)
    MOUNTAINOUS = (MAX_GRADE, (800.0, 5000.0), 0.024)

    @property
    def max_grade(self) -> float:
        return self.value[0]

    @property
    def hill_length(self) -> tuple[float, float]:
        return self.value[1]

    @property
    def spread(self) -> float:
        return self.value[2]


def smooth_box(x: FloatArray, width: int) -> FloatArray:
    """Moving average with edge padding (a linear ramp for every step in x)."""
    if width <= 1:
        return x.copy()
    pad_l, pad_r = width // 2, width - 1 - width // 2
    xp = np.concatenate((np.full(pad_l, x[0]), x, np.full(pad_r, x[-1])))
    c = np.concatenate(([0.0], np.cumsum(xp)))
    return (c[width:] - c[:-width]) / width


def _stretch_grades(
    rng: np.random.Generator,
    terrain: Terrain,
    length_m: float,
    step_m: float,
    z0: float,
    z_band: tuple[float, float],
) -> tuple[FloatArray, float]:
    """Piecewise-constant grades for one stretch: alternating hills, some long climbs."""
    n = round(length_m / step_m)
    out = np.empty(n)
    i = 0
    z = z0
    sign = rng.choice((-1.0, 1.0))
    lo_len, hi_len = terrain.hill_length
    while i < n:
        seg_len = rng.uniform(lo_len, hi_len)
        g = abs(rng.normal(0.0, terrain.spread))
        g = min(g, terrain.max_grade) * sign
        # keep the stretch within its altitude band: steer back when outside
        if (z > z_band[1] and g > 0) or (z < z_band[0] and g < 0):
            g = -g
        k = min(n - i, max(1, round(seg_len / step_m)))
        out[i : i + k] = g
        z += g * k * step_m
        i += k
        # mostly alternate (hills and valleys); sometimes keep going (long climbs/descents)
        if rng.random() < 0.7:
            sign = -math.copysign(1.0, g) if g != 0 else -sign
        else:
            sign = math.copysign(1.0, g) if g != 0 else sign
    return out, z


def generate_terrain(
    length_m: float,
    seed: int,
    stretches: Sequence[tuple[Terrain | str, float]] | None = None,
    step_m: float = 10.0,
    altitude0: float = 100.0,
    curve_m: float = 400.0,
    name: str | None = None,
) -> RoadProfile:
    """Seeded realistic highway terrain.

    ``stretches`` lists ``(terrain, length_m)`` parts in order (their lengths are scaled
    to ``length_m``); by default the generator draws a mix of 5-60 km stretches. Hills
    last 0.5-5 km; grade changes are smoothed into vertical curves (two moving averages
    of about ``curve_m``, giving parabola-like transitions); grades never exceed 6 %.
    The same arguments always give the same road.
    """
    if length_m <= step_m:
        raise ConfigError(f"terrain length must exceed the step ({step_m} m), got {length_m}")
    rng = np.random.default_rng(seed)
    parts: list[tuple[Terrain, float]] = []
    if stretches is None:
        kinds = list(Terrain)
        total = 0.0
        while total < length_m:
            kind = kinds[int(rng.integers(len(kinds)))]
            seg = float(rng.uniform(5_000.0, 60_000.0))
            parts.append((kind, seg))
            total += seg
    else:
        for kind, seg in stretches:
            parts.append((Terrain[kind.upper()] if isinstance(kind, str) else kind, seg))
    scale = length_m / sum(p[1] for p in parts)
    chunks: list[FloatArray] = []
    z = altitude0
    for kind, seg in parts:
        band_half = {
            Terrain.PLAIN: 30.0,
            Terrain.ROLLING: 80.0,
            Terrain.HILLY: 200.0,
            Terrain.MOUNTAINOUS: 600.0,
        }[kind]
        g, z = _stretch_grades(
            rng, kind, seg * scale, step_m, z, (altitude0 - band_half, altitude0 + band_half)
        )
        chunks.append(g)
    grade = np.concatenate(chunks)
    n_target = round(length_m / step_m) + 1
    if grade.size < n_target:
        grade = np.concatenate((grade, np.full(n_target - grade.size, grade[-1])))
    grade = grade[:n_target]
    w = max(1, round(curve_m / step_m))
    grade = smooth_box(smooth_box(grade, w), w)
    grade = np.clip(grade, -MAX_GRADE, MAX_GRADE)
    return RoadProfile.from_grade(
        step_m,
        grade,
        altitude0,
        name=name or f"terrain-{seed}",
        seed=seed,
        stretches=[(k.name.lower(), round(L * scale, 1)) for k, L in parts],
    )
