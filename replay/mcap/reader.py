"""Reading our MCAP recordings: frames, decoded messages, definitions, and damage.

``McapRecording(path)`` maps the file and scans it record by record
(``replay.mcap.records.scan``). Iterating ``frames()`` or ``messages()`` yields everything
intact in file order and then, if anything was damaged, raises ``RecordingError`` naming
the first damage (byte offset, what was expected) and how much more there was; pass
``strict=False`` to collect the damage in ``.scan_result.damage`` instead.
"""

from __future__ import annotations

import base64
import json
import mmap
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import BinaryIO, NamedTuple

from gateway.errors import RecordingError
from replay.mcap import schema as ms
from replay.mcap.records import ChannelRec, ScanResult, scan
from replay.mcap.start_time import TIME_METADATA


class Frame(NamedTuple):
    """A raw frame as recorded (no python-can object: the fast replay path)."""

    log_time: int  # ns
    arbitration_id: int
    data: bytes
    is_extended_id: bool
    is_rx: bool
    channel: str
    fields: dict  # the full JSON object (flags, dlc, ...)


def _time_base(result: ScanResult) -> int:
    for m in result.metadata:
        if m.name == TIME_METADATA:
            try:
                return max(0, int(m.values.get("start_time_ns", "0")))
            except ValueError:  # a bad record costs the base, not the recording
                return 0
    return 0


class McapRecording:
    """One MCAP file opened for reading (a context manager)."""

    def __init__(self, source: Path | str | BinaryIO) -> None:
        self._mmap: mmap.mmap | None = None
        self._fh: BinaryIO | None = None
        self.path = str(source) if isinstance(source, str | Path) else getattr(source, "name", "")
        if isinstance(source, str | Path):
            try:
                self._fh = Path(source).open("rb")  # noqa: SIM115 - closed in close()
            except OSError as exc:
                raise RecordingError(f"cannot open recording {source}: {exc}") from exc
            try:
                self._mmap = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ)
                self._buf: memoryview | bytes = memoryview(self._mmap)
            except ValueError:  # empty file
                self._buf = b""
        else:
            self._buf = source.read()
        self.scan_result = ScanResult()
        self.time_base_ns = 0  # set by the first message read (replay.mcap.start_time)

    def close(self) -> None:
        buf, self._buf = self._buf, b""
        try:
            if isinstance(buf, memoryview):
                buf.release()
            if self._mmap is not None:
                self._mmap.close()
        except BufferError:  # a suspended iterator still holds a view; the GC closes it
            pass
        self._mmap = None
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> McapRecording:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- iteration ------------------------------------------------------------------------
    def raw_messages(
        self, *, strict: bool = True, resync: bool = False
    ) -> Iterator[tuple[ChannelRec, int, bytes]]:
        """(channel, log_time ns, data) for every intact message, in file order.

        A recording on simulated time (``npc.time`` metadata, written before any message)
        gives its own times: the file's log times less ``time_base_ns``."""
        result = self.scan_result = ScanResult()
        channels = result.channels
        count = 0
        base = -1
        for cid, log_time, data in scan(self._buf, result, resync=resync):
            if base < 0:
                base = self.time_base_ns = _time_base(result)
            count += 1
            yield channels[cid], log_time - base, data
        if strict:
            self.raise_for_damage(count)

    def raise_for_damage(self, messages_read: int | None = None) -> None:
        damage = self.scan_result.damage
        if not damage:
            return
        more = f" (and {len(damage) - 1} more problems)" if len(damage) > 1 else ""
        got = "" if messages_read is None else f"; {messages_read} intact messages were read"
        hint = " (run `npc recover` to rewrite it)" if self.scan_result.size else ""
        raise RecordingError(f"{self.path}: damaged recording {damage[0]}{more}{got}{hint}")

    def frames(self, *, strict: bool = True, resync: bool = False) -> Iterator[Frame]:
        """Raw CAN frames (``/can/*`` channels) in file order."""
        kinds: dict[int, tuple[str, bool] | None] = {}
        b64 = base64.b64decode
        loads = json.loads
        for channel, log_time, data in self.raw_messages(strict=strict, resync=resync):
            kind = kinds.get(channel.id, False)
            if kind is False:
                kind = kinds[channel.id] = self._frame_kind(channel)
            if kind is None:
                continue
            obj = loads(data)
            raw = obj["data"]
            yield Frame(
                log_time,
                obj["arbitration_id"],
                b64(raw) if raw else b"",
                obj["is_extended_id"],
                kind[1],
                obj.get("channel") or kind[0],
                obj,
            )

    def _frame_kind(self, channel: ChannelRec) -> tuple[str, bool] | None:
        schema = self.scan_result.schemas.get(channel.schema_id)
        if schema is None or schema.name != ms.FRAME_SCHEMA_NAME:
            return None
        return ms.parse_frame_topic(channel.topic)

    def decoded(self, *, strict: bool = True) -> Iterator[tuple[str, int, dict]]:
        """(message name, log_time ns, JSON object) of the ``/j1939/*`` channels."""
        prefix = ms.DECODED_TOPIC_PREFIX
        for channel, log_time, data in self.raw_messages(strict=strict):
            if channel.topic.startswith(prefix):
                yield channel.topic[len(prefix) :], log_time, json.loads(data)

    def summary(self, *, strict: bool = False) -> ScanResult:
        """Scan the whole file (definitions, counts, damage) without decoding messages."""
        for _ in self.raw_messages(strict=strict):
            pass
        return self.scan_result
