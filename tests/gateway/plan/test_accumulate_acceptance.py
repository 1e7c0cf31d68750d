"""Acceptance (issue 5): a virtual-truck MCAP log replayed through decode -> accumulator
gives the simulation's own ground-truth primitives within quantisation:
v within 0.05 m/s at every valid end point, fuel within 1 % per km.

The log is built from the plant's trace by the fleet's frame path (the same frames the
virtual ECUs send), written with the project's python-can MCAP writer and read back
with the replay API; ground truth comes straight from the plant trace (0.1 s steps).
"""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest

from gateway.j1939.decode import FrameDecoder
from gateway.plan.accumulate import DistanceAccumulator, PrimitiveArrays, accumulate_arrays

fleet = pytest.importorskip("replay.truck.fleet")
from replay.mcap.can_plugin import McapWriter  # noqa: E402
from replay.mcap.replay import replay_frames  # noqa: E402
from replay.truck.driver import Driver, DriverProfile  # noqa: E402
from replay.truck.ecus.nodes import EcuConfig, ec1_payload  # noqa: E402
from replay.truck.params import TruckParams  # noqa: E402
from replay.truck.signals import TraceArrays, decoded_series, frames_from_series  # noqa: E402
from replay.truck.simulate import simulate  # noqa: E402


def virtual_trip(tmp: Path, noise: bool, seed: int = 5):
    spec = fleet.tiny_fleet(seed=seed)
    trip = spec.trips[0]  # 36 t on the hilly tiny route, from standstill
    params = TruckParams.default().with_gross_mass(trip.gross_mass_kg)
    road = fleet.trip_road(spec, trip)
    driver = Driver(params, DriverProfile.random(spec.driver_seeds[trip.driver_id]),
                    seed=trip.seed, slope_ahead=road.slope_at,
                    speed_limit_at=road.speed_limit_fn())
    trace = simulate(params, road, driver, distance_m=4000.0, dt=0.1)
    series = decoded_series(TraceArrays.from_mapping(trace.arrays), params.gearbox.ratios,
                            EcuConfig(seed=seed, noise=noise), seed=seed)
    path = tmp / f"trip_noise{int(noise)}.mcap"
    writer = McapWriter(path, decode=False)
    for f in frames_from_series(series, t_to=math.inf, ec1=ec1_payload(params)):
        writer.on_message_received(can.Message(timestamp=f.t, arbitration_id=f.arbitration_id,
                                               data=f.data, is_extended_id=True,
                                               dlc=len(f.data), check=False))
    writer.stop()
    return trace.arrays, series, path


def replay_accumulate(path: Path):
    dec = FrameDecoder()
    acc = DistanceAccumulator()
    prims, t_first = [], None
    for msg in replay_frames(path):
        if dec.decode(msg.timestamp, msg.arbitration_id, bytes(msg.data)) is None:
            continue
        t_first = msg.timestamp if t_first is None else t_first
        prims += acc.update(msg.timestamp, dec.state)
    return acc, PrimitiveArrays.from_primitives(prims), t_first


def compare(a: dict, prims: PrimitiveArrays, t_first: float):
    s_off = float(np.interp(t_first, a["t"], a["s"]))
    s_true = s_off + prims.s_end
    v_err = prims.v - np.interp(s_true, a["s"], a["v"])
    f_true = np.diff(np.interp(np.concatenate([[s_off], s_true]), a["s"], a["fuel_l"]))
    k = len(prims) // 20 * 20
    f_km = prims.f[:k].reshape(-1, 20).sum(axis=1)
    f_km_true = f_true[:k].reshape(-1, 20).sum(axis=1)
    return v_err, f_km / f_km_true - 1.0


@pytest.fixture(scope="module")
def clean_trip(tmp_path_factory):
    return virtual_trip(tmp_path_factory.mktemp("acc"), noise=False)


def test_replayed_primitives_match_ground_truth(clean_trip):
    a, series, path = clean_trip
    acc, prims, t_first = replay_accumulate(path)
    assert len(prims) == pytest.approx(a["s"][-1] / 50.0, abs=1)
    valid = prims.valid
    assert valid.sum() >= len(prims) - 1  # only the first: it began before CCVS1 arrived
    v_err, f_rel = compare(a, prims, t_first)
    assert np.max(np.abs(v_err[valid])) <= 0.05, np.max(np.abs(v_err[valid]))
    assert np.max(np.abs(f_rel)) <= 0.01, f_rel
    # distance from the wheel speed agrees with the plant within 0.1 %
    assert acc.s == pytest.approx(a["s"][-1] - np.interp(t_first, a["t"], a["s"]), rel=1e-3)
    assert acc.odometer_ratio == pytest.approx(1.0, abs=0.01)
    # the fleet's batch path over the same series gives the same primitives
    batch = accumulate_arrays(**fleet.accumulator_rows(series))
    assert len(batch) == len(prims)
    np.testing.assert_allclose(batch.matrix()[1:], prims.matrix()[1:], rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(batch.valid[1:], prims.valid[1:])


def test_with_sensor_noise_fuel_still_within_one_percent(tmp_path):
    a, _, path = virtual_trip(tmp_path, noise=True)
    _, prims, t_first = replay_accumulate(path)
    v_err, f_rel = compare(a, prims, t_first)
    assert np.max(np.abs(f_rel)) <= 0.01, f_rel
    assert abs(float(np.mean(v_err[prims.valid]))) <= 0.01  # noise, no bias


# figures for the report: python -m tests.gateway.plan.test_accumulate_acceptance
if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        for noisy in (False, True):
            a, _, p = virtual_trip(Path(d), noise=noisy)
            _, prims, t0 = replay_accumulate(p)
            v_err, f_rel = compare(a, prims, t0)
            ok = prims.valid
            print(f"noise={noisy}: {len(prims)} primitives ({int(ok.sum())} valid), "
                  f"|v err| max {np.max(np.abs(v_err[ok])):.4f} m/s, "
                  f"p99 {np.percentile(np.abs(v_err[ok]), 99):.4f} m/s, "
                  f"fuel per km err max {100 * np.max(np.abs(f_rel)):.3f} %")
