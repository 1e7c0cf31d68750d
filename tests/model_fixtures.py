"""Shared fixtures of the model tests (import the fixtures into a test module to use them)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from gateway.plan.predict import Normalization
from models.baselines import build_model
from models.checkpoint import Checkpoint
from models.config import TrainConfig, config_for
from models.dataset import DatasetConfig, WindowSet, build_windows
from tests.synthetic_trips import synthetic_trips

TINY = {"d_model": 16, "n_heads": 2}


def tiny_config(kind: str, **kw):
    base = dict(TINY) if kind != "lstm" else {"d_model": 16}
    base.update(kw)
    return config_for(kind, **base)


@pytest.fixture(scope="session")
def windows() -> WindowSet:
    """Synthetic fleet: 3 trucks x 3 trips x 12 km through the real accumulator/sampler."""
    return build_windows(synthetic_trips(3, 3, 12.0, seed=1), DatasetConfig(stride=3))


@pytest.fixture(scope="session")
def window_file(windows: WindowSet, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("windows") / "windows.npz"
    windows.save(path)
    return path


def random_checkpoint(kind: str, windows: WindowSet, seed: int = 0, **kw) -> Checkpoint:
    """An untrained model with the data set's normalisation (parity needs no training)."""
    torch.manual_seed(seed)
    cfg = tiny_config(kind, dropout=0.0, **kw)
    pts = windows.train_points()
    norm = Normalization(pts.min(axis=0), pts.max(axis=0))
    return Checkpoint(cfg, build_model(cfg).state_dict(), norm, windows.summary(),
                      {"note": "untrained test model"})


def quick_train_config(**kw) -> TrainConfig:
    base = {"epochs": 4, "batch_size": 64, "warmup_epochs": 1, "patience": 10, "threads": 1,
            "seed": 0}
    base.update(kw)
    return TrainConfig(**base)


def physical_inputs(windows: WindowSet, split: str = "test", k: int = 0, n: int = 5):
    """One window's samples, latest and n candidate futures (the truth plus perturbed)."""
    idx = windows.indices(split)
    samples, latest, future = windows.gather(idx[k : k + 1])
    rng = np.random.default_rng(k)
    fut = np.repeat(future[:, :, :3], n, axis=0).astype(np.float64)
    fut[1:, :, 0] += rng.uniform(-1.0, 1.0, size=(n - 1, 1))
    return samples[0], latest[0], fut, future[0, :, 3:]
