"""``npc bench tsc1``: timing of the 10 ms TSC1 sender while the planner runs.

The runtime's own ``Tsc1Sender`` (absolute deadlines, frames computed one slot ahead:
command -> ``encode_tsc1`` with counter and checksum) sends on a python-can ``virtual``
bus for ``--seconds`` while a planner thread runs whole 50 m planning steps back to
back (samplers, predictor over x^2 candidates, optimizer): the shipped ONNX model when
it is present, else the physics test double (the result says which). A receiver node
on the bus checks every frame's counter and checksum.

Figures: period mean/p50/p99/max error against 10 ms (from the send times), deadline
lateness p99, missed slots, counter and checksum faults at the receiver, planning
steps completed meanwhile.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np

from gateway.j1939.tsc1 import Tsc1Counter, checksum_status, encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.service.bus import open_bus
from gateway.service.runtime import PERIOD_S, RT_PRIORITY, SWITCH_INTERVAL_S, Tsc1Sender


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to send [s]")
    parser.add_argument("--candidates", type=int, default=400, help="x^2 futures per step")
    parser.add_argument("--no-load", action="store_true", help="no planner load (baseline)")
    parser.add_argument("--model", default=None, help="model directory (default: shipped)")
    parser.add_argument("--no-rt", action="store_true",
                        help="no SCHED_FIFO for the sender thread (as without CAP_SYS_NICE)")
    parser.add_argument("--in-thread", action="store_true",
                        help="plan in a thread of the sender's process (shows what the GIL "
                        "does to the slot) instead of a planner process like npc run")


def _planner_load(candidates: int, model: str | None) -> tuple[Any, str]:
    """A callable running one planning step, and the predictor's name."""
    from gateway.plan.futures import FutureConfig
    from gateway.plan.planner import Planner
    from gateway.plan.road import Route, RouteTracker
    from gateway.plan.store import PrimitiveStore
    from gateway.plan.testing import synthetic_history

    predictor: Any
    name: str
    try:
        from gateway.plan.predict import default_model_dir, load_predictor

        d = model or default_model_dir()
        predictor = load_predictor(d, threads=1, spinning=False)
        name = f"onnx:{d}"
    except Exception:
        from gateway.plan.testing import PhysicsTestDoublePredictor

        predictor, name = PhysicsTestDoublePredictor(), "test-double (no shipped model)"
    hist = synthetic_history(600)
    store = PrimitiveStore()
    from gateway.plan.accumulate import Primitive

    for k, row in enumerate(hist):
        store.append(Primitive(50.0 * (k + 1), 2.3 * k, *map(float, row), True))
    s_route = np.arange(0.0, 60_000.0, 50.0)
    route = Route.from_arrays(s_route, 200 + 20 * np.sin(s_route / 1500.0))
    x = max(1, round(candidates**0.5))
    planner = Planner(predictor, RouteTracker(route), futures=FutureConfig(x=x))
    s_now = float(store.s_last or 0.0)

    def step() -> None:
        planner.plan(0.0, store, 22.0, s_now=s_now)

    return step, name


def _process_load(candidates: int, model: str | None) -> tuple[Any, str, Any]:
    """Planning steps in a planner process (what ``npc run`` does)."""
    from gateway.plan.predict import default_model_dir
    from gateway.plan.road import Route, RouteTracker
    from gateway.plan.store import History
    from gateway.plan.testing import synthetic_history
    from gateway.service.config import load_config
    from gateway.service.core import PlanRequest
    from gateway.service.planner_process import PlannerProcess, PlannerSpec

    d = Path(model) if model else default_model_dir()
    x = max(1, round(candidates**0.5))
    config = load_config(None, {"planner.x": x})
    kind = "onnx" if (d / "step.onnx").is_file() else "test-double"
    proc = PlannerProcess(PlannerSpec(config, kind, str(d), 1))
    hist = synthetic_history(600)
    s_end = 50.0 * np.arange(1, hist.shape[0] + 1)
    history = History(hist, s_end, np.ones(hist.shape[0], bool))
    s_route = np.arange(0.0, 60_000.0, 50.0)
    route = Route.from_arrays(s_route, 200 + 20 * np.sin(s_route / 1500.0))
    la = RouteTracker(route).lookahead(float(s_end[-1]))
    req = PlanRequest(0.0, float(s_end[-1]), 22.0, 22.0, history, 1, la)

    def step() -> None:
        out = proc.compute(req, 30.0)
        if out.plan is None:
            raise RuntimeError(f"planning failed in the bench: {out.error}")

    name = proc.name + (" (no shipped model)" if kind == "test-double" else "")
    return step, f"{name} in a planner process", proc


