"""MCAP records on disk: a small, fast chunked writer and a damage-aware record scanner.

The layout follows the MCAP specification (https://mcap.dev/spec): magic, Header, then the
data section (Schema and Channel records outside chunks, Metadata and Attachment records,
zstd-compressed Chunks each followed by their Message Index records), Data End, the
summary section (schemas, channels, statistics, chunk/attachment/metadata indexes, summary
offsets), Footer and the closing magic. Every file this writer finishes is readable by any
MCAP reader; the ``mcap`` library is used in the tests to prove it.

Why not ``mcap.writer.Writer``: the recorder needs ~10x the speed of the pure-Python
record builders there, control over when a chunk is cut (small chunks bound what a SIGKILL
loses), and a reader that describes damage precisely and can resynchronise after it
(``npc recover``); the library has neither.

Nothing here reads clocks or owns threads: times are arguments.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

import zstandard

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

OPCODE_NAMES: dict[int, str] = {
    OP_HEADER: "Header",
    OP_FOOTER: "Footer",
    OP_SCHEMA: "Schema",
    OP_CHANNEL: "Channel",
    OP_MESSAGE: "Message",
    OP_CHUNK: "Chunk",
    OP_MESSAGE_INDEX: "MessageIndex",
    OP_CHUNK_INDEX: "ChunkIndex",
    OP_ATTACHMENT: "Attachment",
    OP_ATTACHMENT_INDEX: "AttachmentIndex",
    OP_STATISTICS: "Statistics",
    OP_METADATA: "Metadata",
    OP_METADATA_INDEX: "MetadataIndex",
    OP_SUMMARY_OFFSET: "SummaryOffset",
    OP_DATA_END: "DataEnd",
}

_REC_HEAD = struct.Struct("<BQ")
# opcode, record length, channel id, sequence, log_time, publish_time
_MSG_HEAD = struct.Struct("<BQHIQQ")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
# message_start_time, message_end_time, uncompressed_size, uncompressed_crc
_CHUNK_HEAD = struct.Struct("<QQQI")

# A corrupted length field must not make us allocate gigabytes.
MAX_RECORD_BYTES = 1 << 31


def _str(value: str) -> bytes:
    raw = value.encode()
    return _U32.pack(len(raw)) + raw


def _map_str(values: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in values.items())
    return _U32.pack(len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return _REC_HEAD.pack(opcode, len(body)) + body


@dataclass(slots=True)
class _Index:
    """Where a record went, for the summary section."""

    offset: int
    length: int
    body: bytes = b""


@dataclass(slots=True)
class ChunkStats:
    chunks: int = 0
    bytes_uncompressed: int = 0
    bytes_compressed: int = 0


class McapFileWriter:
    """Writes an MCAP file with small zstd chunks, message indexes and a full summary.

    ``add_message`` is the hot path (a struct pack and a list append). A chunk is cut when
    its uncompressed size passes ``chunk_size`` or when ``flush()`` is called; a live
    recorder calls ``flush()`` on a wall-clock period so a killed process loses at most that
    period. Schema and Channel records are written outside chunks, before the chunk holding
    the first message that uses them, so a file cut anywhere still describes its messages.
    """

    def __init__(
        self,
        stream: BinaryIO,
        *,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        compression_level: int = 1,
        profile: str = "",
        library: str = "npc-gateway",
    ) -> None:
        if compression not in ("zstd", ""):
            raise ValueError(f"unsupported MCAP chunk compression {compression!r} (zstd or none)")
        self._stream = stream
        self._pos = 0
        self._crc = 0
        self.chunk_size = int(chunk_size)
        self._compression = compression
        self._compressor = zstandard.ZstdCompressor(level=compression_level)
        # current chunk
        self._parts: list[bytes] = []
        self._chunk_len = 0
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_count = 0
        # message index per channel id: flat [log_time, offset, log_time, offset, ...]
        self._msg_index: dict[int, list[int]] = {}
        # summary material
        self._schemas: dict[int, bytes] = {}
        self._channels: dict[int, bytes] = {}
        self._chunk_indexes: list[bytes] = []
        self._attachment_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time = 0
        self._end_time = 0
        self._attachment_count = 0
        self._metadata_count = 0
        self.stats = ChunkStats()
        self._finished = False
        self._write(MAGIC)
        self._write(_record(OP_HEADER, _str(profile) + _str(library)))

    # -- plumbing -------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    @property
    def position(self) -> int:
        """Bytes handed to the stream so far (the file offset of the next record)."""
        return self._pos

    @property
    def pending_messages(self) -> int:
        """Messages buffered in the chunk under construction (lost if the process dies)."""
        return sum(len(v) for v in self._msg_index.values()) // 2

    @property
    def message_count(self) -> int:
        return self._message_count

    # -- definitions --------------------------------------------------------------------
    def add_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        if not 0 < schema_id < 0x10000 or schema_id in self._schemas:
            raise ValueError(f"schema id {schema_id} invalid or already used")
        body = _U16.pack(schema_id) + _str(name) + _str(encoding) + _U32.pack(len(data)) + data
        self._schemas[schema_id] = body
        self._write(_record(OP_SCHEMA, body))

    def add_channel(
        self,
        channel_id: int,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> None:
        if not 0 <= channel_id < 0x10000 or channel_id in self._channels:
            raise ValueError(f"channel id {channel_id} invalid or already used")
        if schema_id and schema_id not in self._schemas:
            raise ValueError(f"channel {topic!r} refers to unknown schema id {schema_id}")
        body = (
            _U16.pack(channel_id)
            + _U16.pack(schema_id)
            + _str(topic)
            + _str(message_encoding)
            + _map_str(metadata or {})
        )
        self._channels[channel_id] = body
        self._channel_counts[channel_id] = 0
        self._write(_record(OP_CHANNEL, body))

    # -- hot path -------------------------------------------------------------------------
    def add_message(self, channel_id: int, log_time: int, data: bytes, sequence: int = 0) -> None:
        """Append one message to the current chunk (publish_time = log_time)."""
        head = _MSG_HEAD.pack(OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time, log_time)
        index = self._msg_index.get(channel_id)
        if index is None:
            if channel_id not in self._channels:
                raise ValueError(f"message on unknown channel id {channel_id}")
            index = self._msg_index[channel_id] = []
        if self._chunk_len == 0:
            self._chunk_start = log_time
            self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        index.append(log_time)
        index.append(self._chunk_len)
        self._parts.append(head)
        self._parts.append(data)
        self._chunk_len += 31 + len(data)
        if self._chunk_len >= self.chunk_size:
            self._finish_chunk()

    # -- chunks ---------------------------------------------------------------------------
    def _finish_chunk(self) -> None:
        if not self._chunk_len:
            return
        raw = b"".join(self._parts)
        crc = zlib.crc32(raw)
        payload = self._compressor.compress(raw) if self._compression else raw
        body = (
            _CHUNK_HEAD.pack(self._chunk_start, self._chunk_end, len(raw), crc)
            + _str(self._compression)
            + _U64.pack(len(payload))
        )
        chunk_offset = self._pos
        chunk_record = _REC_HEAD.pack(OP_CHUNK, len(body) + len(payload)) + body
        index_parts: list[bytes] = []
        index_offsets: list[bytes] = []
        index_pos = chunk_offset + len(chunk_record) + len(payload)
        n_messages = 0
        for channel_id in sorted(self._msg_index):
            flat = self._msg_index[channel_id]
            n = len(flat) // 2
            n_messages += n
            self._channel_counts[channel_id] += n
            rec = _record(
                OP_MESSAGE_INDEX,
                _U16.pack(channel_id) + _U32.pack(16 * n) + struct.pack(f"<{len(flat)}Q", *flat),
            )
            index_offsets.append(_U16.pack(channel_id) + _U64.pack(index_pos))
            index_parts.append(rec)
            index_pos += len(rec)
        index_bytes = b"".join(index_parts)
        # one write per chunk: a crash leaves either nothing or a whole record sequence
        # most of the time (and the reader copes with a partial one)
        self._write(chunk_record + payload + index_bytes)
        offsets = b"".join(index_offsets)
        self._chunk_indexes.append(
            struct.pack(
                "<QQQQ",
                self._chunk_start,
                self._chunk_end,
                chunk_offset,
                len(chunk_record) + len(payload),
            )
            + _U32.pack(len(offsets))
            + offsets
            + _U64.pack(len(index_bytes))
            + _str(self._compression)
            + _U64.pack(len(payload))
            + _U64.pack(len(raw))
        )
        if self._message_count == 0:
            self._start_time, self._end_time = self._chunk_start, self._chunk_end
        else:
            self._start_time = min(self._start_time, self._chunk_start)
            self._end_time = max(self._end_time, self._chunk_end)
        self._message_count += n_messages
        self._chunk_count += 1
        self.stats.chunks += 1
        self.stats.bytes_uncompressed += len(raw)
        self.stats.bytes_compressed += len(payload)
        self._parts = []
        self._chunk_len = 0
        self._msg_index = {}

    def flush(self) -> None:
        """Cut the current chunk (if any) and push everything to the OS."""
        self._finish_chunk()
        self._stream.flush()

    # -- attachments and metadata -----------------------------------------------------------
    def add_attachment(
        self, name: str, media_type: str, data: bytes, log_time: int = 0, create_time: int = 0
    ) -> None:
        body = (
            _U64.pack(log_time)
            + _U64.pack(create_time)
            + _str(name)
            + _str(media_type)
            + _U64.pack(len(data))
            + data
        )
        body += _U32.pack(zlib.crc32(body))
        offset = self._pos
        rec = _record(OP_ATTACHMENT, body)
        self._write(rec)
        self._attachment_count += 1
        self._attachment_indexes.append(
            struct.pack("<QQQQQ", offset, len(rec), log_time, create_time, len(data))
            + _str(name)
            + _str(media_type)
        )

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        offset = self._pos
        rec = _record(OP_METADATA, _str(name) + _map_str({k: str(v) for k, v in values.items()}))
        self._write(rec)
        self._metadata_count += 1
        self._metadata_indexes.append(struct.pack("<QQ", offset, len(rec)) + _str(name))

    # -- end ---------------------------------------------------------------------------------
    def finish(self) -> None:
        """Write Data End, the summary section, the Footer and the closing magic."""
        if self._finished:
            return
        self._finish_chunk()
        self._write(_record(OP_DATA_END, _U32.pack(self._crc)))
        summary_start = self._pos
        groups: list[tuple[int, list[bytes]]] = [
            (OP_SCHEMA, list(self._schemas.values())),
            (OP_CHANNEL, list(self._channels.values())),
            (OP_STATISTICS, [self._statistics()]),
            (OP_CHUNK_INDEX, self._chunk_indexes),
            (OP_ATTACHMENT_INDEX, self._attachment_indexes),
            (OP_METADATA_INDEX, self._metadata_indexes),
        ]
        summary = bytearray()
        offsets = bytearray()
        for opcode, bodies in groups:
            if not bodies:
                continue
            group = b"".join(_record(opcode, b) for b in bodies)
            offsets += _record(
                OP_SUMMARY_OFFSET,
                struct.pack("<BQQ", opcode, summary_start + len(summary), len(group)),
            )
            summary += group
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(footer_head, zlib.crc32(bytes(summary)))
        self._write(bytes(summary) + footer_head + _U32.pack(summary_crc) + MAGIC)
        self._stream.flush()
        self._finished = True

    def _statistics(self) -> bytes:
        counts = b"".join(
            _U16.pack(cid) + _U64.pack(n) for cid, n in sorted(self._channel_counts.items())
        )
        return (
            struct.pack(
                "<QHIIIIQQ",
                self._message_count,
                len(self._schemas),
                len(self._channels),
                self._attachment_count,
                self._metadata_count,
                self._chunk_count,
                self._start_time,
                self._end_time,
            )
            + _U32.pack(len(counts))
            + counts
        )


# ======================================================================================
# Reading
# ======================================================================================


@dataclass(slots=True, frozen=True)
class Damage:
    """One place where a file is not what the MCAP format says it should be."""

    offset: int
    what: str

    def __str__(self) -> str:
        return f"at byte {self.offset}: {self.what}"


@dataclass(slots=True)
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(slots=True)
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(slots=True)
class AttachmentRec:
    name: str
    media_type: str
    data: bytes
    log_time: int
    create_time: int


@dataclass(slots=True)
class MetadataRec:
    name: str
    values: dict[str, str]


@dataclass(slots=True)
class ScanResult:
    """What a scan found besides messages (filled while the scan runs)."""

    header_profile: str = ""
    header_library: str = ""
    schemas: dict[int, SchemaRec] = field(default_factory=dict)
    channels: dict[int, ChannelRec] = field(default_factory=dict)
    attachments: list[AttachmentRec] = field(default_factory=list)
    metadata: list[MetadataRec] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    chunks: int = 0
    chunks_lost: int = 0
    bytes_skipped: int = 0
    complete: bool = False  # Footer and closing magic found
    statistics_message_count: int | None = None
    size: int = 0


class _Cursor:
    """Bounds-checked little-endian reads from a buffer; raises _Short on overrun."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: memoryview | bytes, pos: int, end: int) -> None:
        self.buf = buf
        self.pos = pos
        self.end = end

    def need(self, n: int) -> None:
        if self.pos + n > self.end:
            raise _Short(self.pos, n, self.end - self.pos)

    def u8(self) -> int:
        self.need(1)
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def u16(self) -> int:
        self.need(2)
        (v,) = _U16.unpack_from(self.buf, self.pos)
        self.pos += 2
        return v

    def u32(self) -> int:
        self.need(4)
        (v,) = _U32.unpack_from(self.buf, self.pos)
        self.pos += 4
        return v

    def u64(self) -> int:
        self.need(8)
        (v,) = _U64.unpack_from(self.buf, self.pos)
        self.pos += 8
        return v

    def raw(self, n: int) -> bytes:
        self.need(n)
        v = bytes(self.buf[self.pos : self.pos + n])
        self.pos += n
        return v

    def string(self) -> str:
        n = self.u32()
        try:
            return self.raw(n).decode()
        except UnicodeDecodeError as exc:
            raise _Bad(self.pos - n, f"string is not UTF-8 ({exc.reason})") from None

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        stop = self.pos + n
        self.need(n)
        out: dict[str, str] = {}
        while self.pos < stop:
            k = self.string()
            out[k] = self.string()
        return out


