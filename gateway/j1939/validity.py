"""Per-message validity as data: last receive time, expected rate, stale after a timeout.

A controller asks ``is_fresh("EEC1", t)``; time is always an argument. The decoder calls
``seen(pgn, t)`` for every trusted frame (a dict lookup and an attribute store).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

from gateway.errors import ConfigError

DEFAULT_TIMEOUT_FACTOR = 3.0  # stale after this many expected periods without a frame


@dataclass(slots=True)
class MessageValidity:
    pgn: int
    name: str
    period_s: float | None  # expected transmission period (None: on request / event)
    timeout_s: float  # stale when older than this (inf: never goes stale once seen)
    last_rx: float = -math.inf
    count: int = 0

    def is_fresh(self, t: float) -> bool:
        """Seen at least once and not older than the timeout at time ``t``."""
        return self.count > 0 and t - self.last_rx <= self.timeout_s

    def age(self, t: float) -> float:
        return t - self.last_rx


class ValidityTracker:
    """Freshness of every message the decoder knows."""

    def __init__(
        self,
        messages: Iterable[tuple[int, str, float | None]],
        *,
        timeout_factor: float = DEFAULT_TIMEOUT_FACTOR,
        timeouts_s: Mapping[str, float] | None = None,
    ) -> None:
        if timeout_factor <= 0:
            raise ConfigError(f"timeout_factor must be > 0, got {timeout_factor}")
        self._by_pgn: dict[int, MessageValidity] = {}
        self._by_name: dict[str, MessageValidity] = {}
        for pgn, name, period in messages:
            timeout = period * timeout_factor if period else math.inf
            entry = MessageValidity(pgn, name, period, timeout)
            self._by_pgn[pgn] = entry
            self._by_name[name] = entry
        for name, timeout in (timeouts_s or {}).items():
            if timeout <= 0:
                raise ConfigError(f"timeout for {name} must be > 0, got {timeout}")
            self.get(name).timeout_s = float(timeout)

    def get(self, name_or_pgn: str | int) -> MessageValidity:
        """The entry for a message name or PGN (ConfigError if unknown)."""
        entry = (
            self._by_name.get(name_or_pgn)
            if isinstance(name_or_pgn, str)
            else self._by_pgn.get(name_or_pgn)
        )
        if entry is None:
            raise ConfigError(f"validity: unknown message {name_or_pgn!r}")
        return entry

    def seen(self, pgn: int, t: float) -> None:
        entry = self._by_pgn.get(pgn)
        if entry is not None:
            entry.last_rx = t
            entry.count += 1

    def is_fresh(self, name_or_pgn: str | int, t: float) -> bool:
        return self.get(name_or_pgn).is_fresh(t)

    def last_rx(self, name_or_pgn: str | int) -> float:
        return self.get(name_or_pgn).last_rx

    def stale(self, t: float, names: Iterable[str] | None = None) -> list[str]:
        """Names (of ``names``, default all cyclic messages) that are not fresh at ``t``."""
        entries = (
            [self.get(n) for n in names]
            if names is not None
            else [e for e in self._by_pgn.values() if e.period_s]
        )
        return [e.name for e in entries if not e.is_fresh(t)]

    def __iter__(self) -> Iterator[MessageValidity]:
        return iter(self._by_pgn.values())
