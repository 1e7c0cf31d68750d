"""Thin runners around the pure :class:`replay.truck.rig.TruckRig` core.

- :func:`run_simulated`: simulated time, in one process, on a python-can bus (usually
  ``virtual`` with ``preserve_timestamps=True``): every tick the rig's frames go onto
  the bus stamped with simulated time, and whatever other nodes on the bus sent (a
  gateway stepped by ``on_tick``) is drained and handed to the rig. Deterministic and
  as fast as the CPU allows.
- :func:`run_realtime`: the rig as its own process on a real or ``udp_multicast`` bus,
  paced by the wall clock (frames leave at their scheduled times, spread over the tick
  so a multicast bus is not hit by bursts). This is the only place here that reads a
  clock or sleeps; both are injectable for tests.

A bus is opened by the caller through ``gateway.service.bus``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can

from replay.truck.ecus.nodes import Frame
from replay.truck.rig import TruckRig

log = logging.getLogger(__name__)


class FrameSink(Protocol):
    """Where sent frames are also written (an MCAP writer or recorder)."""

    def write_frame(self, msg: can.Message, direction: str = ...) -> None: ...


@dataclass(slots=True)
class RunResult:
    """What a run did (the figures ``npc sim --json`` reports)."""

    sim_s: float
    wall_s: float
    distance_m: float
    fuel_l: float
    frames_sent: int
    frames_received: int
    stop_reason: str
    cpu_s: float = math.nan  # process CPU time of the run (robust to a busy machine)

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    def summary(self) -> dict[str, float | int | str]:
        d = self.distance_m
        return {
            "fuel_l_per_100km": self.fuel_l / d * 1e5 if d > 0 else math.nan,
            "fuel_l": self.fuel_l,
            "distance_m": d,
            "duration_s": self.sim_s,
            "mean_speed_mps": d / self.sim_s if self.sim_s > 0 else 0.0,
            "realtime_factor": self.realtime_factor,
            "realtime_factor_cpu": self.sim_s / self.cpu_s if self.cpu_s > 0 else math.inf,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "stop_reason": self.stop_reason,
        }


def _to_message(f: Frame) -> can.Message:
    return can.Message(
        timestamp=f.t,
        arbitration_id=f.arbitration_id,
        data=f.data,
        is_extended_id=True,
        dlc=len(f.data),
        check=False,
    )


def run_simulated(
    rig: TruckRig,
    bus: can.BusABC | None,
    *,
    distance_m: float,
    max_time_s: float | None = None,
    tick_s: float = 0.01,
    sink: FrameSink | None = None,
    on_tick: Callable[[float], None] | None = None,
) -> RunResult:
    """Drive until the truck covered ``distance_m`` (or ``max_time_s`` of bus time).

    ``bus`` None runs without a bus (frames still built, counted and written to
    ``sink``). ``on_tick(t)`` runs after the rig's frames of each tick are on the bus.
    """
    s0 = rig.state.s
    fuel0 = rig.state.fuel_l
    t0 = rig.t
    if max_time_s is None:
        max_time_s = distance_m / 3.0 + 3600.0
    sent = received = 0
    k = 0
    reason = "distance"
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    send = bus.send if bus is not None else None
    recv = bus.recv if bus is not None else None
    write = sink.write_frame if sink is not None else None
    while True:
        k += 1
        t = t0 + k * tick_s
        for f in rig.step(t):
            if send is not None or write is not None:
                msg = _to_message(f)
                if send is not None:
                    send(msg)
                if write is not None:
                    write(msg, "tx")
            sent += 1
        if on_tick is not None:
            on_tick(t)
        if recv is not None:
            while (m := recv(0.0)) is not None:
                received += 1
                rig.receive(m.timestamp, m.arbitration_id, bytes(m.data))
        if rig.state.s - s0 >= distance_m:
            break
        if t - t0 >= max_time_s:
            reason = "time"
            break
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    st = rig.state
    return RunResult(t - t0, wall, st.s - s0, st.fuel_l - fuel0, sent, received, reason, cpu)


def run_realtime(
    rig: TruckRig,
    bus: can.BusABC,
    *,
    distance_m: float,
    max_time_s: float | None = None,
    tick_s: float = 0.01,
    sink: FrameSink | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    should_stop: Callable[[], bool] | None = None,
) -> RunResult:
    """Run the rig against the wall clock (its own process, e.g. on ``udp_multicast``).

    Bus time is seconds since the start; received frames are stamped on arrival.
    """
    s0 = rig.state.s
    fuel0 = rig.state.fuel_l
    if max_time_s is None:
        max_time_s = distance_m / 3.0 + 3600.0
    start = clock()
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    sent = received = 0
    k = 0
    reason = "distance"
    queue: list[Frame] = []
    while True:
        k += 1
        t_tick = rig.t + tick_s
        queue.extend(rig.step(t_tick))
        # send each frame at its time; listen in between
        while True:
            now = clock() - start
            while queue and queue[0].t <= now:
                f = queue.pop(0)
                msg = _to_message(f)
                msg.timestamp = time.time()
                bus.send(msg)
                if sink is not None:
                    sink.write_frame(msg, "tx")
                sent += 1
            wait_until = min(queue[0].t if queue else t_tick, t_tick)
            remaining = wait_until - now
            if remaining <= 0:
                if now >= t_tick:
                    break
                continue
            m = bus.recv(timeout=remaining)
            if m is not None:
                received += 1
                rig.receive(clock() - start, m.arbitration_id, bytes(m.data))
                if sink is not None:
                    sink.write_frame(m, "rx")
        if rig.state.s - s0 >= distance_m:
            break
        if rig.t >= max_time_s:
            reason = "time"
            break
        if should_stop is not None and should_stop():
            reason = "stopped"
            break
        late = (clock() - start) - rig.t
        if late > 1.0:
            log.warning("real-time rig is %.1f s behind the wall clock", late)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    st = rig.state
    return RunResult(rig.t, wall, st.s - s0, st.fuel_l - fuel0, sent, received, reason, cpu)
