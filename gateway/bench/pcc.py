"""``npc bench pcc``: one PCC planning step (the DP on the 3 km look-ahead), timed.

Plans along a built-in hilly route (the analytic demo profile, so no replay import is
needed) every 50 m with a varying present speed, as the gateway does, and reports wall
and process-CPU percentiles (the CPU figure is robust on a shared machine).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gateway.features import DS, L_F
from gateway.plan.pcc import PccConfig, PccVehicleModel, plan_pcc


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--steps", type=int, default=100, help="planning steps (default 100)")
    parser.add_argument("--mass", type=float, default=40_000.0, help="mass estimate [kg]")
    parser.add_argument("--speeds", type=int, default=None, help="speed grid points")


def _altitude(s: np.ndarray) -> np.ndarray:
    x = s / 10_000.0
    return (35.0 * np.exp(-(((x - 0.25) / 0.09) ** 2)) - 25.0 * np.exp(-(((x - 0.55) / 0.08) ** 2))
            + 6.0 * np.sin(2 * np.pi * x * 6.0) + 200.0)


def run(args: argparse.Namespace) -> dict[str, float | int | str]:
    cfg = PccConfig() if args.speeds is None else PccConfig(n_speeds=int(args.speeds))
    model = PccVehicleModel(mass_kg=float(args.mass))
    wall: list[float] = []
    cpu: list[float] = []
    for k in range(max(1, int(args.steps)) + 3):
        s0 = DS * (k % 140)
        z = _altitude(s0 + DS * np.arange(L_F + 1))
        theta = np.arctan(np.diff(z) / DS)
        w, c = time.perf_counter(), time.process_time()
        plan_pcc(model, cfg, theta, 21.5 + np.sin(k / 7.0), 22.0)
        if k >= 3:  # warm-up excluded
            wall.append(time.perf_counter() - w)
            cpu.append(time.process_time() - c)
    w_ms, c_ms = np.asarray(wall) * 1e3, np.asarray(cpu) * 1e3
    return {"steps": len(wall), "stages": cfg.l_f, "speeds": cfg.n_speeds,
            "multipliers": cfg.n_multipliers,
            "p50_ms": float(np.median(w_ms)), "p99_ms": float(np.percentile(w_ms, 99)),
            "cpu_p50_ms": float(np.median(c_ms)), "cpu_p99_ms": float(np.percentile(c_ms, 99))}