class _Short(Exception):
    def __init__(self, pos: int, wanted: int, have: int) -> None:
        super().__init__(pos, wanted, have)
        self.pos, self.wanted, self.have = pos, wanted, have


class _Bad(Exception):
    def __init__(self, pos: int, what: str) -> None:
        super().__init__(pos, what)
        self.pos, self.what = pos, what


# A message as the scan yields it: (channel_id, log_time_ns, data)
RawMessage = tuple[int, int, bytes]


def _decompress(compression: str, payload: bytes, size: int) -> bytes:
    if compression == "":
        return payload
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == "lz4":
        import lz4.frame  # optional; only foreign files use it

        return lz4.frame.decompress(payload)
    raise ValueError(f"unsupported compression {compression!r}")


def scan(
    buf: memoryview | bytes, result: ScanResult, *, resync: bool = False
) -> Iterator[RawMessage]:
    """Yield every intact message of an MCAP image in file order.

    Definitions (schemas, channels, attachments, metadata) and every damage found go into
    ``result`` as the scan proceeds. A chunk whose CRC, compression or inner records are
    wrong is skipped (counted in ``chunks_lost``) and the scan goes on. A broken record
    frame (truncated file, impossible length, invalid opcode) ends the scan, unless
    ``resync`` is set: then the scan searches forward for the next intact chunk (what
    ``npc recover`` does).
    """
    size = len(buf)
    result.size = size
    if size < len(MAGIC) or bytes(buf[: len(MAGIC)]) != MAGIC:
        result.damage.append(
            Damage(0, f"not an MCAP file: expected magic {MAGIC!r}, found {bytes(buf[:8])!r}")
        )
        return
    pos = len(MAGIC)
    while True:
        problem = _frame_problem(buf, pos, size)
        if problem is not None:
            result.damage.append(Damage(pos, problem))
            if not resync or size - pos < 9:
                return
            nxt = _find_next_chunk(buf, pos + 1, result.channels)
            if nxt is None:
                result.bytes_skipped += size - pos
                return
            result.bytes_skipped += nxt - pos
            pos = nxt
            continue
        opcode, length = _REC_HEAD.unpack_from(buf, pos)
        end = pos + 9 + length
        try:
            if (yield from _scan_record(buf, pos, opcode, end, result)):
                return  # the Footer
        except _Short as exc:
            if opcode == OP_CHUNK:
                result.chunks_lost += 1
            result.damage.append(
                Damage(
                    exc.pos,
                    f"{OPCODE_NAMES.get(opcode, 'record')} record at byte {pos} "
                    f"is malformed: field needs {exc.wanted} bytes, {exc.have} left",
                )
            )
        except _Bad as exc:
            result.damage.append(Damage(exc.pos, exc.what))
        pos = end


