"""HIL-style tests: ``npc sim --realtime`` and ``npc run`` as separate processes over
``udp_multicast`` (a unique group and port per run), with faults injected from this
process on the same bus.

One drive (module fixture, about 40 s) goes through the faults in turn, then every
outcome is checked from the gateway's own recording:
brake event -> released within 100 ms, foreign TSC1 sender taking the engine ->
released within 100 ms, truck process killed -> released within 100 ms of the inputs
going stale (EEC1 timeout 100 ms) while the gateway keeps running, re-engaged when a
new truck process brings traffic back; SIGTERM -> mode-00 frame sent, recording
complete, exit 0. A corrupt model file at start -> passive with a clear message.

Without a shipped model the gateway runs with ``planner.predictor = "test-double"``
(the physics test double): these tests are about the gateway, not the model.
"""

from __future__ import annotations

import itertools
import os
import signal
import socket
import time
from pathlib import Path

import can
import pytest

from gateway.j1939 import pgns
from gateway.j1939.ids import build_id, pgn_of
from gateway.j1939.tsc1 import checksum_status, decode_tsc1, encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from replay.eval.closed_loop import write_route_csv_rows
from replay.truck.scenarios import demo_route
from tests.hil_procs import Proc, bus_args, npc, open_udp, predictor_args, recording_gateway, truck

# wall-clock timed processes: make test runs these after the rest, one at a time
pytestmark = [pytest.mark.timeout(240), pytest.mark.hil]

CAB, FOREIGN = 0x31, 0x2A
EEC1_ID = build_id(3, pgns.EEC1, 0x00)


def _every(bus: can.BusABC, seconds: float, period: float, make) -> None:
    end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < end:
        arb, data = make(k)
        bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True))
        k += 1
        time.sleep(period)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    d = tmp_path_factory.mktemp("hil")
    bus = bus_args()
    gw, rec = recording_gateway(d, bus)
    inject = open_udp(bus)
    marks: dict[str, float] = {}
    trucks = []
    try:
        gw.wait_for("npc run: ACTIVE", 60)
        trucks.append(truck(bus))
        t = gw.wait_for("runtime: ENGAGED", 60)
        # 1. brake: the cab controller reports the brake pedal for 1 s
        brake = bytearray(b"\xff" * 8)
        brake[0], brake[3] = 0xF3, 0x1F
        marks["brake"] = time.monotonic()
        _every(inject, 1.0, 0.1, lambda k: (build_id(6, pgns.CCVS1, CAB), bytes(brake)))
        t = gw.wait_for("runtime: ENGAGED", 30, after=time.monotonic() + 0.5)
        # 2. a foreign device takes the engine (speed control, priority 0) for 1 s. On a
        # starved CPU the gateway may already have let go (stale inputs) when it appears;
        # then once more, up to three times, until it let go for the foreign controller
        for _ in range(3):
            marks["foreign"] = time.monotonic()
            _every(inject, 1.0, 0.01, lambda k: encode_tsc1(
                Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=1150.0, priority=0), k % 8,
                FOREIGN))
            t = gw.wait_for("runtime: ENGAGED", 30, after=time.monotonic() + 0.5)
            if any(ts >= marks["foreign"] and "foreign_controller" in line
                   for ts, line in list(gw.lines)):
                break
        # 3. the truck process dies mid-drive; the gateway must keep running
        trucks[0].p.kill()
        marks["kill"] = time.monotonic()
        gw.wait_for("not engaged (", 10, after=marks["kill"] + 0.5)
        time.sleep(2.0)
        marks["gateway_alive_after_kill"] = float(gw.p.poll() is None)
        trucks.append(truck(bus))
        marks["restart"] = time.monotonic()
        t = gw.wait_for("runtime: ENGAGED", 40, after=marks["restart"])
        marks["reengaged_after_restart_s"] = t - marks["restart"]
        time.sleep(1.0)
        # 4. SIGTERM mid-drive
        gw.p.send_signal(signal.SIGTERM)
        marks["exit_code"] = gw.p.wait(30)
    finally:
        inject.shutdown()
        for p in trucks:
            p.stop()
        gw.stop()
    return {"rec": rec, "marks": marks, "log": gw.text()}


