"""The planner in its own process, so that planning never holds the sender's GIL.

A planning step is seconds of numpy/onnxruntime work in many short calls; in the same
interpreter it would delay the 10 ms TSC1 slot by milliseconds whatever the switch
interval (``npc bench tsc1 --in-thread`` shows it). ``PlannerProcess`` starts a
``spawn`` child that builds the planner from a picklable ``PlannerSpec`` (the
configuration and which predictor), then answers ``PlanRequest`` -> ``PlanOutcome``
over a pipe. The parent side blocks in ``recv`` (GIL released) on the runtime's
planner thread.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import time
from dataclasses import dataclass
from typing import Any

from gateway.errors import ModelError, NpcError
from gateway.plan.road import Route, RouteTracker
from gateway.service.config import GatewayConfig
from gateway.service.core import (
    PlanOutcome,
    PlanRequest,
    compute_plan,
    planner_from_config,
    prepare_next,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class PlannerSpec:
    """How to build the planner in the child: ``kind`` "onnx", "test-double", "pcc" or
    "pcc_rule"."""

    config: GatewayConfig
    kind: str
    model_dir: str = ""
    threads: int = 1
    route: Route | None = None  # for planners that want the whole route (PCC)
    route_offset_m: float = 0.0


def planner_spec(config: GatewayConfig, core: Any = None) -> PlannerSpec:
    """The spec of the configured planner, with the route and offset ``core`` tracks."""
    from gateway.plan.predict import default_model_dir

    p = config.planner
    kind = p.planner if p.planner in ("pcc", "pcc_rule") else p.predictor
    model_dir = p.model_dir or str(default_model_dir())
    tracker = getattr(core, "tracker", None)
    return PlannerSpec(config, kind, model_dir, p.predictor_threads,
                       None if tracker is None else tracker.route,
                       0.0 if tracker is None else tracker.offset_m)


def build_planner(spec: PlannerSpec) -> tuple[Any, str]:
    """The planner and its description (requests carry their look-ahead, so the route
    here only serves planners that look at more than the 3 km ahead)."""
    tracker = None if spec.route is None else RouteTracker(spec.route, spec.route_offset_m)
    if spec.kind in ("pcc", "pcc_rule"):
        from gateway.service.startup import pcc_planner_factory

        return pcc_planner_factory(spec.kind)(spec.config, tracker), spec.kind
    if spec.kind == "test-double":
        from gateway.plan.testing import PhysicsTestDoublePredictor

        predictor: Any = PhysicsTestDoublePredictor()
        name = "test-double"
    else:
        from gateway.plan.predict import load_predictor

        predictor = load_predictor(spec.model_dir, threads=spec.threads, spinning=False)
        name = f"onnx:{spec.model_dir}"
    return planner_from_config(spec.config, predictor, tracker), name


def _child(conn: Any, spec: PlannerSpec) -> None:
    try:
        planner, name = build_planner(spec)
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", name))
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        if req is None:
            return
        outcome = compute_plan(planner, req, time.perf_counter)
        conn.send(outcome)
        prepare_next(planner, outcome)  # while the truck drives to the next point


class PlannerProcess:
    def __init__(self, spec: PlannerSpec, start_timeout_s: float = 120.0) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_child, args=(child, spec), name="npc-planner",
                                daemon=True)
        self.proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise ModelError(f"planner process did not start within {start_timeout_s:.0f} s")
        try:
            kind, detail = self._conn.recv()
        except (EOFError, OSError) as exc:
            self.close()
            raise ModelError(f"planner process died at start: {exc}") from exc
        if kind != "ready":
            self.close()
            raise ModelError(f"planner process failed to start: {detail}")
        self.name = str(detail)
        self._pending = 0  # requests sent whose answer is still to be read
        self.timeouts = 0

    def compute(self, req: PlanRequest, timeout_s: float) -> PlanOutcome:
        """Send ``req`` and wait up to ``timeout_s``; a late answer is read and dropped
        on the next call (the outcome of a late step is a failure)."""
        while self._pending:  # answers of steps that timed out earlier: discard
            if not self._conn.poll(timeout_s):
                self.timeouts += 1
                return PlanOutcome(req, None, "planner busy with a step that timed out")
            self._conn.recv()
            self._pending -= 1
        try:
            self._conn.send(req)
            self._pending += 1
            if not self._conn.poll(timeout_s):
                self.timeouts += 1
                return PlanOutcome(req, None, f"planning step took longer than "
                                   f"{timeout_s:.2f} s")
            out = self._conn.recv()
            self._pending -= 1
        except (EOFError, OSError, BrokenPipeError) as exc:
            raise NpcError(f"planner process died: {exc}") from exc
        if not isinstance(out, PlanOutcome):
            return PlanOutcome(req, None, f"planner process answered {type(out).__name__}")
        return out

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self._conn.send(None)
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)
        self._conn.close()