def _frame_problem(buf: memoryview | bytes, pos: int, size: int) -> str | None:
    """What is wrong with the record frame at ``pos`` (None: a sound frame). A file that
    ends here or within a record header cannot be resynchronised."""
    if pos >= size:
        return ("file ends without a Footer record (truncated: expected a Footer and the "
                "closing magic)")
    if size - pos < 9:
        return f"truncated record header: {size - pos} bytes left, 9 expected"
    opcode, length = _REC_HEAD.unpack_from(buf, pos)
    body = pos + 9
    if opcode == 0 or 0x10 <= opcode <= 0x7F:
        return f"invalid record opcode 0x{opcode:02x} (expected a known MCAP record)"
    if length > MAX_RECORD_BYTES:
        return f"{OPCODE_NAMES.get(opcode, 'record')} declares an impossible length {length}"
    if body + length > size:
        return (f"truncated {OPCODE_NAMES.get(opcode, f'0x{opcode:02x}')} record: declares "
                f"{length} bytes, only {size - body} remain")
    return None


def _scan_record(
    buf: memoryview | bytes, pos: int, opcode: int, end: int, result: ScanResult
) -> Generator[RawMessage, None, bool]:
    """One sound record frame: its messages, definitions or summary facts; returns True
    at the Footer. Message indexes, chunk indexes, summary offsets, data end and unknown
    records are skipped."""
    body = pos + 9
    cur = _Cursor(buf, body, end)
    if opcode == OP_CHUNK:
        result.chunks += 1
        yield from _scan_chunk(buf, pos, cur, result)
    elif opcode == OP_MESSAGE:
        cid = cur.u16()
        cur.u32()
        log_time = cur.u64()
        cur.u64()
        if cid in result.channels:
            yield cid, log_time, bytes(buf[cur.pos : end])
        else:
            result.damage.append(Damage(pos, f"message on undefined channel id {cid}"))
    elif opcode in (OP_SCHEMA, OP_CHANNEL):
        _definition(opcode, cur, result)
    elif opcode == OP_HEADER:
        result.header_profile = cur.string()
        result.header_library = cur.string()
    elif opcode == OP_ATTACHMENT:
        _attachment(buf, pos, body, cur, result)
    elif opcode == OP_METADATA:
        result.metadata.append(MetadataRec(cur.string(), cur.str_map()))
    elif opcode == OP_STATISTICS:
        result.statistics_message_count = cur.u64()
    elif opcode == OP_FOOTER:
        _footer_end(buf, end, result)
        return True
    return False


