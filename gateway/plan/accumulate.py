"""Distance accumulator: decoded signals -> one primitive point per 50 m.

Semantics (docs/DESIGN.md, "Data semantics"), identical for the vehicle (streaming,
``DistanceAccumulator``) and for training data (``accumulate_arrays``):

* Updates arrive at times ``t_0 <= t_1 <= ...`` (one per decoded frame). Between two
  updates every signal is held at its last *numeric, in-range* value (zero-order
  hold): interval ``i`` is ``[t_i, t_{i+1})`` with the values read at ``t_i``.
* Distance ``s`` is the integral of the held wheel speed (CCVS1). The held speed is
  integrated for at most ``speed_hold_s`` after its last sample, so a dead bus does
  not invent distance. VDHR (SPN 917) is only a cross-check (counted, never used).
* A segment ends where ``s`` crosses a multiple of ``DS``; the crossing time inside
  the interval is exact for the held speed: ``tau = (B - s_i) / v_i``.
* v = held speed at the crossing; a = (v_k^2 - v_{k-1}^2) / (2 DS) with ``v_{k-1}`` the
  previous end-point speed (for the trip's first segment: the speed when the truck
  first moved) -- the same formula the future sampler uses; theta = road(s_end) or 0
  with the ``NO_THETA`` flag; T, S = time-weighted means of actual torque [%] and
  engine speed [rpm] over the segment; f = integral of fuel rate [L].
* Flags: an interval whose values were N/A/out of range (``MISSING``) or older than
  ``stale_s`` at the interval's end (``STALE``: covers bus gaps and late frames) taints
  every segment it overlaps; a segment that took longer than ``max_segment_s``
  (standstill inside it, crawling) is ``SLOW``. Tainted segments are emitted with
  ``valid=False`` (never silently interpolated) so the 50 m grid stays regular.
* Updates with a time earlier than the last accepted one (or not finite) are dropped
  and counted; a signal sample older than the one already held (a late frame the
  decoder wrote into the state) is ignored and counted. Standstill produces no
  primitives while time (and idle fuel) passes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntFlag
from typing import Any

import numpy as np

from gateway.errors import InputFormatError
from gateway.features import DS, M
from gateway.state import Value, VehicleState

RoadFn = Callable[[float | np.ndarray], float | np.ndarray]
"""Road slope [rad] as a function of trip distance [m]; must accept scalars and arrays."""


class Flag(IntFlag):
    """Why a primitive point is not (fully) trustworthy."""

    NONE = 0
    MISSING = 1  # a required signal was N/A, out of range or never received
    STALE = 2  # a required signal was older than stale_s (gap, late or lost frames)
    SLOW = 4  # the segment took longer than max_segment_s (standstill, crawling)
    NO_THETA = 8  # no road profile: theta set to 0 (does not invalidate)


INVALIDATING = Flag.MISSING | Flag.STALE | Flag.SLOW


@dataclass(frozen=True, slots=True)
class AccumulatorConfig:
    ds: float = DS  # segment length [m]
    stale_s: float = 0.5  # a signal older than this at an interval's end taints it [s]
    speed_hold_s: float = 1.0  # integrate a held speed at most this long [s]
    max_segment_s: float = 120.0  # a segment longer than this is SLOW (invalid) [s]
    v_max_mps: float = 60.0  # wheel speed plausibility [m/s]
    torque_range_pct: tuple[float, float] = (-125.0, 125.0)
    speed_range_rpm: tuple[float, float] = (0.0, 8031.875)
    fuel_range_lph: tuple[float, float] = (0.0, 3212.75)

    def __post_init__(self) -> None:
        if not (self.ds > 0 and self.stale_s > 0 and self.speed_hold_s > 0
                and self.max_segment_s > 0 and self.v_max_mps > 0):
            raise ValueError(f"AccumulatorConfig needs positive values: {self}")


@dataclass(frozen=True, slots=True)
class Primitive:
    """One 50 m primitive point (FEATURES order v, a, theta, T, S, f) and its provenance."""

    s_end: float  # trip distance of the end point [m]
    t_end: float  # time the end point was passed [s]
    v: float  # speed at the end point [m/s]
    a: float  # (v^2 - v_prev^2) / (2 ds) [m/s^2]
    theta: float  # road slope at the end point [rad]
    T: float  # time-weighted mean actual torque [%]
    S: float  # time-weighted mean engine speed [rpm]
    f: float  # fuel used in the segment [L]
    valid: bool
    flags: int = 0
    duration: float = 0.0  # seconds spent in the segment

    def features(self) -> tuple[float, float, float, float, float, float]:
        return (self.v, self.a, self.theta, self.T, self.S, self.f)


@dataclass(slots=True)
class PrimitiveArrays:
    """A batch of primitives as columns (what the fleet/data set builder uses)."""

    s_end: np.ndarray
    t_end: np.ndarray
    v: np.ndarray
    a: np.ndarray
    theta: np.ndarray
    T: np.ndarray
    S: np.ndarray
    f: np.ndarray
    valid: np.ndarray  # bool
    flags: np.ndarray  # int64
    duration: np.ndarray

    def __len__(self) -> int:
        return int(self.s_end.shape[0])

    def matrix(self) -> np.ndarray:
        """(n, 6) float64 in FEATURES order."""
        return np.stack([self.v, self.a, self.theta, self.T, self.S, self.f], axis=1).reshape(
            -1, M
        )

    def primitives(self) -> list[Primitive]:
        return [
            Primitive(float(self.s_end[k]), float(self.t_end[k]), float(self.v[k]),
                      float(self.a[k]), float(self.theta[k]), float(self.T[k]),
                      float(self.S[k]), float(self.f[k]), bool(self.valid[k]),
                      int(self.flags[k]), float(self.duration[k]))
            for k in range(len(self))
        ]

    @staticmethod
    def from_primitives(prims: list[Primitive]) -> PrimitiveArrays:
        def col(name: str, dtype: type = np.float64) -> np.ndarray:
            return np.array([getattr(p, name) for p in prims], dtype=dtype)

        return PrimitiveArrays(col("s_end"), col("t_end"), col("v"), col("a"), col("theta"),
                               col("T"), col("S"), col("f"), col("valid", bool),
                               col("flags", np.int64), col("duration"))


@dataclass(slots=True)
class AccumulatorCounts:
    updates: int = 0
    dropped_out_of_order: int = 0
    dropped_bad_time: int = 0
    rejected_values: int = 0  # numeric values outside their plausible range
    late_values: int = 0  # samples older than the one already held (ignored)
    primitives: int = 0
    invalid_primitives: int = 0
    missing_intervals: int = 0
    stale_intervals: int = 0
    slow_segments: int = 0
    standstill_s: float = 0.0
    distance_not_integrated_s: float = 0.0  # time with no fresh speed to integrate
    odometer_resets: int = 0
    odometer_jumps: int = 0


def _segment_values(ds: float, v_end, v_prev, dur, d_ct, d_cs, d_cf, t_hold_T, t_hold_S):
    """The one formula set for a finished segment (floats or arrays alike)."""
    a = (v_end * v_end - v_prev * v_prev) / (2.0 * ds)
    pos = dur > 0
    T = np.where(pos, d_ct / np.where(pos, dur, 1.0), t_hold_T)
    S = np.where(pos, d_cs / np.where(pos, dur, 1.0), t_hold_S)
    return a, T, S, d_cf


class _Held:
    """Zero-order hold of one signal: last numeric in-range value and its sample time."""

    __slots__ = ("hi", "lo", "missing", "t", "value")

    def __init__(self, lo: float, hi: float) -> None:
        self.lo, self.hi = lo, hi
        self.value = 0.0
        self.t = -math.inf
        self.missing = True

    def read(self, v: Value, counts: AccumulatorCounts) -> None:
        x = v.value
        if x is None or not math.isfinite(x):
            self.missing = True
            return
        if not (self.lo <= x <= self.hi):
            counts.rejected_values += 1
            self.missing = True
            return
        self.missing = False
        if v.t < self.t:  # an older sample than the one held (a late frame): keep ours
            counts.late_values += 1
            return
        self.value = float(x)
        self.t = float(v.t)


class DistanceAccumulator:
    """Streaming accumulator: call ``update(t, state)`` after every decoded frame."""

    def __init__(self, road: RoadFn | None = None, config: AccumulatorConfig | None = None
                 ) -> None:
        self.config = config or AccumulatorConfig()
        self.road = road
        self.counts = AccumulatorCounts()
        c = self.config
        self._v = _Held(0.0, c.v_max_mps)
        self._T = _Held(*c.torque_range_pct)
        self._S = _Held(*c.speed_range_rpm)
        self._F = _Held(*c.fuel_range_lph)
        self._t: float | None = None
        self.s = 0.0  # trip distance [m] (integral of wheel speed)
        self._ct = self._cs = self._cf = 0.0  # trip integrals of T, S, fuel
        self._seg_t0 = 0.0
        self._seg_ct0 = self._seg_cs0 = self._seg_cf0 = 0.0
        self._seg_flags = 0
        self._v_prev: float | None = None  # previous end-point speed (a's reference)
        # VDHR cross-check
        self._odo_last: float | None = None
        self._odo_t = -math.inf
        self._odo_s = 0.0
        self.odometer_distance_m = 0.0  # sum of plausible VDHR increments
        self.integrated_at_odometer_m = 0.0  # integrated distance over the same spans

    @property
    def t(self) -> float | None:
        return self._t

    @property
    def odometer_ratio(self) -> float | None:
        """VDHR distance / integrated distance over the cross-checked spans (None if none)."""
        if self.integrated_at_odometer_m <= 0:
            return None
        return self.odometer_distance_m / self.integrated_at_odometer_m

    def update(self, t: float, state: VehicleState) -> list[Primitive]:
        """Advance to time ``t`` and read ``state``; returns the primitives completed."""
        t = float(t)
        if not math.isfinite(t):
            self.counts.dropped_bad_time += 1
            return []
        if self._t is not None and t < self._t:
            self.counts.dropped_out_of_order += 1
            return []
        self.counts.updates += 1
        out: list[Primitive] = [] if self._t is None else self._advance(t)
        if self._t is None:
            self._seg_t0 = t
        self._t = t
        c = self.counts
        self._v.read(state.wheel_speed_mps, c)
        self._T.read(state.actual_torque_pct, c)
        self._S.read(state.engine_speed_rpm, c)
        self._F.read(state.fuel_rate_lph, c)
        self._check_odometer(state.total_distance_m)
        return out

    # -- internals ---------------------------------------------------------------------
    def _advance(self, t_next: float) -> list[Primitive]:
        t0 = self._t
        assert t0 is not None
        dt = t_next - t0
        if dt <= 0:
            return []
        cfg = self.config
        v, T, S, F = self._v, self._T, self._S, self._F
        flags = 0
        if v.missing or T.missing or S.missing or F.missing:
            flags |= Flag.MISSING
            self.counts.missing_intervals += 1
        st = cfg.stale_s
        if (t_next - v.t > st or t_next - T.t > st or t_next - S.t > st
                or t_next - F.t > st):
            flags |= Flag.STALE
            self.counts.stale_intervals += 1
        dt_eff = min(dt, max(0.0, (v.t + cfg.speed_hold_s) - t0))
        if dt_eff < dt:
            self.counts.distance_not_integrated_s += dt - dt_eff
        ds = v.value * dt_eff
        if ds <= 0:
            self.counts.standstill_s += dt
        elif self._v_prev is None:
            self._v_prev = v.value
        s0 = self.s
        s1 = s0 + ds
        ct0, cs0, cf0 = self._ct, self._cs, self._cf
        self._seg_flags |= flags
        out: list[Primitive] = []
        k0 = math.floor(s0 / cfg.ds)
        k1 = math.floor(s1 / cfg.ds)
        for j in range(k0 + 1, k1 + 1):
            b = j * cfg.ds
            tau = (b - s0) / v.value
            tb = t0 + tau
            ctb = ct0 + T.value * tau
            csb = cs0 + S.value * tau
            cfb = cf0 + (F.value * tau) / 3600.0
            out.append(self._emit(b, tb, ctb, csb, cfb))
            self._seg_flags = flags
        self.s = s1
        self._ct = ct0 + T.value * dt
        self._cs = cs0 + S.value * dt
        self._cf = cf0 + (F.value * dt) / 3600.0
        return out

    def _emit(self, b: float, tb: float, ctb: float, csb: float, cfb: float) -> Primitive:
        cfg = self.config
        v_end = self._v.value
        v_prev = self._v_prev if self._v_prev is not None else v_end
        dur = tb - self._seg_t0
        a, T, S, f = _segment_values(cfg.ds, v_end, v_prev, dur, ctb - self._seg_ct0,
                                     csb - self._seg_cs0, cfb - self._seg_cf0,
                                     self._T.value, self._S.value)
        flags = self._seg_flags
        if dur > cfg.max_segment_s:
            flags |= Flag.SLOW
            self.counts.slow_segments += 1
        if self.road is None:
            theta = 0.0
            flags |= Flag.NO_THETA
        else:
            theta = float(self.road(b))
        valid = not (flags & INVALIDATING)
        self.counts.primitives += 1
        if not valid:
            self.counts.invalid_primitives += 1
        self._seg_t0, self._seg_ct0, self._seg_cs0, self._seg_cf0 = tb, ctb, csb, cfb
        self._v_prev = v_end
        return Primitive(b, tb, v_end, float(a), theta, float(T), float(S), float(f), valid,
                         int(flags), dur)

    def _check_odometer(self, odo: Value) -> None:
        x = odo.value
        if x is None or not math.isfinite(x) or odo.t == self._odo_t:
            return
        self._odo_t = odo.t
        if self._odo_last is not None:
            d_odo = x - self._odo_last
            d_s = self.s - self._odo_s
            if d_odo < 0:
                self.counts.odometer_resets += 1
            elif d_odo > 1.5 * d_s + 50.0:
                self.counts.odometer_jumps += 1
            else:
                self.odometer_distance_m += d_odo
                self.integrated_at_odometer_m += d_s
        self._odo_last = x
        self._odo_s = self.s


# -- batch path ----------------------------------------------------------------------------
def _held(x: np.ndarray, xt: np.ndarray, lo: float, hi: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Zero-order hold over rows: (held value, its sample time, missing, rejected, late)."""
    finite = np.isfinite(x)
    ok = finite & (x >= lo) & (x <= hi)
    rejected = int(np.count_nonzero(finite & ~ok))
    n = x.shape[0]
    if n == 0:
        return x.copy(), xt.copy(), ~ok, 0, 0
    xt_ok = np.where(ok, xt, -np.inf)
    prev = np.concatenate(([-np.inf], np.maximum.accumulate(xt_ok)[:-1]))
    late = ok & (xt < prev)
    take = ok & ~late
    idx = np.maximum.accumulate(np.where(take, np.arange(n), -1))
    have = idx >= 0
    safe = np.where(have, idx, 0)
    value = np.where(have, x[safe], 0.0)
    tv = np.where(have, xt[safe], -np.inf)
    return value, tv, ~ok, rejected, int(np.count_nonzero(late))


