"""The in-process closed loop: direct coupling and a python-can virtual bus agree."""

from __future__ import annotations

import uuid

import pytest

from replay.eval.closed_loop import ClosedLoopResult, run_closed_loop
from replay.truck.params import TruckParams
from replay.truck.scenarios import demo_route
from tests.gateway.service.test_core import make_core, make_rig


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



def test_approach_only_listens_and_is_not_measured(params, road):
    core = make_core(road)
    slots: list = []
    res = run_closed_loop(make_rig(params, road), core, distance_m=900, plan_from_m=400,
                          observer=lambda t, f: slots.append((t, f)))
    # the measured part is what came after the approach
    assert 480 < res.distance_m < 520 and 15 < res.sim_s < 30
    s = res.series.arrays()
    assert s["s"][0] < 5 and s["t"][0] < 0.2 and s["s"][-1] > 490
    # during the approach the gateway learned (primitives) but never planned or sent
    t_measured = slots[-1][0] - res.sim_s  # when the approach ended
    first_tx = next(t for t, f in slots if f is not None)
    assert first_tx >= t_measured
    assert core.counts.primitives >= 17 and core.counts.plans == res.plans >= 5
    assert core.counts.plan_requests > core.counts.plans + 6  # the approach's, dropped
    assert res.summary()["engaged_share"] > 0.5
    # the same drive without an approach measures all of it
    full = run_closed_loop(make_rig(params, road), make_core(road), distance_m=500)
    assert 495 < full.distance_m < 520
