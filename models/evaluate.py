"""``npc evaluate [--json]``: the paper's Table I for the three models.

MAE and MSE of engine torque [%], engine speed [rpm] and fuel [L per 50 m segment] over
every future point of every window, in physical units (outputs denormalised with each
model's own training statistics), on the test split and on the held-out truck. The
windows are rebuilt from ``--data`` with the data set config each checkpoint recorded;
a checkpoint whose data digest differs from the rebuilt set is refused (another split).
``--json``: the last line is ``{"nvformer": {...}, "lstm": {...}, "transformer": {...}}``
for the test split, keys ``torque_mae, torque_mse, speed_mae, speed_mse, fuel_mae,
fuel_mse``.

Several ``--models`` directories (e.g. one training seed each, every one with all three
kinds, trained on the same data): each run's table, then the mean and the median over
the runs per figure; ``--json`` then carries the mean. Every table ends with how many of
its six figures NVFormer is better on than both baselines: with a dozen training trips
the seed moves the figures by more than the models differ (docs/MODEL.md), so one run
cannot settle the comparison. ``--ablate-context`` adds a row "nvformer, no context":
NVFormer with its Sample Former output zeroed, i.e. what the context is worth. An
NVFormer trained with the auxiliary mass loss (``mass_aux``) also gets a line with the
RMSE and mean error of its context's gross-mass estimate (windows of trips with a known
mass), and the RMSE on its own training trips (how far the context names those trips).
``--by-condition`` (a fleet's data): the MAEs per load, temperature, wind and driver band
over the test split and the held-out truck (``models.conditions``; the mean over several
``--models``), in the JSON as ``"by_condition"``.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gateway.errors import ModelError
from gateway.plan.predict import PRED_IDX
from models.checkpoint import Checkpoint, load_checkpoint
from models.config import MODEL_KINDS, context_tokens
from models.dataset import DatasetConfig, WindowSet, load_windows, mass_stats, trip_masses

log = logging.getLogger(__name__)
FIGURES = ("torque_mae", "torque_mse", "speed_mae", "speed_mse", "fuel_mae", "fuel_mse")
NO_CONTEXT = "nvformer, no context"  # the ablation row (``evaluate(ablate_context=True)``)
# the mass_aux head's estimate: {"rmse_t", "bias_t" (mean error), "windows", and
# "train_rmse_t": the same on the training trips (near 0: the context names those trips)}
MASS_ROW = "nvformer, context mass"
Results = dict[str, dict[str, dict[str, float]]]  # {split: {kind: {figure: value}}}


@torch.no_grad()
def predict_windows(ckpt: Checkpoint, ws: WindowSet, idx: np.ndarray, batch: int = 512,
                    zero_context: bool = False, model: torch.nn.Module | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(prediction, truth), both (len(idx), l_f, 3) T, S, f in physical units.

    ``zero_context``: NVFormer with its Sample Former output replaced by zeros (what it
    learnt for the sets whose context was dropped in training): the context ablation.
    ``model``: ``ckpt.build().eval()`` when already built (else built here).
    """
    model = ckpt.build().eval() if model is None else model
    norm = ckpt.norm
    preds, truth = [], []
    for k in range(0, idx.size, batch):
        samples, latest, future = ws.gather(idx[k : k + batch])
        args = (
            torch.from_numpy(norm.normalize(samples)),
            torch.from_numpy(norm.normalize(latest)),
            torch.from_numpy(norm.normalize(future[..., :3], np.array([0, 1, 2]))),
        )
        if zero_context:
            ctx = torch.zeros(args[0].shape[0], context_tokens(ckpt.config), ckpt.config.d_model)
            out = model.step(ctx, *args[1:]).numpy()
        else:
            out = model(*args).numpy()
        preds.append(norm.denormalize(out, PRED_IDX))
        truth.append(future[..., 3:].astype(np.float64))
    if not preds:
        empty = np.zeros((0, ws.config.l_f, 3))
        return empty, empty
    return np.concatenate(preds), np.concatenate(truth)


