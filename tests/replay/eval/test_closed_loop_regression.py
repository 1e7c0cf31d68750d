"""Replay regression: a recorded closed-loop drive replayed through a fresh GatewayCore
reproduces the stored plans and TSC1 frames exactly.

Update the reference after an intended behaviour change: ``python -m tests.regen_reference``.
"""

from __future__ import annotations

import pytest

from replay.eval.closed_loop import recorded_outputs, replay_through_core
from tests.regen_reference import REFERENCE, make_core, record


@pytest.mark.skipif(not REFERENCE.is_file(), reason="reference missing: run "
                    "`python -m tests.regen_reference`")
def test_replay_reproduces_plans_and_tsc1_exactly():
    stored = recorded_outputs(REFERENCE)
    assert len(stored.plans) >= 5 and len(stored.tsc1) >= 500, "reference too thin"
    again = replay_through_core(REFERENCE, make_core())
    assert len(again.plans) == len(stored.plans)
    for a, b in zip(again.plans, stored.plans, strict=True):
        assert a == b  # every field, floats bit for bit (JSON round trip)
    assert again.tsc1 == stored.tsc1  # (ns, identifier, data) of every frame
    assert again.events == stored.events


def test_recording_then_replay_round_trip(tmp_path):
    """The same property on a fresh recording (independent of the stored file)."""
    path = tmp_path / "drive.mcap"
    record(path, distance_m=250.0)
    stored = recorded_outputs(path)
    again = replay_through_core(path, make_core())
    assert stored.plans and again.plans == stored.plans
    assert again.tsc1 == stored.tsc1


def test_replay_detects_a_different_gateway(tmp_path):
    """A changed configuration must not reproduce the reference (the test can fail)."""
    from gateway.plan.testing import PhysicsTestDoublePredictor
    from gateway.service.config import load_config
    from gateway.service.core import GatewayCore
    from replay.eval.closed_loop import route_from_road
    from replay.truck.scenarios import demo_route

    if not REFERENCE.is_file():
        pytest.skip("reference missing")
    cfg = load_config(None, {"planner.target_speed_mps": 21.0})
    core = GatewayCore(cfg, PhysicsTestDoublePredictor(), route_from_road(demo_route()))
    again = replay_through_core(REFERENCE, core)
    assert again.plans != recorded_outputs(REFERENCE).plans
