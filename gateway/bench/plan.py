"""Time one whole 50 m planning step (past sampler, future sampler, predictor, optimizer).

``npc bench plan [--candidates N] [--model DIR] [--json]`` (default N: the gateway's
``planner.x`` squared, what it ships): with the shipped (or given)
ONNX model when it loads, otherwise the physics test double -- the output's
``predictor`` field says which ("test-double" is not a model figure). The history is a
synthetic 110 km trip in a full ``PrimitiveStore`` on a rolling route, as on the road.
``p50_ms``/``p99_ms`` are for a regular step (sample primitives cached, as between
refreshes) on a look-ahead 50 m on from the last, after the previous step prepared it
(``Planner.prepare``: with ``--seeds`` their DP is solved while the truck drives to the
point, ``prepare_p50_ms``); ``cold_p50_ms``/``cold_p99_ms`` are the same steps with
nothing prepared (a first step, or one after the target or the mass changed);
``refresh_ms`` is one step that also re-selects the sample primitives. onnxruntime
runs with ``--threads`` intra-op threads; with ``--gateway`` the default is the
gateway's ``planner.predictor_threads`` (1: its planner process leaves the other core
to the 10 ms TSC1 sender), so the figures are the deployed planner's (``threads`` in
the output says which).
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

from gateway.errors import ConfigError
from gateway.features import DS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gateway.service.config import PlannerConfig

    shipped = PlannerConfig().x ** 2
    parser.add_argument("--candidates", type=int, default=shipped,
                        help="sampled candidate futures per step (rounded to a square x^2; "
                             f"default {shipped}, the gateway's planner.x^2)")
    parser.add_argument("--model", default=None,
                        help="model directory (default: the shipped model if present)")
    parser.add_argument("--test-double", action="store_true",
                        help="use the physics test double even if a model is present")
    parser.add_argument("--seeds", action="store_true",
                        help="add the physics seeds (planner.physics_seeds: the spec-sheet "
                             "DP's member profiles, 40 t) to the candidates")
    parser.add_argument("--gateway", action="store_true",
                        help="the planner exactly as npc run builds it from its configuration "
                             "(the shipped defaults: price of time, physics seeds and "
                             "tie-break; --candidates sets planner.x), instead of the bare "
                             "planner (the paper's cost, --seeds optional)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="with --gateway: a configuration override, as in npc run "
                             "(e.g. planner.arrival=\"cruise\"); repeatable")
    parser.add_argument("--iterations", type=int, default=200, help="timed steps")
    parser.add_argument("--warmup", type=int, default=10, help="untimed steps first")
    parser.add_argument("--threads", type=int, default=None,
                        help="onnxruntime intra-op threads (default: with --gateway the "
                             "gateway's planner.predictor_threads, what its planner process "
                             "runs with; otherwise 2)")
    parser.add_argument("--naive-iterations", type=int, default=30,
                        help="timed steps of the unsplit model (for speedup_vs_naive)")


def _model_dir(args: argparse.Namespace) -> Any:
    from gateway.plan.predict import default_model_dir

    return args.model or default_model_dir()


def _predictor(args: argparse.Namespace, threads: int) -> tuple[Any, str]:
    from gateway.plan.testing import PhysicsTestDoublePredictor

    if args.test_double:
        return PhysicsTestDoublePredictor(), "test-double"
    try:
        from gateway.plan.predict import load_predictor
    except ImportError:  # pragma: no cover - the model part is optional
        if args.model:
            raise
        return PhysicsTestDoublePredictor(), "test-double"
    model_dir = _model_dir(args)
    if args.model is None and not (model_dir / "step.onnx").is_file():
        return PhysicsTestDoublePredictor(), "test-double"
    pred = load_predictor(model_dir, threads=threads)  # ModelError when unusable
    info = getattr(pred, "info", None)
    kind = getattr(info, "kind", "model")
    version = getattr(info, "version", "")
    return pred, f"onnx:{kind}" + (f" {version}" if version else "")


def _percentile(ms: np.ndarray, q: float) -> float:
    return float(np.percentile(ms, q)) if ms.size else math.nan


def run(args: argparse.Namespace) -> dict[str, float | int | str]:
    from gateway.plan.accumulate import Primitive
    from gateway.plan.futures import FutureConfig
    from gateway.plan.planner import Planner
    from gateway.plan.road import Route, RouteTracker
    from gateway.plan.sampling import latest_window, sample_primitives
    from gateway.plan.store import PrimitiveStore
    from gateway.plan.testing import synthetic_history

    if args.candidates < 1 or args.iterations < 1 or args.warmup < 0:
        raise ConfigError("bench plan: --candidates and --iterations must be >= 1, "
                          "--warmup >= 0")
    x = max(1, round(math.sqrt(args.candidates)))
    store = PrimitiveStore()
    hist = synthetic_history(store.capacity)
    for k, row in enumerate(hist):
        store.append(Primitive(50.0 * (k + 1), 2.3 * k, *map(float, row), True))
    s_now = float(store.s_last or 0.0)
    s_route = np.arange(0.0, s_now + 20_000.0, 50.0)
    route = Route.from_arrays(s_route, 300.0 + 25.0 * np.sin(s_route / 1400.0)
                              + 6.0 * np.sin(s_route / 380.0))
    overrides = list(getattr(args, "overrides", []) or [])
    gateway_config = None
    if getattr(args, "gateway", False):
        from gateway.service.config import load_config
        from gateway.service.run_cli import parse_override

        gateway_config = load_config(None, {"planner.x": x, "planner.target_speed_mps": 22.0,
                                            **dict(parse_override(o) for o in overrides)})
    elif overrides:
        raise ConfigError("bench plan: --set needs --gateway (the gateway's planner)")
    threads = args.threads
    if threads is None:
        threads = gateway_config.planner.predictor_threads if gateway_config is not None else 2
    if threads < 1:
        raise ConfigError(f"bench plan: --threads must be >= 1, got {threads}")
    predictor, name = _predictor(args, threads)

    def build(pred: Any, seeds: Any) -> Any:
        if gateway_config is not None:
            from gateway.service.core import planner_from_config

            return planner_from_config(gateway_config, pred, RouteTracker(route))
        return Planner(pred, RouteTracker(route), futures=FutureConfig(x=x), seeds=seeds)

    seeds = None
    if getattr(args, "seeds", False) and gateway_config is None:
        from gateway.plan.pcc import PccVehicleModel
        from gateway.plan.seeds import PhysicsSeeds

        seeds = PhysicsSeeds(PccVehicleModel(mass_kg=40_000.0))
    planner = build(predictor, seeds)
    seeds = planner.seeds
    v_now = 22.0

    walk = Walk(planner.route, s_now)
    t0 = time.perf_counter()
    planner.plan(0.0, store, v_now, s_now=s_now)  # first step: selects sample primitives
    refresh_ms = (time.perf_counter() - t0) * 1e3
    _time_steps(planner, store, v_now, s_now, args.warmup, walk)
    ms, prep_ms = _time_steps(planner, store, v_now, s_now, args.iterations, walk)
    cold_ms = ms
    if seeds is not None:  # the same steps without the DP prepared ahead (a first step)
        cold_ms, _ = _time_steps(planner, store, v_now, s_now, args.iterations, walk,
                                 prepare=False)

    # where the time goes (same inputs, each part alone)
    la = planner.route.lookahead(s_now) if planner.route is not None else None
    assert la is not None
    n_part = min(50, args.iterations)
    parts: dict[str, list[float]] = {"futures": [], "predict": [], "optimize": [],
                                     "past": [], "seeds": [], "seeds_dp": []}
    samples = planner.past.sample(store, s_now).samples
    latest = latest_window(store, s_now)
    for k in range(n_part):
        t0 = time.perf_counter()
        fs = planner.future_sampler.sample(v_now, planner.config.v_target, la)
        t1 = time.perf_counter()
        pred = predictor.predict(samples, latest, fs.futures)
        t2 = time.perf_counter()
        planner.optimizer.optimize(0.0, fs.futures, pred, planner.config.v_target, s_now)
        t3 = time.perf_counter()
        sample_primitives(store, s_now)
        t4 = time.perf_counter()
        if seeds is not None:  # on look-aheads not solved yet: the DP, then its rollout
            la_k = walk.lookahead(walk.k + 1 + k)
            t4 = time.perf_counter()
            seeds.prepare(v_now, planner.config.v_target, la_k.theta)
            t5 = time.perf_counter()
            seeds.futures(v_now, planner.config.v_target, la_k.theta, la_k.v_limit)
            parts["seeds_dp"].append((t5 - t4) * 1e3)
            parts["seeds"].append((time.perf_counter() - t5) * 1e3)
        parts["futures"].append((t1 - t0) * 1e3)
        parts["predict"].append((t2 - t1) * 1e3)
        parts["optimize"].append((t3 - t2) * 1e3)
        parts["past"].append((t4 - t3) * 1e3)
    figures: dict[str, float | int | str] = {
        "predictor": name,
        "planner": ("gateway configuration" + (f" with {', '.join(overrides)}" if overrides
                                               else "")) if gateway_config is not None
        else "bare (paper's cost)" + (", physics seeds" if seeds is not None else ""),
        "candidates": x * x,
        "threads": threads,
        "seeds": planner.plan(0.0, store, v_now, s_now=s_now).n_candidates - x * x,
        "iterations": args.iterations,
        "p50_ms": _percentile(ms, 50),
        "p99_ms": _percentile(ms, 99),
        "mean_ms": float(ms.mean()),
        "max_ms": float(ms.max()),
        "refresh_ms": refresh_ms,
        "prepare_p50_ms": _percentile(prep_ms, 50),
        "cold_p50_ms": _percentile(cold_ms, 50),
        "cold_p99_ms": _percentile(cold_ms, 99),
    }
    for key, vals in parts.items():
        figures[f"{key}_p50_ms"] = _percentile(np.array(vals), 50)
    shift = getattr(planner, "shift", None)
    if shift is not None:  # the shift-rule fit prepare runs every planner.shift_refit_m
        from gateway.plan.shiftfit import fit_shift_rule

        hist = store.arrays(shift.config.window_points)
        fit_ms = []
        for _ in range(5):
            t0 = time.perf_counter()
            fit_shift_rule(hist, shift.model, shift.rule, shift.config)
            fit_ms.append((time.perf_counter() - t0) * 1e3)
        figures["shift_fit_p50_ms"] = _percentile(np.array(fit_ms), 50)
    if name.startswith("onnx") and args.naive_iterations > 0:
        # the baseline: the whole unsplit model on every candidate, same inputs, same run
        from gateway.plan.predict import load_predictor

        naive = load_predictor(_model_dir(args), threads=threads, naive=True)
        naive_planner = build(naive, seeds)
        naive_planner.plan(0.0, store, v_now, s_now=s_now)
        naive_ms, _ = _time_steps(naive_planner, store, v_now, s_now, args.naive_iterations,
                                  Walk(naive_planner.route, s_now))
        figures["naive_p50_ms"] = _percentile(naive_ms, 50)
        figures["speedup_vs_naive"] = figures["naive_p50_ms"] / float(figures["p50_ms"])
    return figures


class Walk:
    """Look-aheads 50 m apart along the bench's route, as a drive meets them (the seeds'
    DP then has a new look-ahead every step, as on the road; one look-ahead planned again
    and again would hit its solved DP every time)."""

    def __init__(self, route: Any, s0: float, n: int = 300) -> None:
        self.route, self.s0, self.n, self.k = route, float(s0), int(n), 0

    def lookahead(self, k: int) -> Any:
        return self.route.lookahead(self.s0 + DS * (k % self.n))

    def next(self) -> tuple[Any, Any]:
        """(this step's look-ahead, the next one's)."""
        self.k += 1
        return self.lookahead(self.k - 1), self.lookahead(self.k)


def _time_steps(planner: Any, store: Any, v_now: float, s_now: float, n: int, walk: Walk,
                prepare: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Step times [ms] (n,) and, with ``prepare``, the times of the work each step leaves
    for the drive to the next point (``Planner.prepare``, as the planner process does
    after answering)."""
    ms = np.empty(n)
    prep = np.zeros(n)
    vt = planner.config.v_target
    for k in range(n):
        la, la_next = walk.next()
        t0 = time.perf_counter()
        plan = planner.plan(0.01 * k, store, v_now, s_now=s_now, lookahead=la)
        t1 = time.perf_counter()
        ms[k] = (t1 - t0) * 1e3
        if prepare and planner.prepare(la_next, vt, plan.speed_at(s_now + DS)):
            prep[k] = (time.perf_counter() - t1) * 1e3
    return ms, prep
