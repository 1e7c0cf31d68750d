"""``npc bench tsc1``: timing of the 10 ms TSC1 sender while the planner runs.

The runtime's own ``Tsc1Sender`` (absolute deadlines, frames computed one slot ahead:
command -> ``encode_tsc1`` with counter and checksum) sends on a python-can ``virtual``
bus for ``--seconds`` while a planner thread runs whole 50 m planning steps back to
back (samplers, predictor over x^2 candidates, optimizer): the shipped ONNX model when
it is present, else the physics test double (the result says which). A receiver node
on the bus checks every frame's counter and checksum and decodes it (as the gateway's
receive thread does).

Figures: period mean/p50/p99/max error against 10 ms (from the send times), deadline
lateness p99, missed slots, counter and checksum faults at the receiver, planning
steps completed meanwhile.

``--foxglove [PORT]``: in the same run, after those figures, the sender sends as long
again with the Foxglove live view serving (``gateway.service.live_view``) and a real
WebSocket client, in a process of its own as the Foxglove app is, subscribed to every
channel; the second set of figures is prefixed ``foxglove_``, with the messages the
client received.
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

from gateway.j1939.decode import FrameDecoder
from gateway.j1939.tsc1 import Tsc1Counter, checksum_status, encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.service.bus import open_bus
from gateway.service.runtime import PERIOD_S, RT_PRIORITY, SWITCH_INTERVAL_S, Tsc1Sender

PLAN_EVERY = 10  # --foxglove: a plan message per this many steps (npc run: one per 50 m)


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
    parser.add_argument("--foxglove", type=int, nargs="?", const=0, default=None,
                        metavar="PORT",
                        help="then send as long again with the live view on 127.0.0.1:PORT "
                        "(default: a free port) and a Foxglove client process subscribed "
                        "to every channel; prints both figure sets (needs the [live] extra)")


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


class _LivePhase:
    """``--foxglove``: the live view and a client process subscribed to every channel,
    fed as ``npc run`` feeds it (and more): every received frame's decoded message (the
    receiver decodes in both runs, as the gateway's receive thread does), a status
    message every 100 ms (``npc run``: 1 s) and a plan every ``PLAN_EVERY`` planning steps
    (about 2 a second; ``npc run``: one per 50 m, about every 2 s)."""

    def __init__(self, port: int) -> None:
        import subprocess
        import sys

        from gateway.service.live_view import LiveRecorder, LiveView

        self.view = LiveView(port)
        self.tee = LiveRecorder(None, self.view)
        self.stop = threading.Event()
        self._status = threading.Thread(target=self._status_loop, daemon=True)
        self._status.start()
        self.client = subprocess.Popen(
            [sys.executable, "-m", "gateway.service.live_view", self.view.url],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self.client.stdout.readline() if self.client.stdout else ""
        if line.strip() != "receiving":
            self.close()
            raise RuntimeError(f"the Foxglove client got no message from {self.view.url}")

    def _status_loop(self) -> None:
        from gateway.service.core import SCHEMAS, TOPIC_STATUS

        name, schema = SCHEMAS[TOPIC_STATUS]
        k = 0
        while not self.stop.wait(0.1):
            k += 1
            self.tee.write_json(TOPIC_STATUS, name, schema,
                                {"t": 0.1 * k, "state": "engaged", "tsc1_rate": 100.0},
                                round(0.1 * k * 1e9))

    def decoded(self, dm: Any) -> None:
        self.tee.write_decoded(dm)

    def plan(self, k: int) -> None:
        from gateway.service.core import SCHEMAS, TOPIC_PLAN

        name, schema = SCHEMAS[TOPIC_PLAN]
        s = [50.0 * i for i in range(150)]
        self.tee.write_json(TOPIC_PLAN, name, schema,
                            {"t": float(k), "s": s, "v": [22.0] * 150, "compute_s": 0.1},
                            k * 1_000_000_000)

    def close(self) -> dict[str, Any]:
        """Stop feeding, close the client (its message counts) and the server."""
        import json

        self.stop.set()
        self._status.join(5.0)
        out, _ = self.client.communicate(timeout=30.0)
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        counts: dict[str, int] = json.loads(lines[-1]) if lines else {}
        published, dropped = self.view.published, self.view.dropped
        self.tee.close()
        return {"client_messages": sum(counts.values()), "client_topics": len(counts),
                "published": published, "dropped": dropped}


class _BusProbe:
    """The bench's bus: the frames and callbacks of the sender under test, the times it
    sent at, and a receiver node checking every frame's counter and checksum and decoding
    it (feeding the live view when there is one)."""

    def __init__(self, live: _LivePhase | None = None) -> None:
        self.live = live
        self.decoder = FrameDecoder()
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
            dm = self.decoder.decode_message(m)  # as the gateway's receive thread does
            if self.live is not None and dm is not None:
                self.live.decoded(dm)

    def close(self) -> None:
        self.tx_bus.shutdown()
        self.rx_bus.shutdown()


class _Load:
    """Planning steps back to back in a thread during a measurement, counted; the step
    runs in a planner process (as ``npc run``) or, with --in-thread, in this process."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.steps = 0
        self.name = "none"
        self.proc: Any = None
        self.step: Any = None
        if args.no_load:
            return
        if args.in_thread:
            self.step, self.name = _planner_load(args.candidates, args.model)
            self.name += " in a thread"
        else:
            self.step, self.name, self.proc = _process_load(args.candidates, args.model)
        self.step()  # warm-up outside the measurement

    def thread(self, stop: threading.Event, live: _LivePhase | None
               ) -> threading.Thread | None:
        """A new load thread for one measurement (its count starts at 0)."""
        if self.step is None:
            return None
        self.steps = 0

        def loop() -> None:
            while not stop.is_set():
                self.step()
                self.steps += 1
                if live is not None and self.steps % PLAN_EVERY == 0:
                    live.plan(self.steps)

        return threading.Thread(target=loop, daemon=True)


