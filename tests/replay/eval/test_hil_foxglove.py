"""The live view end to end: ``npc run --foxglove 0`` and ``npc sim --realtime --foxglove 0``
as separate processes over ``udp_multicast`` (the HIL helpers), each serving on an
ephemeral port of 127.0.0.1 (the URL read from its start lines); a real WebSocket client
receives the gateway's plan and status and the truck's decoded J1939 channels."""

from __future__ import annotations

import re
import signal
import threading

import pytest

pytest.importorskip("foxglove", reason="the [live] extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="the [live] extra (websockets) is not installed")

from gateway.service.core import TOPIC_PLAN, TOPIC_STATUS
from gateway.service.live_view import receive
from replay.eval.closed_loop import write_route_csv_rows
from replay.truck.scenarios import demo_route
from tests.hil_procs import Proc, bus_args, npc, predictor_args, truck

# wall-clock timed processes: make test runs these after the rest, one at a time
pytestmark = [pytest.mark.timeout(240), pytest.mark.hil]

URL = re.compile(r"ws://127\.0\.0\.1:(\d+)")


def _url(proc: Proc, marker: str) -> str:
    proc.wait_for(marker, 60)
    for _, line in proc.lines:
        if marker in line and (m := URL.search(line)):
            assert int(m.group(1)) > 0  # the ephemeral port the server bound, not 0
            return m.group(0)
    raise AssertionError(f"no ws://127.0.0.1 URL in {marker!r} lines:\n{proc.text()}")


def test_live_views_of_npc_run_and_npc_sim(tmp_path):
    route = tmp_path / "route.csv"
    route.write_text(write_route_csv_rows(demo_route()))
    bus = bus_args()
    gw = Proc(npc("run", "--route", str(route), "--target-speed", "22.0",
                  *predictor_args(), *bus, "--foxglove", "0"))
    tr = None
    got: dict[str, dict] = {}
    try:
        gw.wait_for("npc run: ACTIVE", 60)
        gw_url = _url(gw, "foxglove")
        tr = truck(bus, "--foxglove", "0")
        sim_url = _url(tr, "Foxglove live view on")

        def client(name: str, url: str, topics: set[str]) -> None:
            got[name] = receive(url, topics, timeout_s=120.0)

        # the gateway's view first: by its first plan the truck has sent every frame
        # kind, so the truck's view has all its channels when the second client connects
        # (a client connecting while that server was still creating its channels once
        # missed EEC1's for good; suspected: the server's advertise race, not verified)
        for name, url, topics in (("gw", gw_url, {TOPIC_PLAN, TOPIC_STATUS}),
                                  ("sim", sim_url, {"/j1939/EEC1", "/j1939/CCVS1"})):
            th = threading.Thread(target=client, args=(name, url, topics))
            th.start()
            th.join(150.0)
        gw.p.send_signal(signal.SIGTERM)
        assert gw.p.wait(30) == 0, gw.text()[-2000:]
    finally:
        if tr is not None:
            tr.stop()
        gw.stop()
    plan, status = got["gw"].get(TOPIC_PLAN), got["gw"].get(TOPIC_STATUS)
    said = "\n".join(line for _, line in gw.lines if "foxglove" in line.lower()
                     or "plan" in line.lower())
    assert plan and status, (sorted(got["gw"]), said[-3000:], gw.text()[-1500:])
    assert len(plan[0]["s"]) == len(plan[0]["v"]) > 1  # the plan: speed over distance
    assert {"t", "state"} <= set(status[0])
    eec1 = got["sim"].get("/j1939/EEC1")
    assert eec1 and "ActualEnginePercentTorque" in eec1[0], sorted(got["sim"])
    assert got["sim"].get("/j1939/CCVS1")
    # the gateway serves the decoded J1939 channels too (the recording's channels)
    assert any(t.startswith("/j1939/") for t in got["gw"])
