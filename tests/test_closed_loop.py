"""The in-process closed loop: direct coupling and a python-can virtual bus agree."""

from __future__ import annotations

import uuid

import pytest

from replay.closed_loop import ClosedLoopResult, run_closed_loop
from replay.scenarios import demo_route
from replay.truck.params import TruckParams
from tests.test_core import make_core, make_rig


@pytest.fixture(scope="module")
def road():
    return demo_route()


@pytest.fixture(scope="module")
def params():
    return TruckParams.default(40_000.0)


def _run(params, road, link: str) -> tuple[ClosedLoopResult, list]:
    frames: list = []
    core = make_core(road)
    res = run_closed_loop(make_rig(params, road), core, distance_m=500, link=link,
                          channel=f"npc-test-{uuid.uuid4().hex[:8]}",
                          observer=lambda t, f: frames.append((t, f)))
    return res, frames


def test_virtual_bus_equals_direct_coupling(params, road):
    direct, f_direct = _run(params, road, "direct")
    bus, f_bus = _run(params, road, "virtual")
    assert direct.tsc1_frames > 500 and direct.plans >= 5
    assert f_bus == f_direct  # the same frames in the same slots
    assert bus.distance_m == direct.distance_m and bus.fuel_l == direct.fuel_l


def test_cruise_control_run_without_gateway(params, road):
    res = run_closed_loop(make_rig(params, road), None, distance_m=300)
    assert res.tsc1_frames == 0 and res.frames_to_gateway > 1000
    assert 20.0 < res.summary()["mean_speed_mps"] < 24.0
    s = res.series.arrays()
    assert s["s"][-1] > 290 and s["fuel_l"][-1] > 0

