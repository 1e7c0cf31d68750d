"""The seed runs of ``python -m models.ship --seeds S [S ...]`` on an executor.

One task per (seed, model kind): train that kind with that seed into
``WORK/seed-S/KIND`` and export it to ``OUT/seed-S/KIND``. A task is a pure function of
its :class:`SeedRun` (data, configs, seed), so the executor ``--executor local|ray``
(``replay.executors``, imported inside :func:`run_seeds` only: models import replay only
inside functions) changes where and when it runs, never its result, as long as the run
is bounded by epochs rather than by its time limit. Then each ``OUT/seed-S`` gets its
Table I (``table1.json``) and ``OUT/seeds.json`` the mean and median over the seeds (the
tables ``npc evaluate --models OUT/seed-*`` prints).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from models.config import ModelConfig, TrainConfig


@dataclass(frozen=True)
class SeedRun:
    """One task: ``kind`` trained with ``train.seed`` on ``data`` into ``work``, exported
    to ``out``."""

    kind: str
    data: Path
    stride: int
    work: Path
    out: Path
    train: TrainConfig
    model: ModelConfig
    counterfactual: Path | None = None  # models.counterfactual set of the same windows


def run_one(run: SeedRun) -> dict[str, Any]:
    """Train and export one (seed, kind); its training summary (picklable)."""
    from models.dataset import DatasetConfig, load_windows
    from models.export import export_path
    from models.train import train

    ws = load_windows(run.data, DatasetConfig(stride=run.stride))
    cf = None
    if run.counterfactual is not None:
        from models.counterfactual import CfSet

        cf = CfSet.load(run.counterfactual)
    summary = train(run.kind, ws, run.work, run.train, run.model, progress=False,
                    counterfactual=cf)
    export_path(run.work / "model.pt", run.out)
    keep = ("epochs_run", "best_epoch", "best_val_loss", "final_train_loss", "stopped")
    return {"kind": run.kind, "seed": run.train.seed,
            **{k: summary[k] for k in keep if k in summary}}


def seed_runs(seeds: list[int], kinds: list[str], data: Path, stride: int, work: Path,
              out: Path, train: TrainConfig, models: dict[str, ModelConfig],
              limits: dict[str, float],
              counterfactual: Path | None = None) -> list[SeedRun]:
    """Every (seed, kind) task, seed-major."""
    return [SeedRun(kind, data, stride, work / f"seed-{s}" / kind, out / f"seed-{s}" / kind,
                    replace(train, seed=s, time_limit_s=limits[kind]), models[kind],
                    counterfactual)
            for s in seeds for kind in kinds]


def run_seeds(runs: list[SeedRun], spec: Any) -> list[dict[str, Any]]:
    """The tasks on the executor ``spec`` (``replay.executors.ExecutorSpec``), results in
    task order (whatever order they completed in)."""
    from replay.executors import run_tasks

    done = {(r["seed"], r["kind"]): r for r in run_tasks(run_one, runs, spec)}
    return [done[(r.train.seed, r.kind)] for r in runs]


def tables(seeds: list[int], data: Path, out: Path) -> dict[str, Any]:
    """Table I per seed (``OUT/seed-S/table1.json``), then their mean and median
    (``OUT/seeds.json``); the text of every table."""
    from models.evaluate import aggregate, evaluate, format_table

    cache: dict[str, Any] = {}
    runs = []
    text = []
    for s in seeds:
        res = evaluate(out / f"seed-{s}", data, cache=cache)
        (out / f"seed-{s}" / "table1.json").write_text(json.dumps(res, indent=2) + "\n")
        runs.append(res)
        text.append(format_table(res, f"seed {s}"))
    mean, median = aggregate(runs, "mean"), aggregate(runs, "median")
    text += [format_table(mean, f"mean of {len(runs)} seeds"),
             format_table(median, f"median of {len(runs)} seeds")]
    result = {"seeds": seeds, "mean": mean, "median": median}
    (out / "seeds.json").write_text(json.dumps(result, indent=2) + "\n")
    return {**result, "text": "\n".join(text)}
