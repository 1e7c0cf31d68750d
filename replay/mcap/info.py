"""``npc info FILE.mcap``: channels, counts, time span, bus load and signs of damage."""

from __future__ import annotations

import base64
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from replay.mcap import schema as ms
from replay.mcap.reader import McapRecording

DEFAULT_BITRATE = 250_000  # J1939-11/-15


def frame_bits(is_extended: bool, dlc: int) -> int:
    """Bits of a classic CAN data frame on the wire, without stuff bits (a lower bound)."""
    # SOF..CRC delimiter, ACK, EOF, 3-bit interframe space
    return (67 if is_extended else 47) + 8 * min(dlc, 8)


@dataclass(slots=True)
class ChannelInfo:
    topic: str
    schema: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    backwards: int = 0  # log_time lower than the previous one on this channel


@dataclass(slots=True)
class RecordingInfo:
    path: str
    size: int
    complete: bool
    library: str
    channels: list[ChannelInfo] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[tuple[str, str, int]] = field(default_factory=list)
    messages: int = 0
    frames: int = 0
    frame_bits: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    max_frame_gap_s: float = 0.0
    bitrate: int = DEFAULT_BITRATE
    bitrate_assumed: bool = True
    chunks: int = 0
    chunks_lost: int = 0
    damage: list[str] = field(default_factory=list)

    @property
    def span_s(self) -> float:
        if self.first_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.first_ns) / 1e9

    @property
    def bus_load(self) -> float:
        span = self.span_s
        return self.frame_bits / (span * self.bitrate) if span > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "size": self.size,
            "complete": self.complete,
            "messages": self.messages,
            "frames": self.frames,
            "span_s": self.span_s,
            "bus_load": self.bus_load,
            "bitrate": self.bitrate,
            "chunks": self.chunks,
            "chunks_lost": self.chunks_lost,
            "channels": {c.topic: c.count for c in self.channels},
            "damage": self.damage,
        }

    def lines(self) -> Iterator[str]:
        yield f"file:        {self.path} ({self.size} bytes, written by {self.library or '?'})"
        yield f"complete:    {'yes' if self.complete else 'NO (no footer: cut short?)'}"
        yield f"messages:    {self.messages} in {self.chunks} chunks"
        yield f"time span:   {self.span_s:.3f} s"
        if self.frames:
            assumed = " (assumed; no bitrate in the metadata)" if self.bitrate_assumed else ""
            yield (
                f"CAN frames:  {self.frames} ({self.frames / max(self.span_s, 1e-9):.0f}/s), "
                f"bus load {100 * self.bus_load:.1f} % at {self.bitrate} bit/s{assumed}, "
                f"largest gap {self.max_frame_gap_s:.3f} s"
            )
        yield "channels:"
        for c in self.channels:
            span = ((c.last_ns or 0) - (c.first_ns or 0)) / 1e9
            rate = f"{(c.count - 1) / span:8.1f}/s" if c.count > 1 and span > 0 else " " * 10
            yield f"  {c.topic:<32} {c.count:>9}  {rate}  {c.schema}"
        for name, values in self.metadata.items():
            yield f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in values.items() if v)
        for name, media, size in self.attachments:
            yield f"attachment:  {name} ({media}, {size} bytes)"
        if self.damage:
            yield f"DAMAGE ({len(self.damage)}; `npc recover` rewrites what is intact):"
            for d in self.damage:
                yield f"  {d}"
        else:
            yield "damage:      none found"


def inspect(path: Path | str) -> RecordingInfo:
    """Scan a recording completely and summarise it (never raises for damage)."""
    with McapRecording(path) as rec:
        by_id: dict[int, ChannelInfo] = {}
        info = RecordingInfo(str(path), 0, False, "")
        frame_ids: dict[int, bool] = {}
        prev_frame_ns: int | None = None

        for channel, log_time, data in rec.raw_messages(strict=False):
            c = by_id.get(channel.id)
            if c is None:
                schema = rec.scan_result.schemas.get(channel.schema_id)
                c = by_id[channel.id] = ChannelInfo(channel.topic, schema.name if schema else "")
                frame_ids[channel.id] = c.schema == ms.FRAME_SCHEMA_NAME
            if c.last_ns is not None and log_time < c.last_ns:
                c.backwards += 1
            if c.first_ns is None:
                c.first_ns = log_time
            c.last_ns = log_time if c.last_ns is None else max(c.last_ns, log_time)
            c.count += 1
            info.messages += 1
            if frame_ids[channel.id]:
                obj = json.loads(data)
                dlc = obj.get("dlc")
                if dlc is None:
                    dlc = len(base64.b64decode(obj.get("data") or ""))
                info.frames += 1
                info.frame_bits += frame_bits(bool(obj.get("is_extended_id")), int(dlc))
                if prev_frame_ns is not None:
                    info.max_frame_gap_s = max(
                        info.max_frame_gap_s, (log_time - prev_frame_ns) / 1e9
                    )
                prev_frame_ns = log_time
                info.first_ns = log_time if info.first_ns is None else min(info.first_ns, log_time)
                info.last_ns = log_time if info.last_ns is None else max(info.last_ns, log_time)
        result = rec.scan_result
    if info.first_ns is None:
        times = [(c.first_ns, c.last_ns) for c in by_id.values() if c.first_ns is not None]
        if times:
            info.first_ns = min(t[0] for t in times)
            info.last_ns = max(t[1] for t in times)  # type: ignore[type-var]
    info.size = result.size
    info.complete = result.complete
    info.library = result.header_library
    info.channels = sorted(by_id.values(), key=lambda c: c.topic)
    info.metadata = {m.name: m.values for m in result.metadata}
    info.attachments = [(a.name, a.media_type, len(a.data)) for a in result.attachments]
    info.chunks = result.chunks
    info.chunks_lost = result.chunks_lost
    info.damage = [str(d) for d in result.damage]
    bitrate = info.metadata.get(ms.RECORDING_METADATA, {}).get("bitrate", "")
    if bitrate.isascii() and bitrate.isdigit() and int(bitrate) > 0:
        info.bitrate, info.bitrate_assumed = int(bitrate), False
    if (
        result.statistics_message_count is not None
        and result.statistics_message_count != info.messages
    ):
        info.damage.append(
            f"summary statistics count {result.statistics_message_count} messages, "
            f"{info.messages} are readable"
        )
    backwards = sum(c.backwards for c in info.channels)
    if backwards:
        info.damage.append(f"{backwards} messages go back in time on their channel")
    stats = info.metadata.get(ms.RECORDER_STATS_METADATA, {})
    if stats.get("dropped", "0") not in ("", "0"):
        info.damage.append(f"the recorder dropped {stats['dropped']} frames (fell behind)")
    if stats.get("error"):
        info.damage.append(f"the recorder reported: {stats['error']}")
    return info
