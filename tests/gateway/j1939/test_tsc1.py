"""TSC1: every field, counter, J1939-71 checksum (vectors computed independently), decode."""

from __future__ import annotations

import random
import struct

import pytest

from gateway.errors import EncodeError
from gateway.j1939.tsc1 import (
    Tsc1Counter,
    checksum_status,
    decode_tsc1,
    encode_tsc1,
    tsc1_checksum,
)
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.service.logs import read_log
from tests.conftest import shared_path


def independent_checksum(arbitration_id: int, data7: bytes, counter: int) -> int:
    """The J1939-71 formula written out separately from the product code."""
    total = sum(struct.pack("<I", arbitration_id)) + sum(data7[:7]) + (counter % 16)
    return ((total // 64) % 4 + total // 8 + total) % 8


def test_hand_computed_vector() -> None:
    # TSC1 from the transmission (id 0x0C000003), bytes 1-7 EB FF FA DF FF F1 FF, counter 0:
    # S = (0xEB+0xFF+0xFA+0xDF+0xFF+0xF1+0xFF) + 0 + (0x03+0x00+0x00+0x0C)
    #   = 1714 + 15 = 1729;  (1729>>6)&3 = 27&3 = 3;  1729>>3 = 216
    # checksum = (3 + 216 + 1729) & 7 = 1948 & 7 = 4
    assert tsc1_checksum(0x0C000003, bytes.fromhex("EBFFFADFFFF1FF"), 0) == 4
    # all-zero frame on identifier 0: S = 0 -> checksum 0 (the DoS flood frame verifies)
    assert tsc1_checksum(0, bytes(7), 0) == 0
    # counter 5, id 0x0C0000FE, bytes C1 40 1F 7D FF FF FF:
    # S = (193+64+31+125+255+255+255) + 5 + (0xFE+0x0C) = 1178 + 5 + 266 = 1449
    # (1449>>6)&3 = 22&3 = 2; 1449>>3 = 181; (2+181+1449) & 7 = 1632 & 7 = 0
    assert tsc1_checksum(0x0C0000FE, bytes.fromhex("C1401F7DFFFFFF"), 5) == 0
    # same with counter 6: S = 1450; (22&3) + 181 + 1450 = 1633 -> 1
    assert tsc1_checksum(0x0C0000FE, bytes.fromhex("C1401F7DFFFFFF"), 6) == 1


def test_checksum_matches_independent_formula() -> None:
    rng = random.Random(4207)
    for _ in range(3000):
        arb = rng.randrange(1 << 29)
        data = bytes(rng.randrange(256) for _ in range(7))
        counter = rng.randrange(16)
        assert tsc1_checksum(arb, data, counter) == independent_checksum(arb, data, counter)


def test_encode_every_field() -> None:
    cmd = Tsc1Command(
        OverrideMode.SPEED_TORQUE_LIMIT,
        speed_rpm=1500.0,
        torque_pct=30.25,
        priority=2,
        control_purpose=4,
        speed_conditions=1,
        transmission_rate=6,
    )
    arb, data = encode_tsc1(cmd, counter=5, sa=0x27, da=0x00, priority=3)
    assert arb == 0x0C000027
    assert data[0] == 0b11_10_01_11  # reserved 11, priority 10, conditions 01, mode 11
    assert data[1] | (data[2] << 8) == 12000  # 1500 rpm / 0.125
    assert data[3] == 155  # 30 % + 125
    assert data[4] == 6 | (4 << 3)
    assert data[5] == 0xF0 | 2  # 0.25 % = 2 x 0.125
    assert data[6] == 0xFF
    assert data[7] & 0x0F == 5
    assert data[7] >> 4 == independent_checksum(arb, data[:7], 5)
    back = decode_tsc1(arb, data)
    assert back.checksum_ok is True
    assert back.command() == cmd
    assert (back.sa, back.da, back.id_priority, back.counter) == (0x27, 0x00, 3, 5)


def test_release_and_not_available_fields() -> None:
    arb, data = encode_tsc1(Tsc1Command.release(), counter=0, sa=0x27)
    assert data[0] & 0x3 == 0
    assert data[1:4] == b"\xff\xff\xff"
    assert data[5] & 0x0F == 0xF
    d = decode_tsc1(arb, data)
    assert d.mode is OverrideMode.NO_OVERRIDE and d.speed_rpm is None and d.torque_pct is None
    assert d.checksum_ok is True


def test_counter_wraps_0_to_7_and_checksum_follows() -> None:
    cmd = Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=-125.0)
    c = Tsc1Counter()
    seen = []
    for _ in range(20):
        n = c.next()
        arb, data = encode_tsc1(cmd, n, sa=0x27)
        seen.append(data[7] & 0x0F)
        assert data[7] >> 4 == independent_checksum(arb, data, n)
    assert seen == [i % 8 for i in range(20)]


@pytest.mark.parametrize(
    ("cmd", "counter", "sa"),
    [
        (Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=8032.0), 0, 0x27),
        (Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=-1.0), 0, 0x27),
        (Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=float("nan")), 0, 0x27),
        (Tsc1Command(OverrideMode.SPEED_CONTROL), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL), 0, 0x27),
        (Tsc1Command(OverrideMode.SPEED_TORQUE_LIMIT), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=125.5), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=-126.0), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=float("inf")), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=10.0, priority=4), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=10.0, control_purpose=32), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=10.0, transmission_rate=8), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=10.0, speed_conditions=-1), 0, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=10.0), 8, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=10.0), -1, 0x27),
        (Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=10.0), 0, 254),
        (Tsc1Command(4, torque_pct=10.0), 0, 0x27),  # type: ignore[arg-type]
    ],
)
def test_out_of_range_raises(cmd: Tsc1Command, counter: int, sa: int) -> None:
    with pytest.raises(EncodeError):
        encode_tsc1(cmd, counter, sa)