def _attachment(buf: memoryview | bytes, pos: int, body: int, cur: _Cursor,
                result: ScanResult) -> None:
    log_time, create_time = cur.u64(), cur.u64()
    name, media_type = cur.string(), cur.string()
    data = cur.raw(cur.u64())
    crc_at = cur.pos
    crc = cur.u32()
    actual = zlib.crc32(buf[body:crc_at])
    if crc and crc != actual:
        raise _Bad(
            pos,
            f"attachment {name!r} CRC mismatch (stored 0x{crc:08x}, computed 0x{actual:08x})",
        )
    result.attachments.append(AttachmentRec(name, media_type, data, log_time, create_time))


def _footer_end(buf: memoryview | bytes, end: int, result: ScanResult) -> None:
    """After the Footer: the closing magic, then nothing."""
    size = len(buf)
    if bytes(buf[end : end + len(MAGIC)]) != MAGIC:
        result.damage.append(Damage(end, "closing magic missing after the Footer record"))
        return
    result.complete = True
    if end + len(MAGIC) != size:
        result.damage.append(
            Damage(end + len(MAGIC),
                   f"{size - end - len(MAGIC)} stray bytes after the closing magic")
        )


def _definition(opcode: int, cur: _Cursor, result: ScanResult) -> None:
    if opcode == OP_SCHEMA:
        sid = cur.u16()
        name, encoding = cur.string(), cur.string()
        result.schemas[sid] = SchemaRec(sid, name, encoding, cur.raw(cur.u32()))
    else:
        cid, sid = cur.u16(), cur.u16()
        topic, enc = cur.string(), cur.string()
        result.channels[cid] = ChannelRec(cid, sid, topic, enc, cur.str_map())


