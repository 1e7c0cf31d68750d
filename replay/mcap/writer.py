"""The recording core: CAN frames, decoded J1939 messages and gateway outputs into MCAP.

``RecordingWriter`` takes everything as arguments (no clock, no thread); the python-can
``McapWriter``, the live ``Recorder`` thread, ``npc convert`` and ``npc recover`` all write
through it, so every file we produce has the same channels and schemas
(see ``replay.mcap.schema``).
"""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import can

from gateway import __version__
from replay.mcap import schema as ms
from replay.mcap.records import McapFileWriter
from replay.mcap.start_time import TIME_METADATA
from replay.mcap.start_time import metadata as time_metadata

if TYPE_CHECKING:
    from gateway.j1939.decode import DecodedMessage

log = logging.getLogger(__name__)

_FRAME_JSON = (
    '{"timestamp":%r,"arbitration_id":%d,"is_extended_id":%s,"dlc":%d,"data":"%s",'
    '"is_error_frame":%s,"is_remote_frame":%s,"is_fd":%s,"bitrate_switch":%s,'
    '"error_state_indicator":%s,"channel":%s}'
)
_BOOL = ("false", "true")
_b64 = base64.b64encode
_encode_strict = json.JSONEncoder(allow_nan=False, separators=(",", ":")).encode

LIBRARY = f"npc-gateway {__version__} (replay.mcap.writer)"


def _sanitize(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _sanitize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_sanitize(v) for v in obj]
    return ms.finite_or_none(obj)


def encode_json(obj: Mapping[str, Any]) -> bytes:
    """Compact JSON; NaN and infinities become null (JSON has neither)."""
    try:
        return _encode_strict(obj).encode()
    except ValueError:
        return _encode_strict(_sanitize(obj)).encode()


