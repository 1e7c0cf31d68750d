"""Gateway safety under a hostile or unusual bus (issue 20), in the closed loop against
the virtual truck: an address contest, a flood, short frames, and the brake-system
signals (ABS, retarder, EBC1 brake, red stop lamp, gear shift)."""

from __future__ import annotations

import can
import pytest

from gateway.j1939 import pgns
from gateway.j1939.address_claim import Name, address_claimed_frame
from gateway.j1939.ids import build_id
from gateway.j1939.tsc1 import decode_tsc1, encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.service.core import TOPIC_ADDRESS, GatewayCore
from gateway.service.runtime import GatewayRuntime
from replay.eval.closed_loop import run_closed_loop
from replay.truck.ecus.nodes import Frame
from tests.gateway.service.test_core import make_core, make_rig

OWN = 0x27
# a peer with a lower (= higher priority) NAME than the gateway's, not self-configurable
PEER = Name(identity_number=7, manufacturer_code=0x100, function=0x1C, industry_group=1)


class Slots:
    def __init__(self) -> None:
        self.slots: list[tuple[float, tuple[int, bytes] | None]] = []

    def __call__(self, t, frame) -> None:
        self.slots.append((t, frame))

    def frames(self, after: float = -1.0):
        return [(t, f) for t, f in self.slots if f is not None and t >= after]

    def engaged_after(self, t0: float) -> int:
        return sum(1 for t, f in self.frames(t0)
                   if decode_tsc1(*f).mode is not OverrideMode.NO_OVERRIDE)


def _outputs(core: GatewayCore):
    return core.drain_outputs()


def test_address_lost_in_the_closed_loop(params, road):
    """Items 1+2: the peer takes 0x27; no TSC1 from 0x27 afterwards, none from the new
    address within 250 ms of its claim, and the gateway re-engages and stays engaged
    (on main it released with foreign_controller every ~2 s)."""
    core = make_core(road)
    slots = Slots()
    t_claim = 20.0
    aid, name = address_claimed_frame(PEER, OWN)

    def contest(t, frames):
        if abs(t - t_claim) < 1e-9:
            return [*frames, Frame(t, aid, name)]
        return frames

    run_closed_loop(make_rig(params, road), core, distance_m=900, observer=slots,
                    frame_filter=contest)
    before = slots.frames()
    assert any(t < t_claim and f[0] & 0xFF == OWN for t, f in before)
    after = slots.frames(t_claim)
    assert after, "no TSC1 after the contest"
    assert all(f[0] & 0xFF != OWN for _, f in after), "TSC1 from the lost address"
    new = core.claimer.address
    assert new is not None and new != OWN and new >= 0x80
    assert min(t for t, _ in after) >= t_claim + 0.25 - 1e-9  # J1939-81 wait
    assert slots.engaged_after(t_claim + 5.0) > 1000  # re-engaged, and stays engaged
    # no foreign_controller cycling, no second loss of the address, and no hand-back to
    # the truck's retarder either (the controller's overspeed guard keeps the plan's
    # ceiling of target + 1.3 m/s off its downhill control at + 1.39)
    late = [e for e in core.supervisor.events if e.t > t_claim + 3.0
            and e.reason.value not in ("conditions_clear", "released", "controller_release")]
    assert late == [], late
    rec = core.last_address_change
    assert rec is not None and rec["from"] == OWN and rec["to"] == new
    assert "lost the claim for 0x27" in rec["reason"] and f"{PEER.to_int():016X}" in rec["reason"]
    assert core.status(30.0)["address_changes"] == 1


