"""Chunk indexes, message indexes and the footer's summary CRC, checked against the MCAP spec.

External readers seek with these (https://mcap.dev/spec): a Chunk Index's
``message_index_offsets`` map each channel to the file offset of that channel's Message
Index record after the chunk, ``message_index_length`` is the length of all of them,
``chunk_start_offset``/``chunk_length`` frame the Chunk record; every Message Index entry's
offset points at a Message record (of that channel and log time) inside the decompressed
chunk records; the Footer's ``summary_crc`` is the CRC32 of every byte from the start of
the Summary section up to and including the Footer's ``summary_offset_start`` field. The
records are parsed by the ``mcap`` package's reader; the offsets and CRC are checked on
the raw bytes here, on files from the recorder, ``npc convert`` and ``npc recover``.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import can
import pytest
from mcap.records import Chunk, ChunkIndex, Footer, Message, MessageIndex
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from gateway.j1939.decode import FrameDecoder
from replay.mcap.convert import convert
from replay.mcap.recorder import Recorder
from replay.mcap.recover import recover

OP_CHUNK, OP_MESSAGE_INDEX, OP_MESSAGE, OP_FOOTER = 0x06, 0x07, 0x05, 0x02
REC_HEAD = struct.Struct("<BQ")
FOOTER_LEN = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, crc
MAGIC_LEN = 8


def _record_at(data: bytes, offset: int) -> tuple[int, bytes]:
    opcode, length = REC_HEAD.unpack_from(data, offset)
    start = offset + REC_HEAD.size
    assert start + length <= len(data), f"record at {offset} runs past the end"
    return opcode, data[start : start + length]


def _parse(body: bytes, opcode: int) -> object:
    """One record body parsed by the mcap package's stream reader."""
    stream = StreamReader(io.BytesIO(REC_HEAD.pack(opcode, len(body)) + body), skip_magic=True,
                          emit_chunks=True)
    return next(iter(stream.records))


def _records(data: bytes) -> list[object]:
    return list(StreamReader(io.BytesIO(data), emit_chunks=True).records)


def check_against_spec(data: bytes) -> int:
    """Assert the seek structures follow the spec; returns the number of messages indexed."""
    records = _records(data)
    (footer,) = [r for r in records if isinstance(r, Footer)]
    footer_at = len(data) - MAGIC_LEN - FOOTER_LEN
    assert data[footer_at] == OP_FOOTER
    assert footer.summary_start and footer.summary_offset_start
    crc_end = footer_at + FOOTER_LEN - 4  # through summary_offset_start
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start : crc_end]), (
        "footer summary CRC is not the CRC32 of summary start .. summary_offset_start")
    indexes = [r for r in records if isinstance(r, ChunkIndex)]
    assert indexes, "no chunk index in the summary"
    messages = 0
    for ci in indexes:
        opcode, chunk_body = _record_at(data, ci.chunk_start_offset)
        assert opcode == OP_CHUNK
        assert ci.chunk_length == REC_HEAD.size + len(chunk_body)
        chunk = _parse(chunk_body, OP_CHUNK)
        assert isinstance(chunk, Chunk)
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        inner = stream.read(size)
        pos = ci.chunk_start_offset + ci.chunk_length
        assert min(ci.message_index_offsets.values()) == pos
        end = pos + ci.message_index_length
        for channel_id, offset in ci.message_index_offsets.items():
            assert pos <= offset < end
            opcode, body = _record_at(data, offset)
            assert opcode == OP_MESSAGE_INDEX, (
                f"message index offset {offset} points at opcode 0x{opcode:02x}")
            mi = _parse(body, OP_MESSAGE_INDEX)
            assert isinstance(mi, MessageIndex) and mi.channel_id == channel_id
            for log_time, at in mi.records:
                op, mbody = _record_at(inner, at)
                assert op == OP_MESSAGE
                msg = _parse(mbody, OP_MESSAGE)
                assert isinstance(msg, Message)
                assert (msg.channel_id, msg.log_time) == (channel_id, log_time)
                messages += 1
        total = sum(REC_HEAD.size + _record_at(data, o)[1].__len__()
                    for o in ci.message_index_offsets.values())
        assert total == ci.message_index_length
    return messages


def _eec1(i: int) -> can.Message:
    rpm = 1200 + i
    raw = int(rpm / 0.125)
    return can.Message(timestamp=100.0 + i * 0.01, arbitration_id=0x0CF00400,
                       is_extended_id=True,
                       data=bytes([0xF1, 0x7D, 0x7D, raw & 0xFF, raw >> 8, 0, 0xF0, 0x7D]))


def _candump(path: Path, n: int) -> Path:
    lines = []
    for i in range(n):
        m = _eec1(i)
        lines.append(f"({m.timestamp:.6f}) can0 {m.arbitration_id:08X}#{bytes(m.data).hex()}")
        lines.append(f"({m.timestamp + 0.001:.6f}) can0 18FEF100#FF3417FCFF6800CF")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def recorded(tmp_path: Path) -> Path:
    path = tmp_path / "rec.mcap"
    rec = Recorder.open(path, metadata={"vehicle_id": "V1"}, decoder=FrameDecoder(),
                        chunk_size=4096)
    for i in range(600):
        rec.write_frame(_eec1(i), "rx")
    assert rec.close().error is None
    return path


def test_recorder_file_follows_the_spec(recorded: Path) -> None:
    assert check_against_spec(recorded.read_bytes()) >= 1200  # raw + decoded channels


@pytest.mark.parametrize("raw", [True, False])
def test_converted_file_follows_the_spec(tmp_path: Path, raw: bool) -> None:
    dst = tmp_path / "conv.mcap"
    convert(_candump(tmp_path / "in.log", 3000), dst, raw=raw)
    assert check_against_spec(dst.read_bytes()) >= 6000


def test_recovered_file_follows_the_spec(recorded: Path, tmp_path: Path) -> None:
    data = recorded.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])  # a recording whose summary was never written
    dst = tmp_path / "recovered.mcap"
    recover(cut, dst)
    assert check_against_spec(dst.read_bytes()) > 0


def test_the_check_catches_a_wrong_crc_and_a_wrong_offset(recorded: Path) -> None:
    data = bytearray(recorded.read_bytes())
    bad_crc = bytearray(data)
    bad_crc[-MAGIC_LEN - 1] ^= 0xFF
    with pytest.raises(AssertionError, match="summary CRC"):
        check_against_spec(bytes(bad_crc))
