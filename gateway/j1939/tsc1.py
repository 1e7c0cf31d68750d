"""TSC1 (PGN 0): encode every field, message counter, J1939-71 checksum; decode and verify.

Layout (byte.bit counted from 1):
1.1-2 override control mode (SPN 695), 1.3-4 requested speed control conditions (696),
1.5-6 override control mode priority (897), 1.7-8 reserved (1s);
2-3 requested speed / speed limit (898), 0.125 rpm; 4 requested torque / limit (518),
1 %, -125; 5.1-3 transmission rate (3349); 5.4-8 control purpose (3350);
6.1-4 requested torque fractional (4191), 0.125 %, 6.5-8 reserved; 7 reserved;
8.1-4 message counter (4206), 8.5-8 message checksum (4207).

Checksum: ``S = sum(bytes 1..7) + (counter & 0x0F) + the four identifier bytes``,
``checksum = (((S >> 6) & 3) + (S >> 3) + S) & 7``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gateway.errors import EncodeError
from gateway.j1939 import pgns
from gateway.j1939.ids import ID_MASK, build_id, parse_id
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command

SPEED_SCALE = 0.125  # rpm/bit
SPEED_MAX_RPM = 0xFAFF * SPEED_SCALE  # 8031.875
TORQUE_OFFSET = -125.0
TORQUE_MIN_PCT = -125.0
TORQUE_MAX_PCT = 125.0
FRACTION_SCALE = 0.125  # %/bit
COUNTER_MODULO = 8
NA4 = 0xF
ENGINE_ADDRESS = 0x00
DEFAULT_PRIORITY = 3


def tsc1_checksum(arbitration_id: int, data7: bytes, counter: int) -> int:
    """J1939-71 TSC1 checksum (0..7) over bytes 1-7, the counter and the identifier."""
    if len(data7) < 7:
        raise EncodeError(f"TSC1 checksum needs 7 data bytes, got {len(data7)}")
    s = (
        sum(data7[:7])
        + (counter & 0x0F)
        + (arbitration_id & 0xFF)
        + ((arbitration_id >> 8) & 0xFF)
        + ((arbitration_id >> 16) & 0xFF)
        + ((arbitration_id >> 24) & 0xFF)
    )
    return (((s >> 6) & 3) + (s >> 3) + s) & 7


def _check_int(name: str, value: int, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise EncodeError(f"TSC1 {name} must be an integer {lo}..{hi}, got {value!r}")
    return value


def encode_tsc1(
    cmd: Tsc1Command, counter: int, sa: int, da: int = ENGINE_ADDRESS, priority: int = 3
) -> tuple[int, bytes]:
    """Build one TSC1 frame: (29-bit identifier, 8 data bytes). Raises EncodeError."""
    try:
        mode = OverrideMode(cmd.mode)
    except ValueError:
        raise EncodeError(f"TSC1 override mode must be 0..3, got {cmd.mode!r}") from None
    _check_int("counter", counter, 0, COUNTER_MODULO - 1)
    _check_int("source address", sa, 0, 253)
    _check_int("destination address", da, 0, 255)
    _check_int("identifier priority", priority, 0, 7)
    _check_int("override priority", cmd.priority, 0, 3)
    _check_int("speed control conditions", cmd.speed_conditions, 0, 3)
    _check_int("transmission rate", cmd.transmission_rate, 0, 7)
    _check_int("control purpose", cmd.control_purpose, 0, 31)
    if mode is OverrideMode.SPEED_CONTROL and cmd.speed_rpm is None:
        raise EncodeError("TSC1 speed control needs speed_rpm")
    if mode is OverrideMode.TORQUE_CONTROL and cmd.torque_pct is None:
        raise EncodeError("TSC1 torque control needs torque_pct")
    if mode is OverrideMode.SPEED_TORQUE_LIMIT and cmd.speed_rpm is None and cmd.torque_pct is None:
        raise EncodeError("TSC1 speed/torque limit needs speed_rpm or torque_pct")

    if cmd.speed_rpm is None:
        speed_raw = 0xFFFF
    else:
        speed = float(cmd.speed_rpm)
        if not math.isfinite(speed) or not 0.0 <= speed <= SPEED_MAX_RPM:
            raise EncodeError(f"TSC1 speed must be 0..{SPEED_MAX_RPM} rpm, got {cmd.speed_rpm!r}")
        speed_raw = round(speed / SPEED_SCALE)
    if cmd.torque_pct is None:
        torque_raw, fraction_raw = 0xFF, NA4
    else:
        torque = float(cmd.torque_pct)
        if not math.isfinite(torque) or not TORQUE_MIN_PCT <= torque <= TORQUE_MAX_PCT:
            raise EncodeError(
                f"TSC1 torque must be {TORQUE_MIN_PCT}..{TORQUE_MAX_PCT} %, got {cmd.torque_pct!r}"
            )
        eighths = round((torque - TORQUE_OFFSET) / FRACTION_SCALE)  # 0..2000
        torque_raw, fraction_raw = divmod(eighths, 8)

    data = bytearray(8)
    data[0] = mode | (cmd.speed_conditions << 2) | (cmd.priority << 4) | 0xC0
    data[1] = speed_raw & 0xFF
    data[2] = speed_raw >> 8
    data[3] = torque_raw
    data[4] = cmd.transmission_rate | (cmd.control_purpose << 3)
    data[5] = fraction_raw | 0xF0
    data[6] = 0xFF
    arbitration_id = build_id(priority, pgns.TSC1, sa, da)
    checksum = tsc1_checksum(arbitration_id, data, counter)
    data[7] = counter | (checksum << 4)
    return arbitration_id, bytes(data)


def checksum_status(arbitration_id: int, data: bytes) -> bool | None:
    """True/False when the checksum field holds a checksum, None when it is N/A (0xF)."""
    if len(data) < 8:
        return None
    field = data[7] >> 4
    if field == NA4:
        return None
    return field == tsc1_checksum(arbitration_id, data, data[7] & 0x0F)


@dataclass(frozen=True, slots=True)
class Tsc1Frame:
    """A received TSC1, with every field (None where not available)."""

    sa: int
    da: int
    id_priority: int
    mode: OverrideMode
    speed_conditions: int
    override_priority: int
    speed_rpm: float | None
    torque_pct: float | None
    transmission_rate: int
    control_purpose: int
    counter: int | None
    checksum: int | None
    checksum_ok: bool | None

    def command(self) -> Tsc1Command:
        return Tsc1Command(
            mode=self.mode,
            speed_rpm=self.speed_rpm,
            torque_pct=self.torque_pct,
            priority=self.override_priority,
            control_purpose=self.control_purpose,
            speed_conditions=self.speed_conditions,
            transmission_rate=self.transmission_rate,
        )


def decode_tsc1(arbitration_id: int, data: bytes) -> Tsc1Frame:
    """Decode a TSC1 frame and verify its checksum (``checksum_ok`` None when N/A).

    Raises EncodeError for frames that are not TSC1 at all or shorter than 8 bytes.
    """
    if not 0 <= arbitration_id <= ID_MASK:
        raise EncodeError(f"not a 29-bit identifier: {arbitration_id:#x}")
    jid = parse_id(arbitration_id)
    if jid.pgn != pgns.TSC1:
        raise EncodeError(f"identifier {arbitration_id:#010x} is PGN {jid.pgn}, not TSC1")
    if len(data) < 8:
        raise EncodeError(f"TSC1 needs 8 data bytes, got {len(data)}")
    b0 = data[0]
    speed_raw = data[1] | (data[2] << 8)
    speed = speed_raw * SPEED_SCALE if speed_raw <= 0xFAFF else None
    fraction_raw = data[5] & 0x0F
    torque: float | None
    if data[3] <= 0xFA:
        torque = data[3] + TORQUE_OFFSET
        if fraction_raw <= 7:
            torque += fraction_raw * FRACTION_SCALE
    else:
        torque = None
    counter_raw = data[7] & 0x0F
    checksum_raw = data[7] >> 4
    return Tsc1Frame(
        sa=jid.sa,
        da=jid.ps,
        id_priority=jid.priority,
        mode=OverrideMode(b0 & 0x3),
        speed_conditions=(b0 >> 2) & 0x3,
        override_priority=(b0 >> 4) & 0x3,
        speed_rpm=speed,
        torque_pct=torque,
        transmission_rate=data[4] & 0x7,
        control_purpose=data[4] >> 3,
        counter=counter_raw if counter_raw < COUNTER_MODULO else None,
        checksum=checksum_raw if checksum_raw != NA4 else None,
        checksum_ok=checksum_status(arbitration_id, data),
    )


class Tsc1Counter:
    """Message counter 0..7, wrapping; ``next()`` gives the counter for the next frame."""

    __slots__ = ("_value",)

    def __init__(self, start: int = 0) -> None:
        self._value = _check_int("counter", start, 0, COUNTER_MODULO - 1)

    def next(self) -> int:
        value = self._value
        self._value = (value + 1) % COUNTER_MODULO
        return value
