"""MCAP as a python-can log format (registered for ``.mcap`` by the package's entry points).

With the package installed, ``can.Logger("x.mcap")``, ``can.LogReader("x.mcap")``,
``python -m can.logger -f x.mcap ...`` and ``python -m can.player x.mcap`` work::

    [project.entry-points."can.io.message_writer"]
    ".mcap" = "replay.mcap.can_plugin:McapWriter"
    [project.entry-points."can.io.message_reader"]
    ".mcap" = "replay.mcap.can_plugin:McapReader"

The writer also decodes J1939 onto ``/j1939/<NAME>`` channels (``decode=False`` for raw
frames only). Timestamps are stored as integer nanoseconds, so they round-trip exactly
to the float's resolution (well below a microsecond).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import can
from can.io.generic import BinaryIOMessageWriter, MessageReader

from replay.mcap import schema as ms
from replay.mcap.reader import McapRecording
from replay.mcap.writer import RecordingWriter

log = logging.getLogger(__name__)


def default_dbc() -> Path | None:
    """The gateway's DBC (attached to every recording that decodes), if installed."""
    try:
        from gateway.j1939.pgn_table import DEFAULT_DBC
    except ImportError:
        return None
    return DEFAULT_DBC if DEFAULT_DBC.is_file() else None


def _bool_arg(value: object) -> bool:
    if isinstance(value, str):
        return value.strip().lower() not in ("0", "false", "no", "off", "")
    return bool(value)


class McapWriter(BinaryIOMessageWriter):
    """python-can writer for ``.mcap`` files (raw frames plus decoded J1939 channels).

    Keyword options (also settable from ``python -m can.logger`` as ``--decode=false``):
    ``decode`` (default True), ``dbc`` (path), ``channel`` (name used when a message has
    none, default ``can0``), ``vehicle_id``, ``bus``, ``bitrate``, ``chunk_size``,
    ``start_time_ns`` (a time base for relative timestamps: ``replay.mcap.start_time``).
    """

    def __init__(self, file: str | Path | BinaryIO, append: bool = False, **kwargs: Any) -> None:
        if append:
            raise ValueError("appending to an existing MCAP file is not supported")
        super().__init__(file, mode="wb")
        decode = _bool_arg(kwargs.pop("decode", True))
        dbc = kwargs.pop("dbc", None)
        dbc_path = Path(dbc) if dbc else (default_dbc() if decode else None)
        meta = {
            "vehicle_id": str(kwargs.pop("vehicle_id", "") or ""),
            "bus": str(kwargs.pop("bus", "") or ""),
            "bitrate": str(kwargs.pop("bitrate", "") or ""),
        }
        self._decoder = None
        if decode:
            from gateway.j1939.decode import FrameDecoder

            self._decoder = FrameDecoder(dbc_path=dbc_path)
        try:
            self._writer = RecordingWriter(
                self.file,
                metadata=meta,
                dbc_path=dbc_path,
                default_channel=str(kwargs.pop("channel", ms.DEFAULT_CHANNEL)),
                chunk_size=int(kwargs.pop("chunk_size", 256 * 1024)),
                start_time_ns=int(kwargs.pop("start_time_ns", 0)),
            )
        except BaseException:
            self.file.close()
            raise
        if kwargs:
            log.debug("McapWriter ignores options %s", sorted(kwargs))

    def on_message_received(self, msg: can.Message) -> None:
        self._writer.write_frame(msg)
        decoder = self._decoder
        if decoder is not None and not msg.is_error_frame and not msg.is_remote_frame:
            dm = decoder.decode(
                msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id
            )
            if dm is not None:
                self._writer.write_decoded(dm)

    @property
    def recording(self) -> RecordingWriter:
        """The underlying writer (for decoded messages and gateway channels)."""
        return self._writer

    def file_size(self) -> int:
        return self._writer.bytes_written

    def stop(self) -> None:
        try:
            self._writer.close()
        finally:
            super().stop()


class McapReader(MessageReader):
    """python-can reader for ``.mcap`` files written by us (the ``/can/*`` channels).

    Yields the raw frames in file order with their recorded timestamps (``is_rx`` from
    the channel's direction). A damaged file yields what is intact, then raises
    ``gateway.errors.RecordingError`` naming the damage (``strict=False``: only logs it).
    """

    def __init__(self, file: str | Path | BinaryIO, **kwargs: Any) -> None:
        self._strict = _bool_arg(kwargs.pop("strict", True))
        self._recording = McapRecording(file)

    def __iter__(self) -> Iterator[can.Message]:
        from_ns = ms.from_ns
        message = can.Message
        for f in self._recording.frames(strict=self._strict):
            obj = f.fields
            yield message(
                timestamp=from_ns(f.log_time),
                arbitration_id=f.arbitration_id,
                is_extended_id=f.is_extended_id,
                is_remote_frame=obj.get("is_remote_frame", False),
                is_error_frame=obj.get("is_error_frame", False),
                channel=f.channel,
                dlc=obj.get("dlc"),
                data=f.data,
                is_fd=obj.get("is_fd", False),
                is_rx=f.is_rx,
                bitrate_switch=obj.get("bitrate_switch", False),
                error_state_indicator=obj.get("error_state_indicator", False),
                check=False,
            )
        for damage in self._recording.scan_result.damage:
            log.warning("%s: %s", self._recording.path, damage)

    def stop(self) -> None:
        self._recording.close()
