"""The virtual ECUs on the bus: decodable by our gateway, at the right rates, honouring
TSC1 end to end (SA reporting, torque mode, timeout), claiming their addresses."""

from __future__ import annotations

import collections
import itertools

import can
import pytest

from gateway.j1939 import pgns
from gateway.j1939.address_claim import Name, address_claimed_frame, request_for_address_claim
from gateway.j1939.decode import FrameDecoder
from gateway.j1939.ids import parse_id
from gateway.j1939.tsc1 import encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.service.bus import open_bus
from replay.truck.cruise import CruiseController
from replay.truck.ecus.nodes import CAB_SA, ENGINE_SA, NAV_SA, TRANSMISSION_SA, EcuConfig, Frame
from replay.truck.params import TruckParams
from replay.truck.rig import RigConfig, TruckRig
from replay.truck.roads import RoadProfile
from replay.truck.runners import run_simulated

V = 80 / 3.6
GATEWAY_SA = 0x27


def make_rig(**cfg: object) -> TruckRig:
    params = TruckParams.default(40000)
    road = RoadProfile.flat(50_000)
    return TruckRig(params, road, CruiseController(V, mass_kg=40000), RigConfig(**cfg), v0=V)


@pytest.fixture(scope="module")
def twelve_seconds() -> tuple[TruckRig, list[Frame]]:
    rig = make_rig()
    frames: list[Frame] = []
    t = 0.0
    while t < 12.0 - 1e-9:
        t += 0.01
        frames.extend(rig.step(t))
    return rig, frames


def test_address_claims_first_then_traffic_after_250_ms(twelve_seconds) -> None:
    _, frames = twelve_seconds
    claims = [f for f in frames if parse_id(f.arbitration_id).pgn == pgns.ADDRESS_CLAIMED]
    assert sorted(f.arbitration_id & 0xFF for f in claims) == sorted(
        [ENGINE_SA, TRANSMISSION_SA, CAB_SA, NAV_SA]
    )
    assert all(f.t == 0.0 for f in claims)
    others = [f for f in frames if f not in claims]
    assert min(f.t for f in others) >= 0.25
    assert all(a.t <= b.t for a, b in itertools.pairwise(frames))  # in time order


def test_frames_decode_at_the_right_rates(twelve_seconds) -> None:
    rig, frames = twelve_seconds
    dec = FrameDecoder()
    names: collections.Counter[tuple[str, int]] = collections.Counter()
    ref_torque = []
    for f in frames:
        m = dec.decode(f.t, f.arbitration_id, f.data)
        if m is not None:
            names[(m.name, m.sa)] += 1
            if m.name == "EC1":
                ref_torque.append(m.signals["EngineReferenceTorque"])
    c = dec.counts
    assert c.frames == len(frames) and c.accounted() == len(frames)
    assert c.unknown_pgn == 0 and c.rejected_total() == 0
    span = 12.0 - 0.25
    assert names[("EEC1", 0)] == pytest.approx(span / 0.02, abs=2)
    assert names[("EEC2", 0)] == pytest.approx(span / 0.05, abs=2)
    for key in (
        ("LFE1", 0),
        ("CCVS1", 0),
        ("CCVS1", CAB_SA),
        ("ETC2", TRANSMISSION_SA),
        ("VDS", NAV_SA),
    ):
        assert names[key] == pytest.approx(span / 0.1, abs=2), key
    assert names[("VDHR", 0)] == pytest.approx(span, abs=1)
    # EC1 by BAM every 5 s, reassembled by the gateway's transport receiver
    assert ref_torque and ref_torque[0] == pytest.approx(
        rig.params.engine.reference_torque_nm, abs=1
    )
    assert len(ref_torque) == 3  # announced at 0.75, 5.75 and 10.75 s
    st = dec.state
    assert st.reference_torque_nm.value == pytest.approx(
        rig.params.engine.reference_torque_nm, abs=1
    )
    truth = rig.state
    assert st.wheel_speed_mps.value == pytest.approx(truth.v, abs=0.15)
    assert st.engine_speed_rpm.value == pytest.approx(truth.engine_rpm, abs=8)
    assert st.actual_torque_pct.value == pytest.approx(truth.torque_pct, abs=3)
    assert 5 < st.fuel_rate_lph.value < 60
    assert st.cruise_active.value == 1 and st.torque_mode.value == 2
    assert st.cruise_set_speed_mps.value == pytest.approx(V, abs=0.2)
    assert st.controlling_sa.value == ENGINE_SA
    assert st.brake_switch.value == 0  # from the cab controller; the engine sends N/A
    assert st.brake_switch.sa == CAB_SA and st.wheel_speed_mps.sa == ENGINE_SA
    assert st.current_gear.value == rig.params.gearbox.n_gears
    assert st.altitude_m.value == pytest.approx(0.0, abs=3)
    assert st.total_distance_m.value == pytest.approx(
        EcuConfig().odometer0_m + truth.s, abs=V * 1.1 + 5
    )


