"""Checkpoints that carry everything needed to rebuild, evaluate and export a model.

A checkpoint holds the model config (as a dict with its kind), the weights, the
normalisation statistics of the training split, a summary of the data it was trained on
and of the training run. ``model_id`` is a digest of config + weights + normalisation,
so exported files can prove they come from the same model.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from gateway import __version__
from gateway.errors import ModelError
from gateway.plan.predict import Normalization
from models.baselines import build_model
from models.config import ModelConfig, config_from_dict


@dataclass
class Checkpoint:
    config: ModelConfig
    state_dict: dict[str, torch.Tensor]
    norm: Normalization
    data_summary: dict[str, Any] = field(default_factory=dict)
    train_summary: dict[str, Any] = field(default_factory=dict)

    @property
    def model_id(self) -> str:
        h = hashlib.blake2b(digest_size=12)
        h.update(json.dumps(asdict(self.config), sort_keys=True).encode())
        for name in sorted(self.state_dict):
            h.update(name.encode())
            h.update(self.state_dict[name].detach().cpu().contiguous().numpy().tobytes())
        h.update(self.norm.lo.tobytes() + self.norm.hi.tobytes())
        return h.hexdigest()

    @property
    def version(self) -> str:
        return f"{self.config.kind}-d{self.config.d_model}-{__version__}-{self.model_id[:8]}"

    def build(self) -> nn.Module:
        model = build_model(self.config)
        model.load_state_dict(self.state_dict)
        return model

    def summary_dict(self) -> dict[str, Any]:
        return {
            "model_kind": self.config.kind,
            "model_id": self.model_id,
            "model_version": self.version,
            "config": asdict(self.config),
            "normalization": self.norm.to_dict(),
            "data": self.data_summary,
            "training": self.train_summary,
        }


def save_checkpoint(ckpt: Checkpoint, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": "npc-checkpoint/1",
        "config": asdict(ckpt.config),
        "state_dict": {k: v.detach().cpu() for k, v in ckpt.state_dict.items()},
        "norm_min": ckpt.norm.lo.tolist(),
        "norm_max": ckpt.norm.hi.tolist(),
        "data_summary": ckpt.data_summary,
        "train_summary": ckpt.train_summary,
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def load_checkpoint(path: Path) -> Checkpoint:
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as exc:
        raise ModelError(f"checkpoint not found: {path}") from exc
    except Exception as exc:
        raise ModelError(f"{path}: not a readable checkpoint ({exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != "npc-checkpoint/1":
        raise ModelError(f"{path}: not an npc checkpoint")
    return Checkpoint(
        config=config_from_dict(payload["config"]),
        state_dict=payload["state_dict"],
        norm=Normalization(np.array(payload["norm_min"]), np.array(payload["norm_max"])),
        data_summary=payload.get("data_summary", {}),
        train_summary=payload.get("train_summary", {}),
    )