class _BusProbe:
    """The bench's bus: the frames and callbacks of the sender under test, the times it
    sent at, and a receiver node checking every frame's counter and checksum."""

    def __init__(self) -> None:
        channel = f"npc-bench-tsc1-{uuid.uuid4().hex[:8]}"
        self.tx_bus = open_bus("virtual", channel)
        self.rx_bus = open_bus("virtual", channel)
        self.counter = Tsc1Counter()
        self.sends: list[float] = []
        self.late: list[float] = []
        self.stop = threading.Event()
        self.faults = {"frames": 0, "checksum": 0, "counter": 0}

    def next_frame(self, deadline: float) -> tuple[int, bytes]:
        torque = 30.0 + 5.0 * np.sin(deadline)
        return encode_tsc1(Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=torque),
                           self.counter.next(), 0x27)

    def send(self, frame: tuple[int, bytes], t: float) -> bool:
        self.tx_bus.send(can.Message(arbitration_id=frame[0], data=frame[1],
                                     is_extended_id=True))
        return True

    def on_slot(self, deadline: float, t_sent: float) -> None:
        self.sends.append(t_sent)
        self.late.append(t_sent - deadline)

    def receive(self) -> None:
        """The receiver node's loop (a thread) until ``stop``."""
        faults = self.faults
        last = None
        while not self.stop.is_set():
            m = self.rx_bus.recv(0.05)
            if m is None:
                continue
            faults["frames"] += 1
            if checksum_status(m.arbitration_id, bytes(m.data)) is not True:
                faults["checksum"] += 1
            c = m.data[7] & 0x0F
            if last is not None and c != (last + 1) % 8:
                faults["counter"] += 1
            last = c

    def close(self) -> None:
        self.tx_bus.shutdown()
        self.rx_bus.shutdown()


class _Load:
    """Planning steps back to back in a thread (until ``stop``), counted; the step runs
    in a planner process (as ``npc run``) or, with --in-thread, in this process."""

    def __init__(self, args: argparse.Namespace, stop: threading.Event) -> None:
        self.stop = stop
        self.steps = 0
        self.name = "none"
        self.proc: Any = None
        self.thread: threading.Thread | None = None
        if args.no_load:
            return
        if args.in_thread:
            step, self.name = _planner_load(args.candidates, args.model)
            self.name += " in a thread"
        else:
            step, self.name, self.proc = _process_load(args.candidates, args.model)
        step()  # warm-up outside the measurement
        self.thread = threading.Thread(target=self._loop, args=(step,), daemon=True)

    def _loop(self, step: Any) -> None:
        while not self.stop.is_set():
            step()
            self.steps += 1


def run(args: argparse.Namespace) -> dict[str, float | int | str]:
    """Send for ``--seconds`` with the planner load running, then the figures."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    probe = _BusProbe()
    load = _Load(args, probe.stop)
    threads = [threading.Thread(target=probe.receive, daemon=True)]
    if load.thread is not None:
        threads.append(load.thread)
    for th in threads:
        th.start()
    sender = Tsc1Sender(probe.next_frame, probe.send, time.monotonic, on_slot=probe.on_slot,
                        rt_priority=None if args.no_rt else RT_PRIORITY)
    sender.start()
    time.sleep(args.seconds)
    sender.stop()
    time.sleep(0.1)
    probe.stop.set()
    for th in threads:
        th.join(30.0)
    if load.proc is not None:
        load.proc.close()
    probe.close()
    out = _figures(probe, sender, load, args.seconds)
    print(f"TSC1 sender: {out['frames']} frames, period {out['period_mean_ms']:.4f} ms, "
          f"p99 error {out['period_p99_err_ms']:.3f} ms (max {out['period_max_err_ms']:.3f}), "
          f"{out['missed_slots']} missed; planner ran {load.steps} steps ({load.name})")
    return out


def _figures(probe: _BusProbe, sender: Tsc1Sender, load: _Load, seconds: float
             ) -> dict[str, float | int | str]:
    """Period error, lateness, missed slots, receiver faults and planner steps."""
    t = np.asarray(probe.sends)
    periods = np.diff(t) if t.size > 1 else np.zeros(1)
    err = np.abs(periods - PERIOD_S)
    lat = np.asarray(probe.late) if probe.late else np.zeros(1)
    return {
        "frames": int(t.size),
        "period_mean_ms": float(periods.mean() * 1e3),
        "period_p50_err_ms": float(np.percentile(err, 50) * 1e3),
        "period_p99_err_ms": float(np.percentile(err, 99) * 1e3),
        "period_max_err_ms": float(err.max() * 1e3),
        "late_p99_ms": float(np.percentile(lat, 99) * 1e3),
        "missed_slots": int(sender.stats.missed),
        "rx_frames": probe.faults["frames"],
        "rx_checksum_faults": probe.faults["checksum"],
        "rx_counter_faults": probe.faults["counter"],
        "planner_steps": load.steps,
        "planner_steps_per_s": load.steps / seconds,
        "planner_load": load.name,
        "sender_realtime": int(sender.realtime),
    }
