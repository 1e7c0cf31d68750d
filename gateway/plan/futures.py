"""Future Data Sampler (paper, "Future Data Sampler"): x^2 candidate futures (v, a, theta).

Over the look-ahead (altitude ``z`` at ``0, ds, ..., l_f ds``):

1. Anchor points: altitude smoothed by a centred moving average (``smooth_points``),
   ``g = dz/ds``; points with ``|g| < eps`` are flat. Anchors are where the sign of
   ``g`` flips (crest/valley; on a flat stretch between opposite slopes, its middle),
   where a slope ends in a flat stretch (its first point), where a flat stretch ends in
   a slope (its last point); anchors nearer than ``min_anchor_s_m`` to the vehicle or
   ``end_margin_m`` to the horizon's end are dropped, and of two anchors closer than
   ``min_anchor_gap_m`` the first is kept.
2. Fewer than two anchors (flat road, constant grade, one crest): virtual anchors.
   None: at 1/3 and 2/3 of the horizon. One at ``a``: the second midway between ``a``
   and the end if there is room, else midway between the vehicle and ``a``.
3. Reference speed line: ``v_ref(s)^2 = v0^2 - 2 g k_ref (z(s) - z(0))`` -- the speed the
   truck trades for height (``k_ref`` = share of the potential energy). With ``detrend``
   the altitude is taken relative to the straight line from the vehicle to the horizon's
   end first: a constant grade is no reason to trade speed for height (on a long gentle
   descent the raw line would climb to the window's top and force every candidate to
   power up to it), only the grade's changes are. Clipped to the speed window
   ``[max(v_min, v_t - window), min(v_max, v_t + window)]`` and the limit.
4. Anchors 1 and 2: bounds ``[v_ref - v_d, v_ref + v_d]`` clipped to the window and the
   road's speed limit there, each split evenly into ``x`` values (``np.linspace``,
   endpoints included) -> ``x^2`` key-speed pairs; candidate ``i * x + j`` takes value
   ``i`` at anchor 1 and ``j`` at anchor 2. Later anchors and the end: the target speed
   (clipped the same way). The start: ``v0`` (the gateway passes the current plan's
   speed at the vehicle while the truck follows it, else the measured speed).
5. Linear interpolation between the key points at the ``l_f`` end points, then capped
   at the speed limit of every end point; ``a_u = (v_u^2 - v_{u-1}^2) / (2 ds)`` with
   ``v_0 = v0``; ``theta`` from the map. Output ``(x^2, l_f, 3)`` float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.features import DS, L_F
from gateway.plan.road import LookAhead

G = 9.80665


@dataclass(frozen=True, slots=True)
class FutureConfig:
    x: int = 20  # values per anchor bound -> x^2 candidates
    v_d: float = 2.0  # half width of the bounds at anchors 1 and 2 [m/s]
    eps: float = 0.004  # |dz/ds| below this is flat (0.4 % grade)
    smooth_points: int = 5  # moving-average width over the 50 m grid (odd)
    min_anchor_s_m: float = 300.0
    end_margin_m: float = 300.0
    min_anchor_gap_m: float = 300.0
    k_ref: float = 0.5  # share of potential energy traded for speed in the reference line
    detrend: bool = True  # reference line from the altitude minus its start-to-end trend
    v_min: float = 15.0  # absolute speed window [m/s]
    v_max: float = 25.0
    window_mps: float = 3.0  # and +/- this around the target
    # above the target at most this (None: window_mps): a truck's downhill speed control
    # brakes with its retarder above set + 5 km/h, and a plan that runs into it wastes the
    # energy and hands control back (the supervisor releases on an active retarder)
    over_mps: float | None = None
    l_f: int = L_F
    ds: float = DS

    def __post_init__(self) -> None:
        if self.x < 1 or self.v_d < 0 or self.v_min >= self.v_max or self.smooth_points < 1:
            raise ValueError(f"invalid FutureConfig: {self}")


@dataclass(frozen=True, slots=True)
class FutureSet:
    futures: np.ndarray  # (x^2, l_f, 3) float32: v, a, theta at the end points
    key_s: np.ndarray  # (K,) key-point distances ahead [m] (0, a1, a2, ..., l_f ds)
    key_v: np.ndarray  # (x^2, K) key-point speeds
    anchors: np.ndarray  # real anchors found [m ahead]
    virtual: tuple[bool, bool]  # whether anchors 1 / 2 are virtual
    v_ref: np.ndarray  # (l_f + 1,) reference speed line
    bounds: np.ndarray  # (2, 2): [lo, hi] at anchors 1 and 2
    window: tuple[float, float]  # speed window used


def _smooth(z: np.ndarray, w: int) -> np.ndarray:
    if w <= 1:
        return z
    h = w // 2
    zp = np.concatenate([np.full(h, z[0]), z, np.full(h, z[-1])])
    c = np.concatenate(([0.0], np.cumsum(zp)))
    return (c[w:] - c[:-w])[: z.shape[0]] / w


def find_anchors(z: np.ndarray, ds: float = DS, cfg: FutureConfig | None = None) -> np.ndarray:
    """Anchor distances ahead [m] on an altitude profile sampled every ``ds``."""
    c = cfg or FutureConfig()
    z = np.asarray(z, dtype=np.float64)
    n = z.shape[0]
    if n < 3:
        return np.zeros(0)
    g = np.gradient(_smooth(z, c.smooth_points), ds)
    sgn = np.where(np.abs(g) < c.eps, 0, np.sign(g)).astype(np.int64)
    change = np.flatnonzero(np.diff(sgn)) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change - 1, [n - 1]))
    vals = sgn[starts]
    idx: list[int] = []
    nr = vals.shape[0]
    for r in range(nr):
        left = int(vals[r - 1]) if r > 0 else 0
        right = int(vals[r + 1]) if r + 1 < nr else 0
        a, b, v = int(starts[r]), int(ends[r]), int(vals[r])
        if v != 0:
            if right != 0 and right != v:  # direct crossing: the extreme of the two
                pair = (b, b + 1)
                idx.append(pair[int(np.argmax(z[list(pair)]))] if v > 0
                           else pair[int(np.argmin(z[list(pair)]))])
            continue
        if left and right and left != right:
            idx.append((a + b) // 2)
        elif left and right:
            idx.extend((a, b))
        elif right:
            idx.append(b)
        elif left:
            idx.append(a)
    s = np.array(sorted(set(idx)), dtype=np.float64) * ds
    horizon = (n - 1) * ds
    s = s[(s >= c.min_anchor_s_m) & (s <= horizon - c.end_margin_m)]
    kept: list[float] = []
    for x in s:
        if not kept or x - kept[-1] >= c.min_anchor_gap_m:
            kept.append(float(x))
    return np.array(kept)


def _snap(s: float, ds: float) -> float:
    return float(np.round(s / ds) * ds)


class FutureSampler:
    def __init__(self, config: FutureConfig | None = None) -> None:
        self.config = config or FutureConfig()
        c = self.config
        self._s_u = np.arange(1, c.l_f + 1, dtype=np.float64) * c.ds

    def window(self, v_target: float) -> tuple[float, float]:
        c = self.config
        lo = max(c.v_min, v_target - c.window_mps)
        hi = min(c.v_max, v_target + (c.window_mps if c.over_mps is None
                                      else min(c.window_mps, c.over_mps)))
        if lo > hi:  # target outside the absolute window: hold the nearest edge
            lo = hi = min(max(v_target, c.v_min), c.v_max)
        return lo, hi

    def sample(self, v0: float, v_target: float, lookahead: LookAhead) -> FutureSet:
        return self.sample_arrays(v0, v_target, lookahead.z, lookahead.theta,
                                  lookahead.v_limit)

    def sample_arrays(self, v0: float, v_target: float, z: np.ndarray, theta: np.ndarray,
                      v_limit: np.ndarray | None = None) -> FutureSet:
        c = self.config
        ds, l_f, horizon = c.ds, c.l_f, c.l_f * c.ds
        z = np.asarray(z, dtype=np.float64).reshape(-1)
        theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        if z.shape[0] != l_f + 1 or theta.shape[0] != l_f:
            raise ValueError(f"look-ahead needs {l_f + 1} altitudes and {l_f} slopes, got "
                             f"{z.shape[0]} and {theta.shape[0]}")
        lim = (np.full(l_f, np.inf) if v_limit is None
               else np.asarray(v_limit, dtype=np.float64).reshape(l_f))
        v0 = float(max(v0, 0.0))
        w_lo, w_hi = self.window(v_target)
        lim0 = np.concatenate(([lim[0]], lim))  # limit at 0, ds, ..., l_f ds
        hi_s = np.minimum(w_hi, lim0)
        lo_s = np.minimum(w_lo, hi_s)
        dz = z - z[0]
        if c.detrend:
            dz = dz - dz[-1] * np.linspace(0.0, 1.0, dz.shape[0])
        v_ref = np.sqrt(np.maximum(0.0, v0 * v0 - 2.0 * G * c.k_ref * dz))
        v_ref = np.clip(v_ref, lo_s, hi_s)

        anchors = find_anchors(z, ds, c)
        a1, a2, virtual = self._first_two(anchors, horizon)
        later = anchors[anchors > a2 + 0.5 * ds]
        key_s = np.concatenate(([0.0, a1, a2], later, [horizon]))
        ki = np.rint(key_s / ds).astype(np.int64)

        bounds = np.empty((2, 2))
        for r, k in enumerate(ki[1:3]):
            bounds[r, 0] = np.clip(v_ref[k] - c.v_d, lo_s[k], hi_s[k])
            bounds[r, 1] = np.clip(v_ref[k] + c.v_d, lo_s[k], hi_s[k])
        x = c.x
        g1 = np.linspace(bounds[0, 0], bounds[0, 1], x)
        g2 = np.linspace(bounds[1, 0], bounds[1, 1], x)
        n = x * x
        key_v = np.empty((n, key_s.shape[0]))
        key_v[:, 0] = v0
        key_v[:, 1] = np.repeat(g1, x)
        key_v[:, 2] = np.tile(g2, x)
        key_v[:, 3:] = np.clip(v_target, lo_s[ki[3:]], hi_s[ki[3:]])[None, :]

        weights = np.stack([np.interp(self._s_u, key_s, e) for e in np.eye(key_s.shape[0])])
        v = key_v @ weights
        np.minimum(v, lim, out=v)
        np.maximum(v, 0.0, out=v)
        sq = np.empty((n, l_f + 1))
        sq[:, 0] = v0 * v0
        np.multiply(v, v, out=sq[:, 1:])
        a = np.diff(sq, axis=1)
        a /= 2.0 * ds
        out = np.empty((n, l_f, 3), dtype=np.float32)
        out[..., 0] = v
        out[..., 1] = a
        out[..., 2] = theta
        return FutureSet(out, key_s, key_v, anchors, virtual, v_ref, bounds, (w_lo, w_hi))

    def _first_two(self, anchors: np.ndarray, horizon: float
                   ) -> tuple[float, float, tuple[bool, bool]]:
        c = self.config
        ds = c.ds
        if anchors.shape[0] >= 2:
            return float(anchors[0]), float(anchors[1]), (False, False)
        if anchors.shape[0] == 0:
            return _snap(horizon / 3, ds), _snap(2 * horizon / 3, ds), (True, True)
        a = float(anchors[0])
        if horizon - a >= 2 * c.min_anchor_gap_m:
            return a, _snap(a + (horizon - a) / 2, ds), (False, True)
        if a >= 2 * c.min_anchor_gap_m:
            return _snap(a / 2, ds), a, (True, False)
        b = _snap(a + (horizon - a) / 2, ds)
        return a, max(b, a + ds), (False, True)
