"""29-bit identifiers: parse/build round trips, checked against cantools.j1939."""

from __future__ import annotations

import cantools.j1939 as cj
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.errors import EncodeError
from gateway.j1939.ids import build_id, is_pdu1, parse_id, pgn_of

# (identifier, priority, pgn, sa, da) from real traffic and the facts sheet
CASES = [
    (0x0CF00400, 3, 61444, 0x00, None),  # EEC1 from the engine
    (0x0CF00300, 3, 61443, 0x00, None),  # EEC2
    (0x18FEF100, 6, 65265, 0x00, None),  # CCVS1 from the engine
    (0x18FEF131, 6, 65265, 0x31, None),  # CCVS1 from the cab controller
    (0x18F00503, 6, 61445, 0x03, None),  # ETC2 from the transmission
    (0x0C000003, 3, 0, 0x03, 0x00),  # TSC1 transmission -> engine
    (0x0C00000B, 3, 0, 0x0B, 0x00),  # injected TSC1
    (0x00000000, 0, 0, 0x00, 0x00),  # the DoS flood identifier
    (0x1CECFF00, 7, 0xEC00, 0x00, 0xFF),  # TP.CM BAM
    (0x1CEBFF00, 7, 0xEB00, 0x00, 0xFF),  # TP.DT
    (0x18EAFF31, 6, 0xEA00, 0x31, 0xFF),  # request to global
    (0x18EEFF80, 6, 0xEE00, 0x80, 0xFF),  # address claimed
    (0x0C010305, 3, 0x0100, 0x05, 0x03),  # TC1, PDU1 to the transmission
    (0x19FEF100, 6, 0x1FEF1, 0x00, None),  # data page 1
    (0x1BEA1234, 6, 0x3EA00, 0x34, 0x12),  # EDP + DP set, PDU1
    (0x1FFFFFFF, 7, 0x3FFFF, 0xFF, None),
]


@pytest.mark.parametrize(("arb", "prio", "pgn", "sa", "da"), CASES)
def test_parse_matches_facts_and_cantools(
    arb: int, prio: int, pgn: int, sa: int, da: int | None
) -> None:
    j = parse_id(arb)
    assert (j.priority, j.pgn, j.sa, j.da) == (prio, pgn, sa, da)
    assert pgn_of(arb) == pgn
    ref = cj.frame_id_unpack(arb)
    assert j.priority == ref.priority
    assert j.pf == ref.pdu_format and j.ps == ref.pdu_specific and j.sa == ref.source_address
    assert j.dp == ref.data_page
    assert j.pgn == cj.pgn_from_frame_id(arb)
    assert build_id(j.priority, j.pgn, j.sa, j.da) == arb


@given(st.integers(min_value=0, max_value=0x1FFFFFFF))
@settings(max_examples=1000, deadline=None)
def test_round_trip_random(arb: int) -> None:
    j = parse_id(arb)
    ref = cj.frame_id_unpack(arb)
    assert j.pgn == cj.pgn_from_frame_id(arb)
    assert (j.priority, j.dp, j.pf, j.ps, j.sa) == (
        ref.priority,
        ref.data_page,
        ref.pdu_format,
        ref.pdu_specific,
        ref.source_address,
    )
    assert (j.da is None) == (ref.pdu_format >= 240)
    assert is_pdu1(j.pgn) == (ref.pdu_format < 240)
    # rebuilding gives the identifier back, and cantools packs the same
    assert build_id(j.priority, j.pgn, j.sa, j.da) == arb
    assert (
        cj.frame_id_pack(
            ref.priority,
            ref.reserved,
            ref.data_page,
            ref.pdu_format,
            ref.pdu_specific,
            ref.source_address,
        )
        == arb
    )


@given(
    st.integers(0, 7),
    st.integers(0, 1),
    st.integers(0, 1),
    st.integers(0, 255),
    st.integers(0, 255),
    st.integers(0, 255),
)
@settings(max_examples=500, deadline=None)
def test_build_matches_cantools_pack(
    prio: int, edp: int, dp: int, pf: int, ps: int, sa: int
) -> None:
    pgn = (edp << 17) | (dp << 16) | (pf << 8) | (ps if pf >= 240 else 0)
    da = ps if pf < 240 else None
    assert build_id(prio, pgn, sa, da) == cj.frame_id_pack(prio, edp, dp, pf, ps, sa)


def test_pdu1_default_destination_is_global() -> None:
    assert build_id(6, 0xEA00, 0x80) == 0x18EAFF80


@pytest.mark.parametrize(
    "args",
    [
        (8, 0, 0),
        (-1, 0, 0),
        (3, 0x40000, 0),
        (3, 0, 256),
        (3, 0, -1),
        (3, 0xEA01, 0),
        (3, 0, 0, 256),
        (6, 0xFEF1, 0, 0x12),
    ],
)
def test_build_rejects_bad_fields(args: tuple[int, ...]) -> None:
    with pytest.raises(EncodeError):
        build_id(*args)
