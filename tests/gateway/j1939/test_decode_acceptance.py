"""Acceptance on the real J1939 logs: npc decode figures, fuzz and DoS logs, bounded memory."""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path

import pytest

from gateway.cli import main
from gateway.j1939.decode import FrameDecoder
from gateway.service.logs import read_log
from tests.conftest import shared_path

NORMAL_FRAMES = 19_957


@pytest.fixture(scope="module")
def normal_json(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[dict], str]:
    path = shared_path("j1939-logs", "normal.log")
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        assert main(["decode", "--json", str(path)]) == 0
    rows = [json.loads(line) for line in out.getvalue().splitlines()]
    return rows, err.getvalue()


def _values(rows: list[dict], name: str, signal: str, sa: int) -> list[float | None]:
    return [r["signals"][signal] for r in rows if r["name"] == name and r["sa"] == sa]


def test_normal_log_figures(normal_json: tuple[list[dict], str]) -> None:
    rows, _ = normal_json
    rpm = _values(rows, "EEC1", "EngineSpeed", 0x00)
    assert len(rpm) == 1499 and None not in rpm
    assert min(rpm) >= 1100 and max(rpm) <= 1800  # type: ignore[type-var]
    kmh = _values(rows, "CCVS1", "WheelBasedVehicleSpeed", 0x00)
    assert len(kmh) == 300 and None not in kmh
    assert min(kmh) >= 20 and max(kmh) <= 60  # type: ignore[type-var]
    fuel = _values(rows, "LFE1", "EngineFuelRate", 0x00)
    assert len(fuel) == 300 and min(fuel) >= 1 and max(fuel) <= 15  # type: ignore[type-var]
    ref = _values(rows, "EC1", "EngineReferenceTorque", 0x00)
    assert ref and set(ref) == {1109}
    cab = _values(rows, "CCVS1", "WheelBasedVehicleSpeed", 0x31)
    assert len(cab) == 300 and set(cab) == {None}
    tsc1 = [r for r in rows if r["name"] == "TSC1" and r["sa"] == 0x03]
    assert len(tsc1) == 258
    assert all(r["da"] == 0x00 and "checksum_ok" in r and r["checksum_ok"] is None for r in tsc1)
    # speed/torque limit while shifting, and the release frames with mode 00
    assert {r["signals"]["EngineOverrideControlMode"] for r in tsc1} == {0, 3}
    for r in rows:
        assert set(r) >= {"t", "id", "pgn", "sa", "da", "name", "signals"}


def test_normal_log_every_frame_accounted(normal_json: tuple[list[dict], str]) -> None:
    rows, err = normal_json
    assert f"frames read {NORMAL_FRAMES}:" in err
    assert f"accounted {NORMAL_FRAMES}" in err
    d = FrameDecoder()
    n = sum(
        1
        for m in read_log(shared_path("j1939-logs", "normal.log"))
        if d.decode_message(m) is not None
    )
    c = d.counts
    assert c.frames == NORMAL_FRAMES == c.accounted()
    assert n == len(rows) == c.messages
    dm1_by_bam = 32  # DM1s that arrive by BAM on this log
    ec1 = sum(r["name"] == "EC1" for r in rows)
    assert c.transport > 0 and c.reassembled_decoded == ec1 + dm1_by_bam
    # a multi-packet message appears once, when reassembled
    assert c.reassembled == d.transport.counts.events["completed"]
    s = d.state
    assert s.reference_torque_nm.value == 1109
    assert s.torque_nm() is not None
    assert s.wheel_speed_mps.sa == 0x00 and s.brake_switch.sa == 0x31


@pytest.mark.parametrize("log_name", ["fuzz_1ms_ID_and_Data.log", "dos_1ms.log", "tsc1.log"])
def test_hostile_logs_bounded(log_name: str) -> None:
    path = shared_path("j1939-logs", log_name)
    frames = list(read_log(path))
    d = FrameDecoder()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        peak_sessions = 0
        for m in frames:
            d.decode_message(m)
            peak_sessions = max(peak_sessions, d.transport.active_sessions)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    c = d.counts
    assert c.frames == len(frames) == c.accounted()
    assert peak_sessions <= d.transport.max_sessions
    assert d.transport.buffered_bytes() <= d.transport.max_sessions * 1785
    assert peak - base < 2_000_000  # decoding keeps no per-frame state
    if log_name.startswith("fuzz"):
        assert c.unknown_pgn > 0 and d.transport.counts.rejected_total() > 0
    if log_name.startswith("dos"):
        assert c.decoded > 7000  # the identifier-0 flood decodes as TSC1 from SA 0


def test_cli_table_all_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "x.log"
    log.write_text(
        "(0.000) can0 0CF00400#219B9BDD2F000F9B\n"
        "(0.001) can0 18FEDF00#8AA0287D7DFFFFF5\n"
        "(0.002) can0 123#0102\n"
        "not a frame\n"
        "(0.003) can0 1CECFF00#20220005FFE3FE00\n"
        "(0.004) can0 0C000003#EBFFFADFFFF1FFFF\n"
    )
    assert main(["decode", str(log)]) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert len(lines) == 3 and "EEC1" in lines[0] and "EngineSpeed=1531.62 rpm" in lines[0]
    assert "EEC3" in lines[1] and "NominalFrictionPercentTorque=13 %" in lines[1]
    assert "TSC1" in lines[2] and "checksum_ok=None" in lines[2]
    assert "frames read 5: decoded 3, unknown PGN 0, transport 1, rejected 1" in err
    assert "1 unreadable lines skipped" in err
    assert main(["decode", "--all", "--json", str(log)]) == 0
    out, _ = capsys.readouterr()
    rows = [json.loads(x) for x in out.splitlines()]
    assert [r.get("kind", r.get("name")) for r in rows] == [
        "EEC1",
        "EEC3",
        "rejected",
        "transport",
        "TSC1",
    ]
    assert rows[2]["reason"] == "not_extended"
    assert rows[4]["checksum_ok"] is None
    empty = tmp_path / "junk.log"
    empty.write_text("junk\nmore junk\n")
    assert main(["decode", str(empty)]) != 0
    assert "no CAN frames" in capsys.readouterr().err
    assert main(["decode", str(tmp_path / "absent.log")]) != 0
    assert main(["decode", "--dbc", str(tmp_path / "nope.dbc"), str(log)]) != 0
    assert "DBC not found" in capsys.readouterr().err


def test_mcap_through_entry_point(tmp_path: Path) -> None:
    pytest.importorskip("replay.mcap.can_plugin")
    import can

    path = tmp_path / "x.mcap"
    with can.Logger(str(path)) as w:
        for i in range(3):
            w.on_message_received(
                can.Message(
                    timestamp=1 + i * 0.01,
                    arbitration_id=0x0CF00400,
                    data=bytes.fromhex("219B9BDD2F000F9B"),
                )
            )
    d = FrameDecoder()
    msgs = [d.decode_message(m) for m in read_log(path)]
    assert [m.name for m in msgs if m] == ["EEC1"] * 3
