"""TSC1 command types: the contract between controller/supervisor and the TSC1 encoder.

Encoding, checksum and decoding live in ``gateway.j1939.tsc1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class OverrideMode(IntEnum):
    """SPN 695 Engine Override Control Mode."""

    NO_OVERRIDE = 0  # hand control back
    SPEED_CONTROL = 1
    TORQUE_CONTROL = 2
    SPEED_TORQUE_LIMIT = 3


@dataclass(frozen=True, slots=True)
class Tsc1Command:
    """One TSC1 request in physical units. ``None`` fields are sent as not available."""

    mode: OverrideMode
    speed_rpm: float | None = None  # SPN 898 requested speed / speed limit [rpm]
    torque_pct: float | None = None  # SPN 518 (+4191) requested torque / limit [%]
    priority: int = 3  # SPN 897: 0 highest ... 3 lowest
    control_purpose: int = 31  # SPN 3350: 31 = temporary powertrain control
    speed_conditions: int = 0  # SPN 696 requested speed control conditions
    transmission_rate: int = 7  # SPN 3349: 7 = standard 10 ms

    @staticmethod
    def release() -> Tsc1Command:
        """The frame that ends control: override mode 00."""
        return Tsc1Command(OverrideMode.NO_OVERRIDE)
