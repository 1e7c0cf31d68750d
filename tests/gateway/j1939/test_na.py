"""N/A and error handling for every signal of the DBC, and parity with cantools."""

from __future__ import annotations

import random

import pytest

from gateway.j1939.na import Availability, NaRule, classify, error_raw, valid_max
from gateway.j1939.pgn_table import CompiledMessage, PgnTable

TABLE = PgnTable.load()
ALL_SIGNALS = [(m, f) for m in TABLE for f in m.fields]
IDS = [f"{m.name}.{f.name}" for m, f in ALL_SIGNALS]


def _payload(msg: CompiledMessage, start: int, length: int, raw: int, fill: int = 0) -> bytes:
    """Message bytes with every bit ``fill`` except one field set to ``raw``."""
    word = ((1 << (8 * msg.length)) - 1) if fill else 0
    mask = ((1 << length) - 1) << start
    word = (word & ~mask) | (raw << start)
    return word.to_bytes(msg.length, "little")


@pytest.mark.parametrize(("msg", "field"), ALL_SIGNALS, ids=IDS)
def test_na_and_error_sweep(msg: CompiledMessage, field) -> None:  # type: ignore[no-untyped-def]
    i = msg.names.index(field.name)
    n, rule = field.length, field.rule
    all_ones = (1 << n) - 1
    for fill in (0, 1):

        def value(raw: int, fill: int = fill) -> float | None:
            return msg.extract(_payload(msg, field.start, n, raw, fill))[i]

        # the largest valid raw value and zero are numbers, in the physical range
        for raw in (0, field.valid_max):
            v = value(raw)
            assert v is not None
            assert v == pytest.approx(raw * field.scale + field.offset)
        if rule is NaRule.NONE or n == 1:
            assert value(all_ones) == pytest.approx(all_ones * field.scale + field.offset)
            continue
        # not available (all ones) is always missing
        assert value(all_ones) is None
        assert classify(all_ones, n, rule) is Availability.NOT_AVAILABLE
        err = error_raw(n, rule)
        if err is not None:
            assert value(err) is None
            assert classify(err, n, rule) is Availability.ERROR
        # every raw value above valid_max is missing (sampled for wide fields)
        above = range(field.valid_max + 1, all_ones + 1)
        sample = (
            above
            if len(above) <= 64
            else [above[0], above[1], above[-1]]
            + [above[k] for k in range(0, len(above), max(1, len(above) // 50))]
        )
        for raw in sample:
            assert value(raw) is None, raw
        if n >= 8 and rule is NaRule.SIZE:
            shift = n - 8
            assert value(0xFA << shift) is not None
            for top, kind in (
                (0xFB, Availability.RESERVED),
                (0xFC, Availability.RESERVED),
                (0xFD, Availability.RESERVED),
                (0xFE, Availability.ERROR),
                (0xFF, Availability.NOT_AVAILABLE),
            ):
                assert value(top << shift) is None
                assert classify(top << shift, n, rule) is kind


def test_rule_values() -> None:
    assert valid_max(8) == 0xFA and valid_max(16) == 0xFAFF and valid_max(32) == 0xFAFFFFFF
    assert valid_max(2) == 1 and valid_max(4) == 13 and valid_max(1) == 1
    assert valid_max(8, NaRule.SIZE_FB_VALID) == 0xFB
    assert valid_max(8, NaRule.ADDRESS) == 253
    assert valid_max(4, NaRule.ALL_ONES) == 14
    assert valid_max(2, NaRule.NONE) == 3


def test_known_real_values() -> None:
    """0xFFFF speed from the cab controller is missing, not 255.996 km/h (cantools' value)."""
    ccvs1 = TABLE.by_name("CCVS1")
    sig = ccvs1.decode(bytes.fromhex("F3FFFFC3CCFFFFF0"))
    assert sig["WheelBasedVehicleSpeed"] is None
    assert sig["BrakeSwitch"] == 0  # released, valid from this source
    raw = ccvs1.cantools_message.decode(bytes.fromhex("F3FFFFC3CCFFFFF0"), decode_choices=False)
    assert raw["WheelBasedVehicleSpeed"] == pytest.approx(255.996, abs=1e-3)
    gear = TABLE.by_name("ETC2").decode(bytes.fromhex("FB0000FBFFFFFFFF"))
    assert gear["TransmissionCurrentGear"] == 126  # 251 = park: parameter specific, kept


@pytest.mark.parametrize("msg", list(TABLE), ids=[m.name for m in TABLE])
def test_extractors_agree_with_cantools(msg: CompiledMessage) -> None:
    """Compiled extractors == cantools Message.decode for every valid value."""
    rng = random.Random(msg.pgn)
    cm = msg.cantools_message
    for k in range(400):
        if k % 4 == 0:
            data = bytes(rng.randrange(256) for _ in range(msg.length))
        else:  # bias towards valid values: random raw per field within its valid range
            word = 0
            for f in msg.fields:
                word |= rng.randint(0, f.valid_max) << f.start
            word |= ((1 << (8 * msg.length)) - 1) & ~sum(f.mask << f.start for f in msg.fields)
            data = word.to_bytes(msg.length, "little")
        ours = msg.decode(data)
        ref = cm.decode(data, decode_choices=False, scaling=True)
        raw = cm.decode(data, decode_choices=False, scaling=False)
        assert raw == msg.raw_fields(data)
        for f in msg.fields:
            if raw[f.name] <= f.valid_max:
                assert ours[f.name] == ref[f.name], f.name
                assert type(ours[f.name]) is type(ref[f.name]), f.name
            else:
                assert ours[f.name] is None, f.name


def test_short_payload_missing_bytes_are_missing() -> None:
    ec1 = TABLE.by_name("EC1")
    data = bytes.fromhex(
        "A816B13052C2E81CB96022C7C044CB8057FFFF5504385E1446FA7DC7805786 00F702".replace(" ", "")
    )
    assert len(data) == 34
    sig = ec1.decode(data)
    assert sig["EngineReferenceTorque"] == 1109
    assert sig["EngineDefaultTorqueLimit"] == 759  # bytes 33-34
    assert sig["SupportVariableRateTSC1Message"] is None  # byte 35 not sent
    eec1 = TABLE.by_name("EEC1")
    assert eec1.decode(b"\x21\x9b\x9b\xdd\x2f")["EngineSpeed"] == pytest.approx(1531.625)
    assert eec1.decode(b"\x21\x9b\x9b\xdd\x2f")["SourceAddressOfControllingDevice"] is None