def figures(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    err = (pred - truth).reshape(-1, 3)
    mae = np.abs(err).mean(axis=0)
    mse = (err**2).mean(axis=0)
    return {
        "torque_mae": float(mae[0]), "torque_mse": float(mse[0]),
        "speed_mae": float(mae[1]), "speed_mse": float(mse[1]),
        "fuel_mae": float(mae[2]), "fuel_mse": float(mse[2]),
    }


def _dataset_config(ckpt: Checkpoint) -> DatasetConfig:
    cfg = dict(ckpt.data_summary.get("config", {}))
    if not cfg:
        raise ModelError("checkpoint has no data set config (not written by `npc train`?)")
    cfg["split"] = tuple(cfg["split"])
    return DatasetConfig(**cfg)


@torch.no_grad()
def context_mass_rmse(ckpt: Checkpoint, ws: WindowSet, idx: np.ndarray, batch: int = 512,
                      model: torch.nn.Module | None = None) -> dict[str, float] | None:
    """RMSE [t] of the context's gross-mass estimate (an NVFormer with a mass head), over
    the windows of ``idx`` whose trip has a known mass; None without head or masses.
    ``model`` as in :func:`predict_windows`."""
    model = ckpt.build().eval() if model is None else model
    if getattr(model, "mass_head", None) is None:
        return None
    truth = trip_masses(ws)[ws.trip_index[idx]]
    idx, truth = idx[np.isfinite(truth)], truth[np.isfinite(truth)]
    if idx.size == 0:
        return None
    # the scale training used (recorded since; older checkpoints: the full training split)
    mean, std = ckpt.data_summary.get("mass_scale_kg") or mass_stats(ws, ws.indices("train"))
    est = []
    for k in range(0, idx.size, batch):
        samples, _, _ = ws.gather(idx[k : k + batch])
        ctx = model.context(torch.from_numpy(ckpt.norm.normalize(samples)))
        est.append(model.mass(ctx).numpy().astype(np.float64) * std + mean)
    err = np.concatenate(est) - truth
    return {"rmse_t": float(np.sqrt(np.mean(err**2))) / 1e3,
            "bias_t": float(np.mean(err)) / 1e3, "windows": float(idx.size)}


def evaluate(models_dir: Path, data: Path, stride: int | None = None,
             cache: dict[str, WindowSet] | None = None, ablate_context: bool = False
             ) -> Results:
    """{split: {kind: figures}} for split in (test, holdout).

    ``cache``: window sets by data set config, shared across calls (several runs).
    ``ablate_context``: also NVFormer with its context zeroed, as row ``NO_CONTEXT``.
    """
    results: Results = {"test": {}, "holdout": {}}
    cache = {} if cache is None else cache
    for kind in MODEL_KINDS:
        ckpt, ws = _checkpoint_and_windows(models_dir, kind, data, stride, cache)
        model = ckpt.build().eval()  # once per checkpoint, for every split and figure
        fit = (context_mass_rmse(ckpt, ws, ws.indices("train"), model=model)
               if kind == "nvformer" else None)  # the mass on the trips it learnt from
        for split in results:
            idx = ws.indices(split)
            if idx.size:
                results[split][kind] = figures(*predict_windows(ckpt, ws, idx, model=model))
                if ablate_context and kind == "nvformer":
                    results[split][NO_CONTEXT] = figures(
                        *predict_windows(ckpt, ws, idx, zero_context=True, model=model))
                mass = (context_mass_rmse(ckpt, ws, idx, model=model)
                        if kind == "nvformer" else None)
                if mass is not None and fit is not None:
                    results[split][MASS_ROW] = {**mass, "train_rmse_t": fit["rmse_t"]}
    return results


def _checkpoint_and_windows(models_dir: Path, kind: str, data: Path, stride: int | None,
                            cache: dict[str, WindowSet]) -> tuple[Checkpoint, WindowSet]:
    """``models_dir/kind/model.pt`` and its window set rebuilt from ``data`` (``cache``d
    by config); refused when that set's digest is not the one the checkpoint was trained
    on (unless ``stride`` asks for other windows)."""
    path = models_dir / kind / "model.pt"
    if not path.is_file():
        raise ModelError(f"no {kind} checkpoint at {path}")
    ckpt = load_checkpoint(path)
    dcfg = _dataset_config(ckpt)
    if stride is not None:
        dcfg = DatasetConfig(**{**dcfg.__dict__, "stride": stride})
    key = json.dumps(dcfg.__dict__, sort_keys=True, default=list)
    if key not in cache:
        cache[key] = load_windows(data, dcfg)
    ws = cache[key]
    want = ckpt.data_summary.get("digest")
    if stride is None and want is not None and want != ws.digest():
        raise ModelError(f"{path}: trained on data set {want}, --data gives {ws.digest()} "
                         "(other data)")
    return ckpt, ws


def evaluate_by_condition(models_dir: Path, data: Path, stride: int | None = None,
                          cache: dict[str, WindowSet] | None = None) -> dict[str, Any]:
    """Table I's MAEs per trip condition band (``models.conditions``) over the windows
    of the test split and the held-out truck."""
    from models.conditions import split_by_condition, trip_conditions, trip_labels

    conditions = trip_conditions(data)
    cache = {} if cache is None else cache
    table: dict[str, Any] = {}
    for kind in MODEL_KINDS:
        ckpt, ws = _checkpoint_and_windows(models_dir, kind, data, stride, cache)
        idx = np.concatenate([ws.indices("test"), ws.indices("holdout")])
        pred, truth = predict_windows(ckpt, ws, idx)
        part = split_by_condition({kind: pred}, truth, ws.trip_index[idx],
                                  trip_labels(ws.trips, conditions))
        for band, rows in part.items():
            for lab, row in rows.items():
                table.setdefault(band, {}).setdefault(lab, {}).update(row)
    return table


def aggregate(runs: list[Results], how: str) -> Results:
    """Per split, kind and figure the mean or the median over runs that have it."""
    reduce = {"mean": np.mean, "median": np.median}[how]
    out: Results = {}
    for split in ("test", "holdout"):
        out[split] = {}
        for kind in (*MODEL_KINDS, NO_CONTEXT, MASS_ROW):
            rows = [r[split][kind] for r in runs if kind in r.get(split, {})]
            if rows:
                out[split][kind] = {f: float(reduce([row[f] for row in rows])) for f in rows[0]}
    return out


def nvformer_wins(rows: dict[str, dict[str, float]]) -> int | None:
    """How many of the six figures NVFormer is lower on than every baseline in ``rows``."""
    others = [rows[k] for k in ("lstm", "transformer") if k in rows]
    if "nvformer" not in rows or not others:
        return None
    nv = rows["nvformer"]
    return sum(all(nv[f] < o[f] for o in others) for f in FIGURES)


def format_table(results: Results, title: str = "") -> str:
    lines = []
    head = (f"{'model':<20} {'T MAE [%]':>10} {'T MSE':>9} {'S MAE [rpm]':>12} "
            f"{'S MSE x1e4':>11} {'f MAE x1e-3':>12} {'f MSE x1e-7':>12}")
    for split, rows in results.items():
        if not rows:
            continue
        where = "test split" if split == "test" else "held-out truck"
        lines.append(f"Table I ({where}{', ' + title if title else ''})")
        lines.append(head)
        for kind in ("lstm", "transformer", "nvformer", NO_CONTEXT):
            if kind not in rows:
                continue
            r = rows[kind]
            lines.append(
                f"{kind:<20} {r['torque_mae']:>10.3f} {r['torque_mse']:>9.2f} "
                f"{r['speed_mae']:>12.2f} {r['speed_mse'] / 1e4:>11.3f} "
                f"{r['fuel_mae'] * 1e3:>12.3f} {r['fuel_mse'] * 1e7:>12.3f}"
            )
        wins = nvformer_wins(rows)
        if wins is not None:
            lines.append(f"nvformer better than both baselines on {wins} of 6 figures")
        if MASS_ROW in rows:
            m = rows[MASS_ROW]
            lines.append(f"nvformer context's gross-mass estimate: RMSE {m['rmse_t']:.2f} t, "
                         f"mean error {m['bias_t']:+.2f} t ({int(m['windows'])} windows); "
                         f"on its training trips RMSE {m['train_rmse_t']:.2f} t")
        lines.append("")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from gateway.plan.predict import default_model_dir

    dirs = args.models or [default_model_dir().parent]
    cache: dict[str, WindowSet] = {}
    runs = [evaluate(d, args.data, args.stride, cache, args.ablate_context) for d in dirs]
    results = runs[0]
    if len(runs) == 1:
        print(format_table(results))
    else:
        for d, r in zip(dirs, runs, strict=True):
            print(format_table(r, str(d)))
        results = aggregate(runs, "mean")
        print(format_table(results, f"mean of {len(runs)} runs"))
        print(format_table(aggregate(runs, "median"), f"median of {len(runs)} runs"))
    out: dict[str, Any] = {k: results["test"][k] for k in MODEL_KINDS if k in results["test"]}
    if getattr(args, "by_condition", False):
        from models.conditions import format_by_condition, mean_over_runs

        tables = [evaluate_by_condition(d, args.data, args.stride, cache) for d in dirs]
        title = "" if len(tables) == 1 else f"mean of {len(tables)} runs"
        out["by_condition"] = mean_over_runs(tables)
        print(format_by_condition(out["by_condition"], title))
    if args.json:
        print(json.dumps(out))
    return 0
