"""`npc record` across processes over udp_multicast: SIGKILL loses at most ~1 s,
SIGTERM finishes the file cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from gateway.service.bus import open_bus
from replay.mcap.player import play
from replay.mcap.reader import McapRecording

NPC = [sys.executable, "-m", "gateway.cli"]


def _group(offset: int) -> tuple[str, int]:
    pid = os.getpid()
    return f"239.75.{(pid + offset) % 250 + 1}.{pid % 199 + 1}", 30000 + (pid * 5 + offset) % 25000


def _frames(n: int, period: float) -> list[can.Message]:
    # unique payloads (a counter) so what arrived can be matched exactly
    return [
        can.Message(
            timestamp=i * period,
            arbitration_id=0x18FF1000 | (i % 200),
            data=i.to_bytes(4, "little") + b"\xaa\xbb\xcc\xdd",
        )
        for i in range(n)
    ]


class _TimedBus:
    """Wraps the sending bus: remembers when every frame went out."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.sent: list[tuple[float, bytes]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        self.sent.append((time.monotonic(), bytes(msg.data)))


def _start_recorder(out: Path, group: str, port: int, *extra: str) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen(
        [
            *NPC,
            "record",
            str(out),
            "-i",
            "udp_multicast",
            "-c",
            group,
            "--bus-kwargs",
            f"port={port}",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()  # printed once the bus is open and the file started
    if b"recording" not in line:
        proc.kill()
        raise AssertionError(f"recorder did not start: {line!r} {proc.stderr.read()!r}")
    return proc


def _play_in_thread(tbus: _TimedBus, frames: list[can.Message], stop: threading.Event):
    th = threading.Thread(
        target=play, args=(lambda: frames, tbus), kwargs={"stop": stop}, daemon=True
    )
    th.start()
    return th


@pytest.mark.slow
def test_sigkill_loses_at_most_one_second(tmp_path: Path) -> None:
    group, port = _group(11)
    out = tmp_path / "killed.mcap"
    proc = _start_recorder(out, group, port)
    frames = _frames(8000, 0.001)  # 1 kHz, paced: 8 s if never stopped
    stop = threading.Event()
    with open_bus("udp_multicast", group, port=port) as bus:
        tbus = _TimedBus(bus)
        time.sleep(0.2)
        th = _play_in_thread(tbus, frames, stop)
        # kill once 3 s of traffic went out (a count, not a sleep)
        deadline = time.monotonic() + 60
        while len(tbus.sent) < 3000:
            assert time.monotonic() < deadline and th.is_alive()
            time.sleep(0.01)
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=20)
        stop.set()
        th.join(timeout=20)
    before = [data for t, data in tbus.sent if t < t_kill - 1.0]
    assert len(before) >= 1500
    with McapRecording(out) as rec:
        got = [f.data for f in rec.frames(strict=False)]
        damage = rec.scan_result.damage
    assert damage and not rec.scan_result.complete  # killed: no footer, and it says so
    assert got[: len(before)] == before, (len(got), len(before))


@pytest.mark.slow
def test_sigterm_finishes_the_file(tmp_path: Path) -> None:
    group, port = _group(12)
    out = tmp_path / "term.mcap"
    proc = _start_recorder(out, group, port)
    frames = _frames(300, 0.002)
    with open_bus("udp_multicast", group, port=port) as bus:
        time.sleep(0.2)
        play(lambda: frames, bus)

    def on_disk() -> int:
        with McapRecording(out) as rec:
            return sum(1 for _ in rec.frames(strict=False))

    deadline = time.monotonic() + 30
    while on_disk() < len(frames):  # chunks reach the disk every 0.25 s: wait for them
        assert time.monotonic() < deadline, "recorder never wrote the frames"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    stdout, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0
    assert b"recorded 300 frames" in stdout
    with McapRecording(out) as rec:
        got = [f.data for f in rec.frames()]  # strict: a complete, undamaged file
        assert rec.scan_result.complete
    assert got == [bytes(m.data) for m in frames]
