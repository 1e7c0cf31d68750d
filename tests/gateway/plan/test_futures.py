"""Future sampler on constructed altitude profiles: anchors, bounds, x^2 candidates."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.features import DS, L_F
from gateway.plan.futures import FutureConfig, FutureSampler, G, find_anchors

S = np.arange(L_F + 1) * DS  # 0 .. 3000 m


def theta_of(z: np.ndarray) -> np.ndarray:
    return np.arctan(np.gradient(z, DS))[1:]


def crest(at=1200.0, h=30.0, w=300.0):
    return h * np.exp(-(((S - at) / w) ** 2))


def test_anchor_at_crest_and_feet():
    a = find_anchors(crest())
    assert np.min(np.abs(a - 1200.0)) <= 50.0
    # the flat stretches before and after the hill give anchors at the hill's feet
    assert len(a) == 3 and a[0] < 1000.0 < 1400.0 < a[2]


def test_anchor_in_valley():
    a = find_anchors(-crest(at=1500.0))
    assert np.min(np.abs(a - 1500.0)) <= 50.0


def test_anchors_of_rolling_road():
    z = 20.0 * np.sin(2 * np.pi * S / 2000.0)  # max 500, min 1500, max 2500
    a = find_anchors(z)
    np.testing.assert_allclose(a, [500.0, 1500.0, 2500.0], atol=50.0)


def test_noise_below_eps_is_flat():
    rng = np.random.default_rng(0)
    z = rng.normal(0, 0.02, S.shape)  # 2 cm noise on a flat road
    assert find_anchors(z).size == 0


def test_anchor_margins_and_gap():
    cfg = FutureConfig()
    z = 5.0 * np.sin(2 * np.pi * S / 400.0)  # extremes every 200 m
    a = find_anchors(z, DS, cfg)
    assert np.all(np.diff(a) >= cfg.min_anchor_gap_m)
    assert np.all(a >= cfg.min_anchor_s_m) and np.all(a <= 3000.0 - cfg.end_margin_m)


def check_candidates(fs, v0, v_t, theta, sampler, lim=None):
    c = sampler.config
    x = c.x
    fut = fs.futures
    assert fut.shape == (x * x, L_F, 3) and fut.dtype == np.float32
    assert np.all(np.isfinite(fut))
    v = fut[:, :, 0].astype(np.float64)
    # key points: anchors 1 and 2 inside their bounds, which are inside the window
    lo_w, hi_w = fs.window
    k1, k2 = (round(s / DS) - 1 for s in fs.key_s[1:3])
    for k, (lo, hi) in zip((k1, k2), fs.bounds, strict=True):
        assert lo_w - 1e-9 <= lo <= hi <= hi_w + 1e-9
        assert np.all(v[:, k] >= lo - 1e-4) and np.all(v[:, k] <= hi + 1e-4)
        assert hi - lo <= 2 * c.v_d + 1e-9
    # x values at anchor 1 x x values at anchor 2 -> x^2 distinct pairs
    pairs = {(round(a, 4), round(b, 4)) for a, b in zip(v[:, k1], v[:, k2], strict=True)}
    if fs.bounds[0, 1] > fs.bounds[0, 0] and fs.bounds[1, 1] > fs.bounds[1, 0]:
        assert len(pairs) == x * x
    assert np.allclose(v[:, -1], np.clip(v_t, lo_w, min(hi_w, np.inf if lim is None
                                                          else lim[-1])), atol=1e-4)
    # a from v, theta from the map
    vp = np.concatenate([np.full((v.shape[0], 1), v0), v[:, :-1]], axis=1)
    np.testing.assert_allclose(fut[:, :, 1], (v * v - vp * vp) / (2 * DS), atol=1e-4)
    np.testing.assert_allclose(fut[:, :, 2], np.broadcast_to(theta, v.shape).astype(np.float32))
    if lim is not None:
        assert np.all(v <= lim[None, :] + 1e-4)


@pytest.mark.parametrize("profile", ["flat", "climb", "crest", "valley", "rolling", "one"])
def test_candidates_inside_bounds_on_all_profiles(profile):
    z = {"flat": np.zeros_like(S), "climb": 0.02 * S, "crest": crest(),
         "valley": -crest(at=1500.0), "rolling": 20.0 * np.sin(2 * np.pi * S / 2000.0),
         "one": -0.02 * np.abs(S - 2000.0)}[profile]
    sampler = FutureSampler()
    th = theta_of(z)
    fs = sampler.sample_arrays(21.0, 22.0, z, th)
    check_candidates(fs, 21.0, 22.0, th, sampler)
    if profile in ("flat", "climb"):
        assert fs.anchors.size == 0 and fs.virtual == (True, True)
        np.testing.assert_allclose(fs.key_s, [0.0, 1000.0, 2000.0, 3000.0])
    if profile == "one":
        np.testing.assert_allclose(fs.anchors, [2000.0], atol=50)
        assert fs.virtual == (False, True) and fs.key_s[2] == pytest.approx(2500.0)
    if profile == "rolling":
        assert fs.virtual == (False, False) and fs.key_s.shape == (5,)  # 0, 3 anchors, end


def test_one_anchor_late_gives_virtual_first():
    cfg = FutureConfig()
    sampler = FutureSampler(cfg)
    a, b, virt = sampler._first_two(np.array([2700.0]), 3000.0)
    assert virt == (True, False) and (a, b) == (1350.0, 2700.0)


def test_reference_line_trades_speed_for_height():
    cfg = FutureConfig(k_ref=0.5, window_mps=10.0, v_min=5.0, v_max=30.0)
    sampler = FutureSampler(cfg)
    z = crest(h=10.0)
    fs = sampler.sample_arrays(22.0, 22.0, z, theta_of(z))
    k = int(np.argmax(z))
    expect = np.sqrt(22.0 ** 2 - 2 * G * 0.5 * (z[k] - z[0]))
    assert fs.v_ref[k] == pytest.approx(expect)
    assert fs.v_ref[0] == pytest.approx(22.0)
    # default window clips it: at a 30 m crest the line sits on the window's floor
    fs2 = FutureSampler().sample_arrays(22.0, 22.0, crest(), theta_of(crest()))
    assert fs2.v_ref[24] == pytest.approx(fs2.window[0])


def test_speed_limit_and_window_respected():
    lim = np.where(S[1:] >= 1500.0, 20.0, 25.0)
    sampler = FutureSampler(FutureConfig(x=7))
    z = 20.0 * np.sin(2 * np.pi * S / 2000.0)
    th = theta_of(z)
    fs = sampler.sample_arrays(23.0, 22.0, z, th, lim)
    check_candidates(fs, 23.0, 22.0, th, sampler, lim)
    assert fs.bounds[1, 1] <= 20.0  # anchor 2 (1500 m) is under the 20 m/s limit


def test_degenerate_bounds_still_give_x2_candidates():
    lim = np.full(L_F, 19.0)  # limit at the window's floor: bounds collapse
    sampler = FutureSampler(FutureConfig(x=4))
    z = np.zeros_like(S)
    fs = sampler.sample_arrays(19.0, 22.0, z, theta_of(z), lim)
    assert fs.futures.shape == (16, L_F, 3)
    assert np.allclose(fs.futures[:, :, 0], 19.0)


def test_target_outside_absolute_window():
    sampler = FutureSampler()
    assert sampler.window(30.0) == (25.0, 25.0)
    assert sampler.window(10.0) == (15.0, 15.0)
    assert sampler.window(22.0) == (19.0, 25.0)


def test_shape_errors():
    with pytest.raises(ValueError):
        FutureSampler().sample_arrays(20.0, 22.0, np.zeros(10), np.zeros(9))
    with pytest.raises(ValueError):
        FutureConfig(x=0)


def test_candidate_index_layout():
    sampler = FutureSampler(FutureConfig(x=3))
    z = 20.0 * np.sin(2 * np.pi * S / 2000.0)
    fs = sampler.sample_arrays(22.0, 22.0, z, theta_of(z))
    g1 = np.linspace(*fs.bounds[0], 3)
    g2 = np.linspace(*fs.bounds[1], 3)
    for i in range(3):
        for j in range(3):
            np.testing.assert_allclose(fs.key_v[i * 3 + j, 1:3], [g1[i], g2[j]])


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.floats(0.0, 40.0), st.floats(200.0, 6000.0),
                          st.floats(0.0, 6.3)), min_size=0, max_size=4),
       st.floats(12.0, 28.0), st.floats(15.0, 25.0), st.sampled_from([None, 18.0, 22.0]),
       st.integers(1, 8))
def test_random_profiles_always_give_sane_candidates(waves, v0, v_t, limit, x):
    z = np.zeros_like(S)
    for amp, wl, ph in waves:
        z = z + amp * np.sin(2 * np.pi * S / wl + ph)
    lim = None if limit is None else np.full(L_F, limit)
    sampler = FutureSampler(FutureConfig(x=x))
    fs = sampler.sample_arrays(v0, v_t, z, theta_of(z), lim)
    assert fs.futures.shape == (x * x, L_F, 3)
    assert np.all(np.isfinite(fs.futures))
    assert np.all(np.diff(fs.key_s) > 0) and fs.key_s[0] == 0 and fs.key_s[-1] == 3000.0
    v = fs.futures[:, :, 0]
    assert np.all(v >= 0)
    if lim is not None:
        assert np.all(v <= limit + 1e-4)
    lo_w, hi_w = fs.window
    key_after_start = fs.key_v[:, 1:]
    assert np.all(key_after_start >= min(lo_w, limit or lo_w) - 1e-9)
    assert np.all(key_after_start <= hi_w + 1e-9)


def test_detrended_reference_ignores_a_constant_grade():
    z = -0.015 * S  # a steady 1.5 % descent over the whole horizon
    wide = dict(window_mps=10.0, v_min=5.0, v_max=30.0)
    fs = FutureSampler(FutureConfig(**wide)).sample_arrays(21.0, 22.0, z, theta_of(z))
    np.testing.assert_allclose(fs.v_ref, 21.0)  # no reason to trade speed for height
    # the bounds at both anchors straddle the present speed, so holding it is a candidate
    assert fs.bounds[0, 0] < 21.0 < fs.bounds[0, 1] and fs.bounds[1, 0] < 21.0 < fs.bounds[1, 1]
    raw = FutureSampler(FutureConfig(detrend=False, **wide)).sample_arrays(
        21.0, 22.0, z, theta_of(z))
    expect = np.sqrt(21.0 ** 2 + 2 * G * 0.5 * 0.015 * S[-1])
    assert raw.v_ref[-1] == pytest.approx(expect)  # the raw line climbs with the descent
    # a crest on top of the grade still shapes the detrended line
    zc = z + crest(h=10.0)
    fc = FutureSampler(FutureConfig(**wide)).sample_arrays(21.0, 22.0, zc, theta_of(zc))
    assert fc.v_ref[24] < 20.0 and fc.v_ref[-1] == pytest.approx(21.0)


@pytest.mark.parametrize(("v0", "v_target"), [(18.0, 22.0), (24.5, 20.0), (22.0, 22.0)])
def test_first_key_point_is_the_start_speed(v0, v_target):
    """The first key point is (0, v0), whatever the target: every candidate starts from
    the speed the truck has (or the plan says it has), and the first step's
    acceleration is computed from it."""
    z = crest()
    fs = FutureSampler().sample_arrays(v0, v_target, z, theta_of(z))
    assert fs.key_s[0] == 0.0
    np.testing.assert_array_equal(fs.key_v[:, 0], v0)
    v1 = fs.futures[:, 0, 0].astype(np.float64)
    a1 = fs.futures[:, 0, 1].astype(np.float64)
    np.testing.assert_allclose(a1, (v1 * v1 - v0 * v0) / (2 * DS), rtol=1e-4, atol=1e-4)
    # the first point lies on the line from v0 to the first anchor's speed
    w = DS / fs.key_s[1]
    np.testing.assert_allclose(v1, (1 - w) * v0 + w * fs.key_v[:, 1], rtol=1e-5)


def test_candidates_stay_below_the_trucks_downhill_speed_control():
    from gateway.plan.futures import FutureConfig, FutureSampler

    # flat, a 4 % descent into a valley, a 2.6 % climb out: the reference line rises there
    z = np.concatenate([np.zeros(11), -np.arange(1, 21) * 2.0, -40 + np.arange(1, 31) * 1.3])
    theta = np.arctan(np.diff(z) / 50.0)
    sym = FutureSampler(FutureConfig()).sample_arrays(22.0, 22.0, z, theta)
    capped = FutureSampler(FutureConfig(over_mps=1.3)).sample_arrays(22.0, 22.0, z, theta)
    assert sym.window == (19.0, 25.0) and capped.window == (19.0, 23.3)
    assert float(sym.futures[..., 0].max()) > 23.3 + 1e-3
    assert float(capped.futures[..., 0].max()) <= 23.3 + 1e-5
    assert float(capped.futures[..., 0].min()) == pytest.approx(float(sym.futures[..., 0].min()))
