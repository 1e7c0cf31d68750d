"""In-process closed loop with simulated time: the virtual truck and the gateway.

The same ``gateway.service.core.GatewayCore`` that ``npc run`` drives runs here against the
virtual truck (``replay.truck.rig.TruckRig``), either directly coupled (frames handed over in
memory: fastest) or over a python-can ``virtual`` bus (each side with its own bus
object on a private channel, like two nodes). Per 10 ms tick ``t``:

1. the rig advances to ``t`` and sends its frames (stamped with their own times);
2. the gateway receives them in order (``on_frame``); a completed 50 m primitive is
   planned right away (``plan``: simulated time, no planning latency); address-claim
   answers go back to the rig;
3. the gateway's send slot (``tick(t)``): a TSC1 frame or silence, received by the rig.

Everything is recorded to MCAP when a writer is given (frames both ways, decoded
messages, primitives, plans, supervisor events), together with the tick grid in the
metadata, so ``replay_through_core`` can drive a recorded drive through a fresh core and
reproduce its plans and TSC1 frames exactly (the replay regression test).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import can
import numpy as np

from gateway.errors import RecordingError
from gateway.plan.road import Route
from gateway.service.core import GatewayCore, Output, quantize, to_ns
from replay.truck.ecus.nodes import Frame
from replay.truck.rig import TruckRig

TICK_S = 0.01
META_TICK_T0 = "tick_t0_ns"
META_TICK_S = "tick_period_ns"
META_TICK_LAST = "tick_last_ns"
META_LATE = "late_frames"
CLOSED_LOOP_METADATA = "npc.closed_loop"


class Sink(Protocol):
    """A recording writer (``replay.mcap.writer.RecordingWriter`` or
    ``replay.mcap.recorder.Recorder``)."""

    def write_frame(self, msg: can.Message, direction: str = ...) -> None: ...

    def write_decoded(self, dm: Any) -> None: ...

    def write_json(self, topic: str, schema_name: str, schema: Any, obj: Any,
                   log_time_ns: int) -> None: ...


def route_from_road(road: Any) -> Route:
    """A gateway ``Route`` from a ``replay.truck.roads.RoadProfile`` (what the map would give)."""
    return Route.from_arrays(np.asarray(road.s), np.asarray(road.altitude),
                             None if road.speed_limit is None else np.asarray(road.speed_limit),
                             name=str(getattr(road, "name", "")))


def write_route_csv_rows(road: Any) -> str:
    """A route file for ``npc run --route`` (columns s,z) from a RoadProfile."""
    rows = "".join(f"{s:.3f},{z:.4f}\n" for s, z in zip(road.s, road.altitude, strict=True))
    return "s,z\n" + rows


@dataclass(slots=True)
class Series:
    """The drive sampled every ``every`` ticks (for plots and summaries)."""

    t: list[float] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    v: list[float] = field(default_factory=list)
    torque_pct: list[float] = field(default_factory=list)
    fuel_l: list[float] = field(default_factory=list)
    altitude_m: list[float] = field(default_factory=list)
    gear: list[int] = field(default_factory=list)
    engaged: list[bool] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k)) for k in self.__slots__}  # type: ignore[attr-defined]


@dataclass(slots=True)
class ClosedLoopResult:
    sim_s: float
    wall_s: float
    distance_m: float
    fuel_l: float
    stop_reason: str
    series: Series
    frames_to_gateway: int = 0
    tsc1_frames: int = 0
    release_frames: int = 0
    plans: int = 0
    plan_failures: int = 0
    engaged_s: float = 0.0
    events: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        d = self.distance_m
        return {
            "fuel_l_per_100km": self.fuel_l / d * 1e5 if d > 0 else math.nan,
            "fuel_l": self.fuel_l,
            "distance_m": d,
            "duration_s": self.sim_s,
            "mean_speed_mps": d / self.sim_s if self.sim_s > 0 else 0.0,
            "engaged_share": self.engaged_s / self.sim_s if self.sim_s > 0 else 0.0,
            "tsc1_frames": self.tsc1_frames,
            "release_frames": self.release_frames,
            "plans": self.plans,
            "plan_failures": self.plan_failures,
            "wall_s": self.wall_s,
            "realtime_factor": self.sim_s / self.wall_s if self.wall_s > 0 else math.inf,
            "stop_reason": self.stop_reason,
        }


def _msg(t: float, arbitration_id: int, data: bytes, *, is_rx: bool, channel: str
         ) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=arbitration_id, data=data,
                       is_extended_id=True, dlc=len(data), is_rx=is_rx, channel=channel,
                       check=False)


def write_outputs(sink: Sink, outputs: list[Output]) -> None:
    for o in outputs:
        sink.write_json(o.topic, o.schema_name, o.schema, o.obj, to_ns(o.t))


class _Link:
    """How frames travel between rig and gateway: in memory or over a virtual bus."""

    def __init__(self, mode: str, channel: str) -> None:
        if mode not in ("direct", "virtual"):
            raise ValueError(f"closed-loop link must be 'direct' or 'virtual', got {mode!r}")
        self.mode = mode
        self.truck_bus: can.BusABC | None = None
        self.gw_bus: can.BusABC | None = None
        self._to_gw: list[tuple[float, int, bytes]] = []
        if mode == "virtual":
            from gateway.service.bus import open_bus

            self.truck_bus = open_bus("virtual", channel, preserve_timestamps=True)
            self.gw_bus = open_bus("virtual", channel, preserve_timestamps=True)

    def truck_send(self, f: Frame) -> None:
        if self.truck_bus is None:
            self._to_gw.append((f.t, f.arbitration_id, f.data))
        else:
            self.truck_bus.send(_msg(f.t, f.arbitration_id, f.data, is_rx=False, channel=""))

    def gateway_receive(self) -> Iterator[tuple[float, int, bytes]]:
        if self.gw_bus is None:
            q, self._to_gw = self._to_gw, []
            yield from q
            return
        while (m := self.gw_bus.recv(0.0)) is not None:
            yield m.timestamp, m.arbitration_id, bytes(m.data)

    def gateway_send(self, rig: TruckRig, t: float, arbitration_id: int, data: bytes) -> None:
        if self.gw_bus is None:
            rig.receive(t, arbitration_id, data)
            return
        self.gw_bus.send(_msg(t, arbitration_id, data, is_rx=False, channel=""))
        assert self.truck_bus is not None
        while (m := self.truck_bus.recv(0.0)) is not None:
            rig.receive(m.timestamp, m.arbitration_id, bytes(m.data))

    def close(self) -> None:
        for b in (self.truck_bus, self.gw_bus):
            if b is not None:
                b.shutdown()


def run_closed_loop(
    rig: TruckRig,
    core: GatewayCore | None,
    *,
    distance_m: float,
    max_time_s: float | None = None,
    tick_s: float = TICK_S,
    sink: Sink | None = None,
    link: str = "direct",
    channel: str = "npc-closed-loop",
    bus_name: str = "can0",
    record_decoded: bool = True,
    sample_every: int = 10,
    frame_filter: Callable[[float, list[Frame]], list[Frame]] | None = None,
    observer: Callable[[float, tuple[int, bytes] | None], None] | None = None,
    plan_from_m: float = 0.0,
) -> ClosedLoopResult:
    """Drive until ``distance_m`` (or ``max_time_s`` of simulated time); ``core`` None =
    the truck alone on its own cruise control (the comparison run).

    ``plan_from_m``: an approach. Until the truck has driven this far the gateway only
    listens (its planning requests are dropped, so it never engages and the truck runs
    on its own cruise control) and builds its trip history; the result (fuel, time,
    distance, engaged time, series) counts from there on.

    Fault injection for tests: ``frame_filter(t, frames)`` returns the frames that reach
    the bus this tick (drop some: an outage; add some: a brake switch, a foreign TSC1);
    ``observer(t, tsc1_frame_or_None)`` sees every send slot.
    """
    if max_time_s is None:
        max_time_s = distance_m / 3.0 + 600.0
    drive = _Drive(rig, core, _Link(link, channel), sink, bus_name, record_decoded,
                   observer, plan_from_m)
    t0 = rig.t
    s0 = rig.state.s
    if sink is not None and hasattr(sink, "add_metadata"):
        sink.add_metadata(CLOSED_LOOP_METADATA, {META_TICK_T0: str(to_ns(t0)),
                                                 META_TICK_S: str(to_ns(tick_s))})
    reason = "distance"
    wall0 = time.perf_counter()
    try:
        drive.start(t0)
        k = 0
        while True:
            k += 1
            t = quantize(t0 + k * tick_s)
            frames = rig.step(t)
            if frame_filter is not None:
                frames = frame_filter(t, frames)
            drive.tick(t, frames)
            if drive.approach and rig.state.s - s0 >= plan_from_m:
                drive.end_approach(t)
            if k % sample_every == 0 and not drive.approach:
                drive.sample(t)
            if rig.state.s - s0 >= distance_m:
                break
            if t - t0 >= max_time_s:
                reason = "time"
                break
        drive.finish(t)
    finally:
        drive.link.close()
    return drive.result(t, time.perf_counter() - wall0, reason, tick_s)


class _Drive:
    """The state of one closed-loop drive between its ticks (``run_closed_loop``)."""

    def __init__(self, rig: TruckRig, core: GatewayCore | None, link: _Link,
                 sink: Sink | None, bus_name: str, record_decoded: bool,
                 observer: Callable[[float, tuple[int, bytes] | None], None] | None,
                 plan_from_m: float) -> None:
        self.rig, self.core, self.link, self.sink = rig, core, link, sink
        self.bus_name, self.record_decoded, self.observer = bus_name, record_decoded, observer
        self.approach = plan_from_m > 0.0
        # where the measured part starts (moved to the end of the approach when reached)
        self.tm, self.sm, self.fm = rig.t, rig.state.s, rig.state.fuel_l
        self.series = Series()
        self.frames_to_gateway = 0
        self.engaged_ticks = 0
        # frames the rig produced after the slot their timestamp belongs to (its plant
        # step is longer than a tick, or float rounding): the gateway sees them just after
        # the previous slot, and that is the time recorded and used (so replays interleave
        # them with the slots exactly as here)
        self.late = 0
        self.t_prev = quantize(rig.t)

    def _tx(self, t: float, arb: int, data: bytes) -> None:
        _gw_tx(self.link, self.rig, self.sink, t, arb, data, self.bus_name)

    def start(self, t0: float) -> None:
        if self.core is not None:
            for arb, data in self.core.start(t0):
                self._tx(t0, arb, data)

    def tick(self, t: float, frames: list[Frame]) -> None:
        """One 10 ms tick: the truck's frames onto the link, the gateway's receive side
        and its send slot."""
        for f in frames:
            self.link.truck_send(f)
        if self.core is None:
            self._receive_unattended()
        else:
            self._gateway_receive(self.core)
            self._gateway_slot(self.core, t)
        self.t_prev = t

    def _receive_unattended(self) -> None:
        sink = self.sink
        for ft, arb, data in self.link.gateway_receive():
            self.frames_to_gateway += 1
            if sink is not None:
                sink.write_frame(_msg(ft, arb, data, is_rx=True, channel=self.bus_name), "rx")

    def _gateway_receive(self, core: GatewayCore) -> None:
        sink = self.sink
        for ft, arb, data in self.link.gateway_receive():
            self.frames_to_gateway += 1
            ft = quantize(ft)
            if ft <= self.t_prev:  # made after the previous slot: seen just after it
                self.late += 1
                ft = self.t_prev + 1e-9
            if sink is not None:
                sink.write_frame(_msg(ft, arb, data, is_rx=True, channel=self.bus_name), "rx")
            dm = core.on_frame(ft, arb, data)
            if dm is not None and sink is not None and self.record_decoded:
                sink.write_decoded(dm)
            if core.plan_due:
                if self.approach:
                    core.take_plan_request()  # listening only: dropped
                else:
                    core.plan(ft)
            for a2, d2 in core.drain_tx():
                self._tx(ft, a2, d2)

    def _gateway_slot(self, core: GatewayCore, t: float) -> None:
        frame = core.tick(t)
        for a2, d2 in core.drain_tx():
            self._tx(t, a2, d2)
        if frame is not None:
            self._tx(t, frame[0], frame[1])
        if self.observer is not None:
            self.observer(t, frame)
        if core.engaged and not self.approach:
            self.engaged_ticks += 1
        if self.sink is not None:
            write_outputs(self.sink, core.drain_outputs())

    def end_approach(self, t: float) -> None:
        self.approach = False
        self.tm, self.sm, self.fm = t, self.rig.state.s, self.rig.state.fuel_l

    def sample(self, t: float) -> None:
        st = self.rig.state
        se = self.series
        se.t.append(t - self.tm)
        se.s.append(st.s - self.sm)
        se.v.append(st.v)
        se.torque_pct.append(st.torque_pct)
        se.fuel_l.append(st.fuel_l - self.fm)
        se.altitude_m.append(st.altitude_m)
        se.gear.append(st.gear)
        se.engaged.append(self.core is not None and self.core.engaged)

    def finish(self, t: float) -> None:
        """Control handed back at the end, and the recording's closing metadata."""
        core, sink = self.core, self.sink
        if core is not None:
            for arb, data in core.shutdown(t):
                self._tx(t, arb, data)
                if self.observer is not None:
                    self.observer(t, (arb, data))
            if sink is not None:
                write_outputs(sink, core.drain_outputs())
        if sink is not None and hasattr(sink, "add_metadata"):
            sink.add_metadata(CLOSED_LOOP_METADATA + ".end", {META_TICK_LAST: str(to_ns(t)),
                                                              META_LATE: str(self.late)})

    def result(self, t: float, wall: float, reason: str, tick_s: float) -> ClosedLoopResult:
        st = self.rig.state
        out = ClosedLoopResult(t - self.tm, wall, st.s - self.sm, st.fuel_l - self.fm, reason,
                               self.series, frames_to_gateway=self.frames_to_gateway,
                               engaged_s=self.engaged_ticks * tick_s)
        if self.core is not None:
            c = self.core.counts
            out.tsc1_frames, out.release_frames = c.tsc1_frames, c.release_frames
            out.plans, out.plan_failures = c.plans, c.plan_failures
            out.events = [e.as_record() for e in self.core.supervisor.events]
        return out


