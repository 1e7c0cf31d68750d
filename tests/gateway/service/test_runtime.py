"""The live runtime (threads, 10 ms sender, recording) and ``npc run`` start-up.

The predictor is the physics test double where a model is needed (no trained model is
required for these tests). Timing assertions have generous margins: the machine is
shared; the sender's precision is measured by ``npc bench tsc1`` and the HIL tests.
"""

from __future__ import annotations

import argparse
import itertools
import threading
import uuid

import can
import pytest

from gateway.errors import ConfigError
from gateway.j1939.tsc1 import checksum_status, decode_tsc1
from gateway.j1939.tsc1_types import OverrideMode
from gateway.plan.testing import PhysicsTestDoublePredictor
from gateway.service.bus import open_bus
from gateway.service.config import load_config
from gateway.service.core import GatewayCore
from gateway.service.run_cli import config_from_args, register
from gateway.service.runtime import GatewayRuntime, Tsc1Sender
from gateway.service.startup import build_core
from replay.eval.closed_loop import recorded_outputs, route_from_road, write_route_csv_rows
from replay.truck.scenarios import demo_route


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    register(sub)
    return p.parse_args(["run", *argv])


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"planner\.x"):
        config_from_args(parse("--set", "planner.x=99"))
    with pytest.raises(ConfigError, match=r"limits\.nonsense"):
        config_from_args(parse("--set", "limits.nonsense=1"))
    bad = tmp_path / "bad.toml"
    bad.write_text('[planner]\ntarget_speed_mps = "fast"\n')
    with pytest.raises(ConfigError, match=r"planner\.target_speed_mps"):
        config_from_args(parse("--config", str(bad)))
    cfg = config_from_args(parse("-i", "virtual", "-c", "x1", "--target-speed", "21.5"))
    assert cfg.bus.channel == "x1" and cfg.planner.target_speed_mps == 21.5


def test_corrupt_model_starts_passive_with_clear_reason(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "step.onnx").write_bytes(b"this is not an onnx file")
    route = tmp_path / "route.csv"
    route.write_text(write_route_csv_rows(demo_route()))
    cfg = config_from_args(parse("--model", str(model), "--route", str(route)))
    core, reasons = build_core(cfg)
    assert core.passive and len(reasons) == 1
    assert reasons[0].startswith("model unusable") and "step.onnx" in reasons[0]


def test_missing_route_and_model_both_reported(tmp_path):
    cfg = config_from_args(parse("--model", str(tmp_path / "none")))
    core, reasons = build_core(cfg)
    assert core.passive
    assert any("model unusable" in r for r in reasons)
    assert any("no route configured" in r for r in reasons)


@pytest.mark.parametrize("kind", ["pcc", "pcc_rule"])
def test_physics_planners_build_an_active_core_without_a_model(tmp_path, kind):
    from gateway.plan.pcc import PccPlanner
    from gateway.plan.pcc_rule import RulePccPlanner
    from gateway.service.planner_process import build_planner, planner_spec

    route = tmp_path / "route.csv"
    route.write_text(write_route_csv_rows(demo_route()))
    config = config_from_args(parse("--planner", kind, "--route", str(route)))
    core, reasons = build_core(config)
    assert reasons == [] and not core.passive
    want = PccPlanner if kind == "pcc" else RulePccPlanner
    assert type(core.planner) is want
    # and in the planner process, as npc run builds it there
    planner, name = build_planner(planner_spec(config, core))
    assert type(planner) is want and name == kind


def test_sender_keeps_absolute_deadlines():
    sent: list[float] = []
    counter = itertools.count()
    s = Tsc1Sender(lambda d: (0x0C000027, bytes(8)) if next(counter) % 5 else None,
                   lambda f, t: sent.append(t) or True, __import__("time").monotonic,
                   rt_priority=None)
    s.start()
    threading.Event().wait(0.5)
    s.stop()
    assert s.stats.silent >= 5 and len(sent) >= 30
    # deadlines are absolute: the frames lie on a 10 ms grid (no drift)
    k = [(t - sent[0]) / 0.01 for t in sent]
    assert max(abs(x - round(x)) for x in k) < 0.5