def _empty() -> PrimitiveArrays:
    z = np.zeros(0)
    return PrimitiveArrays(z, z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), z.copy(),
                           z.copy(), np.zeros(0, bool), np.zeros(0, np.int64), z.copy())


def accumulate_arrays(
    t: np.ndarray,
    v: np.ndarray,
    T: np.ndarray,
    S: np.ndarray,
    fuel_rate: np.ndarray,
    *,
    v_t: np.ndarray | None = None,
    T_t: np.ndarray | None = None,
    S_t: np.ndarray | None = None,
    fuel_t: np.ndarray | None = None,
    road: RoadFn | None = None,
    config: AccumulatorConfig | None = None,
    counts: AccumulatorCounts | None = None,
) -> PrimitiveArrays:
    """Vectorised twin of ``DistanceAccumulator`` over update rows.

    Row ``i`` is what the streaming accumulator reads at update time ``t[i]``: each
    signal's value (NaN = None/N/A) and, optionally, the time of the frame that set it
    (``*_t``; default ``t``, i.e. every row is a fresh sample). Results equal the
    streaming path bit for bit (tested). Use ``rows_from_signals`` to build rows from
    per-signal series at their own bus rates.

    The steps: accept update times as ``update()`` does, hold each signal, integrate
    distance, torque, engine speed and fuel over the intervals, find where the distance
    crosses each ``ds`` boundary, then the segments' values and flags.
    """
    cfg = config or AccumulatorConfig()
    cnt = counts if counts is not None else AccumulatorCounts()
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    cols = _columns(t, (("v", v, v_t), ("T", T, T_t), ("S", S, S_t),
                        ("fuel_rate", fuel_rate, fuel_t)))
    accept = _accepted_times(t, cnt)
    t = t[accept]
    n = t.shape[0]
    cnt.updates += n
    if n < 2:
        return _empty()
    (hv, tv, mv), (hT, tT, mT), (hS, tS, mS), (hF, tF, mF) = _held_columns(cols, accept,
                                                                          cfg, cnt)
    pos = (t[1:] - t[:-1]) > 0
    iflags = _interval_flags(t, pos, (mv | mT | mS | mF)[:-1], (tv, tT, tS, tF), cfg, cnt)
    vi, ds, s, ct, cs, cf = _integrals(t, pos, hv, tv, hT[:-1], hS[:-1], hF[:-1], cfg, cnt)
    k = np.floor(s / cfg.ds).astype(np.int64)
    crossings = k[1:] - k[:-1]
    total = int(crossings.sum())
    if total == 0:
        return _empty()
    # segment ends: interval ib of each crossing, boundary distance b, time tb
    ib = np.repeat(np.arange(n - 1), crossings)
    first = np.cumsum(crossings) - crossings
    b = (k[ib] + 1 + (np.arange(total) - np.repeat(first, crossings))) * cfg.ds
    vb = vi[ib]
    tau = (b - s[ib]) / vb
    tb = t[:-1][ib] + tau
    tb_prev = np.concatenate(([t[0]], tb[:-1]))
    dur = tb - tb_prev
    v_first = vi[np.flatnonzero(ds > 0)[0]]
    T_ib, S_ib = hT[:-1][ib], hS[:-1][ib]
    a, Tm, Sm, f = _segment_values(
        cfg.ds, vb, np.concatenate(([v_first], vb[:-1])), dur,
        _steps(ct[ib] + T_ib * tau), _steps(cs[ib] + S_ib * tau),
        _steps(cf[ib] + (hF[:-1][ib] * tau) / 3600.0), T_ib, S_ib)
    flags = _segment_flags(iflags, ib, dur, cfg, cnt)
    if road is None:
        theta = np.zeros(total)
        flags |= int(Flag.NO_THETA)
    else:
        theta = np.array(np.broadcast_to(np.asarray(road(b), dtype=np.float64), (total,)))
    valid = (flags & int(INVALIDATING)) == 0
    cnt.primitives += total
    cnt.invalid_primitives += int(np.count_nonzero(~valid))
    return PrimitiveArrays(b, tb, vb.copy(), np.asarray(a, np.float64),
                           theta, np.asarray(Tm, np.float64), np.asarray(Sm, np.float64),
                           np.asarray(f, np.float64), valid, flags, dur)


