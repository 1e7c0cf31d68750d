"""Distance accumulator: semantics, real-traffic hazards, streaming == batch."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from gateway.errors import InputFormatError
from gateway.plan.accumulate import (
    AccumulatorConfig,
    AccumulatorCounts,
    DistanceAccumulator,
    Flag,
    PrimitiveArrays,
    SignalSeries,
    accumulate_arrays,
    rows_from_signals,
)
from gateway.state import Value, VehicleState

# frame kinds: (name, period) -- EEC1 carries T and S, CCVS1 v, LFE1 fuel rate
EEC1, CCVS1, LFE1, VDHR = "EEC1", "CCVS1", "LFE1", "VDHR"


def apply_frame(state: VehicleState, kind: str, t: float, vals: dict) -> None:
    if kind == EEC1:
        state.actual_torque_pct = Value(vals.get("T"), t, 0)
        state.engine_speed_rpm = Value(vals.get("S"), t, 0)
    elif kind == CCVS1:
        state.wheel_speed_mps = Value(vals.get("v"), t, 0)
    elif kind == LFE1:
        state.fuel_rate_lph = Value(vals.get("f"), t, 0)
    elif kind == VDHR:
        state.total_distance_m = Value(vals.get("odo"), t, 0)
    state.t = t


def frames(duration: float, v_fn, T_fn=lambda t: 40.0, S_fn=lambda t: 1200.0,
           f_fn=lambda t: 30.0, t0: float = 0.0):
    """Sorted (t, kind, values) for the bus rates EEC1 20 ms, CCVS1/LFE1 100 ms."""
    out = []
    for k in range(int(duration / 0.02) + 1):
        t = t0 + k * 0.02
        out.append((t, EEC1, {"T": T_fn(t), "S": S_fn(t)}))
        if k % 5 == 0:
            out.append((t + 0.003, CCVS1, {"v": v_fn(t)}))
            out.append((t + 0.007, LFE1, {"f": f_fn(t)}))
    out.sort(key=lambda r: r[0])
    return out


def run_stream(frame_list, road=None, config=None):
    """Stream frames; also return the rows the accumulator saw (for the batch twin)."""
    acc = DistanceAccumulator(road, config)
    st = VehicleState()
    prims = []
    rows = {k: [] for k in ("t", "v", "v_t", "T", "T_t", "S", "S_t", "fuel_rate", "fuel_t")}
    for t, kind, vals in frame_list:
        apply_frame(st, kind, t, vals)
        prims += acc.update(t, st)
        rows["t"].append(t)
        for key, val in (("v", st.wheel_speed_mps), ("T", st.actual_torque_pct),
                         ("S", st.engine_speed_rpm), ("fuel_rate", st.fuel_rate_lph)):
            rows[key].append(np.nan if val.value is None else val.value)
            rows[("fuel" if key == "fuel_rate" else key) + "_t"].append(val.t)
    return acc, prims, {k: np.array(v, dtype=float) for k, v in rows.items()}


def test_constant_cruise_exact_values():
    acc, prims, _ = run_stream(frames(30.0, lambda t: 20.0))
    # CCVS1 first arrives at 0.003 s; 20 m/s -> one point per 2.5 s
    assert len(prims) == 12  # 600 m in 30 s
    assert not prims[0].valid  # the first segment began before CCVS1 had arrived
    p = prims[3]
    assert p.s_end == 200.0 and p.valid
    assert p.v == 20.0 and p.a == 0.0 and p.theta == 0.0 and p.flags & Flag.NO_THETA
    assert pytest.approx(40.0, abs=1e-9) == p.T and pytest.approx(1200.0, abs=1e-9) == p.S
    assert p.f == pytest.approx(30.0 / 3600 * 2.5, rel=1e-9)
    assert p.duration == pytest.approx(2.5, abs=1e-9)
    assert [q.s_end for q in prims] == [50.0 * (k + 1) for k in range(12)]
    assert acc.s == pytest.approx(20.0 * (30.007 - 0.003), abs=1e-6)  # last update: LFE1


def test_acceleration_definition_and_theta_from_road():
    road = lambda s: 0.01 + 0.0 * np.asarray(s)  # noqa: E731
    _, prims, _ = run_stream(frames(40.0, lambda t: 15.0 + 0.2 * t), road=road)
    for a, b in itertools.pairwise(prims):
        assert b.a == pytest.approx((b.v ** 2 - a.v ** 2) / 100.0, rel=1e-12)
        assert b.a == pytest.approx(0.2, rel=0.1)
    assert all(p.theta == pytest.approx(0.01) and not p.flags & Flag.NO_THETA for p in prims)


def test_time_weighted_means():
    # torque 80 % in the first half of each second, 20 % in the second half -> 50 %
    T_fn = lambda t: 80.0 if (t % 1.0) < 0.5 else 20.0  # noqa: E731
    _, prims, _ = run_stream(frames(60.0, lambda t: 10.0, T_fn=T_fn))
    assert all(pytest.approx(50.0, abs=0.5) == p.T for p in prims[1:])


def test_gap_marks_segment_invalid_not_interpolated():
    fl = [f for f in frames(30.0, lambda t: 20.0) if not (10.0 <= f[0] < 11.5)]
    _, prims, _ = run_stream(fl)
    bad = [p for p in prims if not p.valid]
    assert bad and all(p.flags & Flag.STALE for p in bad)
    assert all(8.0 < p.t_end < 14.0 for p in bad[1:])  # only the segments touching the gap
    assert sum(p.valid for p in prims) == len(prims) - 3  # first (no CCVS1 yet) + 2 at gap
    # no distance invented beyond speed_hold_s: 1.5 s gap, 1.0 s hold -> ~10 m lost
    assert prims[-1].s_end <= 20.0 * 30.0 - 10.0


def test_stale_single_signal_taints():
    fl = [f for f in frames(30.0, lambda t: 20.0) if not (f[1] == LFE1 and 10 < f[0] < 12)]
    _, prims, _ = run_stream(fl)
    bad = [p for p in prims if not p.valid]
    assert bad and all(p.flags & Flag.STALE for p in bad)


def test_not_available_values():
    fl = frames(30.0, lambda t: 20.0, T_fn=lambda t: None if 10 < t < 10.5 else 40.0)
    acc, prims, _ = run_stream(fl)
    bad = [p for p in prims if not p.valid]
    assert bad and all(p.flags & Flag.MISSING for p in bad)
    assert acc.counts.missing_intervals > 0
    assert all(math.isfinite(p.T) for p in prims)


def test_out_of_range_values_rejected_and_counted():
    fl = frames(10.0, lambda t: 300.0 if 4 < t < 4.2 else 20.0)
    acc, prims, _ = run_stream(fl)
    assert acc.counts.rejected_values >= 1
    assert any(not p.valid for p in prims)
    assert acc.s < 20.0 * 10.0 + 1.0  # the absurd speed never became distance


def test_standstill_no_primitives_time_passes():
    v_fn = lambda t: 0.0 if 5.0 <= t < 65.0 else 20.0  # noqa: E731
    acc, prims, _ = run_stream(frames(80.0, v_fn))
    assert acc.counts.standstill_s == pytest.approx(60.0, abs=0.3)
    ends = [p.t_end for p in prims]
    assert not any(5.2 < t < 65.0 for t in ends)  # none while stopped
    slow = [p for p in prims if p.flags & Flag.SLOW]
    assert len(slow) == 0  # 60 s stop < max_segment_s (120 s): still one valid segment
    stop_seg = next(p for p in prims if p.t_end > 65.0)
    assert stop_seg.f > 0.4  # the idle fuel of the stop is in that segment


def test_crawling_marks_slow():
    cfg = AccumulatorConfig(max_segment_s=60.0)
    _acc, prims, _ = run_stream(frames(400.0, lambda t: 0.3), config=cfg)
    assert len(prims) == 2
    assert all(p.flags & Flag.SLOW and not p.valid for p in prims)
    assert prims[0].duration == pytest.approx(50 / 0.3, rel=1e-3)


def test_out_of_order_and_bad_time_dropped():
    fl = frames(20.0, lambda t: 20.0)
    fl.insert(300, (fl[299][0] - 1.0, CCVS1, {"v": 5.0}))  # a late frame
    fl.insert(400, (math.nan, EEC1, {"T": 40.0, "S": 1200.0}))
    acc, prims, _ = run_stream(fl)
    assert acc.counts.dropped_out_of_order == 1 and acc.counts.dropped_bad_time == 1
    # the late frame's value sits in the state, but it is older than the held sample
    assert acc.counts.late_values >= 1
    assert all(p.valid for p in prims[1:])


def test_odometer_reset_and_jump_counted_not_used():
    fl = frames(60.0, lambda t: 20.0)
    for k, t in enumerate(np.arange(0.5, 60.0, 1.0)):
        odo = 1_000_000.0 + 20.0 * t
        if k == 20:
            odo = 5.0  # reset
        if k >= 21:
            odo = 5.0 + 20.0 * (t - 20.5) + (10_000.0 if k >= 40 else 0.0)  # jump at 40
        fl.append((float(t), VDHR, {"odo": odo}))
    fl.sort(key=lambda r: r[0])
    acc, prims, _ = run_stream(fl)
    assert acc.counts.odometer_resets == 1 and acc.counts.odometer_jumps == 1
    assert acc.odometer_ratio == pytest.approx(1.0, abs=0.02)
    assert len(prims) == int(acc.s // 50)  # distance from wheel speed only


def _hazard_stream(seed: int):
    rng = np.random.default_rng(seed)
    speed_knots = rng.uniform(0, 30, 12)
    speed_knots[rng.integers(12)] = 0.0  # a stop somewhere

    def v_fn(t):
        return float(np.interp(t, np.linspace(0, 200, 12), speed_knots))

    fl = frames(200.0, v_fn, T_fn=lambda t: 50 + 30 * math.sin(t),
                S_fn=lambda t: 1100 + 100 * math.cos(t / 3), f_fn=lambda t: 20 + 10 * math.sin(t))
    out = []
    for t, kind, vals in fl:
        r = rng.random()
        if r < 0.01:
            continue  # lost frame
        if r < 0.015:
            vals = {k: None for k in vals}  # N/A
        if r < 0.017:
            t = t - rng.uniform(0.01, 0.5)  # late / out of order
        out.append((t, kind, vals))
    g0 = rng.uniform(20, 180)
    return [f for f in out if not (g0 <= f[0] < g0 + rng.uniform(0.2, 2.0))]  # a gap


@pytest.mark.parametrize("seed", range(6))
def test_streaming_equals_batch_bit_for_bit(seed):
    fl = _hazard_stream(seed)
    road = lambda s: 0.02 * np.sin(np.asarray(s) / 300.0)  # noqa: E731
    acc, prims, rows = run_stream(fl, road=road)
    counts = AccumulatorCounts()
    batch = accumulate_arrays(**rows, road=road, counts=counts)
    stream = PrimitiveArrays.from_primitives(prims)
    assert len(stream) == len(batch) > 10
    for name in ("s_end", "t_end", "v", "a", "theta", "T", "S", "f", "duration"):
        np.testing.assert_array_equal(getattr(stream, name), getattr(batch, name), err_msg=name)
    np.testing.assert_array_equal(stream.flags, batch.flags)
    np.testing.assert_array_equal(stream.valid, batch.valid)
    for name in ("updates", "dropped_out_of_order", "dropped_bad_time", "rejected_values",
                 "late_values", "primitives", "invalid_primitives", "missing_intervals",
                 "stale_intervals", "slow_segments"):
        assert getattr(acc.counts, name) == getattr(counts, name), name
    assert acc.counts.standstill_s == pytest.approx(counts.standstill_s)


def test_rows_from_signals_matches_streaming():
    fl = [f for f in frames(60.0, lambda t: 18.0 + 2 * math.sin(t / 5)) if not 20 < f[0] < 21]
    _, prims, _ = run_stream(fl)

    def series(kind, key):
        sel = [(t, vals[key]) for t, k, vals in fl if k == kind]
        return SignalSeries(np.array([a for a, _ in sel]),
                            np.array([np.nan if b is None else b for _, b in sel]))

    rows = rows_from_signals(series(CCVS1, "v"), series(EEC1, "T"), series(EEC1, "S"),
                             series(LFE1, "f"))
    batch = accumulate_arrays(**rows)
    stream = PrimitiveArrays.from_primitives(prims)
    np.testing.assert_array_equal(stream.matrix(), batch.matrix())
    np.testing.assert_array_equal(stream.valid, batch.valid)


def test_batch_input_errors_and_trivial_cases():
    with pytest.raises(InputFormatError):
        accumulate_arrays(np.arange(3.0), np.ones(2), np.ones(3), np.ones(3), np.ones(3))
    with pytest.raises(InputFormatError):
        SignalSeries(np.array([1.0, 0.0]), np.array([1.0, 2.0]))
    empty = accumulate_arrays(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
    assert len(empty) == 0 and empty.matrix().shape == (0, 6)
    t = np.arange(0, 100, 0.1)
    still = accumulate_arrays(t, np.zeros_like(t), t * 0 + 5, t * 0 + 600, t * 0 + 2)
    assert len(still) == 0


def test_batch_handles_an_hour_of_rows():
    t = np.arange(0, 3600.0, 0.02)  # one hour of 20 ms rows
    v = 22 + np.sin(t / 60)
    out = accumulate_arrays(t, v, 40 + 0 * t, 1200 + 0 * t, 30 + 0 * t)
    assert len(out) == int(np.sum(v[:-1] * 0.02) // 50)
