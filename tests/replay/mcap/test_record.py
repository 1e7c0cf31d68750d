"""The live Recorder: bounded queue, writer thread, periodic chunks, clear start errors."""

from __future__ import annotations

import os
import time
from pathlib import Path

import can
import pytest

from gateway.cli import main as npc_main
from gateway.errors import RecordingError
from gateway.j1939.decode import DecodedMessage, FrameDecoder
from replay.mcap import schema as ms
from replay.mcap.reader import McapRecording
from replay.mcap.recorder import Recorder


def _eec1(t: float, rpm: float) -> can.Message:
    raw = round(rpm / 0.125)
    data = bytes([0xF1, 0x7D, 0x8C, raw & 0xFF, raw >> 8, 0x00, 0xFF, 0x8C])
    return can.Message(timestamp=t, arbitration_id=0x0CF00400, data=data)


def _counter_frames(n: int, t0: float = 100.0) -> list[can.Message]:
    return [
        can.Message(
            timestamp=t0 + i * 0.001,
            arbitration_id=0x18FF0000 | (i % 256),
            data=i.to_bytes(4, "little") + b"\x00\x00\x00\x00",
        )
        for i in range(n)
    ]


def test_recorder_writes_frames_decoded_and_gateway_channels(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    rec = Recorder.open(path, metadata={"vehicle_id": "V1"}, decoder=FrameDecoder())
    frames = [_eec1(10 + i * 0.02, 1200 + i) for i in range(200)]
    for m in frames:
        rec.write_frame(m, "rx")
    rec.write_frame(_counter_frames(1)[0], "tx")
    rec.write_decoded(
        DecodedMessage(11.0, 0x0C000003, 0, 3, 0, "TSC1", {"EngineRequestedSpeedSpeedLimit": None})
    )
    schema = ms.json_schema_for("npc.Supervisor", {"state": {"type": "string"}})
    rec.write_json("/npc/supervisor", "npc.Supervisor", schema, {"state": "armed"}, 12_000_000_000)
    stats = rec.close()
    assert stats.error is None and stats.dropped == 0
    assert stats.frames == 201 and stats.decoded == 201 and stats.json_messages == 1
    with McapRecording(path) as r:
        got = list(r.frames())
        decoded = list(r.decoded())
        topics = {c.topic for c in r.scan_result.channels.values()}
        meta = {m.name: m.values for m in r.scan_result.metadata}
    assert [(f.arbitration_id, f.data) for f in got[:200]] == [
        (m.arbitration_id, bytes(m.data)) for m in frames
    ]
    assert got[-1].is_rx is False
    assert topics == {
        "/can/can0/rx",
        "/can/can0/tx",
        "/j1939/EEC1",
        "/j1939/TSC1",
        "/npc/supervisor",
    }
    eec1 = [obj for name, _, obj in decoded if name == "EEC1"]
    assert [o["EngineSpeed"] for o in eec1] == [1200.0 + i for i in range(200)]
    assert meta["npc.recording"]["vehicle_id"] == "V1"
    assert meta["npc.recorder_stats"]["frames"] == "201"


def test_full_queue_drops_and_counts_never_blocks(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "d.mcap", queue_size=100, start=False)
    frames = _counter_frames(250)
    t = time.perf_counter()
    for m in frames:
        rec.write_frame(m)
    assert time.perf_counter() - t < 1.0  # no I/O, no waiting on the producer side
    assert rec.queued == 100
    rec.start()
    stats = rec.close()
    assert stats.frames == 100 and stats.dropped == 150
    with McapRecording(tmp_path / "d.mcap") as r:
        assert len(list(r.frames())) == 100
        meta = {m.name: m.values for m in r.scan_result.metadata}
    assert meta["npc.recorder_stats"]["dropped"] == "150"


def test_chunks_reach_the_disk_while_recording(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    rec = Recorder(path, flush_interval_s=0.1)
    try:
        for m in _counter_frames(500):
            rec.write_frame(m)

        def on_disk() -> int:
            with McapRecording(path) as r:
                return sum(1 for _ in r.frames(strict=False))

        deadline = time.monotonic() + 20
        while on_disk() < 500:  # a condition, not a sleep: no wall-clock luck
            assert time.monotonic() < deadline, "frames never flushed"
            time.sleep(0.05)
    finally:
        rec.close()


def test_unwritable_paths_are_clear_errors_at_start(tmp_path: Path) -> None:
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    with pytest.raises(RecordingError, match="does not exist"):
        Recorder(tmp_path / "missing" / "x.mcap")
    with pytest.raises(RecordingError, match="does not exist"):
        Recorder(afile / "x.mcap")
    with pytest.raises(RecordingError, match="is a directory"):
        Recorder(tmp_path)
    with pytest.raises(RecordingError, match="MiB free"):
        Recorder(tmp_path / "x.mcap", min_free_bytes=1 << 62)
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_full_disk_is_an_error_at_start() -> None:
    with pytest.raises(RecordingError, match="cannot record to /dev/full"):
        Recorder("/dev/full", min_free_bytes=0)


def test_npc_record_reports_unwritable_path(tmp_path: Path, capsys) -> None:
    rc = npc_main(["record", str(tmp_path / "no" / "x.mcap"), "--raw", "-i", "virtual"])
    assert rc != 0
    err = capsys.readouterr().err
    assert "npc record: error: cannot record to" in err and err.count("\n") == 1