def _scan_chunk(
    buf: memoryview | bytes, rec_pos: int, cur: _Cursor, result: ScanResult
) -> Iterator[RawMessage]:
    cur.need(28)
    _start, _end, usize, crc = _CHUNK_HEAD.unpack_from(buf, cur.pos)
    cur.pos += 28
    compression = cur.string()
    payload = cur.raw(cur.u64())
    if cur.pos != cur.end:
        raise _Bad(
            rec_pos,
            f"chunk record length disagrees with its contents "
            f"({cur.end - cur.pos} bytes unaccounted)",
        )
    try:
        raw = _decompress(compression, payload, usize)
    except Exception as exc:  # zstd/lz4 raise their own types for corrupt frames
        result.chunks_lost += 1
        raise _Bad(rec_pos, f"chunk cannot be decompressed ({compression}): {exc}") from None
    if len(raw) != usize:
        result.chunks_lost += 1
        raise _Bad(rec_pos, f"chunk decompresses to {len(raw)} bytes, header says {usize}")
    if crc:
        actual = zlib.crc32(raw)
        if actual != crc:
            result.chunks_lost += 1
            raise _Bad(
                rec_pos,
                f"chunk CRC mismatch (stored 0x{crc:08x}, computed "
                f"0x{actual:08x}): its messages are skipped",
            )
    # parse inner records fully before yielding, so a bad chunk yields nothing
    out: list[RawMessage] = []
    p, n = 0, len(raw)
    channels = result.channels
    unpack_msg = _MSG_HEAD.unpack_from
    while p < n:
        if n - p < 9:
            result.chunks_lost += 1
            raise _Bad(rec_pos, f"chunk content ends inside a record header (offset {p})")
        op, ln = _REC_HEAD.unpack_from(raw, p)
        e = p + 9 + ln
        if e > n:
            result.chunks_lost += 1
            raise _Bad(rec_pos, f"chunk content: record at offset {p} overruns the chunk")
        if op == OP_MESSAGE:
            if ln < 22:
                result.chunks_lost += 1
                raise _Bad(rec_pos, f"chunk content: message at offset {p} too short")
            _, _, cid, _, log_time, _ = unpack_msg(raw, p)
            if cid not in channels:
                result.chunks_lost += 1
                raise _Bad(rec_pos, f"chunk holds a message on undefined channel id {cid}")
            out.append((cid, log_time, raw[p + 31 : e]))
        elif op in (OP_SCHEMA, OP_CHANNEL):
            try:
                _definition(op, _Cursor(raw, p + 9, e), result)
            except _Short:
                result.chunks_lost += 1
                raise _Bad(rec_pos, f"chunk content: malformed definition at offset {p}") from None
        p = e
    yield from out


def _find_next_chunk(
    buf: memoryview | bytes, start: int, channels: dict[int, ChannelRec]
) -> int | None:
    """Offset of the next record that parses as an intact chunk (CRC checked), or None."""
    data = bytes(buf) if isinstance(buf, memoryview) else buf
    size = len(data)
    pos = data.find(b"\x06", start)
    while pos != -1:
        if pos + 9 + 40 <= size:
            (length,) = _U64.unpack_from(data, pos + 1)
            end = pos + 9 + length
            if 40 <= length <= MAX_RECORD_BYTES and end <= size:
                cur = _Cursor(data, pos + 9, end)
                probe = ScanResult(channels=dict(channels))
                try:
                    list(_scan_chunk(data, pos, cur, probe))
                    return pos
                except (_Short, _Bad):
                    pass
        pos = data.find(b"\x06", pos + 1)
    return None
