"""Frame packers compiled once from the project's DBC, for the virtual ECUs' hot loop.

``cantools`` ``Message.encode`` needs a dict of every signal and checks ranges (about
5-10 microseconds a frame here); a simulated truck sends about 120 frames per simulated
second, so the rig packs frames with :class:`FramePacker`: for one DBC message and a
fixed tuple of signal names it generates, once, a small function with the shifts, masks,
scales and offsets inlined, which packs a tuple of physical values with a few integer
operations (about half the cost of cantools, without building a dict of every signal).
Everything not given is sent as "not available" (all
ones), like a real ECU that does not support a
parameter. ``None`` as a value also means not available.

Values are quantised exactly as the DBC says (round to the nearest raw step) and clamped
into the valid range of the field (for fields of 8 bits or more the most significant
byte stays <= 0xFA; shorter fields stay below the all-ones N/A code minus one), so the
rig never sends an error or N/A code by accident. ``tests/replay/truck/test_ecus_frames.py`` checks
parity with ``cantools`` ``encode_message``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path

import cantools.database
import numpy as np
from cantools.database.can import Database, Message, Signal
from numpy.typing import ArrayLike

from gateway.errors import DbcError, EncodeError
from gateway.j1939.pgn_table import DEFAULT_DBC

DBC_PATH = DEFAULT_DBC  # the one DBC the gateway decodes with


@cache
def load_dbc(path: Path = DBC_PATH) -> Database:
    """The project's J1939 DBC, parsed once per process."""
    try:
        db = cantools.database.load_file(str(path), strict=False)
    except (OSError, ValueError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise DbcError(f"cannot load DBC {path}: {exc}") from exc
    if not isinstance(db, Database):
        raise DbcError(f"{path} is not a CAN database")
    return db


def _max_valid_raw(length: int) -> int:
    if length >= 8:
        return ((0xFA + 1) << (length - 8)) - 1
    if length == 1:
        return 1
    return (1 << length) - 2  # all ones = N/A; callers may send "error" only on purpose


def max_raw(sig: Signal) -> int:
    """Largest raw value the rig sends for a signal: the DBC's declared maximum, never
    beyond the J1939 valid range of the field size."""
    top = _max_valid_raw(sig.length)
    if sig.maximum is not None:
        top = min(top, round((float(sig.maximum) - float(sig.offset)) / float(sig.scale)))
    return max(top, 0)


def quantize(values: ArrayLike, sig: Signal) -> np.ndarray:
    """Vectorised twin of :meth:`FramePacker.pack` plus decoding: the physical values a
    receiver decodes from what the rig sends (NaN stays NaN = not available)."""
    x = np.asarray(values, dtype=np.float64)
    scale, offset = float(sig.scale), float(sig.offset)
    raw = np.floor((x - offset) * (1.0 / scale) + 0.5)
    raw = np.clip(raw, 0, max_raw(sig))
    return raw * scale + offset


def signal(message_name: str, signal_name: str, db: Database | None = None) -> Signal:
    """A signal of the project's DBC by message and signal name."""
    db = db or load_dbc()
    try:
        return db.get_message_by_name(message_name).get_signal_by_name(signal_name)
    except KeyError as exc:
        raise DbcError(f"DBC has no signal {message_name}.{signal_name}") from exc


class FramePacker:
    """Pack physical values for ``names`` (in that order) into one DBC message's bytes."""

    __slots__ = ("_fields", "_template", "length", "message", "names", "pack")

    def __init__(self, message: Message, names: Sequence[str]) -> None:
        self.message = message
        self.names = tuple(names)
        self.length = message.length
        template = (1 << (8 * message.length)) - 1  # every field N/A
        fields: list[tuple[int, int, float, float, int, int]] = []
        by_name = {s.name: s for s in message.signals}
        for name in self.names:
            sig = by_name.get(name)
            if sig is None:
                raise DbcError(f"DBC message {message.name} has no signal {name!r}")
            if sig.byte_order != "little_endian" or sig.is_signed:
                raise DbcError(f"{message.name}.{name}: only unsigned Intel signals supported")
            mask = (1 << sig.length) - 1
            fields.append(
                (
                    sig.start,
                    mask,
                    1.0 / float(sig.scale),
                    float(sig.offset),
                    sig.length,
                    max_raw(sig),
                )
            )
        self._fields = tuple(fields)
        self._template = template
        # the hot-loop packer: generated once with every constant inlined
        self.pack: Callable[[Sequence[float | int | None]], bytes] = self._compile()

    def _compile(self) -> Callable[[Sequence[float | int | None]], bytes]:
        """``pack``: :meth:`pack_reference` unrolled, with every constant inlined."""
        n = len(self._fields)
        lines = [
            "def pack(values):",
            f"    if len(values) != {n}:",
            f"        raise EncodeError('{self.message.name}: expected {n} values')",
        ]
        lines.append(
            "    " + ", ".join(f"v{i}" for i in range(n)) + ("," if n == 1 else "") + " = values"
        )
        lines.append(f"    w = {self._template}")
        for i, (start, mask, inv_scale, offset, _length, top) in enumerate(self._fields):
            lines += [
                f"    if v{i} is not None and v{i} == v{i}:",
                f"        r = int((v{i} - {offset!r}) * {inv_scale!r} + 0.5)",
                "        if r < 0:",
                "            r = 0",
                f"        elif r > {top}:",
                f"            r = {top}",
                f"        w = (w & {~(mask << start) & self._template}) | (r << {start})",
            ]
        lines.append(f"    return w.to_bytes({self.length}, 'little')")
        scope: dict[str, object] = {"EncodeError": EncodeError}
        exec(compile("\n".join(lines), f"<packer {self.message.name}>", "exec"), scope)
        return scope["pack"]  # type: ignore[return-value]

    def pack_reference(self, values: Sequence[float | int | None]) -> bytes:
        """Bytes of the message with ``values`` (physical units, None = not available).

        The plain loop that ``pack`` (generated code, same results; tested) unrolls."""
        word = self._template
        for (start, mask, inv_scale, offset, _length, max_raw), value in zip(
            self._fields, values, strict=True
        ):
            if value is None:
                continue
            raw = int((value - offset) * inv_scale + 0.5) if value == value else -1
            if raw < 0:
                if value != value:  # NaN: not available
                    continue
                raw = 0
            elif raw > max_raw:
                raw = max_raw
            word &= ~(mask << start)
            word |= raw << start
        return word.to_bytes(self.length, "little")

    def pack_raw(self, raws: Sequence[int | None]) -> bytes:
        """Bytes from raw field values (no scaling; for N/A or error codes on purpose)."""
        word = self._template
        for (start, mask, *_), raw in zip(self._fields, raws, strict=True):
            if raw is None:
                continue
            if not 0 <= raw <= mask:
                raise EncodeError(f"{self.message.name}: raw value {raw} outside field")
            word &= ~(mask << start)
            word |= raw << start
        return word.to_bytes(self.length, "little")


def packer(message_name: str, names: Sequence[str], db: Database | None = None) -> FramePacker:
    """A packer for a message of the project's DBC by name."""
    db = db or load_dbc()
    try:
        msg = db.get_message_by_name(message_name)
    except KeyError as exc:
        raise DbcError(f"DBC has no message {message_name!r}") from exc
    return FramePacker(msg, names)
