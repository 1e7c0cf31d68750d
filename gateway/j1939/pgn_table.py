"""PGN -> message table, with field extractors compiled from the DBC once at load time.

cantools matches messages by whole identifier only; J1939 traffic sends one PGN at
several priorities and from several source addresses, so the gateway looks messages up
by PGN. Each message is compiled into plain tuples (shift, mask, largest valid raw value,
scale, offset) so that decoding a frame is one ``int.from_bytes`` and a shift, a mask and
a comparison per signal; the result agrees with ``cantools`` ``Message.decode`` on every
valid value (tested) and turns not-available / error values into ``None``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cantools
import cantools.j1939

from gateway.errors import DbcError
from gateway.j1939.ids import is_pdu1
from gateway.j1939.na import NA_ATTRIBUTE, NaRule, rule_from_attribute, valid_max

log = logging.getLogger(__name__)

_REPO_DBC = Path(__file__).resolve().parents[2] / "dbc" / "npc_j1939.dbc"
# In a checkout the DBC lives in dbc/; an installed wheel carries it as package data
# (gateway/data/npc_j1939.dbc is a link to dbc/ that setuptools copies as a file).
_PACKAGED_DBC = Path(__file__).resolve().parents[1] / "data" / "npc_j1939.dbc"
DEFAULT_DBC = _REPO_DBC if _REPO_DBC.is_file() else _PACKAGED_DBC


@dataclass(frozen=True, slots=True)
class SignalField:
    """One signal as the decoder sees it (all derived from the DBC at load time)."""

    name: str
    spn: int | None
    start: int  # DBC start bit (little-endian: LSB position)
    length: int
    mask: int
    valid_max: int  # raw values above this are not available / error
    scale: float
    offset: float
    is_signed: bool
    unit: str | None
    minimum: float | None
    maximum: float | None
    rule: NaRule
    end_byte: int  # bytes needed to hold the field

    def physical(self, raw: int) -> float | None:
        """Raw field value -> physical value, or None when N/A / error."""
        if raw > self.valid_max:
            return None
        if self.is_signed and raw >> (self.length - 1):
            raw -= 1 << self.length
        return raw * self.scale + self.offset

    def raw_of(self, value: float) -> int:
        """Physical value -> raw (rounded); no range check."""
        raw = round((value - self.offset) / self.scale)
        if self.is_signed and raw < 0:
            raw += 1 << self.length
        return raw


def _number(x: float) -> float:
    """Keep integral scale/offset as int so integer signals decode to int (as cantools)."""
    return int(x) if float(x).is_integer() else float(x)


class CompiledMessage:
    """A DBC message compiled for fast decoding; matched by PGN."""

    __slots__ = (
        "_fast",
        "cantools_message",
        "cycle_time_s",
        "default_priority",
        "fields",
        "length",
        "name",
        "names",
        "pdu1",
        "pgn",
        "signed",
    )

    def __init__(self, message: cantools.database.can.Message, pgn: int) -> None:
        self.cantools_message = message
        self.name: str = message.name
        self.pgn = pgn
        self.pdu1 = is_pdu1(pgn)
        self.length: int = message.length
        self.default_priority: int = (message.frame_id >> 26) & 0x7
        cycle = message.cycle_time
        self.cycle_time_s: float | None = cycle / 1000.0 if cycle else None
        fields: list[SignalField] = []
        for sig in message.signals:
            if sig.byte_order != "little_endian":
                raise DbcError(f"{message.name}.{sig.name}: J1939 fields are little-endian")
            if sig.is_float:
                raise DbcError(f"{message.name}.{sig.name}: float signals are not J1939 fields")
            if sig.is_multiplexer or sig.multiplexer_ids:
                raise DbcError(f"{message.name}.{sig.name}: multiplexed signals not supported")
            attrs = sig.dbc.attributes if sig.dbc is not None else {}
            rule_attr = attrs.get(NA_ATTRIBUTE)
            rule = rule_from_attribute(rule_attr.value if rule_attr is not None else None)
            spn_attr = attrs.get("SPN")
            fields.append(
                SignalField(
                    name=sig.name,
                    spn=int(spn_attr.value) if spn_attr is not None else None,
                    start=sig.start,
                    length=sig.length,
                    mask=(1 << sig.length) - 1,
                    valid_max=valid_max(sig.length, rule),
                    scale=_number(sig.scale),
                    offset=_number(sig.offset),
                    is_signed=sig.is_signed,
                    unit=sig.unit,
                    minimum=sig.minimum,
                    maximum=sig.maximum,
                    rule=rule,
                    end_byte=(sig.start + sig.length + 7) // 8,
                )
            )
        fields.sort(key=lambda f: f.start)
        self.fields: tuple[SignalField, ...] = tuple(fields)
        self.names: tuple[str, ...] = tuple(f.name for f in fields)
        self.signed = any(f.is_signed for f in fields)
        self._fast: tuple[tuple[int, int, int, float, float], ...] = tuple(
            (f.start, f.mask, f.valid_max, f.scale, f.offset) for f in fields
        )

    def index(self, name: str) -> int:
        """Position of a signal in ``names`` / ``extract`` output (KeyError if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"{self.name} has no signal {name!r}") from None

    def extract(self, data: bytes) -> list[float | None]:
        """Physical values in ``names`` order; N/A, error and absent bytes -> None."""
        if len(data) < self.length or self.signed:
            return self._extract_slow(data)
        raw_all = int.from_bytes(data, "little")
        return [
            (r * scale + offset) if (r := (raw_all >> shift) & mask) <= vmax else None
            for shift, mask, vmax, scale, offset in self._fast
        ]

    def _extract_slow(self, data: bytes) -> list[float | None]:
        n = len(data)
        raw_all = int.from_bytes(data, "little")
        return [
            f.physical((raw_all >> f.start) & f.mask) if f.end_byte <= n else None
            for f in self.fields
        ]

    def decode(self, data: bytes) -> dict[str, float | None]:
        """Signal name -> physical value (None when missing)."""
        return dict(zip(self.names, self.extract(data), strict=True))

    def raw_fields(self, data: bytes) -> dict[str, int]:
        """Signal name -> raw field value (no N/A handling), for diagnostics and tests."""
        raw_all = int.from_bytes(bytes(data).ljust(self.length, b"\xff"), "little")
        return {f.name: (raw_all >> f.start) & f.mask for f in self.fields}

    def __repr__(self) -> str:
        return f"CompiledMessage({self.name}, pgn={self.pgn:#x}, {len(self.fields)} signals)"


