"""How well trained models tell one state's candidates apart: ``python -m models.cf_score
--data data/fleet --cf data/counterfactual.npz MODEL.pt [MODEL.pt ...]``.

For the states of a counterfactual set (``models.counterfactual``), the mean squared
error of a model's fuel differences between the candidates of a state (the training
term of ``--counterfactual``) and that error as a share of the true differences'
variance: ``unexplained`` 0 means every difference right, 1 no better than predicting
no difference. It is the per-state ranking question the planner asks, without a drive.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import torch

from gateway.errors import InputFormatError
from models.baselines import build_model
from models.checkpoint import load_checkpoint
from models.counterfactual import CfSet
from models.dataset import SPLITS, DatasetConfig, load_windows
from models.train import CfTensors, Dist, TensorWindows, evaluate_cf_loss


def score(checkpoint: Path | str, ws: Any, cf: CfSet, split: str = "val",
          max_states: int = 0) -> dict[str, float | int | str]:
    """How well a trained model (``model.pt``) tells the candidates of one state apart:
    the mean squared error of its fuel differences (the training term) and that error as
    a share of the true differences' variance (``unexplained``: 0 = every difference
    right, 1 = no better than predicting no difference), over ``split``'s states."""
    cf.check_windows(ws)
    ck = load_checkpoint(Path(checkpoint))
    model = build_model(ck.config)
    model.load_state_dict(ck.state_dict)
    cpu = torch.device("cpu")
    t = CfTensors(cf, ws, ck.norm, cpu)
    if split not in SPLITS:
        raise InputFormatError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    states = t.states(split)
    if max_states:
        states = states[:max_states]
    if states.size == 0:
        raise InputFormatError(f"the counterfactual set has no {split} states (build one "
                               f"with models.counterfactual --splits {split})")
    var = t.true_variance(torch.from_numpy(states))
    err = evaluate_cf_loss(model, TensorWindows(ws, ck.norm, cpu), t, states, 32, Dist())
    return {"model": str(checkpoint), "split": split, "states": int(states.size),
            "cf_mse": err, "true_variance": var, "unexplained": err / var}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="models.cf_score", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", type=Path, nargs="+", metavar="MODEL_PT")
    p.add_argument("--data", type=Path, default=Path("data/fleet"), help="fleet directory")
    p.add_argument("--cf", type=Path, default=Path("data/counterfactual.npz"))
    p.add_argument("--stride", type=int, default=10, help="window stride, as for training")
    p.add_argument("--holdout-truck", default="auto")
    p.add_argument("--split", default="val", choices=SPLITS,
                   help="states scored (a set built with models.counterfactual --splits "
                        "test holdout scores those)")
    p.add_argument("--max-states", type=int, default=0, help="0 = all")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    holdout = None if args.holdout_truck == "none" else args.holdout_truck
    ws = load_windows(args.data, DatasetConfig(stride=args.stride, holdout_truck=holdout))
    cf = CfSet.load(args.cf)
    rows = [score(c, ws, cf, args.split, args.max_states) for c in args.checkpoints]
    for r in rows:
        print(f"{r['model']}: unexplained {r['unexplained']:.3f} of the candidates' fuel "
              f"differences ({r['states']} {r['split']} states)")
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