def test_sender_withholds_a_frame_built_before_the_address_was_lost(road):
    """Item 2, the live path: the frame for slot k+1 is built right after slot k; if the
    address is lost in between, the last check at the deadline withholds it."""
    core = make_core(road)
    bus = can.Bus(interface="virtual", channel="npc-hostile-withhold", receive_own_messages=False)
    spy = can.Bus(interface="virtual", channel="npc-hostile-withhold")
    try:
        rt = GatewayRuntime(core, bus, sender_rt_priority=None, helper_rt_priority=None)
        core.start(100.0)
        frame = encode_tsc1(Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=30.0), 0, OWN)
        assert rt._send_tsc1(frame, 100.1) is None  # within the 250 ms claim wait
        assert rt._send_tsc1(frame, 100.3) is True
        assert spy.recv(0.5) is not None
        aid, name = address_claimed_frame(PEER, OWN)
        core.on_frame(100.31, aid, name)
        assert core.claimer.address != OWN
        assert rt._send_tsc1(frame, 100.32) is None  # built from 0x27: withheld
        moved = encode_tsc1(Tsc1Command.release(), 1, core.claimer.address)
        assert rt._send_tsc1(moved, 100.33) is None  # new address, wait not over
        assert rt._send_tsc1(moved, 100.57) is True
        got = spy.recv(0.5)
        assert got is not None and got.arbitration_id & 0xFF == core.claimer.address
        assert spy.recv(0.05) is None
        outs = [o for o in core.drain_outputs() if o.topic == TOPIC_ADDRESS]
        assert len(outs) == 1 and outs[0].obj["from"] == OWN
    finally:
        bus.shutdown()
        spy.shutdown()


FLOOD_ID = 0x00000000  # the dos capture's identifier: TSC1 from SA 0 at priority 0


@pytest.mark.parametrize("starve", [False, True], ids=["flood", "flood+starved inputs"])
def test_flood_disengages_bus_flood_and_reengages_after_normal(params, road, starve):
    """Item 4: ~2,500 frames/s of one high-priority ID for 4 s. Disengaged with reason
    bus_flood (or, when the flood also starves our inputs, by the staleness checks
    first), silent during the flood, re-engaged only reengage_after_s after the bus
    was normal again."""
    core = make_core(road)
    slots = Slots()
    t0, t1 = 20.0, 24.0

    def flood(t, frames):
        if t0 <= t < t1:
            extra = [Frame(t + i * 4e-4, FLOOD_ID, bytes(8)) for i in range(25)]
            return extra if starve else [*frames, *extra]
        return frames

    run_closed_loop(make_rig(params, road), core, distance_m=900, observer=slots,
                    frame_filter=flood)
    assert slots.engaged_after(t0 - 1.0) > 0
    rel = [e for e in core.supervisor.events if e.t >= t0 and e.to_state.value == "releasing"]
    assert rel and rel[0].t - t0 <= core.bus_health.config.window_s + 0.02
    expect = {"eec1_stale", "ccvs1_stale", "bus_flood"} if starve else {"bus_flood"}
    assert rel[0].reason.value in expect, rel[0]
    assert core.bus_health.counts.floods >= 1
    assert not [f for t, f in slots.frames(rel[0].t + 0.05) if t < t1
                and decode_tsc1(*f).mode is not OverrideMode.NO_OVERRIDE]
    first = min(t for t, f in slots.frames(t1)
                if decode_tsc1(*f).mode is not OverrideMode.NO_OVERRIDE)
    assert first >= t1 + core.config.limits.reengage_after_s
    if not starve:  # starved, the plan has to catch up first (plan age, history gap)
        assert first <= t1 + 2 * core.bus_health.config.window_s + \
            core.config.limits.reengage_after_s + 0.05
    assert not core.bus_health.flooded


def test_short_frames_never_refresh_inputs_or_act_as_requests(params, road):
    """Item 3: real EEC1 cut at t0, replaced by 5-byte EEC1 frames (speed and torque
    present, the rest missing) and 3-byte identifier-0 frames: the short frames are
    rejected and counted per PGN, EEC1 goes stale and the gateway releases (on main the
    short frames kept EEC1 fresh and the gateway kept driving on them)."""
    core = make_core(road)
    slots = Slots()
    t0 = 20.0
    eec1 = build_id(3, pgns.EEC1, 0x00)

    def short(t, frames):
        if t0 <= t < t0 + 2.0:
            kept = [f for f in frames if f.arbitration_id != eec1]
            return [*kept, Frame(t, eec1, bytes((0xF1, 0xA5, 0xA5, 0x40, 0x24))),
                    Frame(t + 1e-4, FLOOD_ID, bytes(3))]
        return frames

    run_closed_loop(make_rig(params, road), core, distance_m=800, observer=slots,
                    frame_filter=short)
    c = core.decoder.counts
    assert c.short_by_pgn[pgns.EEC1] >= 190 and c.short_by_pgn[pgns.TSC1] >= 190
    assert core.status(40.0)["decoder_short_by_pgn"]["61444"] == c.short_by_pgn[pgns.EEC1]
    rel = [e for e in core.supervisor.events if e.t >= t0 and e.to_state.value == "releasing"]
    assert rel and rel[0].reason.value == "eec1_stale" and rel[0].t - t0 <= 0.1 + 0.03
    assert slots.engaged_after(t0 + 5.0) > 100  # back once real EEC1 returns


