"""--start-time: recordings on simulated time get a documented, fixed epoch start
(replay.mcap.start_time); what Foxglove reads (the MCAP log times, checked with the
``mcap`` library) starts at that date, what our readers give back is unchanged."""

from __future__ import annotations

import io

import can
import pytest
from mcap.reader import make_reader

from gateway.cli import main as npc_main
from gateway.errors import ConfigError
from gateway.service.core import SCHEMAS, TOPIC_STATUS
from replay.mcap.reader import McapRecording
from replay.mcap.start_time import (
    DEFAULT_START_TIME,
    TIME_METADATA,
    iso,
    parse_start_time,
)
from replay.mcap.writer import RecordingWriter

BASE = 1_704_067_200 * 10**9  # 2024-01-01T00:00:00Z


def test_parse_start_time_forms_and_errors() -> None:
    assert parse_start_time(DEFAULT_START_TIME) == BASE
    assert parse_start_time("2024-01-01T01:00:00+01:00") == BASE
    assert parse_start_time("2024-01-01T00:00:00") == BASE  # naive = UTC
    assert parse_start_time("1704067200") == BASE
    assert parse_start_time("1704067200.5") == BASE + 500_000_000
    assert parse_start_time("0") == 0
    assert iso(BASE) == DEFAULT_START_TIME and iso(BASE + 250_000_000).endswith(":00.25Z")
    for bad in ("yesterday", "-5", "1e12", ""):
        with pytest.raises(ConfigError, match="--start-time"):
            parse_start_time(bad)


def _write(start_time_ns: int) -> bytes:
    buf = io.BytesIO()
    w = RecordingWriter(buf, metadata={"source": "test"}, start_time_ns=start_time_ns)
    for k in range(5):
        w.write_frame(can.Message(timestamp=0.01 * k, arbitration_id=0x0CF00400,
                                  data=bytes(8), is_extended_id=True), "rx")
    name, schema = SCHEMAS[TOPIC_STATUS]
    w.write_json(TOPIC_STATUS, name, schema, {"t": 0.04, "state": "engaged"}, 40_000_000)
    w.close()
    return buf.getvalue()


def _log_times(data: bytes) -> list[int]:
    return [m.log_time for _, _, m in make_reader(io.BytesIO(data)).iter_messages()]


def test_writer_offsets_log_times_and_readers_give_the_drive_time_back() -> None:
    plain, based = _write(0), _write(BASE)
    assert based == _write(BASE)  # deterministic: same inputs, same bytes
    assert _log_times(plain)[0] == 0  # 1970 in Foxglove
    assert [t - BASE for t in _log_times(based)] == _log_times(plain)
    stats = make_reader(io.BytesIO(based)).get_summary().statistics
    assert stats.message_start_time == BASE  # what Foxglove shows: 2024-01-01
    meta = {m.name: m.metadata for m in make_reader(io.BytesIO(based)).iter_metadata()}
    assert meta[TIME_METADATA] == {"start_time_ns": str(BASE), "start_time": DEFAULT_START_TIME}
    assert TIME_METADATA not in {m.name for m in make_reader(io.BytesIO(plain)).iter_metadata()}
    with McapRecording(io.BytesIO(plain)) as a, McapRecording(io.BytesIO(based)) as b:
        assert list(a.raw_messages()) == list(b.raw_messages())
        assert b.time_base_ns == BASE and a.time_base_ns == 0


def _candump(path, t0: float) -> None:
    path.write_text("".join(f"({t0 + 0.01 * k:.6f}) can0 0CF00400#00112233445566{k:02X}\n"
                            for k in range(20)))


def test_convert_gives_relative_logs_the_start_time_and_back(tmp_path) -> None:
    src, mc, back = tmp_path / "rel.log", tmp_path / "rel.mcap", tmp_path / "back.log"
    _candump(src, 0.0)
    assert npc_main(["convert", str(src), str(mc)]) == 0  # the default start time
    times = _log_times(mc.read_bytes())
    assert times[0] == BASE and times[-1] == BASE + 190_000_000
    assert npc_main(["convert", str(mc), str(back)]) == 0
    assert [ln.split()[0] for ln in back.read_text().splitlines()] == \
        [ln.split()[0] for ln in src.read_text().splitlines()]  # relative again
    assert npc_main(["convert", str(src), str(mc), "--start-time", "0"]) == 0
    assert _log_times(mc.read_bytes())[0] == 0
    assert npc_main(["convert", str(src), str(mc), "--start-time",
                     "2025-06-01T12:00:00Z"]) == 0
    assert _log_times(mc.read_bytes())[0] == parse_start_time("2025-06-01T12:00:00Z")


def test_convert_keeps_absolute_timestamps(tmp_path) -> None:
    src, mc = tmp_path / "abs.log", tmp_path / "abs.mcap"
    _candump(src, 1_750_000_000.0)
    assert npc_main(["convert", str(src), str(mc)]) == 0
    assert _log_times(mc.read_bytes())[0] == 1_750_000_000 * 10**9


def test_sim_fast_recording_starts_at_the_start_time(tmp_path) -> None:
    rec = tmp_path / "sim.mcap"
    assert npc_main(["sim", "--fast", "--road", "flat", "--distance", "100",
                     "--record", str(rec), "--start-time", "2025-06-01T12:00:00Z"]) == 0
    stats = make_reader(rec.open("rb")).get_summary().statistics
    start = parse_start_time("2025-06-01T12:00:00Z")
    assert start <= stats.message_start_time < start + 10**9
    with McapRecording(rec) as r:
        assert next(r.frames()).log_time < 10**9  # the drive's own time