def test_noise_is_seeded() -> None:
    def run(seed: int) -> list[bytes]:
        rig = make_rig(ecus=EcuConfig(seed=seed))
        return [f.data for f in rig.step(1.0)]

    assert run(1) == run(1)
    assert run(1) != run(2)


class Gateway:
    """A minimal TSC1 sender on its own virtual-bus node (stands in for the gateway)."""

    def __init__(self, channel: str, cmd: Tsc1Command, until_t: float, release: bool) -> None:
        self.bus = open_bus("virtual", channel, preserve_timestamps=True)
        self.cmd = cmd
        self.until_t = until_t
        self.release = release
        self.counter = 0
        self.decoder = FrameDecoder()
        self.eec1: list[tuple[float, float | None, float | None, float | None]] = []
        self.sent_release = False

    def tick(self, t: float) -> None:
        while (m := self.bus.recv(0.0)) is not None:
            d = self.decoder.decode(m.timestamp, m.arbitration_id, bytes(m.data))
            if d is not None and d.name == "EEC1":
                s = d.signals
                self.eec1.append(
                    (
                        d.t,
                        s["SourceAddressOfControllingDevice"],
                        s["EngineTorqueMode"],
                        s["ActualEnginePercentTorque"],
                    )
                )
        cmd = None
        if t <= self.until_t:
            cmd = self.cmd
        elif self.release and not self.sent_release:
            cmd, self.sent_release = Tsc1Command.release(), True
        if cmd is not None:
            aid, data = encode_tsc1(cmd, self.counter, GATEWAY_SA)
            self.counter = (self.counter + 1) % 8
            self.bus.send(
                can.Message(timestamp=t, arbitration_id=aid, data=data, is_extended_id=True)
            )


def closed_loop(release: bool, channel: str) -> tuple[TruckRig, Gateway]:
    rig = make_rig(dt_s=0.01)
    bus = open_bus("virtual", channel, preserve_timestamps=True)
    gw = Gateway(
        channel,
        Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=5.0, priority=1),
        until_t=2.0,
        release=release,
    )
    try:
        run_simulated(rig, bus, distance_m=1e9, max_time_s=3.0, tick_s=0.01, on_tick=gw.tick)
    finally:
        bus.shutdown()
        gw.bus.shutdown()
    return rig, gw


def test_tsc1_torque_control_sa_reported_then_timeout() -> None:
    rig, gw = closed_loop(release=False, channel="test-ecus-timeout")
    during = [e for e in gw.eec1 if 1.0 < e[0] < 2.0]
    assert during and all(e[1] == GATEWAY_SA and e[2] == 14 for e in during)
    assert all(abs(e[3] - 5.0) <= 2 for e in during if e[0] > 1.5)  # torque followed
    after = [e for e in gw.eec1 if e[0] > 2.2]
    assert after and all(e[1] == ENGINE_SA and e[2] == 2 for e in after)  # back to cruise
    assert len(rig.arbiter.faults) == 1
    f = rig.arbiter.faults[0]
    assert f.sa == GATEWAY_SA and 2.08 <= f.t <= 2.12  # 90 ms after the last frame
    assert rig.arbiter.counts.accepted >= 190 and rig.arbiter.counts.checksum == 0


def test_tsc1_release_hands_back_without_fault() -> None:
    rig, gw = closed_loop(release=True, channel="test-ecus-release")
    assert not rig.arbiter.faults and rig.arbiter.counts.released == 1
    assert all(e[1] == ENGINE_SA for e in gw.eec1 if e[0] > 2.1)


def test_tsc1_for_another_destination_and_bad_checksum_ignored() -> None:
    rig = make_rig()
    cmd = Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=5.0)
    aid, data = encode_tsc1(cmd, 0, GATEWAY_SA, da=0x03)
    rig.receive(0.5, aid, data)
    aid, data = encode_tsc1(cmd, 1, GATEWAY_SA)
    bad = data[:7] + bytes(((data[7] & 0x0F) | (((data[7] >> 4) + 1) % 8) << 4,))
    rig.receive(0.5, aid, bad)
    assert rig.counts.tsc1_other_destination == 1 and rig.arbiter.counts.checksum == 1
    assert not rig.arbiter.active


