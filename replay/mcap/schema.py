"""What our MCAP recordings contain: topics, JSON schemas, metadata (Foxglove-friendly).

Every channel uses ``json`` message encoding with a ``jsonschema`` schema, which Foxglove
and every MCAP tool read without plugins:

- ``/can/<channel>/rx`` and ``/can/<channel>/tx``: raw frames (schema ``npc.can.Frame``),
  one channel per bus and direction. ``log_time`` is the bus timestamp in integer
  nanoseconds (the authoritative time; the ``timestamp`` field repeats it in seconds for
  plotting). ``data`` is base64 (``contentEncoding: base64``, Foxglove's bytes convention).
- ``/j1939/<NAME>``: one channel per decoded J1939 message (schema ``npc.j1939.<NAME>``),
  signals as flat numeric fields (null when not available) plus ``sa``, ``da``, ``pgn``.
- Any other topic through ``json_schema_for`` / ``RecordingWriter.write_json``: the
  gateway's own outputs (primitives, plans, supervisor events) add channels that way.

The DBC goes in as an attachment and the recording's facts (software version, bus,
bitrate, DBC hash, vehicle id) as the ``npc.recording`` metadata record.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

FRAME_SCHEMA_NAME = "npc.can.Frame"
DECODED_SCHEMA_PREFIX = "npc.j1939."
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
RECORDING_METADATA = "npc.recording"
RECORDER_STATS_METADATA = "npc.recorder_stats"
DBC_MEDIA_TYPE = "text/x-dbc"
PROFILE = ""  # no ROS profile: plain JSON channels
FRAME_TOPIC_PREFIX = "/can/"
DECODED_TOPIC_PREFIX = "/j1939/"
DEFAULT_CHANNEL = "can0"

FRAME_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": FRAME_SCHEMA_NAME,
    "description": "One CAN frame as seen on the bus (python-can Message fields).",
    "type": "object",
    "properties": {
        "timestamp": {"type": "number", "description": "bus timestamp, s (log_time in ns)"},
        "arbitration_id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF},
        "is_extended_id": {"type": "boolean"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 64},
        "data": {"type": "string", "contentEncoding": "base64"},
        "is_error_frame": {"type": "boolean"},
        "is_remote_frame": {"type": "boolean"},
        "is_fd": {"type": "boolean"},
        "bitrate_switch": {"type": "boolean"},
        "error_state_indicator": {"type": "boolean"},
        "channel": {"type": ["string", "null"]},
    },
    "required": [
        "timestamp",
        "arbitration_id",
        "is_extended_id",
        "dlc",
        "data",
        "is_error_frame",
        "is_remote_frame",
        "channel",
    ],
    "additionalProperties": False,
}


def frame_topic(channel: str, is_rx: bool) -> str:
    return f"{FRAME_TOPIC_PREFIX}{channel}/{'rx' if is_rx else 'tx'}"


def parse_frame_topic(topic: str) -> tuple[str, bool] | None:
    """``/can/can0/rx`` -> ("can0", True); None for any other topic."""
    if not topic.startswith(FRAME_TOPIC_PREFIX):
        return None
    channel, _, direction = topic[len(FRAME_TOPIC_PREFIX) :].rpartition("/")
    if not channel or direction not in ("rx", "tx"):
        return None
    return channel, direction == "rx"


def decoded_topic(name: str) -> str:
    return f"{DECODED_TOPIC_PREFIX}{name}"


def decoded_schema(
    name: str, signals: Iterable[str], units: Mapping[str, str] | None = None
) -> dict[str, Any]:
    """JSON schema of one decoded J1939 message: flat numeric signals, null when missing."""
    props: dict[str, Any] = {
        "t": {"type": "number", "description": "bus timestamp, s"},
        "arbitration_id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF},
        "pgn": {"type": "integer", "minimum": 0, "maximum": 0x3FFFF},
        "sa": {"type": "integer", "minimum": 0, "maximum": 255},
        "da": {"type": ["integer", "null"], "minimum": 0, "maximum": 255},
        "checksum_ok": {"type": ["boolean", "null"]},
    }
    units = units or {}
    for sig in signals:
        entry: dict[str, Any] = {"type": ["number", "null"]}
        if units.get(sig):
            entry["description"] = f"unit: {units[sig]}"
        props[sig] = entry
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"{DECODED_SCHEMA_PREFIX}{name}",
        "description": f"J1939 {name} decoded by the NPC gateway (null = not available)",
        "type": "object",
        "properties": props,
        "required": ["t", "arbitration_id", "pgn", "sa", "da"],
        # signals outside the first-seen set stay numeric (or null)
        "additionalProperties": {"type": ["number", "null"]},
    }


def json_schema_for(title: str, properties: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
    """Helper for the gateway's own channels: an object schema with the given properties."""
    schema: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": dict(properties),
    }
    schema.update(extra)
    return schema


def schema_bytes(schema: Mapping[str, Any]) -> bytes:
    return json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()


def to_ns(timestamp: float) -> int:
    """Seconds (float) -> integer nanoseconds, exact to the float's own resolution."""
    whole = int(timestamp)
    return whole * 1_000_000_000 + round((timestamp - whole) * 1e9)


def from_ns(ns: int) -> float:
    """Integer nanoseconds -> seconds, correctly rounded (int/int true division)."""
    return ns / 1_000_000_000


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def recording_metadata(
    *,
    software_version: str,
    bus: str = "",
    bitrate: int | None = None,
    dbc_sha256: str = "",
    dbc_name: str = "",
    vehicle_id: str = "",
    extra: Mapping[str, object] | None = None,
) -> dict[str, str]:
    """The ``npc.recording`` metadata record (MCAP metadata values are strings)."""
    meta = {
        "software": "npc-gateway",
        "software_version": software_version,
        "bus": bus,
        "bitrate": "" if bitrate is None else str(int(bitrate)),
        "dbc_name": dbc_name,
        "dbc_sha256": dbc_sha256,
        "vehicle_id": vehicle_id,
    }
    for key, value in (extra or {}).items():
        meta[str(key)] = "" if value is None else str(value)
    return meta


def finite_or_none(value: object) -> object:
    """JSON has no NaN/inf: such values become null (missing)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
