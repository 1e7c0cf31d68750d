"""Our MCAP files as any MCAP reader sees them, and how damage is read and recovered."""

from __future__ import annotations

import io
import json
import random
from pathlib import Path

import can
import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from gateway.errors import RecordingError
from replay.mcap import schema as ms
from replay.mcap.reader import McapRecording
from replay.mcap.records import MAGIC, McapFileWriter, ScanResult, scan
from replay.mcap.recover import recover
from replay.mcap.writer import RecordingWriter


def _frames(n: int, seed: int = 1) -> list[can.Message]:
    rng = random.Random(seed)
    out = []
    t = 1_700_000_000.123456
    for i in range(n):
        t += rng.choice((0.000250, 0.001, 0.0005, 0.000001))
        ext = rng.random() < 0.9
        fd = rng.random() < 0.05
        size = rng.choice((0, 1, 8, 12, 64)) if fd else rng.randint(0, 8)
        out.append(
            can.Message(
                timestamp=round(t, 6),
                arbitration_id=rng.getrandbits(29 if ext else 11),
                is_extended_id=ext,
                data=bytes(rng.getrandbits(8) for _ in range(size)),
                is_fd=fd,
                bitrate_switch=fd and rng.random() < 0.5,
                is_remote_frame=(not fd) and i % 97 == 5,
                is_error_frame=i % 101 == 7,
                channel=rng.choice(("can0", "can1")),
                is_rx=i % 13 != 0,
            )
        )
    return out


def _write(path: Path, frames: list[can.Message], **kw: object) -> None:
    w = RecordingWriter.create(path, metadata={"vehicle_id": "T-1", "bitrate": "250000"}, **kw)
    for m in frames:
        w.write_frame(m)
    w.write_json(
        "/npc/plan",
        "npc.Plan",
        ms.json_schema_for(
            "npc.Plan", {"v": {"type": "array", "items": {"type": ["number", "null"]}}}
        ),
        {"v": [1.0, float("nan"), 3.0]},
        5,
    )
    w.close()