def _analyse(rec: Path) -> dict:
    from replay.eval.closed_loop import recorded_outputs
    from replay.mcap.reader import McapRecording

    out = recorded_outputs(rec)  # strict: raises if the file is not complete
    rx: list[tuple[float, int, bytes]] = []
    with McapRecording(rec) as r:
        for f in r.frames():
            if f.is_rx:
                rx.append((f.log_time / 1e9, f.arbitration_id, f.data))
    tx = [(ns / 1e9, a, d) for ns, a, d in out.tsc1]
    return {"out": out, "rx": rx, "tx": tx}


@pytest.fixture(scope="module")
def rec(drive):
    return _analyse(drive["rec"])


def _first_release_after(tx, t0: float) -> float:
    for t, a, d in tx:
        if t >= t0 and decode_tsc1(a, d).mode is OverrideMode.NO_OVERRIDE:
            return t
    raise AssertionError(f"no mode-00 frame after {t0}")


def _engaged_before(tx, t0: float) -> bool:
    return any(t0 - 0.5 < t < t0 and decode_tsc1(a, d).mode is not OverrideMode.NO_OVERRIDE
               for t, a, d in tx)


def test_every_tsc1_frame_valid_and_counters_consecutive(rec):
    tx = rec["tx"]
    assert len(tx) > 200
    assert all(checksum_status(a, d) is True for _, a, d in tx)
    ctr = [d[7] & 0x0F for _, _, d in tx]
    assert all(b == (a + 1) % 8 for a, b in itertools.pairwise(ctr))


def test_brake_event_releases_within_100ms(rec):
    first = next(t for t, a, d in rec["rx"] if pgn_of(a) == pgns.CCVS1 and (a & 0xFF) == CAB
                 and (d[3] >> 4) & 3 == 1)
    assert _engaged_before(rec["tx"], first)
    dt = _first_release_after(rec["tx"], first) - first
    print(f"HIL brake -> mode 00 in {dt * 1e3:.1f} ms")
    assert dt <= 0.100


def test_foreign_tsc1_sender_taking_the_engine_releases_within_100ms(rec):
    # the first time the engine reports the foreign controller while the gateway is
    # engaged (the drive repeats the takeover if the gateway had let go for another reason)
    first = next(t for t, a, d in rec["rx"] if a == EEC1_ID and len(d) >= 6 and d[5] == FOREIGN
                 and _engaged_before(rec["tx"], t))
    dt = _first_release_after(rec["tx"], first) - first
    print(f"HIL foreign controller in EEC1 -> mode 00 in {dt * 1e3:.1f} ms")
    assert dt <= 0.100
    reasons = [e["reason"] for e in rec["out"].events]
    assert "foreign_controller" in reasons and "brake" in reasons


def test_truck_killed_releases_within_100ms_of_stale_and_reengages(rec, drive):
    rx_eec1 = [t for t, a, _ in rec["rx"] if a == EEC1_ID]
    gaps = [(b - a, a) for a, b in itertools.pairwise(rx_eec1)]
    gap, last = max(gaps)
    assert gap > 1.5, "the kill must show as a gap in the engine's traffic"
    released = _first_release_after(rec["tx"], last)
    # EEC1 times out 100 ms after its last frame; then at most 100 ms to the release
    print(f"HIL truck killed: last EEC1 -> mode 00 in {(released - last) * 1e3:.1f} ms "
          f"(EEC1 timeout 100 ms); re-engaged {drive['marks']['reengaged_after_restart_s']:.1f}"
          " s after the new truck process started")
    assert released - last <= 0.100 + 0.100, released - last
    assert drive["marks"]["gateway_alive_after_kill"] == 1.0
    after = [t for t, a, d in rec["tx"] if t > last + gap and decode_tsc1(a, d).mode
             is OverrideMode.TORQUE_CONTROL]
    assert len(after) > 50, "re-engaged when traffic returned"
    assert any(e["reason"] in ("eec1_stale", "ccvs1_stale") for e in rec["out"].events)


