"""``npc bench machine``: what the other figures were measured on, and how fast it is.

Timings differ by 2x between virtual machines of the same name (same CPU model, other
host, other neighbours), so every ``npc bench`` table starts with this reference: the
CPU model and two numpy workloads measured in the same run, one bound by arithmetic
(float32 512 x 512 matrix product, GFLOP/s) and one by memory (a 32 MiB copy, GB/s).
Compare timings from two tables only after scaling by these.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=30, help="timed runs of each workload")


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name (Linux), else what ``platform`` knows."""
    try:
        for line in cpuinfo.read_text(encoding="utf-8", errors="replace").splitlines():
            key, sep, value = line.partition(":")
            if sep and key.strip() == "model name":
                return " ".join(value.split())
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _best_seconds(work: Any, repeats: int) -> float:
    work()  # warm caches and the BLAS thread pool
    best = float("inf")
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - t0)
    return best


def run(args: argparse.Namespace) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    a = rng.random((512, 512), dtype=np.float32)
    b = rng.random((512, 512), dtype=np.float32)
    out = np.empty_like(a)
    matmul_s = _best_seconds(lambda: np.matmul(a, b, out=out), args.repeats)
    src = rng.random(4 << 20)  # 32 MiB of float64
    dst = np.empty_like(src)
    copy_s = _best_seconds(lambda: np.copyto(dst, src), args.repeats)
    return {
        "cpu": cpu_model(),
        "cpus": os.cpu_count() or 0,
        "python": platform.python_version(),
        "matmul_gflops": 2 * 512**3 / matmul_s / 1e9,
        "copy_gb_per_s": 2 * src.nbytes / copy_s / 1e9,  # read + write
    }
