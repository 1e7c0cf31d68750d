"""python -m models.ship --seeds: one task per (seed, model) on the executor; a task run
in a worker process gives the same weights, bit for bit, as the same task in process."""

from __future__ import annotations

import json

import torch

from models.checkpoint import load_checkpoint
from models.config import TrainConfig
from models.seeds import run_one, seed_runs
from models.ship import main as ship_main
from tests.model_fixtures import tiny_config, window_file, windows  # noqa: F401


def test_seed_runs_on_two_processes_equal_the_same_task_in_process(window_file, tmp_path  # noqa: F811
                                                                    ) -> None:
    out, work = tmp_path / "out", tmp_path / "work"
    rc = ship_main(["--data", str(window_file), "--out", str(out), "--work", str(work),
                    "--seeds", "0", "1", "--epochs", "1", "--jobs", "2", "--threads", "1",
                    "--executor", "local", "--set", "d_model=16", "--set", "n_heads=2",
                    "--no-progress"])
    assert rc == 0
    for s in (0, 1):
        for kind in ("nvformer", "transformer", "lstm"):
            assert (out / f"seed-{s}" / kind / "step.onnx").is_file(), (s, kind)
        assert json.loads((out / f"seed-{s}" / "table1.json").read_text())["test"]
    seeds = json.loads((out / "seeds.json").read_text())
    assert seeds["seeds"] == [0, 1] and set(seeds["mean"]["test"]) >= {"nvformer", "lstm"}
    # the same (seed 1, lstm) task in this process: the worker's weights, bit for bit
    (run,) = seed_runs([1], ["lstm"], window_file, 10, tmp_path / "w1", tmp_path / "o1",
                       TrainConfig(epochs=1, threads=1), {"lstm": tiny_config("lstm")},
                       {"lstm": 7200.0 * 0.2})
    run_one(run)
    here = load_checkpoint(tmp_path / "w1" / "seed-1" / "lstm" / "model.pt").state_dict
    there = load_checkpoint(work / "seed-1" / "lstm" / "model.pt").state_dict
    other = load_checkpoint(work / "seed-0" / "lstm" / "model.pt").state_dict
    assert here.keys() == there.keys()
    assert all(torch.equal(here[k], there[k]) for k in here)
    assert not all(torch.equal(here[k], other[k]) for k in here)  # the seed matters
