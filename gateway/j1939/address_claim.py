"""J1939-81 address claiming: the NAME, and a claim state machine that takes time.

The state machine owns no bus: ``start``, ``on_frame`` and ``poll`` return the frames to
send, as ``(arbitration_id, data)``. Behaviour:
- at start it claims its preferred address (Address Claimed, PGN 60928, to global) and
  may send other traffic 250 ms later if nobody contests;
- it answers requests for address claim (PGN 59904, data ``00 EE 00``) sent to the
  global address or to its own address;
- a claim for its address from another NAME is a contest: the lower NAME wins. The
  winner re-claims; the loser, if arbitrary-address capable, claims the next free
  address of the self-configurable range (128-247), else sends "cannot claim" (Address
  Claimed from the null address 254) after a pseudo-random delay of 0-153 ms derived
  from its NAME (deterministic, so tests do not depend on luck).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum

from gateway.errors import EncodeError, InputFormatError
from gateway.j1939 import pgns
from gateway.j1939.ids import GLOBAL_ADDRESS, NULL_ADDRESS, build_id

CLAIM_WAIT_S = 0.250
CANNOT_CLAIM_DELAY_STEP_S = 0.0006  # 0..255 steps -> 0..153 ms
AC_PRIORITY = 6
REQUEST_PRIORITY = 6
SELF_CONFIGURABLE = range(128, 248)
REQUEST_FOR_CLAIM = bytes((0x00, 0xEE, 0x00))

TxFrame = tuple[int, bytes]

_FIELDS = (
    # name, bit offset, bits
    ("identity_number", 0, 21),
    ("manufacturer_code", 21, 11),
    ("ecu_instance", 32, 3),
    ("function_instance", 35, 5),
    ("function", 40, 8),
    ("reserved", 48, 1),
    ("vehicle_system", 49, 7),
    ("vehicle_system_instance", 56, 4),
    ("industry_group", 60, 3),
    ("arbitrary_address_capable", 63, 1),
)


@dataclass(frozen=True, slots=True)
class Name:
    """The 64-bit J1939 NAME (little-endian on the bus). Lower value = higher priority."""

    identity_number: int = 0
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 0
    arbitrary_address_capable: bool = False
    reserved: int = 0

    def __post_init__(self) -> None:
        for field_name, _offset, bits in _FIELDS:
            value = int(getattr(self, field_name))
            if not 0 <= value < (1 << bits):
                raise EncodeError(f"NAME {field_name} must be 0..{(1 << bits) - 1}, got {value}")

    def to_int(self) -> int:
        value = 0
        for field_name, offset, _bits in _FIELDS:
            value |= int(getattr(self, field_name)) << offset
        return value

    def to_bytes(self) -> bytes:
        return self.to_int().to_bytes(8, "little")

    @classmethod
    def from_int(cls, value: int) -> Name:
        if not 0 <= value < (1 << 64):
            raise InputFormatError(f"NAME must be a 64-bit value, got {value:#x}")
        kw: dict[str, int | bool] = {}
        for field_name, offset, bits in _FIELDS:
            kw[field_name] = (value >> offset) & ((1 << bits) - 1)
        kw["arbitrary_address_capable"] = bool(kw["arbitrary_address_capable"])
        return cls(**kw)  # type: ignore[arg-type]

    @classmethod
    def from_bytes(cls, data: bytes) -> Name:
        if len(data) != 8:
            raise InputFormatError(f"NAME needs 8 bytes, got {len(data)}")
        return cls.from_int(int.from_bytes(data, "little"))


class ClaimState(Enum):
    IDLE = "idle"  # not started
    CLAIMING = "claiming"  # claim sent, waiting 250 ms for contests
    CLAIMED = "claimed"  # address owned, normal traffic allowed
    CANNOT_CLAIM = "cannot_claim"  # no address: only cannot-claim answers


def address_claimed_frame(name: Name, sa: int) -> TxFrame:
    return build_id(AC_PRIORITY, pgns.ADDRESS_CLAIMED, sa, GLOBAL_ADDRESS), name.to_bytes()


def request_for_address_claim(sa: int = NULL_ADDRESS, da: int = GLOBAL_ADDRESS) -> TxFrame:
    """Request (PGN 59904) for Address Claimed, data ``00 EE 00``."""
    return build_id(REQUEST_PRIORITY, pgns.REQUEST, sa, da), REQUEST_FOR_CLAIM


class AddressClaimer:
    """One node's J1939-81 claim procedure; time is an argument everywhere."""

    def __init__(
        self,
        name: Name,
        preferred_address: int,
        *,
        address_range: Iterable[int] = SELF_CONFIGURABLE,
    ) -> None:
        if not 0 <= preferred_address <= 253:
            raise EncodeError(f"preferred address must be 0..253, got {preferred_address}")
        self.name = name
        self._name_int = name.to_int()
        self.preferred_address = preferred_address
        self.address_range = tuple(a for a in address_range if 0 <= a <= 253)
        self.state = ClaimState.IDLE
        self._address: int | None = None
        self._claim_t = float("-inf")
        self._others: dict[int, int] = {}  # address -> NAME of other nodes (<= 254 entries)
        self._lost: set[int] = set()
        self._scheduled: list[tuple[float, TxFrame]] = []
        self.contests_won = 0
        self.contests_lost = 0

    # -- queries -----------------------------------------------------------------------
    @property
    def address(self) -> int | None:
        """The address being claimed or held (None when idle or unable to claim)."""
        return self._address

    def can_send(self, t: float) -> bool:
        """True once the address is claimed and 250 ms have passed without a contest."""
        self._settle(t)
        return self.state is ClaimState.CLAIMED

    def known_addresses(self) -> dict[int, Name]:
        return {a: Name.from_int(n) for a, n in self._others.items()}

    # -- inputs ------------------------------------------------------------------------
    def start(self, t: float) -> list[TxFrame]:
        self._lost.clear()
        return self._claim(t, self.preferred_address)

    def poll(self, t: float) -> list[TxFrame]:
        """Advance timers: the 250 ms wait and scheduled cannot-claim frames."""
        self._settle(t)
        if not self._scheduled:
            return []
        due = [f for when, f in self._scheduled if when <= t]
        self._scheduled = [(when, f) for when, f in self._scheduled if when > t]
        return due

    def on_frame(self, t: float, arbitration_id: int, data: bytes) -> list[TxFrame]:
        """Feed every received frame; returns frames to send in reply."""
        self._settle(t)
        ps = (arbitration_id >> 8) & 0xFF
        sa = arbitration_id & 0xFF
        edp_dp_pf = (arbitration_id >> 16) & 0x3FF  # PDU1 PGNs: PS is the destination
        if edp_dp_pf == (pgns.REQUEST >> 8):
            for_us = ps == GLOBAL_ADDRESS or (self._address is not None and ps == self._address)
            if for_us and bytes(data[:3]) == REQUEST_FOR_CLAIM:
                return self._answer_request(t)
            return []
        if edp_dp_pf == (pgns.ADDRESS_CLAIMED >> 8) and len(data) == 8:
            return self._on_claim(t, sa, int.from_bytes(data, "little"))
        return []

    # -- internals ---------------------------------------------------------------------
    def _settle(self, t: float) -> None:
        if self.state is ClaimState.CLAIMING and t - self._claim_t >= CLAIM_WAIT_S:
            self.state = ClaimState.CLAIMED

    def _claim(self, t: float, address: int) -> list[TxFrame]:
        self._address = address
        self.state = ClaimState.CLAIMING
        self._claim_t = t
        return [address_claimed_frame(self.name, address)]

    def _answer_request(self, t: float) -> list[TxFrame]:
        if self.state is ClaimState.IDLE:
            return []
        if self.state is ClaimState.CANNOT_CLAIM:
            return self._cannot_claim(t)
        assert self._address is not None
        return [address_claimed_frame(self.name, self._address)]

    def _cannot_claim(self, t: float) -> list[TxFrame]:
        delay = (self.name.identity_number & 0xFF) * CANNOT_CLAIM_DELAY_STEP_S
        frame = address_claimed_frame(self.name, NULL_ADDRESS)
        if delay <= 0:
            return [frame]
        self._scheduled.append((t + delay, frame))
        return []

    def _on_claim(self, t: float, sa: int, other: int) -> list[TxFrame]:
        if sa == NULL_ADDRESS:
            return []  # somebody else's cannot-claim
        if other == self._name_int:
            return []  # our own claim seen again
        if len(self._others) < 254 or sa in self._others:
            # a NAME moving to a new address frees its old one
            for addr in [a for a, n in self._others.items() if n == other]:
                del self._others[addr]
            self._others[sa] = other
        if self._address is None or sa != self._address or self.state is ClaimState.IDLE:
            return []
        if self._name_int < other:
            self.contests_won += 1
            return [address_claimed_frame(self.name, self._address)]
        self.contests_lost += 1
        self._lost.add(self._address)
        if self.name.arbitrary_address_capable:
            for candidate in self.address_range:
                if candidate not in self._others and candidate not in self._lost:
                    return self._claim(t, candidate)
        self._address = None
        self.state = ClaimState.CANNOT_CLAIM
        return self._cannot_claim(t)
