"""Online Past Data Sampler: p sample primitives of l_h points from the trip's past.

Rule (the same offline, for training, and online; see ``sample_primitives``):

* History = the trip's primitives with ``s_end <= s_now`` (50 m grid, oldest first).
* Candidate windows are ``l_h`` (40) consecutive points whose last point lies on the
  1 km grid of trip distance (``s_end % step_m == 0``: windows stepped by 1 km), that
  end before the latest ``l_h`` points (the inference primitive's data), whose first
  point is at most ``max_back_m`` (100 km) back, and whose points are all valid.
* Selection covers different working conditions: greedy k-center (farthest point) over
  window features (mean slope, mean speed, mean torque, each divided by a fixed scale),
  starting from the most recent window (or, with ``rng``, a random one); ties go to
  the more recent window. The p windows are returned oldest first.
* Cold start (no mask; always (p, l_h, 6)), ``tier``:
  0 = p or more eligible windows; 1 = 1..p-1 eligible windows, repeated cyclically to
  p; 2 = no eligible window: aligned windows that may overlap the latest data plus the
  latest l_h points themselves, repeated; 3 = fewer than l_h contiguous valid points:
  the newest run of valid points, front-padded by repeating its first point, p times.
  No valid point at all raises ``InsufficientHistory``.
* Refresh schedule (``last_refresh_point``): every 1 km up to 20 km, every 20 km up to
  100 km, then every 100 km -- more often while history grows, ~100 km afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from gateway.features import DS, I_T, I_THETA, I_V, L_H, SAMPLE_MAX_BACK_M, SAMPLE_STEP_M, M, P
from gateway.plan.accumulate import PrimitiveArrays
from gateway.plan.store import History, PrimitiveStore
from gateway.plan.types import PlanningError


class InsufficientHistory(PlanningError):
    """Not a single valid primitive to build sample or latest data from."""


class Tier(IntEnum):
    FULL = 0
    FEW_WINDOWS = 1
    OVERLAP_LATEST = 2
    PADDED = 3


@dataclass(frozen=True, slots=True)
class SamplerConfig:
    p: int = P
    l_h: int = L_H
    ds: float = DS
    step_m: float = SAMPLE_STEP_M
    max_back_m: float = SAMPLE_MAX_BACK_M
    scale_theta: float = 0.01  # rad (about 1 % grade)
    scale_v: float = 2.0  # m/s
    scale_T: float = 10.0  # % torque
    fill_step_m: float = 1_000.0
    fill_until_m: float = 20_000.0
    mid_step_m: float = 20_000.0
    refresh_m: float = 100_000.0


@dataclass(frozen=True, slots=True)
class SampleSet:
    samples: np.ndarray  # (p, l_h, 6) float32, read-only
    s_end: np.ndarray  # (p,) trip distance of each window's last point (padded: NaN-free)
    tier: Tier
    n_distinct: int  # distinct windows behind the p samples
    n_eligible: int  # candidate windows that passed the rules
    s_at: float  # s_now it was built for


Source = PrimitiveStore | History | PrimitiveArrays | tuple


def as_history(source: Source) -> History:
    if isinstance(source, History):
        return source
    if isinstance(source, PrimitiveStore):
        return source.arrays()
    if isinstance(source, PrimitiveArrays):
        return History.from_arrays(source)
    data, s_end, valid = source
    return History(np.asarray(data, np.float64).reshape(-1, M), np.asarray(s_end, np.float64),
                   np.asarray(valid, bool))


def last_refresh_point(s_now: float, cfg: SamplerConfig | None = None) -> float:
    """The most recent scheduled refresh distance at or before ``s_now``."""
    c = cfg or SamplerConfig()
    if s_now < c.fill_until_m:
        return float(np.floor(s_now / c.fill_step_m) * c.fill_step_m)
    if s_now < c.refresh_m:
        return float(max(c.fill_until_m, np.floor(s_now / c.mid_step_m) * c.mid_step_m))
    return float(np.floor(s_now / c.refresh_m) * c.refresh_m)


def _upto(h: History, s_now: float, ds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = int(np.searchsorted(h.s_end, s_now + 1e-6 * ds, side="right"))
    return h.data[:n], h.s_end[:n], h.valid[:n]


def _window_ends(s_end: np.ndarray, valid: np.ndarray, l_h: int, ds: float, step_m: float,
                 last_end: int, min_start_s: float) -> np.ndarray:
    """Indices e <= last_end of aligned, contiguous, all-valid windows [e - l_h + 1, e]."""
    n = s_end.shape[0]
    if n < l_h or last_end < l_h - 1:
        return np.zeros(0, dtype=np.int64)
    g = np.rint(s_end / ds).astype(np.int64)
    step = max(1, round(step_m / ds))
    e = np.arange(l_h - 1, min(n - 1, last_end) + 1)
    bad = np.concatenate(([0], np.cumsum(~valid)))
    ok = ((g[e] % step) == 0) & (g[e] - g[e - l_h + 1] == l_h - 1)
    ok &= (bad[e + 1] - bad[e - l_h + 1]) == 0
    ok &= s_end[e - l_h + 1] >= min_start_s
    return e[ok]


def _features(data: np.ndarray, ends: np.ndarray, l_h: int, cfg: SamplerConfig) -> np.ndarray:
    # direct means (not cumulative sums): exact whatever the array's offset in the trip
    mean = data[ends[:, None] + np.arange(1 - l_h, 1)[None, :]].mean(axis=1)
    return np.stack([mean[:, I_THETA] / cfg.scale_theta, mean[:, I_V] / cfg.scale_v,
                     mean[:, I_T] / cfg.scale_T], axis=1)


def k_center(features: np.ndarray, k: int, first: int | None = None) -> np.ndarray:
    """Greedy farthest-point selection; ties to the higher (more recent) index."""
    n = features.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    k = min(k, n)
    start = n - 1 if first is None else int(first)
    chosen = [start]
    d = np.sum((features - features[start]) ** 2, axis=1)
    d[start] = -1.0
    for _ in range(k - 1):
        nxt = n - 1 - int(np.argmax(d[::-1]))
        chosen.append(nxt)
        d = np.minimum(d, np.sum((features - features[nxt]) ** 2, axis=1))
        d[chosen] = -1.0
    return np.array(chosen, dtype=np.int64)


def _repeat_to(ends: np.ndarray, p: int) -> np.ndarray:
    return np.sort(np.resize(np.sort(ends), p), kind="stable")


def _freeze(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float32)
    a.flags.writeable = False
    return a


def sample_primitives(source: Source, s_now: float, rng: np.random.Generator | None = None,
                      config: SamplerConfig | None = None) -> SampleSet:
    """The p sample primitives at trip distance ``s_now`` (see the module rule)."""
    cfg = config or SamplerConfig()
    data, s_end, valid = _upto(as_history(source), s_now, cfg.ds)
    n, l_h, p = s_end.shape[0], cfg.l_h, cfg.p
    min_start = s_now - cfg.max_back_m
    ends = _window_ends(s_end, valid, l_h, cfg.ds, cfg.step_m, n - 1 - l_h, min_start)
    n_eligible = int(ends.size)
    tier = Tier.FULL if ends.size >= p else Tier.FEW_WINDOWS
    if ends.size == 0:
        tier = Tier.OVERLAP_LATEST
        ends = _window_ends(s_end, valid, l_h, cfg.ds, cfg.step_m, n - 1, min_start)
        latest_ok = n >= l_h and bool(np.all(valid[n - l_h:]))
        if latest_ok and (ends.size == 0 or ends[-1] != n - 1):
            ends = np.append(ends, n - 1)
    if ends.size:
        first = None if rng is None else int(rng.integers(ends.size))
        picked = ends[k_center(_features(data, ends, l_h, cfg), p, first)]
        picked = _repeat_to(picked, p)
        idx = picked[:, None] + np.arange(1 - l_h, 1)[None, :]
        return SampleSet(_freeze(data[idx]), s_end[picked].copy(), tier,
                         int(np.unique(picked).size), n_eligible, float(s_now))
    window = padded_latest(data, valid, l_h)
    last_valid = int(np.flatnonzero(valid)[-1])
    samples = np.broadcast_to(window, (p, l_h, M))
    return SampleSet(_freeze(samples), np.full(p, s_end[last_valid]), Tier.PADDED, 1,
                     0, float(s_now))


def padded_latest(data: np.ndarray, valid: np.ndarray, l_h: int) -> np.ndarray:
    """The newest run of valid points (at most l_h), front-padded with its first point."""
    good = np.flatnonzero(valid)
    if good.size == 0:
        raise InsufficientHistory("no valid primitive in the history yet")
    end = int(good[-1])
    start = end
    while start > 0 and valid[start - 1] and end - start + 1 < l_h:
        start -= 1
    run = data[start:end + 1]
    if run.shape[0] < l_h:
        run = np.concatenate([np.repeat(run[:1], l_h - run.shape[0], axis=0), run])
    return run


def latest_window(source: Source, s_now: float, l_h: int = L_H, ds: float = DS) -> np.ndarray:
    """The inference primitive's past part: the l_h points ending at ``s_now`` (float32).

    Fewer than l_h points: front-padded with the oldest point. Any invalid point among
    them raises ``InsufficientHistory`` (the model is never fed invented data).
    """
    data, _, valid = _upto(as_history(source), s_now, ds)
    n = data.shape[0]
    if n == 0:
        raise InsufficientHistory("no primitive in the history yet")
    tail, vt = data[max(0, n - l_h):], valid[max(0, n - l_h):]
    if not np.all(vt):
        raise InsufficientHistory(f"{int(np.count_nonzero(~vt))} of the latest {tail.shape[0]}"
                                  " points are invalid")
    if tail.shape[0] < l_h:
        tail = np.concatenate([np.repeat(tail[:1], l_h - tail.shape[0], axis=0), tail])
    return np.ascontiguousarray(tail, dtype=np.float32)


class PastSampler:
    """Online sampler: recomputes at the scheduled refresh points, otherwise cached.

    The cached ``SampleSet.samples`` array is the same (read-only) object between
    refreshes, so a predictor may cache its Sample Former output on identity.
    """

    def __init__(self, config: SamplerConfig | None = None) -> None:
        self.config = config or SamplerConfig()
        self.current: SampleSet | None = None
        self._refreshed_at = -np.inf
        self.refreshes = 0

    def due(self, s_now: float) -> bool:
        return self.current is None or last_refresh_point(s_now, self.config) > \
            self._refreshed_at

    def sample(self, source: Source, s_now: float) -> SampleSet:
        if self.due(s_now):
            self.current = sample_primitives(source, s_now, None, self.config)
            self._refreshed_at = last_refresh_point(s_now, self.config)
            self.refreshes += 1
        assert self.current is not None
        return self.current