def test_answers_request_and_loses_contest() -> None:
    rig = make_rig()
    rig.step(0.5)
    aid, data = request_for_address_claim()
    rig.receive(0.6, aid, data)
    claims = [f for f in rig.step(0.61) if parse_id(f.arbitration_id).pgn == pgns.ADDRESS_CLAIMED]
    assert len(claims) == 4
    # a node with a lower NAME claims 0x03: our transmission cannot claim and goes quiet
    aid, data = address_claimed_frame(Name(identity_number=1), TRANSMISSION_SA)
    rig.receive(0.7, aid, data)
    frames = rig.step(3.0)
    assert not [f for f in frames if f.arbitration_id & 0xFF == TRANSMISSION_SA]
    assert any(f.arbitration_id & 0xFF == 0xFE for f in frames)  # cannot claim
    assert [f for f in frames if f.arbitration_id & 0xFF == ENGINE_SA]


def test_hostile_frames_never_crash_the_rig() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    rig = make_rig()
    rig.step(0.3)

    @settings(max_examples=300, deadline=None)
    @given(
        st.integers(0, 0x1FFFFFFF),
        st.binary(min_size=0, max_size=8),
        st.sampled_from([0x0C000000, 0x18EA0000, 0x18EE0000, 0]),
    )
    def feed(aid: int, data: bytes, base: int) -> None:
        if base:
            aid = base | (aid & 0xFFFF)
        rig.receive(0.31, aid, data)

    feed()
    assert rig.counts.rx_frames >= 300
    assert rig.step(0.5)  # still sending


def test_transmission_takes_the_engine_while_shifting() -> None:
    from replay.truck.scenarios import load_scenario

    params = TruckParams.default(40000)
    road = load_scenario("uphill_steep")
    rig = TruckRig(params, road, CruiseController(V, mass_kg=40000), RigConfig(), v0=V)
    dec = FrameDecoder()
    tsc1, eec1_tx = [], []
    t = 0.0
    while t < 150.0 and len(tsc1) < 150:
        t += 0.01
        for f in rig.step(t):
            d = dec.decode(f.t, f.arbitration_id, f.data)
            if d is None:
                continue
            if d.name == "TSC1":
                tsc1.append(d)
            elif d.name == "EEC1" and d.signals["SourceAddressOfControllingDevice"] == 0x03:
                eec1_tx.append(d.signals["EngineTorqueMode"])
    assert tsc1, "no shift on a 5 % climb"
    assert all(d.sa == TRANSMISSION_SA and d.da == ENGINE_SA for d in tsc1)
    assert all(d.checksum_ok is None for d in tsc1)  # counter/checksum N/A, like the real one
    modes = [d.signals["EngineOverrideControlMode"] for d in tsc1]
    assert 1 in modes and 0 in modes  # speed control while shifting, then released
    assert eec1_tx and set(eec1_tx) == {6}  # transmission control in force


def _hold_tsc1(rig: TruckRig, torque_pct: float, seconds: float) -> list[tuple[float, float, int]]:
    """Send a TSC1 torque request every 10 ms; (speed, SPN 512 demand, gear) per second."""
    cmd = Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=torque_pct, priority=1)
    out = []
    for k in range(1, round(seconds * 100) + 1):
        t = k * 0.01
        rig.step(t)
        aid, data = encode_tsc1(cmd, k % 8, GATEWAY_SA)
        rig.receive(t, aid, data)
        if k % 100 == 0:
            st = rig.plant.state
            out.append((st.v, st.demand_pct, st.gear))
    return out


def test_overridden_cruise_tracks_the_engine_and_does_not_drive_the_gears() -> None:
    # a TSC1 holds the truck about 0.5 m/s under the cruise set speed for 40 s: the
    # cruise integrator follows the delivered torque (no wind-up), SPN 512 stays at
    # actual torque plus the proportional part, and the AMT shifts on the TSC1 request
    params = TruckParams.default(40000)
    rig = TruckRig(params, RoadProfile.flat(50_000), CruiseController(V, mass_kg=40000),
                   RigConfig(dt_s=0.01), v0=V - 0.5)
    trace = _hold_tsc1(rig, 38.0, 40.0)
    cc = rig.controller
    assert isinstance(cc, CruiseController)
    st = rig.plant.state
    assert cc._i == pytest.approx(st.torque_pct, abs=1.0)
    for v, demand, gear in trace[10:]:
        assert V - 1.5 < v < V  # below the set speed the whole time
        assert demand < 38.0 + cc.kp * (V - v) + 3.0 < 100.0
        assert gear == params.gearbox.n_gears  # no downshift from a cruise it ignores
