"""29-bit J1939 identifiers: parse and build priority, PGN, source and destination address.

Layout (J1939-21): ``priority(3) | EDP(1) | DP(1) | PF(8) | PS(8) | SA(8)``.
PF < 240 is PDU1: PS is a destination address and is not part of the PGN.
PF >= 240 is PDU2: PS is a group extension and is part of the PGN.
The PGN here is 18 bits, ``EDP<<17 | DP<<16 | PF<<8 | PS-or-0``, as in ``cantools.j1939``.
"""

from __future__ import annotations

from typing import NamedTuple

from gateway.errors import EncodeError

ID_MASK = 0x1FFFFFFF
PGN_MASK = 0x3FFFF
GLOBAL_ADDRESS = 0xFF
NULL_ADDRESS = 0xFE
PDU2_MIN_PF = 240


class J1939Id(NamedTuple):
    priority: int
    pgn: int
    sa: int
    da: int | None  # None for PDU2 (broadcast by definition)
    dp: int
    pf: int
    ps: int


def pgn_of(arbitration_id: int) -> int:
    """The PGN of a 29-bit identifier (cheap: no tuple built)."""
    pf = (arbitration_id >> 16) & 0xFF
    if pf < PDU2_MIN_PF:
        return (arbitration_id >> 8) & 0x3FF00
    return (arbitration_id >> 8) & PGN_MASK


def is_pdu1(pgn: int) -> bool:
    """True when the PGN is destination-specific (PF < 240)."""
    return ((pgn >> 8) & 0xFF) < PDU2_MIN_PF


def parse_id(arbitration_id: int) -> J1939Id:
    """Split a 29-bit identifier into its J1939 fields.

    Bits above 29 are ignored (callers that must reject them check ``ID_MASK`` first).
    """
    priority = (arbitration_id >> 26) & 0x7
    pf = (arbitration_id >> 16) & 0xFF
    ps = (arbitration_id >> 8) & 0xFF
    sa = arbitration_id & 0xFF
    dp = (arbitration_id >> 24) & 0x1
    if pf < PDU2_MIN_PF:
        return J1939Id(priority, (arbitration_id >> 8) & 0x3FF00, sa, ps, dp, pf, ps)
    return J1939Id(priority, (arbitration_id >> 8) & PGN_MASK, sa, None, dp, pf, ps)


def build_id(priority: int, pgn: int, sa: int, da: int | None = None) -> int:
    """Build a 29-bit identifier. For PDU1 PGNs ``da`` goes into PS (default global 0xFF).

    Raises EncodeError for out-of-range fields, a PDU1 PGN whose low byte is not zero, or a
    destination address given for a PDU2 PGN that does not match its group extension.
    """
    if not 0 <= priority <= 7:
        raise EncodeError(f"J1939 priority must be 0..7, got {priority}")
    if not 0 <= pgn <= PGN_MASK:
        raise EncodeError(f"PGN must be 0..{PGN_MASK}, got {pgn}")
    if not 0 <= sa <= 0xFF:
        raise EncodeError(f"source address must be 0..255, got {sa}")
    if is_pdu1(pgn):
        if pgn & 0xFF:
            raise EncodeError(f"PDU1 PGN {pgn:#x} must have PS = 0 (the DA goes there)")
        dest = GLOBAL_ADDRESS if da is None else da
        if not 0 <= dest <= 0xFF:
            raise EncodeError(f"destination address must be 0..255, got {dest}")
        return (priority << 26) | (pgn << 8) | (dest << 8) | sa
    if da is not None and da != GLOBAL_ADDRESS:
        raise EncodeError(f"PGN {pgn:#x} is PDU2 (broadcast): no destination address {da:#x}")
    return (priority << 26) | (pgn << 8) | sa
