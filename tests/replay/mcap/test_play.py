"""Playback timing: absolute deadlines, --rate, --fast, --loop, skip of idle gaps."""

from __future__ import annotations

import threading
from pathlib import Path

import can
import pytest

from gateway.cli import main as npc_main
from gateway.errors import ConfigError
from replay.mcap.player import Schedule, play


class FakeClock:
    """A clock that only moves when the player sleeps (plus a fixed overshoot)."""

    def __init__(self, overshoot: float = 0.0) -> None:
        self.now = 1000.0
        self.overshoot = overshoot
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.now += dt + self.overshoot


class ListBus:
    def __init__(self, clock: FakeClock | None = None) -> None:
        self.clock = clock
        self.sent: list[tuple[float, can.Message]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.clock() if self.clock else 0.0, msg))


def _msgs(times: list[float]) -> list[can.Message]:
    return [can.Message(timestamp=t, arbitration_id=i, data=b"\x00") for i, t in enumerate(times)]


def test_schedule_is_absolute_and_scaled() -> None:
    s = Schedule(start=50.0, rate=2.0, skip_s=None)
    assert [s.deadline(t) for t in (10.0, 10.5, 11.0, 14.0)] == [50.0, 50.25, 50.5, 52.0]
    with pytest.raises(ConfigError):
        Schedule(0.0, rate=0.0)


def test_schedule_shortens_long_idle_gaps() -> None:
    s = Schedule(start=0.0, rate=1.0, skip_s=5.0)
    assert [s.deadline(t) for t in (0.0, 1.0, 101.0, 102.0)] == [0.0, 1.0, 6.0, 7.0]


def test_sleep_overshoot_does_not_accumulate() -> None:
    clock = FakeClock(overshoot=0.0004)  # every sleep wakes 0.4 ms late
    bus = ListBus(clock)
    times = [i * 0.001 for i in range(1000)]
    stats = play(lambda: _msgs(times), bus, clock=clock, sleep=clock.sleep, keep_lateness=True)
    assert stats.sent == 1000
    sent_at = [t for t, _ in bus.sent]
    # frame i goes out within one overshoot of start + t_i: no drift after 1000 frames
    for t_sent, t_rec in zip(sent_at, times, strict=True):
        assert 0.0 <= t_sent - (1000.0 + t_rec) <= 0.0004 + 1e-9
    assert stats.max_lateness_s <= 0.0004 + 1e-9


def test_rate_fast_and_loop() -> None:
    times = [0.0, 0.5, 1.0]
    clock = FakeClock()
    bus = ListBus(clock)
    play(lambda: _msgs(times), bus, rate=4.0, clock=clock, sleep=clock.sleep)
    assert [t - 1000.0 for t, _ in bus.sent] == [0.0, 0.125, 0.25]

    clock = FakeClock()
    bus = ListBus(clock)
    play(lambda: _msgs(times), bus, fast=True, clock=clock, sleep=clock.sleep)
    assert clock.sleeps == [] and len(bus.sent) == 3

    clock = FakeClock()
    bus = ListBus(clock)
    stats = play(lambda: _msgs(times), bus, loop=True, max_loops=3, clock=clock, sleep=clock.sleep)
    assert stats.loops == 3 and stats.sent == 9
    # each pass follows the last one by one mean frame gap (0.5 s)
    assert [round(t - 1000.0, 9) for t, _ in bus.sent] == [0, 0.5, 1, 1.5, 2, 2.5, 3, 3.5, 4]


def test_stop_event_ends_playback() -> None:
    stop = threading.Event()
    bus = ListBus()

    def source():
        for m in _msgs([0.0] * 100):
            if m.arbitration_id == 10:
                stop.set()
            yield m

    stats = play(source, bus, fast=True, stop=stop)
    assert stats.sent == 10


def test_npc_play_on_virtual_bus(tmp_path: Path, capsys) -> None:
    log = tmp_path / "short.log"
    log.write_text(
        "".join(f"({i * 0.001:.6f}) can0 18FEF100#{i:02X}00000000000000\n" for i in range(50))
        + "(0.050000) garbage line\n"
    )
    assert npc_main(["play", str(log), "-i", "virtual", "-c", "p1", "--rate", "10"]) == 0
    assert "sent 50 frames" in capsys.readouterr().out
    assert npc_main(["play", str(tmp_path / "none.log"), "-i", "virtual"]) != 0


def test_play_delivers_in_order_on_virtual_bus() -> None:
    from gateway.service.bus import open_bus

    msgs = [
        can.Message(timestamp=i * 0.0005, arbitration_id=0x100 + i, data=bytes([i]))
        for i in range(200)
    ]
    with open_bus("virtual", "play-order") as tx, open_bus("virtual", "play-order") as rx:
        play(lambda: msgs, tx)
        got = []
        while (m := rx.recv(0.5)) is not None:
            got.append(m.arbitration_id)
    assert got == [m.arbitration_id for m in msgs]
