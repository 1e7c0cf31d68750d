"""Arguments of ``npc train`` (no torch import: registered by ``models.cli``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from models.config import MODEL_KINDS, TrainConfig
from models.dataset import DatasetConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", choices=MODEL_KINDS, required=True)
    p.add_argument("--data", type=Path, required=True,
                   help="fleet directory (manifest.json), directory of recorded logs, or a "
                        "window cache .npz")
    p.add_argument("--out", type=Path, required=True, help="output directory (model.pt ...)")
    t = TrainConfig()
    p.add_argument("--epochs", type=int, default=t.epochs)
    p.add_argument("--batch-size", type=int, default=t.batch_size)
    p.add_argument("--lr", type=float, default=None, help="peak learning rate")
    p.add_argument("--warmup-epochs", type=int, default=t.warmup_epochs)
    p.add_argument("--patience", type=int, default=t.patience)
    p.add_argument("--seed", type=int, default=t.seed)
    p.add_argument("--split-seed", type=int, default=None,
                   help="trip shuffle of the train/val/test split (default: --seed); fix it "
                        "to train seeds on one split, as models.ship --seeds does")
    p.add_argument("--threads", type=int, default=t.threads, help="0 = cores / processes")
    p.add_argument("--max-train-windows", type=int, default=0)
    p.add_argument("--time-limit", type=float, default=0.0, help="seconds, 0 = none")
    p.add_argument("--ema", type=float, default=t.ema,
                   help="weight moving-average decay per step (0 = off, e.g. 0.998)")
    p.add_argument("--stride", type=int, default=DatasetConfig().stride,
                   help="points between window starts")
    p.add_argument("--holdout-truck", default="auto",
                   help="truck held out as generalisation test ('auto', a name, or 'none')")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="model config override, e.g. --set d_model=48 (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--counterfactual", type=Path, default=None, metavar="FILE",
                   help="counterfactual candidates of the same windows (python -m "
                        "models.counterfactual): adds their fuel-difference loss")
    p.add_argument("--counterfactual-weight", type=float, default=t.counterfactual_weight)
    p.add_argument("--counterfactual-batch", type=int, default=t.counterfactual_batch,
                   help="states per step")
