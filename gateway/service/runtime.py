"""The live gateway: the only part that reads clocks, sleeps and owns threads.

Threads around one ``GatewayCore`` (guarded by one lock, held only for the core's quick
calls, never while planning):

* receive thread: ``bus.recv`` -> ``core.on_frame`` (time = the runtime clock at
  arrival); address-claim answers are sent at once; a completed 50 m primitive hands a
  planning request to the planner worker. Every frame is recorded.
* TSC1 sender (``Tsc1Sender``): a 10 ms slot on absolute deadlines
  (``start + k * period``: no drift), sleeping to just before the deadline and spinning
  the last fraction of a millisecond. The frame for slot ``k`` is computed right after
  slot ``k - 1`` was sent (``core.tick``: controller, supervisor, TSC1 encoding with
  counter and checksum), so at the deadline only a last check (``core.may_send_tsc1``:
  the frame's source address is still ours and past the 250 ms claim wait; a frame
  built before an address was lost is withheld and counted) and ``bus.send`` run. The planner cannot
  delay it: planning runs in its own thread outside the lock, the GIL switch interval
  is set small (``sys.setswitchinterval``), and a missed slot is skipped and counted,
  never sent late in a burst.
* planner worker: the newest request only (older ones are superseded), computed outside
  the lock; a step slower than ``plan_timeout_s`` counts as failed (disengage); the
  result is swapped in atomically under the lock (``core.install_plan``).
* the caller's thread (``run``): status once per second (engaged or why not, plan
  age, speed error, fuel rate, frame rates, drops), bus health and reconnection with
  back-off (disengaged while the bus is unhealthy), shutdown: hand control back
  (override mode 00), stop the threads, close the recording.

Recording is injected (``recorder``: anything with the ``replay.mcap.recorder.Recorder``
methods ``write_frame``, ``write_decoded``, ``write_json``, ``close``); this package
never imports ``replay``.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can

from gateway.errors import NpcError
from gateway.service.core import GatewayCore, Output, PlanOutcome, PlanRequest, TxFrame, to_ns

log = logging.getLogger("npc.runtime")

PERIOD_S = 0.010
SPIN_S = 0.0003  # busy-wait this long before a deadline (sleep overshoot is ~0.1 ms)
SWITCH_INTERVAL_S = 0.0005
LATE_KEPT = 20_000  # lateness samples kept for the p99 (about 3 minutes of slots)
RT_PRIORITY = 50  # SCHED_FIFO priority of the sender thread (best effort)
HELPER_RT_PRIORITY = 10  # the process's other threads (receive, recorder, status)


class RecorderLike(Protocol):
    def write_frame(self, msg: can.Message, direction: str = ...) -> None: ...

    def write_decoded(self, dm: Any) -> None: ...

    def write_json(self, topic: str, schema_name: str, schema: Any, obj: Any,
                   log_time_ns: int) -> None: ...

    def close(self) -> Any: ...


def set_fifo(priority: int | None, tid: int = 0) -> bool:
    """Best effort: SCHED_FIFO at ``priority`` for one thread (``tid`` 0: the caller)."""
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, ValueError):
        return False
    return True


def _get_sched() -> tuple[int, int] | None:
    try:
        return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):
        return None


def _restore_sched(saved: tuple[int, int] | None) -> None:
    if saved is None:
        return
    try:
        os.sched_setscheduler(0, saved[0], os.sched_param(saved[1]))
    except (PermissionError, OSError, ValueError):
        log.debug("could not restore the scheduling class of the caller's thread")


def _address_text(st: dict[str, Any]) -> str:
    """The status line's address part: only when it is not the configured one."""
    ch = st.get("last_address_change")
    if not ch:
        return ""
    sa = st.get("address")
    return (f" | address {'none' if sa is None else f'0x{sa:02X}'} "
            f"({st.get('address_state')}; changed at t={ch['t']:.3f}: {ch['reason']})")


class Clock:
    """Monotonic time expressed as epoch seconds (recordings show real dates)."""

    def __init__(self) -> None:
        self._mono0 = time.monotonic()
        self._epoch0 = time.time()

    def __call__(self) -> float:
        return self._epoch0 + (time.monotonic() - self._mono0)


@dataclass(slots=True)
class SenderStats:
    sent: int = 0
    silent: int = 0
    missed: int = 0  # slots skipped because the sender woke too late
    send_errors: int = 0
    withheld: int = 0  # frames the last check refused (address lost since they were built)
    max_late_s: float = 0.0
    late_s: list[float] = field(default_factory=list)  # per sent slot (last LATE_KEPT)

    def late_p99_ms(self) -> float:
        if not self.late_s:
            return math.nan
        xs = sorted(self.late_s)
        return xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1e3


