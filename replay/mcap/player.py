"""``npc play``: put a recorded log back on a bus with its recorded timing.

Like python-can's ``MessageSync``, every frame has an absolute deadline
``start + (t - t0) / rate`` on a monotonic clock, so sleep overshoot never accumulates;
``fast`` sends back to back; ``loop`` repeats the log (the next pass starts one mean
frame gap after the last frame); idle gaps longer than ``skip_s`` are shortened to it.

``Schedule`` is the pure part (recorded time -> deadline); ``play`` is the live loop,
which owns the clock and the sleeping (both injectable for tests).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import can

from gateway.errors import ConfigError

log = logging.getLogger(__name__)


class Schedule:
    """Maps recorded timestamps to deadlines on the playback clock."""

    def __init__(self, start: float, rate: float = 1.0, skip_s: float | None = 60.0) -> None:
        if not rate > 0:
            raise ConfigError(f"--rate must be > 0, got {rate}")
        self.start = start
        self.rate = rate
        self.skip_s = skip_s
        self._t0: float | None = None
        self._prev: float | None = None
        self._skipped = 0.0
        self.offset = 0.0  # added to recorded times (loops)

    def deadline(self, t_recorded: float) -> float:
        t = t_recorded + self.offset
        if self._t0 is None:
            self._t0 = self._prev = t
        assert self._prev is not None
        gap = t - self._prev
        if self.skip_s is not None and gap > self.skip_s:
            self._skipped += gap - self.skip_s
        if t > self._prev:
            self._prev = t
        return self.start + (t - self._t0 - self._skipped) / self.rate


@dataclass(slots=True)
class PlayStats:
    sent: int = 0
    send_errors: int = 0
    loops: int = 0
    lateness_s: list[float] = field(default_factory=list)  # only with keep_lateness

    @property
    def max_lateness_s(self) -> float:
        return max(self.lateness_s, default=0.0)


def play(
    source: Callable[[], Iterable[can.Message]],
    bus: can.BusABC,
    *,
    rate: float = 1.0,
    fast: bool = False,
    loop: bool = False,
    skip_s: float | None = 60.0,
    max_loops: int | None = None,
    stop: threading.Event | None = None,
    keep_lateness: bool = False,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> PlayStats:
    """Send the frames of ``source()`` to ``bus`` on their recorded timing.

    ``source`` is called once per pass (so ``loop`` can restart it). Returns the counts;
    with ``keep_lateness`` also every frame's lateness against its deadline.
    """
    stats = PlayStats()
    schedule = Schedule(clock(), rate, skip_s)
    first_t: float | None = None
    last_t: float | None = None
    n_pass = 0
    while True:
        n_in_pass = 0
        for msg in source():
            if stop is not None and stop.is_set():
                return stats
            if first_t is None:
                first_t = msg.timestamp
            if not fast:
                deadline = schedule.deadline(msg.timestamp)
                delay = deadline - clock()
                if delay > 0:
                    sleep(delay)
                if keep_lateness:
                    stats.lateness_s.append(max(0.0, clock() - deadline))
            try:
                bus.send(msg)
                stats.sent += 1
            except can.CanError as exc:
                stats.send_errors += 1
                if stats.send_errors <= 3:
                    log.warning("send failed: %s", exc)
            last_t = msg.timestamp
            n_in_pass += 1
        n_pass += 1
        stats.loops = n_pass
        if not loop or n_in_pass == 0 or (max_loops is not None and n_pass >= max_loops):
            return stats
        assert first_t is not None and last_t is not None
        span = last_t - first_t
        gap = span / max(1, n_in_pass - 1) if n_in_pass > 1 else 0.001
        schedule.offset += span + gap