def run(args: argparse.Namespace) -> dict[str, float | int | str]:
    """Send for ``--seconds`` with the planner load running, then the figures; with
    ``--foxglove``, as long again with a Foxglove client connected."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    load = _Load(args)
    try:
        out = _measure(args, load, None)
        if args.foxglove is not None:
            live = _LivePhase(args.foxglove)
            try:
                with_client = _measure(args, load, live)
            finally:
                client = live.close()
            out.update({f"foxglove_{k}": v for k, v in with_client.items()})
            out.update({f"foxglove_{k}": v for k, v in client.items()})
    finally:
        if load.proc is not None:
            load.proc.close()
    print(f"TSC1 sender: {out['frames']} frames, period {out['period_mean_ms']:.4f} ms, "
          f"p99 error {out['period_p99_err_ms']:.3f} ms (max {out['period_max_err_ms']:.3f}), "
          f"{out['missed_slots']} missed; planner ran {out['planner_steps']} steps "
          f"({load.name})")
    if args.foxglove is not None:
        print(f"with a Foxglove client: {out['foxglove_frames']} frames, period "
              f"{out['foxglove_period_mean_ms']:.4f} ms, p99 error "
              f"{out['foxglove_period_p99_err_ms']:.3f} ms (max "
              f"{out['foxglove_period_max_err_ms']:.3f}), {out['foxglove_missed_slots']} "
              f"missed; the client received {out['foxglove_client_messages']} messages")
    return out


def _measure(args: argparse.Namespace, load: _Load, live: _LivePhase | None
             ) -> dict[str, float | int | str]:
    """Send for ``args.seconds`` (planning meanwhile when there is a load)."""
    probe = _BusProbe(live)
    threads = [threading.Thread(target=probe.receive, daemon=True)]
    load_thread = load.thread(probe.stop, live)
    if load_thread is not None:
        threads.append(load_thread)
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
    probe.close()
    return _figures(probe, sender, load, args.seconds)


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
