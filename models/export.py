"""``npc export``: a trained checkpoint -> ONNX graphs split as the truck runs them.

NVFormer: ``context.onnx`` (Sample Former, once per sample refresh), ``step.onnx``
(Inference Former + decoder, every 50 m, dynamic candidate axis n, latest encoded once)
and ``full.onnx`` (unsplit, every input batch n: the naive reference for benchmarks).
Baselines: ``step.onnx`` only. Every file carries the metadata ``gateway.plan.predict``
validates (see ``gateway.plan.predict.REQUIRED_METADATA``). Graphs are exported in eval mode
(dropout off) with the TorchScript-based exporter (``dynamo=False``) at opset 17.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import nn

from gateway.errors import ModelError
from gateway.features import DS, FEATURES
from gateway.plan.predict import FORMAT, GRAPH_FILES
from models.checkpoint import Checkpoint, load_checkpoint
from models.config import context_tokens

log = logging.getLogger(__name__)
OPSET = 17
MS_DOMAIN = "com.microsoft"  # onnxruntime's contrib operators (MultiHeadAttention)


def place_attention_bias(proto: Any) -> int:
    """Move each masked MultiHeadAttention's bias from input 3 to ``attention_bias`` (5).

    ``models.layers._FusedAttention`` can only write inputs in order; onnxruntime reads
    input 3 as the projection bias and 4 as a key padding mask, both absent here.
    Returns the number of nodes changed.
    """
    changed = 0
    for node in proto.graph.node:
        if node.domain == MS_DOMAIN and node.op_type == "MultiHeadAttention" \
                and len(node.input) == 4:
            q, k, v, bias = node.input
            del node.input[:]
            node.input.extend([q, k, v, "", "", bias])
            changed += 1
    return changed


class _Context(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, samples: torch.Tensor) -> torch.Tensor:
        return self.model.context(samples)


class _Step(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, *args: torch.Tensor) -> torch.Tensor:
        return self.model.step(*args)


def metadata(ckpt: Checkpoint, graph: str) -> dict[str, str]:
    """The JSON metadata_props of one exported graph."""
    cfg = ckpt.config
    values: dict[str, Any] = {
        "npc_format": FORMAT,
        "graph": graph,
        "model_kind": cfg.kind,
        "model_id": ckpt.model_id,
        "model_version": ckpt.version,
        "features": list(FEATURES),
        "norm_min": ckpt.norm.lo.tolist(),
        "norm_max": ckpt.norm.hi.tolist(),
        "ds": DS,
        "l_h": cfg.l_h,
        "l_f": cfg.l_f,
        "p": getattr(cfg, "p", 10),
        "d_model": cfg.d_model,
        "ctx_tokens": context_tokens(cfg) if cfg.kind == "nvformer" else 0,
        "config": asdict(cfg),
        "data_summary": ckpt.data_summary,
        "train_summary": ckpt.train_summary,
    }
    return {k: json.dumps(v) for k, v in values.items()}


def _export(
    module: nn.Module,
    args: tuple[torch.Tensor, ...],
    names: list[str],
    dynamic: dict[str, dict[int, str]],
    path: Path,
    meta: dict[str, str],
) -> None:
    import onnx

    module.eval()
    with warnings.catch_warnings():
        # the TorchScript exporter's deprecation notice and its trace warnings about
        # LSTM size checks (the candidate axis is dynamic: tested for parity at n != 3)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=names,
            output_names=["ctx" if path.name == GRAPH_FILES["context"] else "out"],
            dynamic_axes=dynamic,
            opset_version=OPSET,
            do_constant_folding=True,
            dynamo=False,
            custom_opsets={MS_DOMAIN: 1},
        )
    proto = onnx.load(str(path))
    place_attention_bias(proto)
    del proto.metadata_props[:]
    for key, value in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    proto.producer_name = "npc export"
    onnx.checker.check_model(proto)
    onnx.save(proto, str(path))


def export_checkpoint(ckpt: Checkpoint, out_dir: Path) -> list[Path]:
    """Write the graphs of one checkpoint into ``out_dir``; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    model = ckpt.build().eval()
    cfg = ckpt.config
    l_h, l_f, m, m_f = cfg.l_h, cfg.l_f, cfg.m, cfg.m_f
    n = 3  # example candidate count; the axis is dynamic
    latest = torch.rand(1, l_h, m)
    futures = torch.rand(n, l_f, m_f)
    written: list[Path] = []
    with torch.no_grad():
        if cfg.kind == "nvformer":
            samples = torch.rand(1, cfg.p, l_h, m)
            path = out_dir / GRAPH_FILES["context"]
            _export(_Context(model), (samples,), ["samples"], {}, path, metadata(ckpt, "context"))
            written.append(path)
            ctx = model.context(samples)
            path = out_dir / GRAPH_FILES["step"]
            _export(
                _Step(model), (ctx, latest, futures), ["ctx", "latest", "futures"],
                {"futures": {0: "n"}, "out": {0: "n"}}, path, metadata(ckpt, "step"),
            )
            written.append(path)
            path = out_dir / GRAPH_FILES["full"]
            _export(
                model,
                (samples.expand(n, -1, -1, -1), latest.expand(n, -1, -1), futures),
                ["samples", "latest", "futures"],
                {"samples": {0: "n"}, "latest": {0: "n"}, "futures": {0: "n"}, "out": {0: "n"}},
                path, metadata(ckpt, "full"),
            )
            written.append(path)
        else:
            path = out_dir / GRAPH_FILES["step"]
            _export(
                _Step(model), (latest, futures), ["latest", "futures"],
                {"futures": {0: "n"}, "out": {0: "n"}}, path, metadata(ckpt, "step"),
            )
            written.append(path)
    return written


def export_path(checkpoint: Path, out_dir: Path) -> list[Path]:
    ckpt = load_checkpoint(checkpoint)
    files = export_checkpoint(ckpt, out_dir)
    summary = out_dir / "summary.json"
    summary.write_text(json.dumps(ckpt.summary_dict(), indent=2) + "\n")
    files.append(summary)
    if checkpoint.resolve() != (out_dir / "model.pt").resolve():
        shutil.copyfile(checkpoint, out_dir / "model.pt")
        files.append(out_dir / "model.pt")
    return files


def run(args: argparse.Namespace) -> int:
    """``npc export CHECKPOINT --out DIR``."""
    if not args.checkpoint.is_file():
        raise ModelError(f"checkpoint not found: {args.checkpoint}")
    for path in export_path(args.checkpoint, args.out):
        print(path)
    return 0
