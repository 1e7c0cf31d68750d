"""Not-available and error values (J1939-71 field-size rules) -> missing.

For a field of 8 bits or more the most significant byte decides: 0x00-0xFA valid,
0xFB parameter specific, 0xFC-0xFD reserved, 0xFE error, 0xFF not available.
For shorter fields: all ones = not available, all ones minus one = error (1-bit fields
carry no such code). Some fields use every raw value (TSC1 mode, NAME fields) or define
all ones minus one as a state (torque mode 14 "other"): the DBC says so per signal with
the ``J1939NotAvailable`` attribute.

Every rule reduces to one number per signal, the largest valid raw value, so the decode
hot path is a single comparison: ``raw <= valid_max``.
"""

from __future__ import annotations

from enum import Enum, IntEnum

from gateway.errors import DbcError

NA_ATTRIBUTE = "J1939NotAvailable"


class NaRule(Enum):
    """How a signal marks not-available / error (values of the DBC attribute)."""

    SIZE = "SizeRule"
    SIZE_FB_VALID = "SizeRuleFBValid"  # 0xFB is a real value (gear 251 = park)
    ADDRESS = "AddressRule"  # 0..253 valid, 254 null, 255 not available
    NONE = "NoRule"  # every raw value is meaningful
    ALL_ONES = "AllOnesRule"  # only all ones is "not available" (enums whose
    # all-ones-minus-one is a defined state, e.g. torque mode 14 "other")


class Availability(IntEnum):
    VALID = 0
    NOT_AVAILABLE = 1
    ERROR = 2
    RESERVED = 3  # 0xFB-0xFD in the top byte (parameter specific / reserved)


def valid_max(length: int, rule: NaRule = NaRule.SIZE) -> int:
    """Largest raw value of a ``length``-bit field that is a real measurement."""
    if length < 1:
        raise DbcError(f"signal length must be >= 1 bit, got {length}")
    all_ones = (1 << length) - 1
    if rule is NaRule.NONE or length == 1:
        return all_ones
    if rule is NaRule.ADDRESS:
        if length != 8:
            raise DbcError(f"AddressRule needs an 8-bit field, got {length} bits")
        return 0xFD
    if rule is NaRule.ALL_ONES:
        return all_ones - 1
    if length >= 8:
        top = 0xFB if rule is NaRule.SIZE_FB_VALID else 0xFA
        return ((top + 1) << (length - 8)) - 1
    return all_ones - 2


def classify(raw: int, length: int, rule: NaRule = NaRule.SIZE) -> Availability:
    """What a raw value means under the rule (for counts, tests and diagnostics)."""
    if raw <= valid_max(length, rule):
        return Availability.VALID
    if rule is NaRule.ADDRESS or rule is NaRule.ALL_ONES:
        return Availability.NOT_AVAILABLE  # 254 null address, 255 / all ones not available
    if length >= 8:
        top = raw >> (length - 8)
        if top == 0xFF:
            return Availability.NOT_AVAILABLE
        if top == 0xFE:
            return Availability.ERROR
        return Availability.RESERVED
    all_ones = (1 << length) - 1
    return Availability.NOT_AVAILABLE if raw == all_ones else Availability.ERROR


def rule_from_attribute(value: object) -> NaRule:
    """The rule named by a DBC attribute value (enum index or choice string)."""
    if value is None:
        return NaRule.SIZE
    if isinstance(value, str):
        for rule in NaRule:
            if rule.value == value:
                return rule
        raise DbcError(f"unknown {NA_ATTRIBUTE} value {value!r}")
    choices = list(NaRule)
    index = int(value)  # type: ignore[call-overload]
    if not 0 <= index < len(choices):
        raise DbcError(f"{NA_ATTRIBUTE} index {index} out of range")
    return choices[index]


def not_available_raw(length: int, rule: NaRule = NaRule.SIZE) -> int:
    """The raw value that says "not available" for a field (all ones)."""
    del rule  # every rule uses all ones for "not available" where it has one
    return (1 << length) - 1


def error_raw(length: int, rule: NaRule = NaRule.SIZE) -> int | None:
    """The raw value that says "error", or None when the field has no error code."""
    if rule is NaRule.NONE or length == 1:
        return None
    if rule is NaRule.ADDRESS or rule is NaRule.ALL_ONES:
        return None
    if length >= 8:
        return (0xFE << (length - 8)) | ((1 << (length - 8)) - 1)
    return (1 << length) - 2