def test_mcap_library_reads_every_message_and_each_validates(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    frames = _frames(3000)
    _write(path, frames, chunk_size=16 * 1024)
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(frames) + 1
        assert len(summary.chunk_indexes) > 5  # small chunks
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        validators = {}
        count = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            v = validators.get(schema.id)
            if v is None:
                v = validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            v.validate(json.loads(message.data))
            count += 1
        assert count == len(frames) + 1
        topics = {c.topic for c in summary.channels.values()}
        assert {
            "/can/can0/rx",
            "/can/can0/tx",
            "/can/can1/rx",
            "/can/can1/tx",
            "/npc/plan",
        } <= topics
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta[ms.RECORDING_METADATA]["vehicle_id"] == "T-1"
    # the streaming reader with CRC validation agrees
    with path.open("rb") as f:
        n = sum(
            1 for r in StreamReader(f, validate_crcs=True).records if type(r).__name__ == "Message"
        )
    assert n == len(frames) + 1


def test_frames_round_trip_with_ns_timestamps(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    frames = _frames(2000, seed=7)
    _write(path, frames)
    back = list(can.LogReader(path))
    assert len(back) == len(frames)
    for a, b in zip(frames, back, strict=True):
        assert b.timestamp == a.timestamp  # exact float, not only to the microsecond
        assert (b.arbitration_id, bytes(b.data), b.is_extended_id) == (
            a.arbitration_id,
            bytes(a.data),
            a.is_extended_id,
        )
        assert (b.is_fd, b.bitrate_switch, b.is_remote_frame, b.is_error_frame) == (
            a.is_fd,
            a.bitrate_switch,
            a.is_remote_frame,
            a.is_error_frame,
        )
        assert (b.channel, b.is_rx, b.dlc) == (a.channel, a.is_rx, a.dlc)


def test_to_ns_is_exact_for_microsecond_timestamps() -> None:
    rng = random.Random(3)
    for _ in range(20000):
        us = rng.randrange(0, 2_000_000_000_000_000)
        t = us / 1e6
        ns = ms.to_ns(t)
        assert abs(ns - us * 1000) < 300  # float resolution at 2e9 s is 238 ns
        assert ms.from_ns(ns) == t or round(ms.from_ns(ns) * 1e6) == us


def _image(frames: int = 4000) -> bytes:
    buf = io.BytesIO()
    w = RecordingWriter(buf, metadata={}, chunk_size=8 * 1024)
    for m in _frames(frames, seed=11):
        w.write_frame(m)
    w.close()
    return buf.getvalue()


def _chunk_offsets(data: bytes) -> list[int]:
    import struct

    out, pos = [], len(MAGIC)
    while pos < len(data):
        op, ln = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            out.append(pos)
        if op == 0x02:
            break
        pos += 9 + ln
    return out


def test_truncated_file_yields_complete_chunks_then_names_the_damage(tmp_path: Path) -> None:
    data = _image()
    full = list(can.LogReader(_save(tmp_path / "full.mcap", data)))
    chunks = _chunk_offsets(data)
    assert len(chunks) > 10
    cut = chunks[6] + 100  # inside the 7th chunk
    path = _save(tmp_path / "cut.mcap", data[:cut])
    got: list[can.Message] = []
    with pytest.raises(RecordingError) as err:
        got.extend(can.LogReader(path))
    assert "truncated Chunk record" in str(err.value)
    assert f"at byte {chunks[6]}" in str(err.value)
    assert 0 < len(got) < len(full)
    assert [m.timestamp for m in got] == [m.timestamp for m in full[: len(got)]]
    # cut exactly at a chunk boundary: everything before it, then "no footer"
    path = _save(tmp_path / "cut2.mcap", data[: chunks[3]])
    got = []
    with pytest.raises(RecordingError, match="without a Footer"):
        got.extend(can.LogReader(path))
    assert len(got) > 0


def test_every_truncation_point_is_a_clear_error_never_a_crash() -> None:
    data = _image(600)
    step = max(1, len(data) // 400)
    for cut in range(0, len(data) - 1, step):
        result = ScanResult()
        list(scan(data[:cut], result))
        assert result.damage, cut
        assert not result.complete


def test_corrupted_chunk_is_skipped_and_reported(tmp_path: Path) -> None:
    data = bytearray(_image())
    chunks = _chunk_offsets(bytes(data))
    data[chunks[2] + 80] ^= 0x5A  # inside the compressed payload of chunk 3
    path = _save(tmp_path / "bad.mcap", bytes(data))
    rec = McapRecording(path)
    got = list(rec.frames(strict=False))
    assert rec.scan_result.chunks_lost == 1
    assert str(chunks[2]) in str(rec.scan_result.damage[0])
    with pytest.raises(RecordingError, match=f"at byte {chunks[2]}"):
        list(McapRecording(path).frames())
    full = list(McapRecording(_save(tmp_path / "ok.mcap", _image())).frames())
    assert len(full) > len(got) > len(full) * 0.8
    rec.close()


def test_not_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"(000.000000)  can0  18FCF200   [8]  E1 FF FF FF FF FF FF FF\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        list(can.LogReader(path))
    with pytest.raises(RecordingError):
        recover(path, tmp_path / "y.mcap")


@pytest.mark.parametrize("damage", ["truncate", "flip_chunk", "smash_header"])
def test_recover_rewrites_a_valid_file(tmp_path: Path, damage: str) -> None:
    data = bytearray(_image())
    chunks = _chunk_offsets(bytes(data))
    if damage == "truncate":
        data = data[: chunks[-2] + 50]
    elif damage == "flip_chunk":
        data[chunks[4] + 60] ^= 0xFF
    else:  # break the record framing of a chunk: the scan must resynchronise after it
        data[chunks[4] + 1 : chunks[4] + 9] = b"\xff" * 8
    src = _save(tmp_path / "bad.mcap", bytes(data))
    dst = tmp_path / "fixed.mcap"
    report = recover(src, dst)
    assert report.damage and report.messages > 0
    with dst.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        n = sum(1 for _ in reader.iter_messages())
        assert n == report.messages
        assert any(m.name == "npc.recovered" for m in reader.iter_metadata())
    fixed = McapRecording(dst)
    frames = list(fixed.frames())  # strict: no damage left
    assert len(frames) == report.messages
    assert fixed.scan_result.complete and not fixed.scan_result.damage
    fixed.close()
    if damage == "smash_header":
        # only the smashed chunk is lost; later chunks were found again
        per_chunk = report.messages / (len(chunks) - 1)
        total = len(list(McapRecording(_save(tmp_path / "ok.mcap", _image())).frames()))
        assert report.messages >= total - 2 * per_chunk


def test_low_level_writer_rejects_undefined_channels() -> None:
    w = McapFileWriter(io.BytesIO())
    with pytest.raises(ValueError):
        w.add_message(3, 0, b"{}")
    with pytest.raises(ValueError):
        w.add_channel(1, "/x", "json", 9)


def _save(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_random_corruption_never_raises_from_the_scan() -> None:
    data = _image(800)
    rng = random.Random(5)
    for _ in range(60):
        bad = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            bad[rng.randrange(len(bad))] = rng.getrandbits(8)
        for resync in (False, True):
            result = ScanResult()
            n = sum(1 for _ in scan(bytes(bad), result, resync=resync))
            assert n <= 800
