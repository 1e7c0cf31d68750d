"""``npc convert IN OUT``: between .mcap and every log format python-can reads and writes.

Input: anything ``gateway.service.logs.read_log`` reads (candump ``can0 123#...`` and the display
form ``(t) can0 123 [8] ..`` of the shared logs, .asc, .blf, .csv, .trc, .mcap).
Output: by suffix through ``can.Logger`` (.log candump, .asc, .blf, .csv, .trc, .mcap with
decoded J1939 channels unless ``raw``). Timestamps and order are kept frame for frame.

``start_time_ns`` (``npc convert --start-time``): a log with relative timestamps (its first
before 1990, ``replay.mcap.start_time.RELATIVE_BEFORE_S``) written to .mcap gets that time
base, so Foxglove shows a date, not 1970; reading the .mcap back gives the relative times
again. Logs with absolute timestamps, and the other output formats, are written as read.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import can

from gateway.errors import ConfigError, InputFormatError, RecordingError
from replay.mcap.replay import replay_frames
from replay.mcap.start_time import RELATIVE_BEFORE_S

WRITE_SUFFIXES = (".mcap", ".log", ".asc", ".blf", ".csv", ".trc")


@dataclass(slots=True)
class ConvertStats:
    frames: int = 0
    first_t: float | None = None
    last_t: float | None = None


def convert(
    src: Path | str,
    dst: Path | str,
    *,
    raw: bool = False,
    vehicle_id: str = "",
    bitrate: int | None = None,
    start_time_ns: int = 0,
) -> ConvertStats:
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise InputFormatError(f"no such log file: {src}")
    suffix = dst.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise ConfigError(
            f"cannot write {dst.name}: output suffix must be one of {', '.join(WRITE_SUFFIXES)}"
        )
    if src.resolve() == dst.resolve():
        raise ConfigError("convert needs a different output file than its input")
    kwargs: dict[str, object] = {}
    if suffix == ".mcap":
        kwargs = {"decode": not raw, "vehicle_id": vehicle_id, "bus": f"converted from {src.name}"}
        if bitrate:
            kwargs["bitrate"] = bitrate
    frames = replay_frames(src)
    first = next(frames, None)
    if (suffix == ".mcap" and start_time_ns and first is not None
            and first.timestamp < RELATIVE_BEFORE_S):
        kwargs["start_time_ns"] = start_time_ns
    try:
        writer = can.Logger(dst, **kwargs)
    except OSError as exc:
        raise RecordingError(f"cannot write {dst}: {exc.strerror or exc}") from exc
    stats = ConvertStats()
    try:
        for msg in itertools.chain(() if first is None else (first,), frames):
            if stats.first_t is None:
                stats.first_t = msg.timestamp
            stats.last_t = msg.timestamp
            writer.on_message_received(msg)
            stats.frames += 1
    finally:
        writer.stop()
    return stats