def _gw_tx(lk: _Link, rig: TruckRig, sink: Sink | None, t: float, arb: int, data: bytes,
           bus_name: str) -> None:
    if sink is not None:
        sink.write_frame(_msg(t, arb, data, is_rx=False, channel=bus_name), "tx")
    lk.gateway_send(rig, t, arb, data)


# -- replay regression -----------------------------------------------------------------------
@dataclass(slots=True)
class ReplayOutputs:
    """What the gateway produced: plan records and TSC1 frames (ns, id, data)."""

    plans: list[dict[str, Any]]
    tsc1: list[tuple[int, int, bytes]]
    events: list[dict[str, Any]]


def recorded_outputs(path: Path | str) -> ReplayOutputs:
    """The plans, TSC1 frames and supervisor events a recording holds."""
    import json

    from gateway.j1939 import pgns
    from gateway.j1939.ids import pgn_of
    from replay.mcap import schema as ms
    from replay.mcap.reader import McapRecording

    plans: list[dict[str, Any]] = []
    tsc1: list[tuple[int, int, bytes]] = []
    events: list[dict[str, Any]] = []
    with McapRecording(path) as rec:
        for ch, log_time, data in rec.raw_messages():
            if ch.topic == "/gateway/plan":
                plans.append(json.loads(data))
            elif ch.topic == "/gateway/supervisor":
                events.append(json.loads(data))
            else:
                kind = ms.parse_frame_topic(ch.topic)
                if kind is not None and not kind[1]:
                    obj = json.loads(data)
                    if pgn_of(obj["arbitration_id"]) == pgns.TSC1:
                        import base64

                        tsc1.append((log_time, obj["arbitration_id"], base64.b64decode(
                            obj["data"])))
    return ReplayOutputs(plans, tsc1, events)


