"""MCAP as a python-can format: entry points, can.Logger/LogReader, the CLI tools,
and the acceptance round trip normal.log -> .mcap -> .log."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import jsonschema
import pytest
from mcap.reader import make_reader

from gateway.cli import main as npc_main
from gateway.service.logs import read_log
from replay.mcap import schema as ms
from replay.mcap.can_plugin import McapReader, McapWriter

PY = sys.executable


def _key(m: can.Message) -> tuple[int, bytes, bool, int]:
    return (m.arbitration_id, bytes(m.data), m.is_extended_id, round(m.timestamp * 1e6))


def test_entry_points_register_mcap() -> None:
    from can.io.logger import MESSAGE_WRITERS, _update_writer_plugins
    from can.io.player import MESSAGE_READERS, _update_reader_plugins

    _update_writer_plugins()
    _update_reader_plugins()
    assert MESSAGE_WRITERS[".mcap"] is McapWriter
    assert MESSAGE_READERS[".mcap"] is McapReader


def test_normal_log_round_trip(normal_log: Path, tmp_path: Path, capsys) -> None:
    x, y = tmp_path / "x.mcap", tmp_path / "y.log"
    assert npc_main(["convert", str(normal_log), str(x)]) == 0
    assert npc_main(["convert", str(x), str(y)]) == 0
    capsys.readouterr()
    ref = [_key(m) for m in read_log(normal_log)]
    assert len(ref) == 19957
    assert [_key(m) for m in read_log(y)] == ref
    assert [_key(m) for m in can.LogReader(x)] == ref
    # y.log is plain candump: python-can reads it too
    assert [_key(m) for m in can.LogReader(y)] == ref


def test_decoded_channels_validate_against_their_schemas(normal_log: Path, tmp_path: Path) -> None:
    x = tmp_path / "x.mcap"
    with can.Logger(x, vehicle_id="TRUCK-7", bitrate=250000) as w:
        for m in read_log(normal_log):
            w(m)
    with x.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        validators: dict[int, jsonschema.Draft202012Validator] = {}
        topics: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            v = validators.get(schema.id)
            if v is None:
                body = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(body)
                v = validators[schema.id] = jsonschema.Draft202012Validator(body)
            obj = json.loads(message.data)
            v.validate(obj)
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic == "/j1939/EEC1":
                assert obj["sa"] == 0 and obj["pgn"] == 61444
                assert obj["EngineSpeed"] is None or 0 <= obj["EngineSpeed"] <= 8031.875
                assert message.log_time == ms.to_ns(obj["t"])
        attachments = list(reader.iter_attachments())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert topics["/can/can0/rx"] == 19957
    for name in ("EEC1", "CCVS1", "LFE1", "TSC1", "EC1"):
        assert topics[f"/j1939/{name}"] > 0
    assert [a.name for a in attachments] == ["npc_j1939.dbc"]
    rec = meta[ms.RECORDING_METADATA]
    assert rec["vehicle_id"] == "TRUCK-7" and rec["bitrate"] == "250000"
    assert rec["dbc_sha256"] == hashlib.sha256(attachments[0].data).hexdigest()


def _wait_for(pred, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("condition not reached in time")
        time.sleep(0.05)


def _group(offset: int) -> tuple[str, int]:
    n = (os.getpid() * 7 + offset) % 250 + 1
    return f"239.74.{n}.{(os.getpid() % 200) + 1}", 40000 + (os.getpid() * 3 + offset) % 20000


def _interrupt(proc: subprocess.Popen, tries: int = 4, wait_s: float = 15.0) -> None:
    """Ctrl-C, as a user stops ``can.logger``; once more each ``wait_s`` it is still
    running (a first SIGINT has been seen to go unanswered under load in `make test`,
    cause not found); still running after ``tries``: its threads' stacks in the failure."""
    for _ in range(tries):
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue
    status = Path(f"/proc/{proc.pid}/status")
    sig = [ln for ln in status.read_text().splitlines() if ln.startswith("Sig")] \
        if status.exists() else []  # which signals it ignores, blocks, catches (hex masks)
    proc.send_signal(signal.SIGABRT)
    out, _ = proc.communicate(timeout=30)
    pytest.fail(f"can.logger did not stop on SIGINT ({sig}); its stacks:\n"
                f"{out.decode()[-4000:]}")


def test_python_can_logger_and_player_cli(tmp_path: Path) -> None:
    group, port = _group(1)
    out = tmp_path / "log.mcap"
    logger = subprocess.Popen(
        [
            PY,
            "-X",
            "faulthandler",  # SIGABRT dumps where it is, should it not stop (below)
            "-c",
            # Ctrl-C raises KeyboardInterrupt in the logger whatever SIGINT state it
            # inherits (a process ignoring SIGINT passes that on to what it starts)
            "import runpy, signal, sys"
            "; signal.signal(signal.SIGINT, signal.default_int_handler)"
            "; signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})"
            "; sys.argv[0] = 'can.logger'"
            "; runpy.run_module('can.logger', run_name='__main__', alter_sys=True)",
            "-f",
            str(out),
            "-i",
            "udp_multicast",
            "-c",
            group,
            "--bus-kwargs",
            f"port={port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        assert logger.stdout is not None
        line = logger.stdout.readline()  # "Connected to ..." once the bus is open
        assert b"Connected" in line, line
        logger.stdout.readline()
        # the MCAP writer is open (the header and the DBC attachment are on disk) before
        # anything is sent: on a loaded machine the plugin's imports take seconds, and a
        # SIGINT that lands in them rather than in the receive loop is not this test's point
        deadline = time.monotonic() + 60.0
        while not (out.exists() and out.stat().st_size > 0) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert out.exists() and out.stat().st_size > 0, "can.logger never opened the file"
        sent = [
            can.Message(arbitration_id=0x18FEF100 + i, data=bytes([i % 256] * 8), timestamp=0)
            for i in range(50)
        ]
        with can.Bus(interface="udp_multicast", channel=group, port=port) as bus:
            time.sleep(0.3)
            for m in sent:
                bus.send(m)
                time.sleep(0.002)
        time.sleep(1.0)  # the logger reads 50 datagrams in milliseconds; generous margin
    finally:
        _interrupt(logger)
    got = list(can.LogReader(out))
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in sent
    ]
    # python -m can.player replays the .mcap (short span, so this is quick)
    res = subprocess.run(
        [PY, "-m", "can.player", "-i", "virtual", "-c", "x", str(out)],
        capture_output=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr.decode()[-2000:]


def test_writer_options_and_append(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="append"):
        McapWriter(tmp_path / "a.mcap", append=True)
    w = McapWriter(tmp_path / "b.mcap", decode="false", channel="vcan3")
    w(can.Message(arbitration_id=1, is_extended_id=False, data=b"\x01", timestamp=2.5))
    w.stop()
    (m,) = list(can.LogReader(tmp_path / "b.mcap"))
    assert m.channel == "vcan3" and m.timestamp == 2.5 and not m.is_extended_id
    with (tmp_path / "b.mcap").open("rb") as f:
        s = make_reader(f).get_summary()
    assert s is not None
    assert {c.topic for c in s.channels.values()} == {"/can/vcan3/rx"}
    assert not s.attachment_indexes  # no decoding: no DBC attached
