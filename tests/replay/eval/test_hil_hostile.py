"""HIL (issue 20): an address contest and a flood over udp_multicast between processes.

``npc run`` (the live threaded runtime) and ``npc sim --realtime`` run as separate
processes (the helpers of ``test_hil``); this process is the hostile peer on the same
bus. Once the gateway is engaged:

1. the peer claims the gateway's address 0x27 with a higher-priority NAME: no TSC1 from
   0x27 after the claim, none from the new address within 250 ms of the gateway's own
   claim for it (J1939-81), and the gateway re-engages and stays engaged while the engine
   reports the new address as its controller (no ``foreign_controller`` cycling);
2. the peer floods one high-priority identifier (about 2,500 frames/s for 2 s): the
   gateway disengages with ``bus_flood`` and re-engages after the flood.

Everything is checked from the gateway's own recording; bounded time, 127.0.0.1 only.
"""

from __future__ import annotations

import json
import signal
import time

import can
import pytest

from gateway.j1939 import pgns
from gateway.j1939.address_claim import Name, address_claimed_frame
from gateway.j1939.ids import build_id, pgn_of
from gateway.j1939.tsc1 import decode_tsc1
from gateway.j1939.tsc1_types import OverrideMode
from gateway.service.core import TOPIC_ADDRESS
from replay.eval.closed_loop import recorded_outputs
from replay.mcap.reader import McapRecording
from tests.hil_procs import bus_args as _bus_args
from tests.hil_procs import open_udp as _open
from tests.hil_procs import recording_gateway, truck

# wall-clock timed processes: make test runs these after the rest, one at a time
pytestmark = [pytest.mark.timeout(240), pytest.mark.hil]

OWN = 0x27
PEER = Name(identity_number=7, manufacturer_code=0x100, function=0x1C, industry_group=1)
FLOOD_ID = build_id(0, 0xEF00, 0x66)  # proprietary A, priority 0, from 0x66
FLOOD_S, FLOOD_PER_10MS = 2.0, 25


def _flood(bus: can.BusABC) -> None:
    end = time.monotonic() + FLOOD_S
    nxt = time.monotonic()
    while time.monotonic() < end:
        for _ in range(FLOOD_PER_10MS):
            bus.send(can.Message(arbitration_id=FLOOD_ID, data=b"\x00" * 8,
                                 is_extended_id=True))
        nxt += 0.01
        time.sleep(max(0.0, nxt - time.monotonic()))


@pytest.fixture(scope="module")
def contest(tmp_path_factory):
    d = tmp_path_factory.mktemp("hil-hostile")
    bus = _bus_args()
    gw, rec = recording_gateway(d, bus)
    inject = _open(bus)
    tr = None
    marks: dict[str, float] = {}
    try:
        gw.wait_for("npc run: ACTIVE", 60)
        tr = truck(bus)
        gw.wait_for("runtime: ENGAGED", 60)
        time.sleep(1.0)
        aid, name = address_claimed_frame(PEER, OWN)
        for _ in range(2):  # udp_multicast may drop one
            inject.send(can.Message(arbitration_id=aid, data=name, is_extended_id=True))
            time.sleep(0.005)
        marks["claim"] = time.monotonic()
        gw.wait_for("runtime: ENGAGED", 30, after=marks["claim"] + 0.26)
        time.sleep(4.0)  # engaged from the new address, for seconds
        marks["flood"] = time.monotonic()
        _flood(inject)
        gw.wait_for("runtime: ENGAGED", 40, after=time.monotonic())
        time.sleep(0.5)
        gw.p.send_signal(signal.SIGTERM)
        marks["exit_code"] = gw.p.wait(30)
    finally:
        inject.shutdown()
        if tr is not None:
            tr.stop()
        gw.stop()
    out = recorded_outputs(rec)
    rx, tx, changes = [], [], []
    with McapRecording(rec) as r:
        for f in r.frames():
            (rx if f.is_rx else tx).append((f.log_time / 1e9, f.arbitration_id, f.data))
        for ch, log_time, data in r.raw_messages():
            if ch.topic == TOPIC_ADDRESS:
                changes.append((log_time / 1e9, json.loads(data)))
    return {"out": out, "rx": rx, "tx": tx, "changes": changes, "log": gw.text(),
            "marks": marks}


def _tsc1(frames):
    return [(t, a, d) for t, a, d in frames if (a >> 8) & 0x3FF00 == pgns.TSC1]


def test_no_tsc1_from_the_lost_address_nor_within_250ms_and_stays_engaged(contest):
    assert contest["marks"]["exit_code"] == 0, contest["log"][-2000:]
    claim_t = min(t for t, a, d in contest["rx"]
                  if pgn_of(a) == pgns.ADDRESS_CLAIMED and a & 0xFF == OWN
                  and bytes(d) == PEER.to_bytes())
    tx = contest["tx"]
    tsc1 = _tsc1(tx)
    assert any(t < claim_t and a & 0xFF == OWN for t, a, _ in tsc1), "engaged before"
    after = [(t, a, d) for t, a, d in tsc1 if t > claim_t]
    assert after and all(a & 0xFF != OWN for _, a, _ in after), "TSC1 from the lost address"
    new = after[0][1] & 0xFF
    # the gateway claims its new address when it loses the old one (/gateway/address)
    ((own_claim, change),) = contest["changes"]
    assert change["from"] == OWN and change["to"] == new and "lost the claim" in change["reason"]
    assert claim_t <= own_claim < claim_t + 0.1
    first = min(t for t, a, _ in after if a & 0xFF == new)
    print(f"HIL address contest: lost 0x{OWN:02X} -> 0x{new:02X}; first TSC1 from it "
          f"{(first - own_claim) * 1e3:.1f} ms after its claim")
    assert first >= own_claim + 0.250 - 1e-6
    engaged = [t for t, a, d in after
               if decode_tsc1(a, d).mode is not OverrideMode.NO_OVERRIDE]
    assert len(engaged) > 300, "re-engaged from the new address and stayed engaged"
    events = contest["out"].events
    cycling = [e for e in events if e["reason"] == "foreign_controller"]
    assert cycling == [], cycling


def test_flood_disengages_with_bus_flood_and_reengages(contest):
    events = contest["out"].events
    reasons = [e["reason"] for e in events]
    assert "bus_flood" in reasons, reasons
    flood_rx = [t for t, a, _ in contest["rx"] if a == FLOOD_ID]
    assert len(flood_rx) > 1000
    tsc1 = _tsc1(contest["tx"])
    release = min(t for t, a, d in tsc1 if t >= flood_rx[0]
                  and decode_tsc1(a, d).mode is OverrideMode.NO_OVERRIDE)
    print(f"HIL flood: first flood frame -> mode 00 in {(release - flood_rx[0]) * 1e3:.0f} ms")
    assert release - flood_rx[0] < 1.5  # two 0.5 s bus-health windows and a slot
    again = [t for t, a, d in tsc1 if t > flood_rx[-1]
             and decode_tsc1(a, d).mode is not OverrideMode.NO_OVERRIDE]
    assert again, "re-engaged after the flood"
    assert not any(flood_rx[0] + 1.5 < t < flood_rx[-1] for t in again), "engaged in a flood"
