"""``npc train --model nvformer|lstm|transformer --data DIR --out DIR``.

One loop for the three models: Adam, MSE on the normalised (T, S, f) of the future
(NVFormer with ``mass_aux`` > 0: plus that weight times the MSE of its context's estimate
of the trip's normalised gross mass, the auxiliary task), linear warm-up then cosine
decay (per step), validation every epoch, early stopping on the validation loss, seeds,
a tqdm progress bar. Checkpoints carry their config, the normalisation (training split
only) and a data summary: ``OUT/model.pt`` is the best epoch, ``OUT/last.pt`` the latest.
Under ``torchrun`` (env ``WORLD_SIZE`` > 1) it runs
DistributedDataParallel (gloo on CPU, nccl when CUDA is there): each rank trains on
its own shard of every epoch's permutation, validation losses are all-reduced so every
rank takes the same early-stopping decision, rank 0 writes the files.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from gateway.errors import ConfigError, InputFormatError, NpcError
from gateway.features import I_F, I_S, I_T
from gateway.plan.predict import KNOWN_IDX, Normalization
from models.baselines import build_model
from models.checkpoint import Checkpoint, save_checkpoint
from models.config import ModelConfig, TrainConfig, config_for
from models.dataset import (
    SPLITS,
    DatasetConfig,
    WindowSet,
    fit_normalization_arrays,
    load_windows,
    mass_stats,
    trip_masses,
)
from models.train_args import add_arguments

log = logging.getLogger(__name__)
PRED = [I_T, I_S, I_F]


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed() -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


class TensorWindows:
    """A WindowSet as normalised torch tensors with vectorised batch gathering."""

    def __init__(self, ws: WindowSet, norm: Normalization, device: torch.device) -> None:
        lo = torch.tensor(norm.lo, dtype=torch.float32)
        span = torch.tensor(norm.span, dtype=torch.float32)
        self.points = ((torch.from_numpy(ws.points).float() - lo) / span).to(device)
        self.sets = ((torch.from_numpy(ws.sample_sets).float() - lo) / span).to(device)
        self.start = torch.from_numpy(ws.start).long().to(device)
        self.set_index = torch.from_numpy(ws.set_index).long().to(device)
        self.l_h, self.l_f = ws.config.l_h, ws.config.l_f
        self.ar_h = torch.arange(self.l_h, device=device)
        self.ar_f = torch.arange(self.l_f, device=device) + self.l_h
        self.mass = torch.from_numpy(trip_masses(ws)[ws.trip_index]).to(device)  # (W,) kg

    def mass_target(self, idx: torch.Tensor, mean: float, std: float
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(normalised gross mass (B,), known (B,) bool) of windows idx."""
        m = self.mass[idx]
        known = torch.isfinite(m)
        return torch.where(known, (m - mean) / std, torch.zeros_like(m)), known

    def batch(self, idx: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """-> sets (U,p,l_h,6), set index (B,) into them, latest (B,l_h,6), futures
        (B,l_f,3), target (B,l_f,3); U = distinct sample sets in the batch."""
        s = self.start[idx]
        latest = self.points[s[:, None] + self.ar_h]
        future = self.points[s[:, None] + self.ar_f]
        uniq, inverse = torch.unique(self.set_index[idx], return_inverse=True)
        return self.sets[uniq], inverse, latest, future[..., :3], future[..., 3:]


class CfTensors:
    """A counterfactual set (models.counterfactual) as normalised tensors: N states, K
    candidates each; ``train`` / ``val``: the states of those splits' windows."""

    def __init__(self, cf: Any, ws: WindowSet, norm: Normalization,
                 device: torch.device) -> None:
        lo = torch.tensor(norm.lo, dtype=torch.float32)
        span = torch.tensor(norm.span, dtype=torch.float32)
        known = torch.from_numpy(KNOWN_IDX)
        self.k = int(cf.valid.shape[1])
        self.window = torch.from_numpy(cf.window).long().to(device)
        self.futures = ((torch.from_numpy(cf.futures).float() - lo[known]) / span[known]
                        ).to(device)  # (N, K, l_f, 3)
        self.fuel = ((torch.from_numpy(cf.target[..., 2]).float() - lo[I_F]) / span[I_F]
                     ).mean(-1).to(device)  # (N, K): mean normalised fuel per segment
        self.valid = torch.from_numpy(cf.valid).to(device)
        several = cf.valid.sum(axis=1) >= 2  # a difference needs two candidates
        self._states = {split: np.flatnonzero(ws.split_mask(split)[cf.window] & several)
                        for split in SPLITS}
        self.train = self._states["train"]
        self.val = self._states["val"]

    def states(self, split: str) -> np.ndarray:
        """The states of ``split``'s windows that have two feasible candidates or more."""
        return self._states[split]

    def rows(self, data: TensorWindows, states: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(sets (U,p,l_h,6), set index (B*K,), latest (B*K,l_h,6), futures (B*K,l_f,3))
        of ``states``: every candidate of a state with its window's past."""
        sets, inverse, latest, _, _ = data.batch(self.window[states])
        fut = self.futures[states]
        return (sets, inverse.repeat_interleave(self.k), latest.repeat_interleave(self.k, 0),
                fut.reshape(-1, *fut.shape[2:]))

    def _spread(self, pred: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """Mean over the feasible candidates of ``states`` of the squared error of their
        fuel differences from their state's mean, ``pred`` (B, K) against true."""
        true = self.fuel[states]
        m = self.valid[states].to(true.dtype)
        n = m.sum(1, keepdim=True).clamp(min=1.0)
        d_pred = pred - (pred * m).sum(1, keepdim=True) / n
        d_true = true - (true * m).sum(1, keepdim=True) / n
        return (((d_pred - d_true) ** 2) * m).sum() / m.sum().clamp(min=1.0)

    def loss(self, out: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """The counterfactual loss of model output ``out`` (B*K, l_f, 3) on ``states``."""
        return self._spread(out[..., 2].mean(-1).reshape(-1, self.k), states)

    def true_variance(self, states: torch.Tensor) -> float:
        """The loss of predicting no difference: the true differences' variance."""
        return float(self._spread(torch.zeros_like(self.fuel[states]), states))


@torch.no_grad()
def evaluate_cf_loss(model: nn.Module, data: TensorWindows, cf: CfTensors, states: np.ndarray,
                     batch: int, d: Dist) -> float:
    """The counterfactual loss over ``states`` (all ranks' shards, as evaluate_loss)."""
    model.eval()
    total = torch.zeros(2, dtype=torch.float64)
    shard = _shard(states, d, None)
    for k in range(0, shard.size, batch):
        st = torch.from_numpy(shard[k : k + batch]).to(cf.window.device)
        sets, inverse, latest, futures = cf.rows(data, st)
        out = model(sets, latest, futures, inverse)
        total[0] += float(cf.loss(out, st)) * st.numel()
        total[1] += st.numel()
    if d.enabled:
        dist.all_reduce(total)
    return float(total[0] / max(1.0, float(total[1])))


def lr_at(step: int, steps_per_epoch: int, cfg: TrainConfig, lr: float,
          schedule: tuple[int, int] | None = None) -> float:
    """Linear warm-up, then cosine decay to ``min_lr_frac`` at the last scheduled epoch.

    ``schedule`` = (warm-up epochs, total epochs); default (cfg.warmup_epochs, cfg.epochs).
    """
    warm_epochs, total_epochs = schedule or (cfg.warmup_epochs, cfg.epochs)
    warm = max(1, warm_epochs * steps_per_epoch)
    if step < warm:
        return lr * (step + 1) / warm
    total = max(warm + 1, total_epochs * steps_per_epoch)
    frac = min(1.0, (step - warm) / (total - warm))
    return lr * (cfg.min_lr_frac + (1 - cfg.min_lr_frac) * 0.5 * (1 + math.cos(math.pi * frac)))


def grouped_order(idx: np.ndarray, set_index: np.ndarray, group: int,
                  rng: np.random.Generator) -> np.ndarray:
    """A random order of ``idx`` in runs of ``group`` windows that share a sample set."""
    idx = idx[rng.permutation(idx.size)]
    if group <= 1 or idx.size == 0:
        return idx
    idx = idx[np.argsort(set_index[idx], kind="stable")]  # by set, random within a set
    sets = set_index[idx]
    new_set = np.concatenate(([True], sets[1:] != sets[:-1]))
    run_start = np.maximum.accumulate(np.where(new_set, np.arange(idx.size), 0))
    cut = new_set | ((np.arange(idx.size) - run_start) % group == 0)
    groups = np.split(idx, np.flatnonzero(cut)[1:])
    return np.concatenate([groups[k] for k in rng.permutation(len(groups))])


def _shard(idx: np.ndarray, d: Dist, rng: np.random.Generator | None,
           set_index: np.ndarray | None = None, group: int = 1) -> np.ndarray:
    if rng is None:
        order = idx
    elif set_index is not None:
        order = grouped_order(idx, set_index, group, rng)
    else:
        order = idx[rng.permutation(idx.size)]
    if d.enabled:
        usable = (order.size // d.world) * d.world if order.size >= d.world else order.size
        order = order[:usable][d.rank :: d.world] if usable else order[d.rank :: d.world]
    return order


@torch.no_grad()
def evaluate_loss(model: nn.Module, data: TensorWindows, idx: np.ndarray, batch: int,
                  d: Dist) -> float:
    model.eval()
    total = torch.zeros(2, dtype=torch.float64)
    shard = _shard(idx, d, None)
    for k in range(0, shard.size, batch):
        b = torch.from_numpy(shard[k : k + batch]).to(data.start.device)
        sets, inverse, latest, futures, target = data.batch(b)
        out = model(sets, latest, futures, inverse)
        total[0] += float(((out - target) ** 2).mean(dim=(1, 2)).sum())
        total[1] += b.numel()
    if d.enabled:
        dist.all_reduce(total)
    return float(total[0] / max(1.0, float(total[1])))


@dataclass
class _Run:
    """One training run: what it trains with and how far it got (shared by its steps)."""

    cfg: ModelConfig
    tcfg: TrainConfig
    d: Dist
    threads: int
    data: TensorWindows
    norm: Normalization
    model: nn.Module
    net: nn.Module  # the model, or its DistributedDataParallel wrapper
    averaged: nn.Module  # what is validated and saved: the model or its EMA
    opt: torch.optim.Optimizer
    lr: float
    steps_per_epoch: int
    mass_aux: float
    mass_scale: tuple[float, float] | None  # (mean, std) kg: the auxiliary target
    data_summary: dict[str, Any]
    t0: float = 0.0
    bar: Any = None
    step: int = 0
    history: list[dict[str, float]] = field(default_factory=list)
    best: tuple[float, int] = (math.inf, -1)  # (validation loss, epoch)
    stale: int = 0
    schedule: tuple[int, int] = (0, 0)  # (warm-up epochs, total epochs)
    cf: CfTensors | None = None  # counterfactual candidates (their loss joins each step)
    cf_rng: np.random.Generator | None = None  # which states join a step


def train(
    kind: str,
    ws: WindowSet,
    out_dir: Path,
    tcfg: TrainConfig,
    model_cfg: ModelConfig | None = None,
    *,
    progress: bool = True,
    d: Dist | None = None,
    counterfactual: Any = None,
) -> dict[str, Any]:
    """Train a ``kind`` model on ``ws`` into ``out_dir``; the training summary. With
    ``counterfactual`` (a ``models.counterfactual.CfSet`` of these windows) every step
    adds its fuel-difference loss (``TrainConfig.counterfactual_*``).

    Steps: threads and seeds, the windows to use, the auxiliary mass task, data and
    model, then the epochs (train, validate, re-fit the schedule, checkpoint, stop?) and
    the final files.
    """
    d = d or Dist()
    threads = tcfg.threads or max(1, (os.cpu_count() or 1) // d.world)
    torch.set_num_threads(threads)
    torch.manual_seed(tcfg.seed + d.rank)
    rng = np.random.default_rng(tcfg.seed)  # same permutation on every rank
    device = torch.device(f"cuda:{d.local_rank}" if torch.cuda.is_available() else "cpu")
    cfg = model_cfg or config_for(kind)
    train_idx, val_idx = _window_indices(ws, tcfg)
    cfg, mass_aux, mass_scale = _mass_task(cfg, ws, train_idx)
    run = _build_run(ws, cfg, tcfg, d, threads, device, train_idx, mass_aux, mass_scale)
    if counterfactual is not None:
        counterfactual.check_windows(ws)
        run.cf = CfTensors(counterfactual, ws, run.norm, device)
        if run.cf.train.size == 0:
            raise InputFormatError("the counterfactual set has no training states")
        run.cf_rng = np.random.default_rng(tcfg.seed + 1_000 + d.rank)
        run.data_summary["counterfactual"] = {
            key: v for key, v in counterfactual.meta.items() if key != "skipped_trips"} | {
            "train_states": int(run.cf.train.size), "val_states": int(run.cf.val.size),
            "weight": tcfg.counterfactual_weight, "batch": tcfg.counterfactual_batch}
    run.t0 = time.monotonic()
    if d.main:
        out_dir.mkdir(parents=True, exist_ok=True)
        log.info("%s: %d params, %d train / %d val windows, world %d, %d threads",
                 cfg.kind, sum(p.numel() for p in run.model.parameters()), train_idx.size,
                 val_idx.size, d.world, threads)
    if progress and d.main:
        from tqdm import tqdm

        run.bar = tqdm(total=tcfg.epochs * run.steps_per_epoch, desc=f"train {cfg.kind}",
                       unit="batch", file=sys.stderr, dynamic_ncols=True)
    stop_reason = _run_epochs(run, ws, train_idx, val_idx, rng, out_dir)
    if run.bar is not None:
        run.bar.close()
    summary = _train_summary(tcfg, run.history, run.best, time.monotonic() - run.t0, d,
                             threads, stop_reason, run.schedule)
    if d.main:
        _write_final(out_dir, cfg, summary, run.data_summary)
    return summary


def _window_indices(ws: WindowSet, tcfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """(training, validation) window indices; the training ones subsampled to
    ``max_train_windows``. InputFormatError when either split is empty."""
    train_idx, val_idx = ws.indices("train"), ws.indices("val")
    if train_idx.size == 0 or val_idx.size == 0:
        raise InputFormatError(
            f"need training and validation windows, got {train_idx.size} and {val_idx.size}"
        )
    if tcfg.max_train_windows and train_idx.size > tcfg.max_train_windows:
        train_idx = np.sort(
            np.random.default_rng(tcfg.seed).choice(train_idx, tcfg.max_train_windows, False)
        )
    return train_idx, val_idx


def _mass_task(cfg: ModelConfig, ws: WindowSet, train_idx: np.ndarray
               ) -> tuple[ModelConfig, float, tuple[float, float] | None]:
    """(config, mass_aux weight, (mean, std) kg of the target): the auxiliary gross-mass
    task, turned off (with a warning, and recorded as mass_aux 0) when the trips carry
    no masses."""
    mass_aux = float(getattr(cfg, "mass_aux", 0.0))  # NVFormer only (baselines: 0)
    if mass_aux <= 0:
        return cfg, mass_aux, None
    try:
        return cfg, mass_aux, mass_stats(ws, train_idx)
    except InputFormatError as e:
        log.warning("%s: training without the auxiliary mass loss (the checkpoint "
                    "records mass_aux 0)", e)
        return replace(cfg, mass_aux=0.0), 0.0, None


def _build_run(ws: WindowSet, cfg: ModelConfig, tcfg: TrainConfig, d: Dist, threads: int,
               device: torch.device, train_idx: np.ndarray, mass_aux: float,
               mass_scale: tuple[float, float] | None) -> _Run:
    """Normalisation (training split), tensors, model (DDP-wrapped under torchrun),
    optimizer, weight average and the data summary the checkpoints carry."""
    norm = Normalization(*fit_normalization_arrays(ws.train_points()))
    data = TensorWindows(ws, norm, device)
    torch.manual_seed(tcfg.seed)  # identical initial weights on every rank
    model = build_model(cfg).to(device)
    net: nn.Module = model
    if d.enabled:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[d.local_rank] if device.type == "cuda" else None
        )
    lr = tcfg.lr if tcfg.lr is not None else tcfg.lr_by_kind[cfg.kind]
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=tcfg.weight_decay)
    averaged = _averaged(model, tcfg.ema)
    per_rank = _shard(train_idx, d, None).size
    steps_per_epoch = max(1, math.ceil(per_rank / tcfg.batch_size))
    data_summary = ws.summary()
    if tcfg.max_train_windows:
        data_summary["train_windows_used"] = int(train_idx.size)
    if mass_scale is not None:  # how the mass head's output maps back to kg (evaluate)
        data_summary["mass_scale_kg"] = list(mass_scale)
    return _Run(cfg, tcfg, d, threads, data, norm, model, net, averaged, opt, lr,
                steps_per_epoch, mass_aux, mass_scale, data_summary,
                schedule=(tcfg.warmup_epochs, tcfg.epochs))


def _run_epochs(run: _Run, ws: WindowSet, train_idx: np.ndarray, val_idx: np.ndarray,
                rng: np.random.Generator, out_dir: Path) -> str:
    """The epochs until the last, early stopping or the time limit; why they stopped."""
    tcfg, d = run.tcfg, run.d
    for epoch in range(tcfg.epochs):
        run.net.train()
        shard = _shard(train_idx, d, rng, ws.set_index, tcfg.group)
        train_loss = _train_epoch(run, shard, epoch)
        val_loss = evaluate_loss(run.averaged, run.data, val_idx, 4 * tcfg.batch_size, d)
        row = {"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss}
        score = val_loss  # what early stopping and model.pt go by: the training objective
        if run.cf is not None and run.cf.val.size:
            val_cf = evaluate_cf_loss(run.averaged, run.data, run.cf, run.cf.val, 32, d)
            row["val_cf_loss"] = val_cf
            score = val_loss + tcfg.counterfactual_weight * val_cf
            row["val_objective"] = score
        elapsed = time.monotonic() - run.t0
        if tcfg.time_limit_s:  # re-fit as epochs slow down (shared machines): only shrinks
            run.schedule = _fit_schedule(tcfg, elapsed, d, epoch + 1, run.schedule)
        run.history.append(row | {"lr": run.opt.param_groups[0]["lr"],
                                  "time_s": round(elapsed, 2)})
        improved = score < run.best[0] - tcfg.min_delta
        if improved:
            run.best, run.stale = (score, epoch + 1), 0
        else:
            run.stale += 1
        if d.main:
            _end_epoch(run, epoch, train_loss, val_loss, improved, elapsed, out_dir)
        if run.stale >= tcfg.patience:
            return f"early stop: no better validation loss for {tcfg.patience} epochs"
        if tcfg.time_limit_s and elapsed >= tcfg.time_limit_s:
            return f"time limit {tcfg.time_limit_s:.0f} s"
    return "epochs"


def _train_epoch(run: _Run, shard: np.ndarray, epoch: int) -> float:
    """One pass over this rank's ``shard`` in batches; the mean training loss (over all
    ranks under torchrun)."""
    tcfg, net, opt = run.tcfg, run.net, run.opt
    loss_sum, seen = 0.0, 0
    for k in range(run.steps_per_epoch):
        b_np = shard[k * tcfg.batch_size : (k + 1) * tcfg.batch_size]
        if b_np.size == 0:
            break
        for group in opt.param_groups:
            group["lr"] = lr_at(run.step, run.steps_per_epoch, tcfg, run.lr, run.schedule)
        b = torch.from_numpy(b_np).to(run.data.start.device)
        loss, loss_total = _batch_loss(run, b)
        opt.zero_grad(set_to_none=True)
        loss_total.backward()
        if tcfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(net.parameters(), tcfg.grad_clip)
        opt.step()
        if run.averaged is not run.model:
            run.averaged.update_parameters(run.model)
        run.step += 1
        loss_sum += float(loss.detach()) * b_np.size
        seen += b_np.size
        if run.bar is not None:
            run.bar.update(1)
            run.bar.set_postfix(epoch=epoch + 1, loss=f"{loss_sum / seen:.5f}")
    if not run.d.enabled:
        return loss_sum / max(1, seen)
    t = torch.tensor([loss_sum, float(seen)], dtype=torch.float64)
    dist.all_reduce(t)
    return float(t[0] / max(1.0, float(t[1])))


def _batch_loss(run: _Run, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(prediction MSE, the loss to minimise: plus mass_aux times the mass MSE over the
    windows whose trip mass is known) of the windows ``b``."""
    sets, inverse, latest, futures, target = run.data.batch(b)
    n = b.numel()
    states = None
    if run.cf is not None and run.cf_rng is not None:  # the candidates join the same pass
        pick = run.cf_rng.choice(run.cf.train, min(run.tcfg.counterfactual_batch,
                                                   run.cf.train.size), replace=False)
        states = torch.from_numpy(pick).to(b.device)
        c_sets, c_inv, c_latest, c_fut = run.cf.rows(run.data, states)
        inverse = torch.cat([inverse, c_inv + sets.shape[0]])
        sets = torch.cat([sets, c_sets])
        latest = torch.cat([latest, c_latest])
        futures = torch.cat([futures, c_fut])
    if run.mass_scale is None:
        out = run.net(sets, latest, futures, inverse)
        mass = None
    else:
        out, mass = run.net(sets, latest, futures, inverse, with_mass=True)
    loss = nn.functional.mse_loss(out[:n], target)
    total = loss
    if mass is not None and run.mass_scale is not None:
        m_true, known = run.data.mass_target(b, *run.mass_scale)
        aux = ((mass[:n] - m_true) ** 2 * known).sum() / known.sum().clamp(min=1)
        total = total + run.mass_aux * aux
    if states is not None and run.cf is not None:
        total = total + run.tcfg.counterfactual_weight * run.cf.loss(out[n:], states)
    return loss, total


def _end_epoch(run: _Run, epoch: int, train_loss: float, val_loss: float, improved: bool,
               elapsed: float, out_dir: Path) -> None:
    """Rank 0 after an epoch: progress, log line, ``last.pt`` and, when the validation
    loss improved, ``model.pt``."""
    if run.bar is not None:
        run.bar.set_postfix(epoch=epoch + 1, loss=f"{train_loss:.5f}", val=f"{val_loss:.5f}")
    cf = run.history[-1].get("val_cf_loss") if run.history else None
    log.info("epoch %d train %.6f val %.6f%s%s", epoch + 1, train_loss, val_loss,
             "" if cf is None else f" val_cf {cf:.3e}", " *" if improved else "")
    summary = _train_summary(run.tcfg, run.history, run.best, elapsed, run.d, run.threads,
                             "running", run.schedule)
    ckpt = Checkpoint(run.cfg, _weights(run.averaged), run.norm, run.data_summary, summary)
    save_checkpoint(ckpt, out_dir / "last.pt")
    if improved:
        save_checkpoint(ckpt, out_dir / "model.pt")


def _write_final(out_dir: Path, cfg: ModelConfig, summary: dict[str, Any],
                 data_summary: dict[str, Any]) -> None:
    """The best checkpoint with the final summary, and ``train_summary.json``."""
    from models.checkpoint import load_checkpoint

    best_ckpt = load_checkpoint(out_dir / "model.pt")
    best_ckpt.train_summary = summary
    save_checkpoint(best_ckpt, out_dir / "model.pt")
    (out_dir / "train_summary.json").write_text(
        json.dumps({"model": asdict(cfg), "training": summary, "data": data_summary},
                   indent=2) + "\n"
    )


def _averaged(model: nn.Module, decay: float) -> nn.Module:
    """``model`` itself (decay 0) or an exponential moving average of its weights.

    The average's decay ramps up as min(decay, (1 + t) / (10 + t)) over the steps t, so
    the first epochs are not dominated by the random initial weights.
    """
    if decay <= 0:
        return model
    if not decay < 1:
        raise ConfigError(f"ema decay must be in [0, 1), got {decay}")
    from torch.optim.swa_utils import AveragedModel

    def ema(avg: torch.Tensor, new: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        beta = min(decay, (1.0 + float(n)) / (10.0 + float(n)))
        return avg * beta + new * (1.0 - beta)

    return AveragedModel(model, avg_fn=ema, use_buffers=True)


def _weights(averaged: nn.Module) -> dict[str, torch.Tensor]:
    """The model's state dict (of an AveragedModel: its inner module's, the same keys)."""
    from torch.optim.swa_utils import AveragedModel

    inner = averaged.module if isinstance(averaged, AveragedModel) else averaged
    return inner.state_dict()


def _fit_schedule(tcfg: TrainConfig, elapsed: float, d: Dist, done: int = 1,
                  current: tuple[int, int] | None = None) -> tuple[int, int]:
    """(warm-up, total) epochs that fit the time limit, from the mean epoch time so far.

    The cosine decay then ends when the time runs out instead of being cut off at a high
    learning rate. The first fit sets the warm-up (its configured length, at most a fifth
    of a shortened schedule); later fits only shorten the total. All ranks agree (the
    smallest estimate wins).
    """
    per_epoch = max(elapsed / max(done, 1), 1e-6)
    fit = max(2, done + int(max(0.0, tcfg.time_limit_s - elapsed) / per_epoch))
    if d.enabled:
        t = torch.tensor([fit], dtype=torch.int64)
        dist.all_reduce(t, op=dist.ReduceOp.MIN)
        fit = int(t[0])
    if current is not None and done > 1:
        warm, total = current[0], min(current[1], max(fit, warm_total_floor(current)))
    else:
        total = min(tcfg.epochs, fit)
        warm = tcfg.warmup_epochs if total >= tcfg.epochs else min(
            tcfg.warmup_epochs, max(1, total // 5))
    if current is None or (warm, total) != current:
        log.info("schedule: %d warm-up epochs of %d (time limit %.0f s)", warm, total,
                 tcfg.time_limit_s)
    return warm, total


def warm_total_floor(schedule: tuple[int, int]) -> int:
    """A re-fitted schedule never ends inside its warm-up."""
    return schedule[0] + 1


def _train_summary(tcfg: TrainConfig, history: list[dict[str, float]], best: tuple[float, int],
                   elapsed: float, d: Dist, threads: int, stop: str,
                   schedule: tuple[int, int]) -> dict[str, Any]:
    return {
        "train_config": asdict(tcfg),
        "schedule": {"warmup_epochs": schedule[0], "epochs": schedule[1]},
        "epochs_run": len(history),
        "best_epoch": best[1],
        "best_val_loss": best[0],
        # what best_val_loss is: the point loss, or with counterfactuals the objective
        # (point loss + weight x counterfactual loss)
        "selected_by": "val_objective" if any("val_objective" in h for h in history)
        else "val_loss",
        "final_train_loss": history[-1]["train_loss"] if history else None,
        "final_val_loss": history[-1]["val_loss"] if history else None,
        "time_s": round(elapsed, 2),
        "world_size": d.world,
        "threads_per_process": threads,
        "torch": str(torch.__version__),
        "stopped": stop,
        "history": history,
    }


# -- CLI ------------------------------------------------------------------------------------
def parse_overrides(items: list[str], kind: str) -> dict[str, Any]:
    base = config_for(kind)
    types = {f.name: type(getattr(base, f.name)) for f in fields(base)}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in types:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE with FIELD in {sorted(types)}")
        if types[key] is bool:
            if value.lower() not in ("1", "0", "true", "false", "yes", "no"):
                raise ConfigError(f"--set {item!r}: expected a boolean")
            out[key] = value.lower() in ("1", "true", "yes")
        else:
            out[key] = types[key](value)
    return out


def run(args: argparse.Namespace) -> int:
    d = init_distributed()
    try:
        holdout = None if args.holdout_truck == "none" else args.holdout_truck
        split_seed = args.seed if args.split_seed is None else args.split_seed
        dcfg = DatasetConfig(stride=args.stride, holdout_truck=holdout, seed=split_seed)
        if d.main:
            ws = load_windows(args.data, dcfg)
        if d.enabled:
            dist.barrier()  # rank 0 built the cache; the others read it
        if not d.main:
            ws = load_windows(args.data, dcfg)
        tcfg = TrainConfig(
            epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
            warmup_epochs=args.warmup_epochs, patience=args.patience, seed=args.seed,
            threads=args.threads, max_train_windows=args.max_train_windows,
            time_limit_s=args.time_limit, ema=args.ema,
            counterfactual_weight=args.counterfactual_weight,
            counterfactual_batch=args.counterfactual_batch,
        )
        cfg = config_for(args.model, **parse_overrides(args.set, args.model))
        cf = None
        if args.counterfactual is not None:
            from models.counterfactual import CfSet

            cf = CfSet.load(args.counterfactual)
        summary = train(args.model, ws, args.out, tcfg, cfg,
                        progress=not args.no_progress, d=d, counterfactual=cf)
        if d.main:
            print(json.dumps({k: v for k, v in summary.items() if k != "history"}))
        if d.enabled:
            # Every rank leaves together: a rank that tears its gloo group down while rank 0
            # still writes the checkpoint can abort ("terminate called without an active
            # exception", seen once in CI).
            dist.barrier()
    finally:
        if d.enabled and dist.is_initialized():
            dist.destroy_process_group()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m models.train`` (what ``torchrun`` launches) = ``npc train``."""
    p = argparse.ArgumentParser(prog="models.train", description=__doc__)
    add_arguments(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return run(args)
    except NpcError as exc:
        print(f"models.train: error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    raise SystemExit(main())