class RecordingWriter:
    """Writes one recording. Not thread-safe: one owner (a thread or a loop) calls it."""

    def __init__(
        self,
        stream: BinaryIO,
        *,
        metadata: Mapping[str, str] | None = None,
        dbc_path: Path | None = None,
        default_channel: str = ms.DEFAULT_CHANNEL,
        chunk_size: int = 256 * 1024,
        owns_stream: bool = False,
        start_time_ns: int = 0,
    ) -> None:
        """``start_time_ns``: the time base of a recording on simulated time (every log
        time is base + the message's own time; ``replay.mcap.start_time``)."""
        self._stream = stream
        self._owns_stream = owns_stream
        self._file = McapFileWriter(stream, chunk_size=chunk_size, library=LIBRARY)
        self.default_channel = default_channel
        self._next_schema = 1
        self._next_channel = 0
        self._schema_ids: dict[tuple[str, bytes], int] = {}
        self._topic_ids: dict[str, int] = {}
        self._frame_schema_id = 0
        # raw frame channels: (channel, is_rx) -> (channel id, channel name as JSON)
        self._frame_channels: dict[tuple[str, bool], tuple[int, str]] = {}
        self._last_frame_key: tuple[object, bool] | None = None
        self._last_frame_channel: tuple[int, str] = (0, "")
        # decoded channels by PGN (int key on the hot path)
        self._decoded_channels: dict[int, int] = {}
        self._units: dict[str, dict[str, str]] | None = None
        self._dbc_path = Path(dbc_path) if dbc_path is not None else None
        self.frames = 0
        self.decoded = 0
        self.json_messages = 0
        self.clamped_timestamps = 0
        self._closed = False
        self.start_time_ns = int(start_time_ns)
        if self.start_time_ns:  # before any message: readers need it from the start
            self._file.add_metadata(TIME_METADATA, time_metadata(self.start_time_ns))
        meta = dict(metadata or {})
        if self._dbc_path is not None:
            data = self._dbc_path.read_bytes()
            meta.setdefault("dbc_name", self._dbc_path.name)
            meta.setdefault("dbc_sha256", hashlib.sha256(data).hexdigest())
            self._file.add_attachment(self._dbc_path.name, ms.DBC_MEDIA_TYPE, data)
        if meta or metadata is not None:
            full = ms.recording_metadata(software_version=__version__)
            full.update({k: str(v) for k, v in meta.items()})
            self._file.add_metadata(ms.RECORDING_METADATA, full)

    @classmethod
    def create(cls, path: Path | str, **kwargs: Any) -> RecordingWriter:
        stream = Path(path).open("wb")  # noqa: SIM115 - owned by the writer, closed in close()
        try:
            return cls(stream, owns_stream=True, **kwargs)
        except BaseException:
            stream.close()
            raise

    # -- registration ----------------------------------------------------------------
    def _schema_id(self, name: str, schema: Mapping[str, Any] | bytes) -> int:
        data = schema if isinstance(schema, bytes) else ms.schema_bytes(schema)
        key = (name, data)
        sid = self._schema_ids.get(key)
        if sid is None:
            sid = self._next_schema
            self._next_schema += 1
            self._file.add_schema(sid, name, ms.SCHEMA_ENCODING, data)
            self._schema_ids[key] = sid
        return sid

    def _channel_id(
        self, topic: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        cid = self._topic_ids.get(topic)
        if cid is None:
            cid = self._next_channel
            self._next_channel += 1
            self._file.add_channel(cid, topic, ms.MESSAGE_ENCODING, schema_id, metadata)
            self._topic_ids[topic] = cid
        return cid

    def _frame_channel(self, channel: object, is_rx: bool) -> tuple[int, str]:
        name = self.default_channel if channel is None or channel == "" else str(channel)
        key = (name, is_rx)
        entry = self._frame_channels.get(key)
        if entry is None:
            if not self._frame_schema_id:
                self._frame_schema_id = self._schema_id(ms.FRAME_SCHEMA_NAME, ms.FRAME_SCHEMA)
            cid = self._channel_id(
                ms.frame_topic(name, is_rx),
                self._frame_schema_id,
                {"bus_channel": name, "direction": "rx" if is_rx else "tx"},
            )
            entry = (cid, json.dumps(name))
            self._frame_channels[key] = entry
        return entry

    def _log_time(self, timestamp: float) -> int:
        if timestamp < 0:
            self.clamped_timestamps += 1
            return self.start_time_ns
        return ms.to_ns(timestamp) + self.start_time_ns

    # -- frames ------------------------------------------------------------------------
    def write_frame(self, msg: can.Message, direction: str | None = None) -> None:
        """One raw frame; direction 'rx'/'tx' (default: from ``msg.is_rx``)."""
        is_rx = msg.is_rx if direction is None else direction == "rx"
        channel = msg.channel
        key = (channel, is_rx)
        if key == self._last_frame_key:
            cid, channel_json = self._last_frame_channel
        else:
            cid, channel_json = self._last_frame_channel = self._frame_channel(channel, is_rx)
            self._last_frame_key = key
        ts = float(msg.timestamp)
        data = msg.data
        payload = _FRAME_JSON % (
            ts,
            msg.arbitration_id,
            _BOOL[msg.is_extended_id],
            msg.dlc,
            _b64(data).decode() if data else "",
            _BOOL[msg.is_error_frame],
            _BOOL[msg.is_remote_frame],
            _BOOL[msg.is_fd],
            _BOOL[msg.bitrate_switch],
            _BOOL[msg.error_state_indicator],
            channel_json,
        )
        self._file.add_message(cid, self._log_time(ts), payload.encode())
        self.frames += 1

    # -- decoded J1939 -----------------------------------------------------------------
    def write_decoded(self, dm: DecodedMessage) -> None:
        """One decoded J1939 message on ``/j1939/<NAME>``."""
        cid = self._decoded_channels.get(dm.pgn)
        if cid is None:
            cid = self._register_decoded(dm)
        obj: dict[str, Any] = {
            "t": dm.t,
            "arbitration_id": dm.arbitration_id,
            "pgn": dm.pgn,
            "sa": dm.sa,
            "da": dm.da,
        }
        obj.update(dm.signals)
        if dm.checksum_ok is not None:
            obj["checksum_ok"] = dm.checksum_ok
        self._file.add_message(cid, self._log_time(dm.t), encode_json(obj))
        self.decoded += 1

    def _register_decoded(self, dm: DecodedMessage) -> int:
        units = self._signal_units().get(dm.name, {})
        schema = ms.decoded_schema(dm.name, dm.signals.keys(), units)
        sid = self._schema_id(ms.DECODED_SCHEMA_PREFIX + dm.name, schema)
        cid = self._channel_id(ms.decoded_topic(dm.name), sid, {"pgn": str(dm.pgn)})
        self._decoded_channels[dm.pgn] = cid
        return cid

    def _signal_units(self) -> dict[str, dict[str, str]]:
        if self._units is None:
            self._units = {}
            if self._dbc_path is not None:
                try:
                    import cantools

                    db = cantools.database.load_file(str(self._dbc_path))
                    for m in db.messages:
                        self._units[m.name] = {s.name: s.unit or "" for s in m.signals}
                except Exception as exc:  # units are a nicety; a bad DBC is reported elsewhere
                    log.warning("no signal units from %s: %s", self._dbc_path, exc)
        return self._units

    # -- gateway outputs -----------------------------------------------------------------
    def write_json(
        self,
        topic: str,
        schema_name: str,
        schema: Mapping[str, Any],
        obj: Mapping[str, Any],
        log_time_ns: int,
    ) -> None:
        """Any JSON object on its own topic (primitives, plans, supervisor events...)."""
        cid = self._topic_ids.get(topic)
        if cid is None:
            cid = self._channel_id(topic, self._schema_id(schema_name, schema))
        self._file.add_message(cid, max(0, int(log_time_ns)) + self.start_time_ns,
                               encode_json(obj))
        self.json_messages += 1

    # -- records ---------------------------------------------------------------------------
    def add_metadata(self, name: str, values: Mapping[str, object]) -> None:
        self._file.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._file.add_attachment(name, media_type, data)

    @property
    def pending_messages(self) -> int:
        return self._file.pending_messages

    @property
    def bytes_written(self) -> int:
        return self._file.position

    @property
    def message_count(self) -> int:
        return self._file.message_count + self._file.pending_messages

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def chunks(self) -> int:
        return self._file.stats.chunks

    def flush(self) -> None:
        """Cut the current chunk and hand it to the OS (survives a SIGKILL from here on)."""
        self._file.flush()

    def fsync(self) -> None:
        """Ask the OS to put what was flushed on the disk (survives a power loss)."""
        fileno = getattr(self._stream, "fileno", None)
        if fileno is not None:
            os.fsync(fileno())

    def abort(self) -> None:
        """Close the stream without finishing the file (after a write error)."""
        self._closed = True
        if self._owns_stream:
            self._stream.close()

    def close(self) -> None:
        """Finish the file (summary, footer) and close the stream if we opened it."""
        if self._closed:
            return
        self._closed = True
        try:
            self._file.finish()
        finally:
            if self._owns_stream:
                self._stream.close()
