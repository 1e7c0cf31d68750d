"""``npc train``, ``npc evaluate``, ``npc export``: the model subcommands.

Torch is imported inside the handlers only, so ``npc --help`` and the gateway's own
commands work without the training extras.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train NVFormer or a baseline on trip data")
    _add_train_arguments(p)
    p.set_defaults(func=_train)

    p = sub.add_parser("evaluate", help="Table I: MAE/MSE of the three models (physical units)")
    p.add_argument("--models", type=Path, nargs="+", default=None, metavar="DIR",
                   help="directory with nvformer/, lstm/, transformer/ (default: shipped); "
                        "several (e.g. one per seed): each table, then mean and median")
    p.add_argument("--data", type=Path, required=True,
                   help="the training data (fleet dir, logs dir or window cache)")
    p.add_argument("--json", action="store_true",
                   help="last line: JSON (test split; the mean of several runs)")
    p.add_argument("--stride", type=int, default=None, help="window stride (default: as trained)")
    p.add_argument("--ablate-context", action="store_true",
                   help="also NVFormer with its context zeroed (what the Sample Former adds)")
    p.add_argument("--by-condition", action="store_true",
                   help="also the MAEs per load, temperature, wind and driver band (a "
                        "fleet's test split and held-out truck; needs its manifest.json)")
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("export", help="export a checkpoint to ONNX (context/step graphs)")
    p.add_argument("checkpoint", type=Path, help="model.pt written by `npc train`")
    p.add_argument("--out", type=Path, required=True, help="model directory to write")
    p.set_defaults(func=_export)


def _add_train_arguments(p: argparse.ArgumentParser) -> None:
    # mirrors models.train.add_arguments without importing torch at registration
    from models import train_args

    train_args.add_arguments(p)


def _train(args: argparse.Namespace) -> int:
    from models.train import run

    return run(args)


def _evaluate(args: argparse.Namespace) -> int:
    from models.evaluate import run

    return run(args)


def _export(args: argparse.Namespace) -> int:
    from models.export import run

    return run(args)
