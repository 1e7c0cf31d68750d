"""FrameDecoder: PGN matching, state updates by trust, N/A never overwrites, counts, fuzz."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.errors import ConfigError
from gateway.j1939 import pgns
from gateway.j1939.decode import DecodedMessage, FrameDecoder, TrustConfig
from gateway.j1939.ids import build_id
from gateway.j1939.pgn_table import PgnTable
from gateway.j1939.tsc1 import encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.state import VehicleState

TABLE = PgnTable.load()
EEC1 = bytes.fromhex("219B9BDD2F000F9B")  # 1531.625 rpm, 30.25 % torque, from the engine
CCVS1_ENGINE = bytes.fromhex("FF3417FCFF6800CF")  # 23.2 km/h, brake N/A
CCVS1_CAB = bytes.fromhex("F3FFFFC3CCFFFFF0")  # speed N/A, brake released
EC1_34 = bytes.fromhex("A816B13052C2E81CB96022C7C044CB8057FFFF5504385E1446FA7DC780578600F702")


def decoder(**kw: object) -> FrameDecoder:
    return FrameDecoder(table=TABLE, **kw)  # type: ignore[arg-type]


def test_match_by_pgn_any_priority_and_source() -> None:
    d = decoder()
    for prio in (0, 3, 6, 7):
        for sa in (0x00, 0x17, 0xFE):
            m = d.decode(1.0, build_id(prio, pgns.EEC1, sa), EEC1)
            assert m is not None and m.name == "EEC1" and m.sa == sa and m.da is None
            assert m.signals["EngineSpeed"] == pytest.approx(1531.625)


def test_decoded_message_contract() -> None:
    d = decoder()
    m = d.decode(2.5, 0x0CF00400, EEC1)
    assert isinstance(m, DecodedMessage)
    assert (m.t, m.arbitration_id, m.pgn, m.sa, m.da, m.name) == (
        2.5,
        0x0CF00400,
        61444,
        0,
        None,
        "EEC1",
    )
    assert m.checksum_ok is None
    assert set(m.signals) == set(TABLE.by_name("EEC1").names)
    j = m.to_json()
    assert set(j) == {"t", "id", "pgn", "sa", "da", "name", "signals"}


def test_state_update_units_and_source() -> None:
    d = decoder()
    d.decode(1.0, 0x0CF00400, EEC1)
    d.decode(1.1, 0x18FEF100, CCVS1_ENGINE)
    d.decode(1.2, 0x18FEF200, bytes.fromhex("4B00FFFFFFFFFFFF"))  # 75 x 0.05 = 3.75 L/h
    s = d.state
    assert s.engine_speed_rpm.value == pytest.approx(1531.625)
    assert (s.engine_speed_rpm.t, s.engine_speed_rpm.sa) == (1.0, 0x00)
    assert s.actual_torque_pct.value == pytest.approx(30.25)  # SPN 513 + 4154
    assert s.wheel_speed_mps.value == pytest.approx(0x1734 / 256 / 3.6)
    assert s.cruise_set_speed_mps.value == pytest.approx(104 / 3.6)
    assert s.fuel_rate_lph.value == pytest.approx(3.75)
    assert s.brake_switch.value is None  # engine sends N/A
    assert s.t == 1.2


def test_na_from_one_source_never_overwrites_valid_from_another() -> None:
    d = decoder()
    d.decode(1.0, 0x18FEF100, CCVS1_ENGINE)
    d.decode(1.05, 0x18FEF131, CCVS1_CAB)
    s = d.state
    assert s.wheel_speed_mps.value == pytest.approx(0x1734 / 256 / 3.6)  # kept from 0x00
    assert s.wheel_speed_mps.sa == 0x00 and s.wheel_speed_mps.t == 1.0
    assert s.brake_switch.value == 0.0 and s.brake_switch.sa == 0x31  # valid from the cab
    d.decode(1.1, 0x18FEF100, CCVS1_ENGINE)  # engine: brake N/A again
    assert s.brake_switch.value == 0.0 and s.brake_switch.sa == 0x31
    # N/A from the source that set the value does clear it
    d.decode(1.2, 0x18FEF100, bytes.fromhex("FFFFFFFCFF6800CF"))
    assert s.wheel_speed_mps.value is None and s.wheel_speed_mps.t == 1.2


def test_untrusted_sources_do_not_update_state_or_freshness() -> None:
    d = decoder()
    m = d.decode(1.0, 0x0CF00417, EEC1)  # EEC1 from the instrument cluster
    assert m is not None  # decoded and reported
    assert d.state.engine_speed_rpm.value is None
    assert not d.validity.is_fresh("EEC1", 1.0)
    d.decode(1.0, 0x18F00500, bytes.fromhex("81E80381352034FF"))  # ETC2 not from 0x03
    assert d.state.current_gear.value is None
    d.decode(1.0, 0x18F00503, bytes.fromhex("81E80381352034FF"))
    assert d.state.current_gear.value == 4.0 and d.state.gear_ratio.value == pytest.approx(1.0)


def test_trust_is_configuration() -> None:
    trust = TrustConfig.from_mapping({"EEC1": [0x17], "CCVS1": "any"})
    d = decoder(trust=trust)
    d.decode(1.0, 0x0CF00400, EEC1)
    assert d.state.engine_speed_rpm.value is None
    d.decode(1.0, 0x0CF00417, EEC1)
    assert d.state.engine_speed_rpm.sa == 0x17
    d.decode(1.0, 0x18FEF1AA, CCVS1_ENGINE)
    assert d.state.wheel_speed_mps.sa == 0xAA
    assert trust.trusts(pgns.ETC2, 0x03)  # defaults kept for the rest
    with pytest.raises(ConfigError):
        TrustConfig.from_mapping({"NOPE": [1]})
    with pytest.raises(ConfigError):
        TrustConfig.from_mapping({"EEC1": [300]})


def test_validity_freshness_per_message() -> None:
    d = decoder()
    assert not d.validity.is_fresh("EEC1", 0.0)
    d.decode(10.0, 0x0CF00400, EEC1)
    v = d.validity.get("EEC1")
    assert v.period_s == pytest.approx(0.020) and v.timeout_s == pytest.approx(0.060)
    assert d.validity.is_fresh("EEC1", 10.059)
    assert d.validity.is_fresh(pgns.EEC1, 10.059)
    assert not d.validity.is_fresh("EEC1", 10.061)
    assert "EEC1" in d.validity.stale(10.1)
    assert d.validity.last_rx("EEC1") == 10.0
    with pytest.raises(ConfigError):
        d.validity.is_fresh("NOPE", 1.0)


def test_tsc1_checksum_ok_field() -> None:
    d = decoder()
    arb, data = encode_tsc1(Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=1000.0), 2, sa=0x27)
    m = d.decode(1.0, arb, data)
    assert m is not None and m.name == "TSC1" and m.checksum_ok is True and m.da == 0x00
    assert m.signals["EngineRequestedSpeedSpeedLimit"] == 1000.0
    assert m.to_json()["checksum_ok"] is True
    bad = bytearray(data)
    bad[7] ^= 0x70
    m = d.decode(1.01, arb, bytes(bad))
    assert m is not None and m.checksum_ok is False
    assert d.counts.checksum_failed == 1
    m = d.decode(1.02, 0x0C000003, bytes.fromhex("EBFFFADFFFF1FFFF"))
    assert m is not None and m.checksum_ok is None and m.to_json()["checksum_ok"] is None


def test_bam_ec1_gives_reference_torque_and_nm() -> None:
    d = decoder()
    d.decode(0.0, 0x0CF00400, EEC1)
    assert d.state.torque_nm() is None
    out = [d.decode(0.1, 0x1CECFF00, bytes([32, 34, 0, 5, 0xFF, 0xE3, 0xFE, 0]))]
    for seq in range(1, 6):
        chunk = EC1_34[(seq - 1) * 7 : seq * 7].ljust(7, b"\xff")
        out.append(d.decode(0.1 + 0.05 * seq, 0x1CEBFF00, bytes([seq]) + chunk))
    msgs = [m for m in out if m is not None]
    assert len(msgs) == 1 and msgs[0].name == "EC1" and msgs[0].sa == 0
    assert msgs[0].signals["EngineReferenceTorque"] == 1109
    assert d.state.reference_torque_nm.value == 1109.0
    assert d.state.torque_nm() == pytest.approx(30.25 / 100 * 1109)
    c = d.counts
    assert c.transport == 6 and c.reassembled_decoded == 1 and c.decoded == 1
    assert c.accounted() == c.frames == 7


def test_rejections_are_counted() -> None:
    d = decoder()
    assert d.decode(0.0, 0x123, EEC1, is_extended=False) is None
    assert d.decode(0.0, 0x2CF00400, EEC1) is None
    assert d.decode(0.0, -1, EEC1) is None
    assert d.decode(0.0, 0x0CF00400, b"") is None
    assert d.decode(0.0, 0x0CF00400, bytes(12)) is None
    assert d.decode_message(can.Message(arbitration_id=1, is_error_frame=True)) is None
    assert d.decode_message(can.Message(arbitration_id=0x0CF00400, is_remote_frame=True)) is None
    assert d.decode(0.0, 0x18FEDE00, bytes(8)) is None  # PGN not in the DBC
    c = d.counts
    assert c.rejected == {
        "not_extended": 1,
        "bad_id": 2,
        "empty": 1,
        "too_long": 1,
        "error_frame": 1,
        "remote_frame": 1,
        "short": 0,
    }
    assert c.unknown_pgn == 1 and c.frames == 8 and c.accounted() == 8


def test_short_frame_of_an_8_byte_pg_is_rejected_per_pgn_and_refreshes_nothing() -> None:
    """J1939-21: an 8-byte parameter group with DLC < 8 is malformed (issue 20, item 3)."""
    d = decoder()
    assert d.decode(1.0, 0x0CF00400, EEC1) is not None
    fresh_t = d.state.engine_speed_rpm.t
    for n in range(1, 8):
        assert d.decode(2.0 + n, 0x0CF00400, EEC1[:n]) is None
    # the flood of issue 20: identifier 0 (TSC1 from SA 0) with 3 data bytes
    for k in range(5):
        assert d.decode(10.0 + k, 0x00000000, bytes(3)) is None
    c = d.counts
    assert c.rejected["short"] == 12 and c.decoded == 1
    assert c.short_by_pgn == {pgns.EEC1: 7, pgns.TSC1: 5}
    assert c.as_dict()["short_by_pgn"] == {"0": 5, "61444": 7}
    assert d.state.engine_speed_rpm.t == fresh_t  # freshness untouched
    assert d.validity.last_rx(pgns.EEC1) == 1.0
    assert c.frames == c.accounted()
    # a PG defined shorter than 8 bytes (RQST, 3) decodes at its own length
    assert d.decode(20.0, 0x18EAFF27, b"\x00\xee\x00") is not None


def test_decode_message_and_state_object_identity() -> None:
    state = VehicleState()
    d = FrameDecoder(table=TABLE, state=state)
    assert d.state is state
    m = d.decode_message(can.Message(timestamp=3.0, arbitration_id=0x0CF00400, data=EEC1))
    assert m is not None and m.t == 3.0 and state.engine_speed_rpm.value == pytest.approx(1531.625)


@given(
    arb=st.one_of(
        st.integers(0, 0x1FFFFFFF),
        st.integers(-(1 << 40), 1 << 40),
        st.sampled_from(
            [0x1CECFF00, 0x1CEBFF00, 0x1CEC0000, 0x1CEB0003, 0x0C000003, 0x0CF00400, 0x18FEE300]
        ),
    ),
    data=st.binary(min_size=0, max_size=64),
    ext=st.booleans(),
    t=st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e9),
)
@settings(max_examples=1500, deadline=None)
def test_random_frames_never_raise(arb: int, data: bytes, ext: bool, t: float) -> None:
    d = FUZZ
    before = d.counts.frames
    m = d.decode(t, arb, data, ext)
    assert d.counts.frames == before + 1
    assert d.counts.accounted() == d.counts.frames
    if m is not None:
        for v in m.signals.values():
            assert v is None or math.isfinite(v)
    assert d.transport.active_sessions <= d.transport.max_sessions


FUZZ = FrameDecoder(table=TABLE)


@given(
    st.lists(
        st.tuples(
            st.sampled_from(
                [0x1CECFF00, 0x1CEBFF00, 0x1CEC0003, 0x1CEB0300, 0x1CEB0003, 0x1CEC0300]
            ),
            st.binary(min_size=8, max_size=8),
            st.floats(0, 0.5),
        ),
        max_size=60,
    )
)
@settings(max_examples=300, deadline=None)
def test_random_transport_sequences_never_raise(frames: list[tuple[int, bytes, float]]) -> None:
    d = FrameDecoder(table=TABLE)
    t = 0.0
    for arb, data, dt in frames:
        t += dt
        d.decode(t, arb, data)
    assert d.counts.accounted() == d.counts.frames == len(frames)
    assert d.transport.buffered_bytes() <= d.transport.max_sessions * 1785


def test_dm1_red_stop_lamp_from_a_silent_source_expires() -> None:
    """A red stop lamp counts while its source keeps broadcasting DM1 (1 s); one stray DM1
    from a source that then goes silent does not latch the lamp for ever."""
    from gateway.j1939.decode import DM1_STALE_S, FrameDecoder
    from gateway.j1939.ids import build_id

    d = FrameDecoder()
    red = bytes([0x10, 0xFF, 0, 0, 0, 0, 0xFF, 0xFF])  # SPN 623 red stop lamp on
    off = bytes([0x00, 0xFF, 0, 0, 0, 0, 0xFF, 0xFF])
    d.decode(10.0, build_id(6, 0xFECA, 0x14), red, True)
    assert d.state.red_stop_lamp.value == 1.0
    d.decode(10.5, build_id(6, 0xFECA, 0x00), off, True)
    assert d.state.red_stop_lamp.value == 1.0  # 0x14's report still counts
    d.decode(10.0 + DM1_STALE_S + 0.1, build_id(6, 0xFECA, 0x00), off, True)
    assert d.state.red_stop_lamp.value == 0.0  # 0x14 silent for longer than DM1_STALE_S
