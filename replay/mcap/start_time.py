"""``--start-time``: the epoch start of recordings made on simulated time.

A drive simulated by ``npc demo`` or ``npc sim --fast``, and a CAN log with relative
timestamps converted by ``npc convert``, start at time 0, which Foxglove shows as
1970-01-01. Their recordings get a time base instead: every MCAP log time is
``start time + the drive's own time``, and the ``npc.time`` metadata record (written
before any message) names the base, so :class:`replay.mcap.reader.McapRecording` gives
back the drive's own times (replays, evaluations and ``npc convert`` back to a log see
exactly what they saw before).

The default is a fixed date, :data:`DEFAULT_START_TIME` (2024-01-01T00:00:00Z), never
the wall clock: the same inputs still give the same bytes. ``--start-time 0`` keeps log
time 0 (no base, no metadata record).
"""

from __future__ import annotations

import argparse
from datetime import UTC, datetime

from gateway.errors import ConfigError

TIME_METADATA = "npc.time"  # metadata record: start_time_ns, start_time (ISO 8601 UTC)
DEFAULT_START_TIME = "2024-01-01T00:00:00Z"
# a log whose first timestamp is before this is taken as relative (seconds since its start)
RELATIVE_BEFORE_S = 631_152_000.0  # 1990-01-01T00:00:00Z


def parse_start_time(text: str) -> int:
    """ISO 8601 (``2024-01-01T00:00:00Z``, an offset or ``Z``; naive means UTC) or
    seconds since the epoch (``1704067200``, ``0``) -> ns since the epoch."""
    text = text.strip()
    try:
        seconds = float(text)
    except ValueError:
        try:
            when = datetime.fromisoformat(text.replace("Z", "+00:00"))
        except ValueError as exc:
            raise ConfigError(f"--start-time {text!r}: expected ISO 8601 (e.g. "
                              f"{DEFAULT_START_TIME}) or seconds since 1970") from exc
        if when.tzinfo is None:
            when = when.replace(tzinfo=UTC)
        delta = when - datetime(1970, 1, 1, tzinfo=UTC)
        return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000
    if not 0.0 <= seconds < 4e9:
        raise ConfigError(f"--start-time {text!r}: seconds since 1970 must be 0..4e9")
    return round(seconds * 1e9)


def iso(ns: int) -> str:
    """ns since the epoch as ISO 8601 UTC (second resolution when whole)."""
    when = datetime.fromtimestamp(ns // 1_000_000_000, tz=UTC)
    frac = ns % 1_000_000_000
    text = when.strftime("%Y-%m-%dT%H:%M:%S")
    return text + (f".{frac:09d}".rstrip("0") if frac else "") + "Z"


def metadata(ns: int) -> dict[str, str]:
    """The ``npc.time`` metadata record's values."""
    return {"start_time_ns": str(int(ns)), "start_time": iso(ns)}


def add_argument(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--start-time", type=parse_start_time, default=parse_start_time(DEFAULT_START_TIME),
        metavar="WHEN",
        help=f"epoch start of {what} (ISO 8601 or seconds since 1970; default "
             f"{DEFAULT_START_TIME}, fixed so outputs stay deterministic; 0: log time 0)")
