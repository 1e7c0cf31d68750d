"""Other log formats: Vehicle Spy CSV read, Vector CSV refused in one line, .trc non-data counted.

The sample files are small and written here, in each format's published column layout.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gateway.errors import InputFormatError
from gateway.j1939.decode import FrameDecoder
from gateway.service.logs import read_log

REPO = Path(__file__).resolve().parents[3]
EEC1_ID = 0x0CF00400
EEC1_DATA = "21 9B 9B DD 2F 00 0F 9B"  # engine speed 0x2FDD * 0.125 = 1531.625 rpm

VECTOR_CSV = (
    "Vector CANalyzer / CANoe CSV export\n"
    "Time [\xb5s];Channel;ID;Name;Dir;DLC;Data\n"
    "1000;1;0CF00400x;EEC1;Rx;8;21 9B 9B DD 2F 00 0F 9B\n"
)
VECTOR_CSV_NO_BANNER = "Time;Chn;ID;Name;Dir;DLC;Data\n0.001;1;CF00400x;EEC1;Rx;8;21 9B\n"
SPY_CSV = (
    "Vehicle Spy 3 Buffer Export\n"
    "Line,Abs Time(Sec),Rel Time (Sec),Status,Er,Tx,Description,Network,Node,Arb ID,"
    "Remote,Xtd,B1,B2,B3,B4,B5,B6,B7,B8\n"
    "1,12.500000,0.000000,0,F,F,EEC1,HS CAN,,0CF00400,F,T," + EEC1_DATA.replace(" ", ",") + "\n"
    "2,12.510000,0.010000,0,F,F,Short,HS CAN,,123,F,F,01,02,,,,,,\n"
    "3,12.520000,0.020000,0,F,F,Network event,HS CAN,,,,,,,,,,,,\n"
)
TRC_V21 = (
    ";$FILEVERSION=2.1\n"
    ";$STARTTIME=43000.5\n"
    ";$COLUMNS=N,O,T,B,I,d,R,L,D\n"
    "      1         0.100 DT 1 0CF00400 Rx - 8  " + EEC1_DATA + "\n"
    "      2         0.200 ER 1 - Rx - 5  00 01 02 00 00\n"
    "      3         0.300 ST 1 - Rx - 4  00 00 00 08\n"
    "      4         0.400 EV 1 - Rx - 0\n"
    "      5         0.500 ER 1 - Rx - 5  00 01 02 00 00\n"
    "      6         0.600 DT 1 0CF00400 Rx - 8  " + EEC1_DATA + "\n"
)


def _npc_decode(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gateway", "decode", str(path)],
        capture_output=True, text=True, cwd=REPO, timeout=60,
    )


@pytest.mark.parametrize("text", [VECTOR_CSV, VECTOR_CSV_NO_BANNER])
def test_vector_csv_is_named_with_the_supported_formats(tmp_path: Path, text: str) -> None:
    path = tmp_path / "vector.csv"
    path.write_bytes(text.encode("latin-1"))  # the µ of 'µs' is byte 0xb5: not UTF-8
    with pytest.raises(InputFormatError) as info:
        list(read_log(path))
    message = str(info.value)
    assert "\n" not in message
    assert "recognised as Vector CANalyzer/CANoe CSV" in message
    assert "supported formats:" in message and "Vector ASC (.asc)" in message
    assert "codec" not in message and "unpack" not in message


def test_npc_decode_says_one_line_for_vector_csv(tmp_path: Path) -> None:
    path = tmp_path / "vector.csv"
    path.write_bytes(VECTOR_CSV.encode("latin-1"))
    done = _npc_decode(path)
    assert done.returncode != 0
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, done.stderr
    assert "Vector CANalyzer/CANoe CSV" in lines[0] and "supported formats" in lines[0]
    assert "Traceback" not in done.stderr


def test_unknown_csv_layout_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "other.csv"
    path.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputFormatError, match=r"unknown layout.*supported formats"):
        list(read_log(path))


def test_python_can_csv_still_read(tmp_path: Path) -> None:
    path = tmp_path / "pc.csv"
    path.write_text(
        "timestamp,arbitration_id,extended,remote,error,dlc,data\n"
        "1.5,0x0CF00400,1,0,0,8,IZub3S8AD5s=\n"
    )
    (msg,) = list(read_log(path))
    assert msg.arbitration_id == EEC1_ID and bytes(msg.data) == bytes.fromhex(EEC1_DATA)


def test_vehicle_spy_csv_is_read_and_decoded(tmp_path: Path) -> None:
    path = tmp_path / "spy.csv"
    path.write_bytes(SPY_CSV.encode("latin-1"))
    frames = read_log(path)
    msgs = list(frames)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in msgs] == [
        (EEC1_ID, True, bytes.fromhex(EEC1_DATA)), (0x123, False, b"\x01\x02")]
    assert msgs[0].timestamp == pytest.approx(12.5)
    assert frames.format == "Vehicle Spy CSV"
    assert frames.bad_lines == 1  # the network-event row
    d = FrameDecoder().decode_message(msgs[0])
    assert d is not None and d.name == "EEC1"
    assert d.signals["EngineSpeed"] == pytest.approx(1531.625)


def test_trc_non_data_records_counted(tmp_path: Path) -> None:
    path = tmp_path / "x.trc"
    path.write_text(TRC_V21)
    frames = read_log(path)
    msgs = list(frames)
    assert len(msgs) == 2 and all(m.arbitration_id == EEC1_ID for m in msgs)
    assert frames.non_data == {"ER": 2, "ST": 1, "EV": 1}


def test_npc_decode_reports_trc_non_data_records(tmp_path: Path) -> None:
    path = tmp_path / "x.trc"
    path.write_text(TRC_V21)
    done = _npc_decode(path)
    assert done.returncode == 0, done.stderr
    assert "non-data records skipped: ER=2, EV=1, ST=1" in done.stderr
    assert done.stdout.count("EEC1") == 2
