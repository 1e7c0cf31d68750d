"""One exception tree for the whole product (like python-can's CanError family).

The CLI turns any ``NpcError`` into one clear line on stderr and a non-zero exit;
``--debug`` shows the traceback.
"""

from __future__ import annotations


class NpcError(Exception):
    """Base of every error the product raises on purpose."""

    exit_code = 1


class ConfigError(NpcError):
    """Invalid configuration or command-line input: names the key and what was expected."""

    exit_code = 2


class InputFormatError(NpcError):
    """A log or data file could not be read: says what was expected and what came."""


class DbcError(NpcError):
    """The DBC is missing or does not define what the gateway needs."""


class EncodeError(NpcError):
    """A frame could not be built (value out of range, unknown field)."""


class RecordingError(NpcError):
    """A recording could not be opened, written or read (damage is described)."""


class ModelError(NpcError):
    """A model file is missing, corrupt or lacks required metadata."""


class BusError(NpcError):
    """The CAN bus could not be opened or failed while running."""