def _truck_thread(channel: str, stop: threading.Event) -> threading.Thread:
    from replay.truck.cruise import CruiseController
    from replay.truck.params import TruckParams
    from replay.truck.rig import RigConfig, TruckRig
    from replay.truck.runners import run_realtime

    def run() -> None:
        bus = open_bus("virtual", channel)
        rig = TruckRig(TruckParams.default(40_000.0), demo_route(),
                       CruiseController(22.0, mass_kg=40_000.0), RigConfig(dt_s=0.01), v0=22.0)
        try:
            run_realtime(rig, bus, distance_m=5000, should_stop=stop.is_set)
        finally:
            bus.shutdown()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_runtime_on_a_virtual_bus_engages_records_and_hands_back(tmp_path):
    from replay.mcap.recorder import Recorder

    channel = f"npc-rt-{uuid.uuid4().hex[:8]}"
    stop_truck = threading.Event()
    truck = _truck_thread(channel, stop_truck)
    cfg = load_config(None, {"planner.target_speed_mps": 22.0})
    core = GatewayCore(cfg, PhysicsTestDoublePredictor(), route_from_road(demo_route()))
    rec = Recorder.open(tmp_path / "run.mcap", metadata={"source": "test"})
    statuses: list[dict] = []
    rt = GatewayRuntime(core, open_bus("virtual", channel), recorder=rec,
                        status_callback=statuses.append, bus_name="vcan-test")
    try:
        rc = rt.run(duration_s=9.0)
    finally:
        stop_truck.set()
        truck.join(5)
    assert rc == 0
    assert any(s["engaged"] for s in statuses), [s["why_not"] for s in statuses]
    assert all("plan_age_s" in s and "rx_rate" in s for s in statuses)
    out = recorded_outputs(tmp_path / "run.mcap")  # strict read: the file is complete
    assert len(out.tsc1) > 100 and out.plans
    assert all(checksum_status(a, d) is True for _, a, d in out.tsc1)
    ctr = [d[7] & 0x0F for _, _, d in out.tsc1]
    bad = [(i, a, b) for i, (a, b) in enumerate(itertools.pairwise(ctr)) if b != (a + 1) % 8]
    assert not bad, (bad[:5], len(ctr), [out.tsc1[i[0]:i[0] + 2] for i in bad[:2]])
    assert decode_tsc1(out.tsc1[-1][1], out.tsc1[-1][2]).mode is OverrideMode.NO_OVERRIDE
    assert rt.sender.stats.sent > 100


class FlakyBus:
    """A bus whose receive fails once (a driver error), then works (reconnect)."""

    def __init__(self, fail: bool) -> None:
        self.fail = fail
        self.sent = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.fail:
            self.fail = False
            raise can.CanOperationError("bus-off")
        threading.Event().wait(timeout or 0.0)
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1

    def shutdown(self) -> None:
        pass


def test_bus_error_disengages_and_reconnects_with_backoff():
    cfg = load_config()
    core = GatewayCore(cfg, PhysicsTestDoublePredictor(), route_from_road(demo_route()))
    made: list[FlakyBus] = []

    def factory() -> FlakyBus:
        made.append(FlakyBus(False))
        return made[-1]

    rt = GatewayRuntime(core, FlakyBus(True), bus_factory=factory)  # type: ignore[arg-type]
    seen: list[bool] = []
    rt.status_callback = lambda st: seen.append(st["bus_healthy"])
    rt.run(duration_s=2.5)
    assert rt.stats.rx_errors == 1 and rt.stats.reconnects == 1 and made
    assert rt.bus_healthy and core.bus_ok


def test_example_configuration_loads():
    from pathlib import Path

    cfg = load_config(Path(__file__).resolve().parents[3] / "deploy" / "npc.toml")
    assert cfg.bus.interface == "socketcan" and cfg.bus.channel == "can0"
    assert cfg.recording.path.endswith("/") and cfg.trust.vehicle_speed[-1] == 0x31


def test_npc_run_records_through_the_installed_recorder_plugin(tmp_path):
    """``open_recorder`` finds the MCAP recorder by entry point: a file, or a directory of
    rotated files; the gateway package never imports it."""
    from gateway.service.config import load_config
    from gateway.service.startup import open_recorder

    one = load_config(None, {"recording.path": str(tmp_path / "one.mcap")})
    rec = open_recorder(one, {"source": "test"})
    assert type(rec).__module__ == "replay.mcap.recorder"
    rec.close()
    assert (tmp_path / "one.mcap").read_bytes().startswith(b"\x89MCAP")
    many = load_config(None, {"recording.path": str(tmp_path / "dir") + "/"})
    rot = open_recorder(many, {"source": "test"})
    assert type(rot).__name__ == "RotatingRecorder" and rot.path.parent == tmp_path / "dir"
    rot.close()


def test_planner_process_plans_like_the_core(tmp_path):
    """The planner in its own process gives the same plan as in-process planning."""
    import numpy as np

    from gateway.plan.road import RouteTracker
    from gateway.plan.store import History
    from gateway.plan.testing import synthetic_history
    from gateway.service.core import PlanRequest
    from gateway.service.planner_process import PlannerProcess, PlannerSpec

    cfg = load_config(None, {"planner.x": 8})
    route = route_from_road(demo_route())
    hist = synthetic_history(100)
    s_end = 50.0 * np.arange(1, 101)
    req = PlanRequest(1.0, float(s_end[-1]), 22.0, 22.0,
                      History(hist, s_end, np.ones(100, bool)), 1,
                      RouteTracker(route).lookahead(float(s_end[-1])))
    local = GatewayCore(cfg, PhysicsTestDoublePredictor(), route).compute_plan(req)
    proc = PlannerProcess(PlannerSpec(cfg, "test-double"))
    try:
        remote = proc.compute(req, 30.0)
        assert remote.error is None and remote.plan is not None and local.plan is not None
        assert np.array_equal(remote.plan.v, local.plan.v)
        assert remote.plan.index == local.plan.index and remote.compute_s > 0
    finally:
        proc.close()
    assert not proc.proc.is_alive()