class Tsc1Sender:
    """The 10 ms send slot on absolute deadlines (its own thread).

    ``next_frame(deadline)`` returns the frame for the slot at ``deadline`` (computed
    one slot ahead); ``send(frame, t)`` puts it on the bus (False on failure, None when
    it was withheld on purpose).
    ``on_slot(deadline, t_sent)`` (optional) sees every sent slot (benchmarks).
    """

    def __init__(self, next_frame: Callable[[float], TxFrame | None],
                 send: Callable[[TxFrame, float], bool | None], clock: Callable[[], float], *,
                 period_s: float = PERIOD_S,
                 on_slot: Callable[[float, float], None] | None = None,
                 rt_priority: int | None = RT_PRIORITY) -> None:
        self.next_frame = next_frame
        self.rt_priority = rt_priority
        self.realtime = False
        self.send = send
        self.clock = clock
        self.period_s = period_s
        self.on_slot = on_slot
        self.stats = SenderStats()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="npc-tsc1", daemon=True)
        self.start_t: float | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _wait_until(self, deadline: float) -> None:
        clock = self.clock
        while True:
            remaining = deadline - clock()
            if remaining <= 0:
                return
            if remaining > SPIN_S:
                time.sleep(remaining - SPIN_S)

    def _set_priority(self) -> None:
        """Best effort: SCHED_FIFO for this thread only (needs CAP_SYS_NICE or root).

        The thread sleeps almost all the time (it spins at most ``SPIN_S`` per slot), so
        a real-time class cannot starve the rest; it keeps other processes on a busy
        machine from delaying the slot by a scheduler time slice."""
        if self.rt_priority is None:
            return
        self.realtime = set_fifo(self.rt_priority)
        if self.realtime:
            log.info("TSC1 sender runs SCHED_FIFO priority %d", self.rt_priority)
        else:
            log.info("TSC1 sender without real-time priority: grant CAP_SYS_NICE for "
                     "tighter timing")

    def _run(self) -> None:
        self._set_priority()
        clock, period, stats = self.clock, self.period_s, self.stats
        start = clock() + period
        self.start_t = start
        k = 0
        frame = self.next_frame(start)
        while True:  # the frame computed for a slot is always sent (counters stay gapless)
            deadline = start + k * period
            self._wait_until(deadline)
            now = clock()
            late = now - deadline
            if late > period:  # woke past the next slot: skip, never burst
                skip = int(late // period)
                stats.missed += skip
                k += skip
                deadline = start + k * period
            if late > stats.max_late_s:
                stats.max_late_s = late
            if frame is not None:
                t_sent = clock()
                ok = self.send(frame, t_sent)
                if ok is None:
                    stats.withheld += 1
                elif ok:
                    stats.sent += 1
                    lat = stats.late_s
                    lat.append(t_sent - deadline)
                    if len(lat) > LATE_KEPT:
                        del lat[: len(lat) - LATE_KEPT // 2]
                    if self.on_slot is not None:
                        self.on_slot(deadline, t_sent)
                else:
                    stats.send_errors += 1
            else:
                stats.silent += 1
            if self._stop.is_set():
                return
            k += 1
            frame = self.next_frame(start + k * period)


class _PlanSlot:
    """Newest-only hand-over of planning requests to the worker."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._req: PlanRequest | None = None
        self.superseded = 0
        self.closed = False

    def put(self, req: PlanRequest) -> None:
        with self._cond:
            if self._req is not None:
                self.superseded += 1
            self._req = req
            self._cond.notify()

    def get(self, timeout: float) -> PlanRequest | None:
        with self._cond:
            if self._req is None and not self.closed:
                self._cond.wait(timeout)
            req, self._req = self._req, None
            return req

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


@dataclass(slots=True)
class RuntimeStats:
    rx_frames: int = 0
    tx_frames: int = 0
    rx_errors: int = 0
    tx_errors: int = 0
    reconnects: int = 0
    own_echo: int = 0  # our own TSC1 frames received back (not fed to the core)
    plan_steps: int = 0
    plan_late: int = 0
    plan_max_s: float = 0.0


class GatewayRuntime:
    """Runs a ``GatewayCore`` on a bus in real time (see the module docstring)."""

    def __init__(self, core: GatewayCore, bus: can.BusABC, *,
                 recorder: RecorderLike | None = None,
                 bus_factory: Callable[[], can.BusABC] | None = None,
                 clock: Callable[[], float] | None = None, period_s: float = PERIOD_S,
                 status_interval_s: float = 1.0, plan_timeout_s: float | None = None,
                 bus_name: str = "can0", record_decoded: bool = True,
                 status_callback: Callable[[dict[str, Any]], None] | None = None,
                 planner_process: Any = None, sender_rt_priority: int | None = RT_PRIORITY,
                 helper_rt_priority: int | None = HELPER_RT_PRIORITY) -> None:
        self.core = core
        self.planner_process = planner_process  # gateway.service.planner_process.PlannerProcess
        self.helper_rt_priority = helper_rt_priority
        self.bus: can.BusABC | None = bus
        self.bus_factory = bus_factory
        self.recorder = recorder
        self.clock = clock or Clock()
        self.period_s = period_s
        self.status_interval_s = status_interval_s
        self.plan_timeout_s = (core.config.planner.plan_timeout_s if plan_timeout_s is None
                               else plan_timeout_s)
        self.bus_name = bus_name
        self.record_decoded = record_decoded
        self.status_callback = status_callback
        self.lock = threading.Lock()
        self.stats = RuntimeStats()
        self.stop_event = threading.Event()
        self.bus_healthy = True
        self.bus_error: str | None = None
        self._bus_lock = threading.Lock()
        self._slot = _PlanSlot()
        self.sender = Tsc1Sender(self._next_frame, self._send_tsc1, self.clock,
                                 period_s=period_s, rt_priority=sender_rt_priority)
        self._rx_thread = threading.Thread(target=self._rx_loop, name="npc-rx", daemon=True)
        self._plan_thread = threading.Thread(target=self._plan_loop, name="npc-planner",
                                             daemon=True)
        self.last_status: dict[str, Any] = {}
        self._shutdown_done = False
        self._main_sched: tuple[int, int] | None = None

    # -- helpers -----------------------------------------------------------------------------
    def _record_outputs(self, outputs: list[Output]) -> None:
        rec = self.recorder
        if rec is None:
            return
        for o in outputs:
            rec.write_json(o.topic, o.schema_name, o.schema, o.obj, to_ns(o.t))

    def _send(self, arb: int, data: bytes, t: float) -> bool:
        bus = self.bus
        if bus is None or not self.bus_healthy:
            return False
        msg = can.Message(timestamp=t, arbitration_id=arb, data=data, is_extended_id=True,
                          is_rx=False, channel=self.bus_name, check=False)
        try:
            bus.send(msg, timeout=0.005)
        except (can.CanError, OSError, ValueError) as exc:
            self.stats.tx_errors += 1
            self._mark_unhealthy(f"send failed: {exc}")
            return False
        self.stats.tx_frames += 1
        if self.recorder is not None:  # stamped with the time taken just before the send
            self.recorder.write_frame(msg, "tx")
        return True

    def _send_tsc1(self, frame: TxFrame, t: float) -> bool | None:
        with self.lock:  # the address may have been lost since the frame was built
            allowed = self.core.may_send_tsc1(frame[0] & 0xFF, t)
        if not allowed:
            return None
        return self._send(frame[0], frame[1], t)

    def _mark_unhealthy(self, why: str) -> None:
        if self.bus_healthy:
            log.error("bus unhealthy: %s (disengaged until it recovers)", why)
        self.bus_healthy = False
        self.bus_error = why
        with self.lock:
            self.core.set_bus_healthy(self.clock(), False, why)

    # -- sender side --------------------------------------------------------------------------
    def _next_frame(self, deadline: float) -> TxFrame | None:
        with self.lock:
            frame = self.core.tick(deadline)
            tx = self.core.drain_tx()
            outputs = self.core.drain_outputs()
        for arb, data in tx:
            self._send(arb, data, deadline)
        self._record_outputs(outputs)
        return frame

    # -- receive side --------------------------------------------------------------------------
    def _rx_loop(self) -> None:
        set_fifo(self.helper_rt_priority)
        core, rec, clock = self.core, self.recorder, self.clock
        own_sa = core.config.identity.source_address
        own_tsc1 = own_sa  # PGN 0 (TSC1) from our address: PF 0, any DA, any priority
        while not self.stop_event.is_set():
            if core.source_address is not None and core.source_address != own_sa:
                own_sa = core.source_address
                own_tsc1 = own_sa
            bus = self.bus
            if bus is None or not self.bus_healthy:
                self.stop_event.wait(0.05)
                continue
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError) as exc:
                self.stats.rx_errors += 1
                self._mark_unhealthy(f"receive failed: {exc}")
                continue
            if msg is None:
                continue
            t = clock()
            self.stats.rx_frames += 1
            if msg.is_error_frame:
                with self.lock:
                    core.on_error_frame(t)
                continue
            arb = msg.arbitration_id
            if (arb & 0x3FF00FF) == own_tsc1 and msg.is_extended_id:
                # our own TSC1 looped back by the bus (udp_multicast): record, skip the core
                self.stats.own_echo += 1
                if rec is not None:
                    msg.timestamp = t
                    msg.channel = self.bus_name
                    rec.write_frame(msg, "rx")
                continue
            with self.lock:
                dm = core.on_frame(t, arb, bytes(msg.data), msg.is_extended_id)
                tx = core.drain_tx()
                req = core.take_plan_request() if core.plan_due else None
                outputs = core.drain_outputs()
            for arb, data in tx:
                self._send(arb, data, t)
            if req is not None:
                self._slot.put(req)
            if rec is not None:
                msg.timestamp = t
                msg.channel = self.bus_name
                rec.write_frame(msg, "rx")
                if dm is not None and self.record_decoded:
                    rec.write_decoded(dm)
                self._record_outputs(outputs)

    # -- planner side ---------------------------------------------------------------------------
    def _plan_loop(self) -> None:
        if self.planner_process is not None:  # only waits on the pipe: no CPU hog
            set_fifo(self.helper_rt_priority)
        core, clock = self.core, self.clock
        while not self.stop_event.is_set():
            req = self._slot.get(0.2)
            if req is None:
                continue
            proc = self.planner_process
            if proc is not None:
                try:
                    outcome = proc.compute(req, self.plan_timeout_s)
                except NpcError as exc:
                    log.error("%s: planning stops (disengaged)", exc)
                    outcome = PlanOutcome(req, None, str(exc))
                    self.planner_process = None
                    proc = None
            else:
                outcome = core.compute_plan(req, clock=time.perf_counter)
            self.stats.plan_steps += 1
            self.stats.plan_max_s = max(self.stats.plan_max_s, outcome.compute_s)
            if outcome.plan is not None and outcome.compute_s > self.plan_timeout_s:
                self.stats.plan_late += 1
                outcome = PlanOutcome(req, None, f"planning took {outcome.compute_s:.2f} s "
                                      f"(limit {self.plan_timeout_s:.2f} s)",
                                      outcome.compute_s)
            with self.lock:
                core.install_plan(clock(), outcome)
                outputs = core.drain_outputs()
            self._record_outputs(outputs)
            if proc is None:  # a planner process prepares on its own, after answering
                core.prepare_next(outcome)  # same thread as compute_plan, outside the lock

    # -- bus health --
    def _reconnect(self, backoff: float) -> float:
        """One reconnection attempt; returns the next back-off."""
        if self.bus_factory is None:
            return backoff
        with self._bus_lock:
            old, self.bus = self.bus, None
            if old is not None:
                try:
                    old.shutdown()
                except Exception as exc:  # a broken bus may fail to close too
                    log.debug("closing the broken bus: %s", exc)
            try:
                self.bus = self.bus_factory()
            except Exception as exc:
                log.warning("bus reconnect failed (%s); next try in %.1f s", exc, backoff)
                return min(backoff * 2.0, 10.0)
        self.stats.reconnects += 1
        self.bus_healthy = True
        self.bus_error = None
        with self.lock:
            self.core.set_bus_healthy(self.clock(), True, "")
        log.warning("bus reconnected")
        return 0.5

    # -- status --
    def status(self, rates: dict[str, float] | None = None) -> dict[str, Any]:
        t = self.clock()
        with self.lock:
            st = self.core.status(t)
        s = self.sender.stats
        st.update({
            "bus_healthy": self.bus_healthy, "bus_error": self.bus_error,
            "rx_frames": self.stats.rx_frames, "tx_frames": self.stats.tx_frames,
            "tsc1_sent": s.sent, "tsc1_withheld_at_send": s.withheld,
            "slots_missed": s.missed, "slot_max_late_ms":
            s.max_late_s * 1e3, "slot_late_p99_ms": s.late_p99_ms(),
            "plans_superseded": self._slot.superseded,
            "plan_late": self.stats.plan_late, "plan_max_ms": self.stats.plan_max_s * 1e3,
            "recorder_dropped": self._recorder_dropped(),
        })
        if rates:
            st.update(rates)
        return st

    def _recorder_dropped(self) -> int | None:
        rec = self.recorder
        stats = getattr(rec, "stats", None)
        if stats is None:
            return None
        try:
            return int(stats().dropped)
        except Exception:  # a recorder without stats
            return None

    def _log_status(self, st: dict[str, Any]) -> None:
        def f(x: Any, fmt: str) -> str:
            return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
                else format(x, fmt)

        state = "ENGAGED" if st["engaged"] else f"not engaged ({st['why_not']})"
        log.info("%s | plan age %s s | v %s m/s, err %s | fuel %s L/h | rx %s/s tsc1 %s/s | "
                 "missed slots %d, rec drops %s, bad frames %s%s%s%s", state,
                 f(st.get("plan_age_s"), ".1f"),
                 f(st.get("v_mps"), ".2f"), f(st.get("speed_error_mps"), "+.2f"),
                 f(st.get("fuel_rate_lph"), ".1f"), f(st.get("rx_rate"), ".0f"),
                 f(st.get("tsc1_rate"), ".0f"), st["slots_missed"],
                 st.get("recorder_dropped"), st.get("decoder_rejected"),
                 "" if st["bus_healthy"] else f" | BUS: {st['bus_error']}",
                 f" | BUS FLOOD: {st['bus_flood_detail']}" if st.get("bus_flooded") else "",
                 _address_text(st))

    # -- lifecycle --
    def start(self) -> None:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        # Every thread of this process that takes the GIL gets a (lower) real-time class
        # too: a GIL holder preempted by other processes would stall the sender.
        rec_thread = getattr(self.recorder, "thread", None)
        tid = getattr(rec_thread, "native_id", None)
        if tid is not None:
            set_fifo(self.helper_rt_priority, tid)
        self._main_sched = _get_sched()
        set_fifo(self.helper_rt_priority)
        t = self.clock()
        with self.lock:
            frames = self.core.start(t)
        for arb, data in frames:
            self._send(arb, data, t)
        self._rx_thread.start()
        self._plan_thread.start()
        self.sender.start()

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> int:
        """Start, serve until ``stop`` is set (or ``duration_s``), shut down. Returns 0."""
        stop = stop or self.stop_event
        self.start()
        t_end = None if duration_s is None else time.monotonic() + duration_s
        last = time.monotonic()
        last_rx = last_tx = 0
        backoff = 0.5
        next_retry = 0.0
        try:
            while not stop.is_set():
                if t_end is not None and time.monotonic() >= t_end:
                    break
                stop.wait(min(self.status_interval_s, 0.1))
                now = time.monotonic()
                if not self.bus_healthy and now >= next_retry and self.bus_factory is not None:
                    backoff = self._reconnect(backoff)
                    next_retry = now + backoff
                if now - last >= self.status_interval_s:
                    dt = now - last
                    rates = {"rx_rate": (self.stats.rx_frames - last_rx) / dt,
                             "tsc1_rate": (self.sender.stats.sent - last_tx) / dt}
                    last_rx, last_tx, last = self.stats.rx_frames, self.sender.stats.sent, now
                    st = self.status(rates)
                    self.last_status = st
                    self._log_status(st)
                    if self.recorder is not None:
                        from gateway.service.core import SCHEMAS, TOPIC_STATUS

                        name, schema = SCHEMAS[TOPIC_STATUS]
                        self.recorder.write_json(TOPIC_STATUS, name, schema, st, to_ns(st["t"]))
                    if self.status_callback is not None:
                        self.status_callback(st)
        finally:
            self.shutdown()
        return 0

    def shutdown(self) -> None:
        """Hand control back (mode 00), stop every thread, close the recording."""
        if self._shutdown_done:
            return
        self._shutdown_done = True
        self.sender.stop()
        t = self.clock()
        with self.lock:
            frames = self.core.shutdown(t)
            outputs = self.core.drain_outputs()
        for i, (arb, data) in enumerate(frames):
            if i:
                time.sleep(self.period_s)
            self._send(arb, data, self.clock())
        self._record_outputs(outputs)
        self.stop_event.set()
        self._slot.close()
        for th in (self._rx_thread, self._plan_thread):
            if th.ident is not None:
                th.join(2.0)
        if self.planner_process is not None:
            self.planner_process.close()
        _restore_sched(self._main_sched)  # the caller's thread gets its class back
        if self.recorder is not None:
            try:
                self.recorder.close()
            except Exception as exc:
                log.error("closing the recording failed: %s", exc)
        bus = self.bus
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:
                log.debug("bus shutdown: %s", exc)
        s = self.sender.stats
        log.info("gateway stopped: %d TSC1 frames sent (%d mode-00 at shutdown), %d received "
                 "frames; send slots: %d missed, lateness p99 %.3f ms, max %.3f ms", s.sent
                 + len(frames), len(frames), self.stats.rx_frames, s.missed, s.late_p99_ms(),
                 s.max_late_s * 1e3)