def test_virtual_truck_broadcasts_the_brake_and_world_messages(params, road):
    """Item 5: the rig sends EBC1, ETC1, ERC1, DM1, AMB, CVW, EEC3, ET1, IC1, VEP1 and the
    gateway decodes them into VehicleState with plausible values, engaged throughout."""
    core = make_core(road)
    slots = Slots()
    run_closed_loop(make_rig(params, road), core, distance_m=500, observer=slots)
    s = core.state
    assert s.gross_combination_weight_kg.value == pytest.approx(40_000.0, abs=10.0)
    assert s.ambient_temp_c.value == pytest.approx(20.0, abs=0.1)
    assert s.barometric_pressure_kpa.value == pytest.approx(101.5, abs=0.5)
    assert s.red_stop_lamp.value == 0 and s.amber_warning_lamp.value == 0
    assert s.abs_active.value == 0 and s.ebs_brake_switch.value == 0
    assert s.retarder_torque_pct.value == 0 and s.shift_in_process.value in (0, 1)
    assert 0 < s.nominal_friction_pct.value < 30 and s.coolant_temp_c.value == 88
    assert s.battery_voltage_v.value == pytest.approx(27.6) and s.intake_manifold_kpa.value > 90
    assert s.output_shaft_rpm.value > 0 and s.input_shaft_rpm.value > 500
    assert slots.engaged_after(5.0) > 1000


def _replay_log(name: str) -> tuple[GatewayCore, list[float], list[float]]:
    """``name`` from ../shared/data/j1939-logs through the core's receive path: the core,
    the bus times at which the supervisor saw a foreign TSC1 (checked at every TSC1
    frame) and those of the TSC1 override requests from SA 0x0B (read from the log)."""
    from gateway.service.config import load_config
    from gateway.service.logs import read_log
    from tests.conftest import shared_path

    path = shared_path("j1939-logs", name)
    core = GatewayCore(load_config(None, {}))
    t0: float | None = None
    seen: list[float] = []
    injected: list[float] = []
    for m in read_log(path):
        t0 = m.timestamp if t0 is None else t0
        t = m.timestamp - t0
        core.on_frame(t, m.arbitration_id, bytes(m.data), m.is_extended_id)
        if m.is_extended_id and (m.arbitration_id >> 16) & 0x3FF == 0:
            if m.arbitration_id & 0xFF == 0x0B and m.data[0] & 0x3:
                injected.append(core.state.t)
            if core.supervisor.foreign_tsc1(core.state.t, core.state) is not None:
                seen.append(core.state.t)
    return core, seen, injected


def test_foreign_tsc1_in_the_real_injection_log():
    """tsc1.log (a real truck, TSC1 injected from SA 0x0B in speed control): every
    injected frame is a foreign override request, seen at the first of them; the
    transmission's own TSC1 (0x03, speed/torque limit during shifts) is not."""
    core, seen, injected = _replay_log("tsc1.log")
    assert core.counts.tsc1_foreign == len(injected) == 923
    assert set(core.state.tsc1_override_t) <= {0x03, 0x0B}
    assert seen[0] == injected[0]  # from the first injected frame
    assert set(injected) <= set(seen)  # and at every one after it
    detail = [d for r, d in core.supervisor.conditions(seen[-1], core.state, None)
              if r.value == "foreign_controller"]
    assert detail == ["TSC1 from SA 0x0B"]


@pytest.mark.parametrize("name", ["normal.log", "dos_1ms.log"])
def test_no_foreign_tsc1_in_normal_driving_or_the_id0_flood(name):
    """normal.log: only the transmission sends TSC1 (cooperative); dos_1ms.log: the
    identifier-0 flood is TSC1 from SA 0x00 with override mode 00 (no request)."""
    core, seen, injected = _replay_log(name)
    assert core.counts.tsc1_foreign == 0 and seen == [] and injected == []
    assert set(core.state.tsc1_override_t) <= {0x03}