def test_sigterm_hands_control_back_and_completes_the_recording(rec, drive):
    assert drive["marks"]["exit_code"] == 0, drive["log"][-2000:]
    last_t, a, d = rec["tx"][-1]
    assert decode_tsc1(a, d).mode is OverrideMode.NO_OVERRIDE
    assert rec["rx"][-1][0] - last_t < 1.0  # the drive was still going on
    assert "gateway stopped" in drive["log"]


def test_sender_period_while_planning(rec):
    import numpy as np

    t = np.array([x[0] for x in rec["tx"]])
    p = np.diff(t)
    p = p[p < 0.05]  # within engaged stretches
    err = np.abs(p - 0.01)
    print(f"HIL TSC1 period mean {p.mean() * 1e3:.3f} ms, p99 error "
          f"{np.percentile(err, 99) * 1e3:.3f} ms, max {err.max() * 1e3:.3f} ms")
    assert abs(np.median(p) - 0.01) < 0.0001  # absolute deadlines: no drift
    # generous (the p99 is a measurement: `npc bench tsc1`, `npc demo --realtime`): on a
    # saturated shared VM about 1 % of slots are hit by multi-ms stalls of every thread
    assert np.mean(err < 0.001) > 0.9
    # while engaged (the frame before is not a release) the next frame always follows
    # within the engine's 90 ms TSC1 timeout: the sender never stalled the engine's control
    engaged_gaps = [b[0] - a[0] for a, b in itertools.pairwise(rec["tx"])
                    if decode_tsc1(a[1], a[2]).mode is not OverrideMode.NO_OVERRIDE]
    assert max(engaged_gaps) < 0.09


def test_corrupt_model_at_start_runs_passive(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "step.onnx").write_bytes(b"\x00garbage, not an ONNX model")
    route = tmp_path / "route.csv"
    route.write_text(write_route_csv_rows(demo_route()))
    rec_path = tmp_path / "passive.mcap"
    bus = bus_args()
    gw = Proc(npc("run", "--model", str(model), "--route", str(route), "--record",
                  str(rec_path), *bus))
    try:
        gw.wait_for("npc run: PASSIVE", 60)
        assert "model unusable" in gw.text() and "step.onnx" in gw.text()
        gw.p.send_signal(signal.SIGTERM)
        assert gw.p.wait(30) == 0
    finally:
        gw.stop()
    assert _analyse(rec_path)["tx"] == []  # a passive gateway never sends TSC1


def test_vcan_socketcan_hil():
    if not hasattr(socket, "AF_CAN"):
        pytest.skip("no AF_CAN in this kernel/Python: the socketcan HIL needs vcan")
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 interface (create it: ip link add dev vcan0 type vcan; "
                    "ip link set up vcan0)")
    route = Path(os.environ.get("TMPDIR", "/tmp")) / "npc-vcan-route.csv"
    route.write_text(write_route_csv_rows(demo_route()))
    bus = ["-i", "socketcan", "-c", "vcan0"]
    gw = Proc(npc("-v", "run", "--route", str(route), "--target-speed", "22.0",
                  *predictor_args(), *bus))
    tr = None
    try:
        gw.wait_for("npc run: ACTIVE", 60)
        tr = truck(bus)
        gw.wait_for("runtime: ENGAGED", 60)
        gw.p.send_signal(signal.SIGTERM)
        assert gw.p.wait(30) == 0
    finally:
        if tr is not None:
            tr.stop()
        gw.stop()
