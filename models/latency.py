"""Step-graph latency sweep over embedding sizes: ``python -m models.latency``.

For each d_model, exports an untrained NVFormer (latency does not depend on the
weights) and times ``gateway.plan.predict`` at n candidates, split (cached context + shared
step) and naive (unsplit ``full.onnx``, every input tiled to n), interleaved so that load
from other processes hits both alike. Two clocks:

- wall time with ``--threads`` intra-op threads (what the truck sees on idle cores; on a
  shared machine it includes other tenants' load);
- CPU time of the calling thread with 1 intra-op thread (``--threads 1`` runs on the
  caller's thread): insensitive to time-sharing, the work itself.

Prints p50/p99 per configuration and a JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gateway.features import L_F, L_H, M, P
from gateway.plan.predict import Normalization, load_predictor
from models.baselines import build_model
from models.checkpoint import Checkpoint
from models.config import config_for
from models.export import export_checkpoint
from models.train import parse_overrides


def _pct(x: list[float]) -> tuple[float, float, float]:
    a = np.array(x) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.min())


def measure(
    d_models: list[int], candidates: list[int], repeats: int, threads: int, heads: int,
    patch: int, overrides: dict[str, Any] | None = None,
) -> list[dict[str, float]]:
    rng = np.random.default_rng(0)
    samples = rng.random((P, L_H, M), dtype=np.float32)
    latest = rng.random((L_H, M), dtype=np.float32)
    rows = []
    clock = time.thread_time if threads == 1 else time.perf_counter
    with tempfile.TemporaryDirectory() as tmp:
        for d in d_models:
            torch.manual_seed(0)
            cfg = config_for("nvformer", d_model=d, n_heads=min(heads, d), patch=patch,
                             **(overrides or {}))
            unit = Normalization(np.zeros(M), np.ones(M))
            ckpt = Checkpoint(cfg, build_model(cfg).state_dict(), unit)
            out = Path(tmp) / f"d{d}"
            export_checkpoint(ckpt, out)
            split = load_predictor(out, threads=threads)
            naive = load_predictor(out, threads=threads, naive=True)
            for n in candidates:
                futures = rng.random((n, L_F, 3), dtype=np.float32)
                for pred in (split, naive):  # warm-up
                    for _ in range(3):
                        pred.predict_normalized(samples, latest, futures)
                t_split, t_naive = [], []
                for i in range(repeats):
                    t0 = clock()
                    split.predict_normalized(samples, latest, futures)
                    t1 = clock()
                    t_split.append(t1 - t0)
                    if i % 4 == 0:  # naive is slow: sample it less often, interleaved
                        t1 = clock()
                        naive.predict_normalized(samples, latest, futures)
                        t_naive.append(clock() - t1)
                s50, s99, smin = _pct(t_split)
                n50, n99, nmin = _pct(t_naive)
                rows.append({
                    "d_model": d, "heads": cfg.n_heads, "patch": patch, "n": n,
                    "threads": threads, "clock": "thread_cpu" if threads == 1 else "wall",
                    "split_p50_ms": s50, "split_p99_ms": s99, "split_min_ms": smin,
                    "naive_p50_ms": n50, "naive_p99_ms": n99, "naive_min_ms": nmin,
                    "speedup_p50": n50 / s50,
                })
                print(
                    f"d={d:3d} h={cfg.n_heads} patch={patch} n={n:4d} thr={threads} "
                    f"split p50 {s50:7.2f} p99 {s99:7.2f} min {smin:7.2f} ms | "
                    f"naive p50 {n50:7.2f} p99 {n99:7.2f} ms | speedup {n50 / s50:.2f}",
                    flush=True,
                )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--d-model", type=int, nargs="+", default=[16, 32, 48, 64])
    ap.add_argument("--candidates", type=int, nargs="+", default=[100, 400])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2, help="1 = measure thread CPU time")
    ap.add_argument("--heads", type=int, default=8)
    ap.add_argument("--patch", type=int, default=1, help="points per token")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="NVFormer config override, e.g. --set point_rnn=1 (repeatable)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = measure(args.d_model, args.candidates, args.repeats, args.threads, args.heads,
                   args.patch, parse_overrides(args.set, "nvformer"))
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
