"""Build the shipped models: ``python -m models.ship --data data/fleet --out models/artifacts``.

The documented rebuild of ``models/artifacts/``: builds (or reuses) the window cache,
trains NVFormer, the Transformer and the LSTM one after the other within a total time
budget (default 2 h on 2 cores; early stopping usually ends sooner), exports each to
``OUT/<kind>/`` (ONNX graphs with metadata, ``model.pt``, ``summary.json``) and writes
Table I (``npc evaluate``) to ``OUT/table1.json`` and ``OUT/TRAINING.md``.
Equivalent to, per model::

    npc train --model KIND --data DATA --out WORK/KIND
    npc export WORK/KIND/model.pt --out OUT/KIND
    npc evaluate --models OUT --data DATA --json

``--seeds S [S ...]``: the seed runs instead (``models.seeds``): every model per seed
into ``OUT/seed-S/`` (the shipped ``OUT/<kind>/`` stay as they are), each seed's Table I
and the mean and median over seeds in ``OUT/seeds.json``; one task per (seed, model) on
``--executor local`` (``--jobs`` processes) or ``--executor ray [--ray-address ADDR]``.
Each task gets the model's share of ``--budget``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING

from models.config import ModelConfig, TrainConfig, config_for
from models.dataset import DatasetConfig, load_windows
from models.evaluate import evaluate, format_table
from models.export import export_path
from models.train import train

if TYPE_CHECKING:
    from models.counterfactual import CfSet

log = logging.getLogger(__name__)
# of the time budget: NVFormer's epochs cost ~2x the Transformer's (the Sample Former)
SHARE = {"nvformer": 0.55, "transformer": 0.25, "lstm": 0.2}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="fleet directory (npc fleet)")
    ap.add_argument("--out", type=Path, default=Path("models/artifacts"))
    ap.add_argument("--work", type=Path, default=Path("out/train"), help="checkpoints")
    ap.add_argument("--budget", type=float, default=7200.0, help="total training seconds")
    ap.add_argument("--epochs", type=int, default=TrainConfig().epochs)
    ap.add_argument("--stride", type=int, default=10, help="points between windows (500 m)")
    ap.add_argument("--models", nargs="+", default=list(SHARE), choices=list(SHARE))
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--skip-train", action="store_true",
                    help="export and evaluate the checkpoints already in WORK/<kind>/model.pt")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, metavar="S",
                    help="seed runs: every model per seed into OUT/seed-S/ (see above)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="seed runs at a time (local processes or a local Ray's CPUs)")
    ap.add_argument("--threads", type=int, default=0,
                    help="torch threads per seed run (default: CPUs / --jobs); part of "
                         "each run's spec, so results do not depend on the executor")
    ap.add_argument("--counterfactual", type=Path, default=None, metavar="FILE",
                    help="counterfactual candidates of the same windows (python -m "
                         "models.counterfactual): every model adds their fuel-difference "
                         "loss (npc train --counterfactual)")
    ap.add_argument("--counterfactual-weight", type=float,
                    default=TrainConfig().counterfactual_weight)
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="FIELD=VALUE",
                    help="model config field, for every model whose config has it")
    from replay.executors import add_executor_arguments

    add_executor_arguments(ap)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.seeds is not None:
        return _main_seeds(args)
    t0 = time.monotonic()
    ws = load_windows(args.data, DatasetConfig(stride=args.stride))
    log.info("data: %s", json.dumps(ws.summary()["splits"]))
    total_share = sum(SHARE[k] for k in args.models)
    cf = None if args.skip_train else _counterfactual(args.counterfactual)
    for kind in args.models:
        limit = args.budget * SHARE[kind] / total_share
        if not args.skip_train:
            tcfg = TrainConfig(epochs=args.epochs, time_limit_s=limit,
                               counterfactual_weight=args.counterfactual_weight)
            train(kind, ws, args.work / kind, tcfg, _model_config(kind, args.overrides),
                  progress=not args.no_progress, counterfactual=cf)
        export_path(args.work / kind / "model.pt", args.out / kind)
    results = evaluate(args.out, args.data)
    (args.out / "table1.json").write_text(json.dumps(results, indent=2) + "\n")
    how = (f"exported from the checkpoints in {args.work} (`--skip-train`)" if args.skip_train
           else f"in {time.monotonic() - t0:.0f} s")
    cf_args = (f" --counterfactual {args.counterfactual} --counterfactual-weight "
               f"{args.counterfactual_weight:g}" if args.counterfactual else "")
    lines = ["# Shipped models: training summary", "",
             f"Built by `python -m models.ship --data {args.data} --out {args.out} --budget "
             f"{args.budget:.0f} --stride {args.stride}{cf_args}` {how}.", "",
             "```", format_table(results), "```", ""]
    for kind in args.models:
        s = json.loads((args.out / kind / "summary.json").read_text())
        tr = s["training"]
        lines.append(f"- {kind}: {tr['epochs_run']} epochs ({tr['stopped']}), best epoch "
                     f"{tr['best_epoch']}, "
                     + ("val objective" if tr.get("selected_by") == "val_objective"
                        else "val loss")
                     + f" {tr['best_val_loss']:.6f}, final train "
                     f"loss {tr['final_train_loss']:.6f}, {tr['time_s']:.0f} s, "
                     f"version {s['model_version']}")
    sp = ws.summary()
    lines += ["", f"Data: {sp['trips']} trips, {sp['km']} km, {sp['windows']} windows "
              f"(digest {sp['digest']}); splits: {json.dumps(sp['splits'])}", ""]
    (args.out / "TRAINING.md").write_text("\n".join(lines))
    print(format_table(results))
    return 0


def _counterfactual(path: Path | None) -> CfSet | None:
    """The counterfactual set at ``path`` (checked against the windows by ``train``)."""
    if path is None:
        return None
    from models.counterfactual import CfSet

    return CfSet.load(path)


def _model_config(kind: str, overrides: list[str]) -> ModelConfig:
    """``config_for(kind)`` with the ``--set`` fields its config has."""
    from dataclasses import fields

    from gateway.errors import ConfigError
    from models.train import parse_overrides

    have = {f.name for f in fields(config_for(kind))}
    every = {f.name for k in SHARE for f in fields(config_for(k))}
    for item in overrides:
        if item.partition("=")[0] not in every:
            raise ConfigError(f"--set {item!r}: no model config has that field")
    return config_for(kind, **parse_overrides(
        [i for i in overrides if i.partition("=")[0] in have], kind))


def _main_seeds(args: argparse.Namespace) -> int:
    import os

    from gateway.errors import ConfigError
    from models.seeds import run_seeds, seed_runs, tables
    from replay.executors import spec_from_args

    if set(args.models) != set(SHARE) or args.skip_train:
        raise ConfigError("--seeds trains and evaluates every model (Table I per seed): "
                          "no --models subset, no --skip-train")
    spec = spec_from_args(args, args.jobs)
    threads = args.threads or max(1, (os.cpu_count() or 1) // args.jobs)
    load_windows(args.data, DatasetConfig(stride=args.stride))  # the cache, built once
    total_share = sum(SHARE[k] for k in args.models)
    limits = {k: args.budget * SHARE[k] / total_share for k in args.models}
    models = {k: _model_config(k, args.overrides) for k in args.models}
    _counterfactual(args.counterfactual)  # a bad file fails here, not in every task
    runs = seed_runs(args.seeds, args.models, args.data, args.stride, args.work, args.out,
                     TrainConfig(epochs=args.epochs, threads=threads,
                                 counterfactual_weight=args.counterfactual_weight),
                     models, limits, args.counterfactual)
    log.info("%d seed runs on %s", len(runs), spec.describe())
    for r in run_seeds(runs, spec):
        log.info("seed %d %s: %s", r["seed"], r["kind"], json.dumps(r))
    print(tables(args.seeds, args.data, args.out)["text"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