def _columns(t: np.ndarray, signals: tuple[tuple[str, Any, Any], ...]
             ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each signal's (values, sample times) as float arrays of ``t``'s length."""
    n = t.shape[0]
    cols = []
    for name, x, xt in signals:
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        xt = t if xt is None else np.asarray(xt, dtype=np.float64).reshape(-1)
        if x.shape[0] != n or xt.shape[0] != n:
            raise InputFormatError(f"accumulate_arrays: {name} has {x.shape[0]} rows "
                                   f"(times {xt.shape[0]}), t has {n}")
        cols.append((x, xt))
    return cols


def _accepted_times(t: np.ndarray, cnt: AccumulatorCounts) -> np.ndarray:
    """Rows to keep: non-finite and out-of-order update times are dropped (and counted)
    exactly like ``update()`` does."""
    finite_t = np.isfinite(t)
    tf = np.where(finite_t, t, -np.inf)
    prev_max = np.concatenate(([-np.inf], np.maximum.accumulate(tf)[:-1])) if t.shape[0] else tf
    accept = finite_t & (tf >= prev_max)
    cnt.dropped_bad_time += int(np.count_nonzero(~finite_t))
    cnt.dropped_out_of_order += int(np.count_nonzero(finite_t & ~accept))
    return accept


def _held_columns(cols: list[tuple[np.ndarray, np.ndarray]], accept: np.ndarray,
                  cfg: AccumulatorConfig, cnt: AccumulatorCounts
                  ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each signal held over the accepted rows, within its plausible range."""
    ranges = ((0.0, cfg.v_max_mps), cfg.torque_range_pct, cfg.speed_range_rpm,
              cfg.fuel_range_lph)
    held = []
    for (x, xt), (lo, hi) in zip(cols, ranges, strict=True):
        h = _held(x[accept], xt[accept], lo, hi)
        cnt.rejected_values += h[3]
        cnt.late_values += h[4]
        held.append(h[:3])
    return held


def _interval_flags(t: np.ndarray, pos: np.ndarray, missing_rows: np.ndarray,
                    sample_times: tuple[np.ndarray, ...], cfg: AccumulatorConfig,
                    cnt: AccumulatorCounts) -> np.ndarray:
    """MISSING / STALE per update interval (intervals of zero length never count)."""
    t1 = t[1:]
    st = cfg.stale_s
    missing = missing_rows & pos
    stale = np.zeros_like(pos)
    for ts in sample_times:
        stale = stale | (t1 - ts[:-1] > st)
    stale &= pos
    cnt.missing_intervals += int(np.count_nonzero(missing))
    cnt.stale_intervals += int(np.count_nonzero(stale))
    return np.where(missing, int(Flag.MISSING), 0) | np.where(stale, int(Flag.STALE), 0)


def _integrals(t: np.ndarray, pos: np.ndarray, hv: np.ndarray, tv: np.ndarray,
               T0: np.ndarray, S0: np.ndarray, F0: np.ndarray, cfg: AccumulatorConfig,
               cnt: AccumulatorCounts) -> tuple[np.ndarray, ...]:
    """-> (speed per interval, distance per interval, and the running integrals at each
    row: distance, torque x time, engine speed x time, fuel [L])."""
    t0 = t[:-1]
    dt = t[1:] - t0
    dt_eff = np.where(pos, np.minimum(dt, np.maximum(0.0, (tv[:-1] + cfg.speed_hold_s) - t0)),
                      0.0)
    cnt.distance_not_integrated_s += float(np.sum(np.where(pos, dt - dt_eff, 0.0)))
    vi = hv[:-1]
    ds = vi * dt_eff
    cnt.standstill_s += float(np.sum(np.where(pos & (ds <= 0), dt, 0.0)))
    dtp = np.where(pos, dt, 0.0)
    s = np.concatenate(([0.0], np.cumsum(ds)))
    ct = np.concatenate(([0.0], np.cumsum(T0 * dtp)))
    cs = np.concatenate(([0.0], np.cumsum(S0 * dtp)))
    cf = np.concatenate(([0.0], np.cumsum((F0 * dtp) / 3600.0)))
    return vi, ds, s, ct, cs, cf


def _steps(cum: np.ndarray) -> np.ndarray:
    """Per-segment increments of a running integral read at the segment ends."""
    return cum - np.concatenate(([0.0], cum[:-1]))


def _segment_flags(iflags: np.ndarray, ib: np.ndarray, dur: np.ndarray,
                   cfg: AccumulatorConfig, cnt: AccumulatorCounts) -> np.ndarray:
    """A segment's flags: OR over the intervals it overlaps ([ib_prev, ib]), and SLOW."""
    ib_prev = np.concatenate(([0], ib[:-1]))
    flags = np.zeros(ib.shape[0], dtype=np.int64)
    for bit in (Flag.MISSING, Flag.STALE):
        c = np.concatenate(([0], np.cumsum((iflags & int(bit)) != 0)))
        flags |= np.where(c[ib + 1] - c[ib_prev] > 0, int(bit), 0)
    slow = dur > cfg.max_segment_s
    cnt.slow_segments += int(np.count_nonzero(slow))
    flags |= np.where(slow, int(Flag.SLOW), 0)
    return flags


@dataclass(slots=True)
class SignalSeries:
    """One signal at its own bus rate: sample times (sorted) and values (NaN = N/A)."""

    t: np.ndarray
    x: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        self.x = np.asarray(self.x, dtype=np.float64).reshape(-1)
        if self.t.shape != self.x.shape:
            raise InputFormatError(f"signal series: {self.t.size} times, {self.x.size} values")
        if self.t.size > 1 and np.any(np.diff(self.t) < 0):
            raise InputFormatError("signal series times must be sorted")


def rows_from_signals(v: SignalSeries, T: SignalSeries, S: SignalSeries,
                      fuel_rate: SignalSeries) -> dict[str, np.ndarray]:
    """Update rows (for ``accumulate_arrays(**rows)``) from per-signal series.

    One row per distinct frame time; each signal holds its latest sample at or before
    that time, with the sample's own time -- what ``VehicleState`` shows the streaming
    accumulator when it is updated after every frame.
    """
    t = np.unique(np.concatenate([v.t, T.t, S.t, fuel_rate.t]))
    rows: dict[str, np.ndarray] = {"t": t}
    for name, ser in (("v", v), ("T", T), ("S", S), ("fuel_rate", fuel_rate)):
        idx = np.searchsorted(ser.t, t, side="right") - 1
        have = idx >= 0
        safe = np.where(have, idx, 0)
        rows[name] = np.where(have, ser.x[safe] if ser.x.size else 0.0, np.nan)
        rows[("fuel" if name == "fuel_rate" else name) + "_t"] = np.where(
            have, ser.t[safe] if ser.t.size else 0.0, -np.inf)
    return rows