def test_range_edges_encode() -> None:
    for speed in (0.0, 8031.875):
        encode_tsc1(Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=speed), 0, 0x27)
    for torque in (-125.0, 125.0, 0.875):
        arb, data = encode_tsc1(
            Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=torque), 0, 0x27
        )
        assert decode_tsc1(arb, data).torque_pct == pytest.approx(torque)


def test_corruption_is_detected() -> None:
    rng = random.Random(1)
    cmd = Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=1200.0)
    arb, data = encode_tsc1(cmd, 3, sa=0x27)
    detected = 0
    for _ in range(500):
        bad = bytearray(data)
        bad[rng.randrange(7)] ^= 1 << rng.randrange(8)
        expected = (bad[7] >> 4) == independent_checksum(arb, bad, bad[7] & 0x0F)
        assert checksum_status(arb, bytes(bad)) is expected
        detected += not expected
    assert detected > 300  # a 3-bit checksum catches most single-bit errors


def test_checksum_na_gives_none() -> None:
    assert checksum_status(0x0C000003, bytes.fromhex("EBFFFADFFFF1FFFF")) is None
    assert checksum_status(0x0C000003, bytes.fromhex("EBFFFADFFFF1FF")) is None  # short


def test_decode_rejects_non_tsc1() -> None:
    with pytest.raises(EncodeError):
        decode_tsc1(0x0CF00400, bytes(8))
    with pytest.raises(EncodeError):
        decode_tsc1(0x0C000003, bytes(7))


@pytest.mark.parametrize("log_name", ["normal.log", "tsc1.log", "dos_1ms.log"])
def test_real_tsc1_frames(log_name: str) -> None:
    """Real TSC1 frames: the transmission (0x03) and the injector (0x0B) send 0xFF in byte 8
    (counter and checksum N/A) -> checksum_ok None; frames with a checksum are verified."""
    path = shared_path("j1939-logs", log_name)
    frames = [
        m for m in read_log(path) if m.is_extended_id and (m.arbitration_id >> 16) & 0x3FF == 0
    ]
    assert frames
    by_status: dict[object, int] = {}
    for m in frames:
        d = decode_tsc1(m.arbitration_id, bytes(m.data))
        if m.data[7] >> 4 == 0xF:
            assert d.checksum_ok is None
        else:
            assert d.checksum_ok is (
                m.data[7] >> 4 == independent_checksum(m.arbitration_id, m.data, m.data[7] & 0xF)
            )
        by_status[d.checksum_ok] = by_status.get(d.checksum_ok, 0) + 1
    if log_name == "normal.log":
        assert by_status == {None: 258}
        d = decode_tsc1(frames[0].arbitration_id, bytes(frames[0].data))
        assert d.sa == 0x03 and d.da == 0x00 and d.mode is OverrideMode.SPEED_TORQUE_LIMIT
        assert d.torque_pct == pytest.approx(98.125)
    if log_name == "tsc1.log":
        injected = [m for m in frames if m.arbitration_id & 0xFF == 0x0B]
        assert len(injected) == 923
        d = decode_tsc1(injected[0].arbitration_id, bytes(injected[0].data))
        assert d.mode is OverrideMode.SPEED_CONTROL and d.checksum_ok is None
    if log_name == "dos_1ms.log":
        # the flood is identifier 0 with eight zero bytes: PGN 0, and its checksum (0) is right
        assert by_status.get(True, 0) >= 7000
