"""gateway.service.logs.read_log: candump forms, python-can formats, bad lines counted."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.errors import InputFormatError
from gateway.service.logs import parse_candump_line, read_log


def test_display_form_with_and_without_timestamp() -> None:
    m = parse_candump_line(" (000.005001)  can0  18FEDF00   [8]  8A A0 28 7D 7D FF FF F5")
    assert m is not None
    assert (m.timestamp, m.arbitration_id, m.is_extended_id, m.channel) == (
        0.005001,
        0x18FEDF00,
        True,
        "can0",
    )
    assert bytes(m.data) == bytes.fromhex("8AA0287D7DFFFFF5")
    m = parse_candump_line("can0  18EAFF31   [3]  E9 FE 00")
    assert m is not None and m.timestamp == 0.0 and bytes(m.data) == b"\xe9\xfe\x00"
    m = parse_candump_line("  vcan0  123   [2]  01 02")
    assert m is not None and not m.is_extended_id and m.arbitration_id == 0x123
    m = parse_candump_line("(1.5) can0 18FEF100 [8] remote request")
    assert m is not None and m.is_remote_frame and m.dlc == 8


def test_hash_form_with_and_without_timestamp() -> None:
    m = parse_candump_line("(1436509052.249713) can0 18FEF100#FF3417FCFF6800CF")
    assert m is not None and m.timestamp == pytest.approx(1436509052.249713)
    assert m.is_extended_id and m.arbitration_id == 0x18FEF100
    assert bytes(m.data) == bytes.fromhex("FF3417FCFF6800CF")
    m = parse_candump_line("can0 18FEF100#FF3417FCFF6800CF")
    assert m is not None and m.timestamp == 0.0 and m.arbitration_id == 0x18FEF100
    m = parse_candump_line("(1.0) can0 123#R")
    assert m is not None and m.is_remote_frame and not m.is_extended_id
    m = parse_candump_line("(1.0) can0 20000080#0000000000000000")
    assert m is not None and m.is_error_frame
    m = parse_candump_line("(1.0) can0 18FEF100##1" + "00" * 12)
    assert m is not None and m.is_fd and len(m.data) == 12
    m = parse_candump_line("(1.0) can0 18FEF100#0102 R")  # trailing direction flag
    assert m is not None and bytes(m.data) == b"\x01\x02"


@pytest.mark.parametrize(
    "line",
    [
        "garbage",
        "(0.1) can0 18FEF100#0",  # odd hex digits
        "(0.1) can0 18FEF100#zz",
        "(0.1) can0 18FEF100#" + "00" * 9,  # 9 bytes classic
        "(0.1) can0 18FEF100 [8] 01 02",  # dlc does not match
        "(0.1) can0 800 [1] 01",  # 11-bit id too big
        "(0.1) can0 7FFFFFFF [1] 01",  # flag bits candump never prints
        "(0.1) can0 18FEF100 [8] 01 02 03 04 05 06 07 0G",
        "(0.1) can0 18FEF100#R\u00b9",  # a remote frame's DLC that isdigit() but not int()
    ],
)
def test_bad_lines_are_none(line: str) -> None:
    assert parse_candump_line(line) is None


@given(st.text(max_size=80))
@settings(max_examples=500, deadline=None)
def test_random_text_never_raises(line: str) -> None:
    parse_candump_line(line)
    parse_candump_line("(1.0) can0 18FEF100#" + line)
    parse_candump_line("(1.0) can0 18FEF100 [8] " + line)


def test_bad_lines_counted_not_fatal(tmp_path: Path) -> None:
    p = tmp_path / "mixed.log"
    p.write_text(
        "# a comment\n"
        " (000.000000)  can0  18FCF200   [8]  E1 FF FF FF FF FF FF FF\n"
        "this is not a frame\n"
        "\n"
        "(0.002) can0 0CF00400#219B9BDD2F000F9B\n"
        "can0 18FEF100#FF3417FC\x00\x01\n"
        "can0 18FEF100#FF3417FCFF6800CF\n"
    )
    frames = read_log(p)
    msgs = list(frames)
    assert [m.arbitration_id for m in msgs] == [0x18FCF200, 0x0CF00400, 0x18FEF100]
    assert frames.frames == 3 and frames.bad_lines == 2 and frames.lines == 7
    assert frames.bad_samples[0][0] == 3


def test_unreadable_file_raises(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError):
        read_log(tmp_path / "missing.log")
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"not a blf file at all" * 10)
    with pytest.raises(InputFormatError):
        list(read_log(bad))


MESSAGES = [
    can.Message(
        timestamp=1.0 + i * 0.01,
        arbitration_id=0x0CF00400 + i,
        is_extended_id=True,
        data=bytes([i] * 8),
        channel=0,
    )
    for i in range(5)
] + [
    can.Message(
        timestamp=1.1, arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02", channel=0
    )
]


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".trc", ".csv", ".log"])
def test_python_can_formats(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"frames{suffix}"
    with can.Logger(str(path)) as writer:
        for m in MESSAGES:
            writer.on_message_received(m)
    got = list(read_log(path))
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in MESSAGES
    ]
    # some formats store times relative to the first frame: compare the spacing
    assert got[1].timestamp - got[0].timestamp == pytest.approx(0.01, abs=1e-3)


def test_gzip_candump(tmp_path: Path) -> None:
    import gzip

    p = tmp_path / "x.log.gz"
    with gzip.open(p, "wt") as fh:
        fh.write("(0.5) can0 0CF00400#219B9BDD2F000F9B\n")
    msgs = list(read_log(p))
    assert len(msgs) == 1 and msgs[0].timestamp == 0.5
