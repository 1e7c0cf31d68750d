"""Primitive store and online past sampler (selection rules, cold start, refresh)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.features import DS, I_T, I_THETA, I_V, L_H, P
from gateway.plan.accumulate import Primitive, PrimitiveArrays
from gateway.plan.sampling import (
    InsufficientHistory,
    PastSampler,
    Tier,
    last_refresh_point,
    latest_window,
    sample_primitives,
)
from gateway.plan.store import DEFAULT_CAPACITY, History, PrimitiveStore


def history(n: int, cond=None, valid=None) -> History:
    """n points on the 50 m grid; cond(k) -> (theta, v, T) per point."""
    data = np.zeros((n, 6))
    for k in range(n):
        th, v, T = cond(k) if cond else (0.0, 22.0, 40.0)
        data[k] = (v, 0.0, th, T, 1150.0, 0.02)
    s = (np.arange(n) + 1) * DS
    return History(data, s, np.ones(n, bool) if valid is None else valid)


def regimes(k: int):
    """Five working conditions, each 8 km long, repeating."""
    r = (k // 160) % 5
    return [(0.0, 22.0, 35.0), (0.03, 18.0, 95.0), (-0.03, 23.0, 0.0), (0.01, 20.0, 60.0),
            (0.0, 16.0, 20.0)][r]


def test_store_ring_buffer_order_and_bounds():
    st = PrimitiveStore(capacity=5)
    assert len(st) == 0 and st.s_last is None
    for k in range(8):
        st.append(Primitive((k + 1) * 50.0, float(k), float(k), 0, 0, 0, 0, 0, k != 3))
    h = st.arrays()
    assert len(st) == 5 and st.total_appended == 8 and st.s_last == 400.0
    np.testing.assert_array_equal(h.s_end, [200.0, 250.0, 300.0, 350.0, 400.0])
    np.testing.assert_array_equal(h.data[:, 0], [3, 4, 5, 6, 7])
    np.testing.assert_array_equal(h.valid, [False, True, True, True, True])
    np.testing.assert_array_equal(st.arrays(last=2).s_end, [350.0, 400.0])
    assert DEFAULT_CAPACITY == 2200  # 100 km + 10 %


def test_store_extend_wraps_and_overflows():
    n = 13
    arr = PrimitiveArrays(*(np.arange(n, dtype=float) for _ in range(8)),
                          valid=np.ones(n, bool), flags=np.zeros(n, np.int64),
                          duration=np.ones(n))
    st = PrimitiveStore(capacity=4)
    st.extend(arr)
    np.testing.assert_array_equal(st.arrays().s_end, [9, 10, 11, 12])
    assert st.total_appended == 13
    st.extend(PrimitiveArrays.from_primitives(arr.primitives()[:2]))
    np.testing.assert_array_equal(st.arrays().s_end, [11, 12, 0, 1])


def test_selection_rules_on_long_trip():
    n = 2400  # 120 km
    h = history(n, regimes, valid=np.array([k not in (1000, 1001) for k in range(n)]))
    s_now = h.s_end[-1]
    ss = sample_primitives(h, s_now)
    assert ss.samples.shape == (P, L_H, 6) and ss.samples.dtype == np.float32
    assert ss.tier is Tier.FULL and ss.n_distinct == P
    assert not ss.samples.flags.writeable
    ends = ss.s_end
    assert np.all(np.diff(ends) >= 1000.0)  # chronological, distinct, stepped >= 1 km
    assert np.all(ends % 1000.0 == 0)
    assert np.all(ends <= s_now - L_H * DS)  # never the latest 40 points
    assert np.all(ends - (L_H - 1) * DS >= s_now - 100_000.0)  # at most 100 km back
    for e in ends:  # no window containing the invalid points (s = 50050, 50100)
        assert not (e - (L_H - 1) * DS <= 50_100.0 and e >= 50_050.0)
    # every working condition is represented (k-center, not just the most recent)
    found = {(round(float(w[:, I_THETA].mean()), 3), round(float(w[:, I_V].mean()), 1))
             for w in ss.samples}
    conds = {(round(c[0], 3), round(c[1], 1)) for c in (regimes(k * 160) for k in range(5))}
    assert conds <= found
    # samples equal the history windows they name
    for w, e in zip(ss.samples, ends, strict=True):
        k = int(e / DS) - 1
        np.testing.assert_allclose(w, h.data[k - L_H + 1:k + 1].astype(np.float32))


def test_deterministic_and_rng():
    h = history(1200, regimes)
    a = sample_primitives(h, h.s_end[-1])
    b = sample_primitives(h, h.s_end[-1])
    np.testing.assert_array_equal(a.s_end, b.s_end)
    r1 = sample_primitives(h, h.s_end[-1], rng=np.random.default_rng(3))
    r2 = sample_primitives(h, h.s_end[-1], rng=np.random.default_rng(3))
    np.testing.assert_array_equal(r1.s_end, r2.s_end)


def test_s_now_restricts_history_offline():
    h = history(1200, regimes)
    ss = sample_primitives(h, 20_000.0)
    assert np.all(ss.s_end <= 20_000.0 - L_H * DS)


@pytest.mark.parametrize(("n", "tier", "distinct"), [
    (1, Tier.PADDED, 1), (30, Tier.PADDED, 1), (39, Tier.PADDED, 1),
    (40, Tier.OVERLAP_LATEST, 1), (79, Tier.OVERLAP_LATEST, 3),
    (100, Tier.FEW_WINDOWS, 2), (200, Tier.FEW_WINDOWS, 7), (300, Tier.FULL, P),
])
def test_cold_start_tiers(n, tier, distinct):
    h = history(n, lambda k: (0.0, 15.0 + 0.01 * k, 40.0))
    ss = sample_primitives(h, h.s_end[-1])
    assert ss.samples.shape == (P, L_H, 6)
    assert ss.tier is tier and ss.n_distinct == distinct
    assert np.all(np.isfinite(ss.samples))
    if tier is Tier.PADDED:  # the newest run, front-padded with its first point
        assert np.all(ss.samples[:, : L_H - n, I_V] == np.float32(15.0))
        np.testing.assert_allclose(ss.samples[0, -1], h.data[-1].astype(np.float32))


def test_cold_start_no_valid_point_raises():
    with pytest.raises(InsufficientHistory):
        sample_primitives(history(50, valid=np.zeros(50, bool)), 2500.0)
    with pytest.raises(InsufficientHistory):
        sample_primitives(history(0), 0.0)


def test_invalid_windows_never_used_even_at_cold_start():
    valid = np.ones(100, bool)
    valid[::7] = False  # no 40-point clean run anywhere
    ss = sample_primitives(history(100, valid=valid), 5000.0)
    assert ss.tier is Tier.PADDED
    assert ss.samples.shape == (P, L_H, 6)


def test_latest_window():
    h = history(100, lambda k: (0.0, float(k), 0.0))
    w = latest_window(h, h.s_end[-1])
    np.testing.assert_array_equal(w[:, I_V], np.arange(60, 100, dtype=np.float32))
    w = latest_window(h, 500.0)  # 10 points -> front-padded
    assert w.shape == (L_H, 6) and np.all(w[:31, I_V] == 0.0) and w[-1, I_V] == 9.0
    valid = np.ones(100, bool)
    valid[95] = False
    with pytest.raises(InsufficientHistory, match="invalid"):
        latest_window(history(100, valid=valid), 5000.0)
    with pytest.raises(InsufficientHistory):
        latest_window(history(0), 0.0)


def test_refresh_schedule():
    assert last_refresh_point(0.0) == 0.0
    assert last_refresh_point(1_049.0) == 1_000.0
    assert last_refresh_point(19_999.0) == 19_000.0
    assert last_refresh_point(39_000.0) == 20_000.0
    assert last_refresh_point(99_999.0) == 80_000.0
    assert last_refresh_point(250_000.0) == 200_000.0


def test_online_sampler_refreshes_on_schedule_and_caches():
    st = PrimitiveStore()
    sampler = PastSampler()
    n = 5000  # 250 km, one 50 m step at a time
    data = history(n, regimes)
    changes, prev = 0, None
    for k in range(n):
        st.append(Primitive(float(data.s_end[k]), 0.0, *data.data[k], True))
        ss = sampler.sample(st, st.s_last)
        changes += ss.samples is not prev
        prev = ss.samples
        assert np.all(ss.s_end <= st.s_last)
        # at most 100 km back when (re)sampled
        assert ss.s_at - (ss.s_end.min() - (L_H - 1) * DS) <= 100_000.0
    # first call + every km to 20 km + 40, 60, 80 km + 100, 200 km
    assert sampler.refreshes == 1 + 19 + 4 + 2
    assert changes == sampler.refreshes  # same object between refreshes
    assert sampler.current is not None and sampler.current.tier is Tier.FULL
    np.testing.assert_array_equal(sampler.current.s_end,
                                  sample_primitives(data, 200_000.0).s_end)


def test_features_used_for_diversity_are_the_right_columns():
    # two regimes that differ only in torque must both be picked
    h = history(1000, lambda k: (0.0, 22.0, 10.0 if k < 500 else 90.0))
    ss = sample_primitives(h, h.s_end[-1])
    assert {10, 90} <= {round(float(w[:, I_T].mean())) for w in ss.samples}


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(1, 700), st.lists(st.integers(0, 699), max_size=40), st.integers(0, 2))
def test_random_histories_never_use_invalid_points(n, bad, seed):
    valid = np.ones(n, bool)
    valid[[b for b in bad if b < n]] = False
    if not valid.any():
        valid[-1] = True
    rng = np.random.default_rng(seed)
    h = History(np.column_stack([rng.uniform(15, 25, n), rng.normal(0, 0.1, n),
                                 rng.normal(0, 0.02, n), rng.uniform(0, 100, n),
                                 rng.uniform(900, 1500, n), rng.uniform(0, 0.05, n)]),
                (np.arange(n) + 1) * DS, valid)
    ss = sample_primitives(h, h.s_end[-1])
    assert ss.samples.shape == (P, L_H, 6) and np.all(np.isfinite(ss.samples))
    good = {tuple(np.round(r, 4)) for r in h.data[valid].astype(np.float32)}
    for w in ss.samples:  # every point of every sample is a valid history point
        assert all(tuple(np.round(r, 4)) in good for r in w)