class PgnTable:
    """All messages of a DBC, found by PGN whatever the priority and source address."""

    def __init__(self, db: cantools.database.can.Database, source: str = "<db>") -> None:
        self.db = db
        self.source = source
        by_pgn: dict[int, CompiledMessage] = {}
        for message in db.messages:
            if not message.is_extended_frame:
                log.warning(
                    "%s: %s is not an extended (29-bit) message; skipped", source, message.name
                )
                continue
            pgn = cantools.j1939.pgn_from_frame_id(message.frame_id)
            attrs = message.dbc.attributes if message.dbc is not None else {}
            declared = attrs.get("PGN")
            if declared is not None and int(declared.value) != pgn:
                raise DbcError(
                    f"{source}: {message.name} declares PGN {declared.value} but its "
                    f"identifier {message.frame_id:#x} has PGN {pgn}"
                )
            if pgn in by_pgn:
                raise DbcError(
                    f"{source}: PGN {pgn} defined twice ({by_pgn[pgn].name}, {message.name})"
                )
            by_pgn[pgn] = CompiledMessage(message, pgn)
        if not by_pgn:
            raise DbcError(f"{source}: no J1939 (extended) messages")
        self._by_pgn = by_pgn
        self._by_name = {m.name: m for m in by_pgn.values()}

    @classmethod
    def load(cls, path: Path | str | None = None) -> PgnTable:
        """Load and compile a DBC (default: the project's ``dbc/npc_j1939.dbc``).

        Tables are immutable, so one per file version is cached and shared.
        """
        dbc_path = Path(path) if path is not None else DEFAULT_DBC
        if not dbc_path.is_file():
            raise DbcError(f"DBC not found: {dbc_path}")
        st = dbc_path.stat()
        return _load_cached(str(dbc_path.resolve()), st.st_mtime_ns, st.st_size)

    @classmethod
    def _load_uncached(cls, dbc_path: Path) -> PgnTable:
        try:
            db = cantools.database.load_file(str(dbc_path), database_format="dbc", strict=True)
        except Exception as exc:  # cantools raises many kinds of parse errors
            raise DbcError(f"cannot load DBC {dbc_path}: {exc}") from exc
        return cls(db, str(dbc_path))

    def get(self, pgn: int) -> CompiledMessage | None:
        return self._by_pgn.get(pgn)

    def by_name(self, name: str) -> CompiledMessage:
        try:
            return self._by_name[name]
        except KeyError:
            raise DbcError(f"{self.source}: no message named {name!r}") from None

    def pgn_of_name(self, name: str) -> int:
        return self.by_name(name).pgn

    def __contains__(self, pgn: object) -> bool:
        return pgn in self._by_pgn

    def __iter__(self) -> Iterator[CompiledMessage]:
        return iter(self._by_pgn.values())

    def __len__(self) -> int:
        return len(self._by_pgn)

    @property
    def by_pgn(self) -> dict[int, CompiledMessage]:
        """The lookup dict itself (read-only use), for hot paths that bind it once."""
        return self._by_pgn


@lru_cache(maxsize=8)
def _load_cached(path: str, mtime_ns: int, size: int) -> PgnTable:
    del mtime_ns, size  # part of the cache key only
    return PgnTable._load_uncached(Path(path))