def _tick_grid(path: Path | str) -> tuple[int, int, int]:
    from replay.mcap.reader import McapRecording

    with McapRecording(path) as rec:
        rec.summary()
        meta = {m.name: m.values for m in rec.scan_result.metadata}
    if CLOSED_LOOP_METADATA in meta and CLOSED_LOOP_METADATA + ".end" in meta:
        m = meta[CLOSED_LOOP_METADATA]
        return (int(m[META_TICK_T0]), int(m[META_TICK_S]),
                int(meta[CLOSED_LOOP_METADATA + ".end"][META_TICK_LAST]))
    raise RecordingError(f"{path}: no {CLOSED_LOOP_METADATA} metadata (tick grid); "
                         "record it with replay.eval.closed_loop")


def replay_through_core(path: Path | str, core: GatewayCore) -> ReplayOutputs:
    """Drive a closed-loop recording's received frames through ``core`` on its tick grid.

    Deterministic and as fast as the CPU allows; the result should equal
    ``recorded_outputs(path)`` for the same configuration, model and route.
    """
    import json

    from replay.mcap.reader import McapRecording

    t0_ns, dt_ns, last_ns = _tick_grid(path)
    t0 = t0_ns / 1e9
    dt = dt_ns / 1e9
    tsc1: list[tuple[int, int, bytes]] = []
    plans: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []

    def collect() -> None:
        for o in core.drain_outputs():
            if o.topic == "/gateway/plan":
                plans.append(json.loads(json.dumps(o.obj)))
            elif o.topic == "/gateway/supervisor":
                events.append(json.loads(json.dumps(o.obj)))

    core.start(t0)
    core.drain_tx()
    k = 0
    t_next = quantize(t0 + dt)
    with McapRecording(path) as rec:
        for f in rec.frames():
            if not f.is_rx:
                continue
            ft = f.log_time / 1e9
            while ft > t_next:  # every tick before this frame
                fr = core.tick(t_next)
                if fr is not None:
                    tsc1.append((to_ns(t_next), fr[0], fr[1]))
                collect()
                k += 1
                t_next = quantize(t0 + (k + 1) * dt)
            core.on_frame(ft, f.arbitration_id, f.data, f.is_extended_id)
            if core.plan_due:
                core.plan(ft)
            core.drain_tx()
        while to_ns(t_next) <= last_ns:
            fr = core.tick(t_next)
            if fr is not None:
                tsc1.append((to_ns(t_next), fr[0], fr[1]))
            collect()
            k += 1
            t_next = quantize(t0 + (k + 1) * dt)
        t_last = last_ns / 1e9
        for arb, data in core.shutdown(t_last):
            tsc1.append((last_ns, arb, data))
        collect()
    return ReplayOutputs(plans, tsc1, events)
