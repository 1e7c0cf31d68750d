"""Which source addresses are trusted for which PGN (configuration with defaults).

Only trusted frames update ``VehicleState`` and the freshness of a message. A PGN not
listed is decoded and reported but updates nothing; ``None`` as the set means "any
source". Defaults follow the J1939 address assignments seen on real trucks: the engine
(0x00) for EEC1/EEC2/LFE1/EC1/VDHR, the transmission (0x03) for ETC2, the engine and the
cab controller (0x31) for CCVS1 (on the reference truck the engine sends speed with the
brake switch N/A and the cab controller sends the brake switch with speed N/A; values
that are N/A from one never overwrite valid values from the other), any source for VDS.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from gateway.errors import ConfigError
from gateway.j1939 import pgns

ENGINE = 0x00
TRANSMISSION = 0x03
CAB_CONTROLLER = 0x31
BRAKES = 0x0B
RETARDERS = (0x0F, 0x10, 0x29)  # engine retarder, driveline retarder, exhaust retarder

DEFAULT_SOURCES: dict[int, frozenset[int] | None] = {
    pgns.EEC1: frozenset({ENGINE}),
    pgns.EEC2: frozenset({ENGINE}),
    pgns.LFE1: frozenset({ENGINE}),
    pgns.EC1: frozenset({ENGINE}),
    pgns.VDHR: frozenset({ENGINE}),
    pgns.ETC2: frozenset({TRANSMISSION}),
    pgns.CCVS1: frozenset({ENGINE, CAB_CONTROLLER}),
    pgns.VDS: None,
    # on the reference truck EBC1 comes from the brakes (0x0B), the engine and the cab
    # controller, each filling its own fields (N/A from one never overwrites another)
    pgns.EBC1: frozenset({BRAKES, ENGINE, CAB_CONTROLLER}),
    pgns.ETC1: frozenset({TRANSMISSION}),
    pgns.ERC1: frozenset(RETARDERS),
    pgns.DM1: None,  # every ECU reports its own lamps; combined per source by the decoder
    pgns.AMB: None,
    pgns.CVW: None,
    pgns.EEC3: frozenset({ENGINE}),
    pgns.ET1: frozenset({ENGINE}),
    pgns.IC1: frozenset({ENGINE}),
    pgns.VEP1: None,
}


@dataclass(frozen=True, slots=True)
class TrustConfig:
    """PGN -> trusted source addresses (``None``: any source)."""

    sources: Mapping[int, frozenset[int] | None] = field(
        default_factory=lambda: dict(DEFAULT_SOURCES)
    )

    @classmethod
    def default(cls) -> TrustConfig:
        return cls()

    @classmethod
    def from_mapping(
        cls, mapping: Mapping[str | int, Iterable[int] | str | None], *, base: bool = True
    ) -> TrustConfig:
        """Build from configuration: keys are message names ("CCVS1") or PGNs, values a
        list of source addresses or "any". With ``base`` the defaults are kept for PGNs
        the mapping does not mention."""
        sources: dict[int, frozenset[int] | None] = dict(DEFAULT_SOURCES) if base else {}
        for key, value in mapping.items():
            pgn = _pgn_key(key)
            if value is None or (isinstance(value, str) and value.lower() == "any"):
                sources[pgn] = None
                continue
            if isinstance(value, str):
                raise ConfigError(f"trust[{key!r}]: expected a list of addresses or 'any'")
            addresses = frozenset(int(a) for a in value)
            bad = [a for a in addresses if not 0 <= a <= 253]
            if bad:
                raise ConfigError(f"trust[{key!r}]: source addresses must be 0..253, got {bad}")
            sources[pgn] = addresses
        return cls(sources)

    def trusts(self, pgn: int, sa: int) -> bool:
        if pgn not in self.sources:
            return False
        allowed = self.sources[pgn]
        return allowed is None or sa in allowed

    def listed(self, pgn: int) -> bool:
        return pgn in self.sources


def _pgn_key(key: str | int) -> int:
    if isinstance(key, int):
        if not 0 <= key <= 0x3FFFF:
            raise ConfigError(f"trust: PGN {key} out of range")
        return key
    if key in pgns.BY_NAME:
        return pgns.BY_NAME[key]
    try:
        return int(key, 0)
    except ValueError:
        raise ConfigError(
            f"trust: unknown message {key!r} (known: {', '.join(sorted(pgns.BY_NAME))})"
        ) from None
