"""The ONNX predictor: the one place that runs onnxruntime (never torch).

A model directory (written by ``npc export``) holds, for NVFormer:

- ``context.onnx``: Sample Former, ``samples (1, p, l_h, 6) -> ctx (1, c, d)``, run once
  per sample-primitive refresh; its output is cached, keyed by the samples' content.
- ``step.onnx``: Inference Former + decoder, ``ctx (1, c, d), latest (1, l_h, 6),
  futures (n, l_f, 3) -> out (n, l_f, 3)``, run every 50 m over all candidates at once,
  the latest-data encoding computed once and shared.
- ``full.onnx``: the unsplit model, every input with batch n (``naive`` mode: what the
  split saves is measured against it, e.g. by ``npc bench plan``).

Baselines (LSTM, Transformer) have ``step.onnx`` only: ``latest, futures -> out``.
Every file carries JSON metadata (``metadata_props``): feature order, normalisation,
ds, l_h, l_f, p, model id/version/kind, training-data summary. Everything the files
say is validated at load: a missing, corrupt or inconsistent file is a ``ModelError``.

``OnnxPredictor.predict`` implements ``gateway.plan.predictor.Predictor`` in physical units;
it normalises to [0, 1] with the file's statistics and denormalises the output.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import ModelError
from gateway.features import DS, FEATURES, I_A, I_F, I_S, I_T, I_THETA, I_V, L_F, L_H, M, P

log = logging.getLogger(__name__)

FORMAT = "npc-onnx/1"
REQUIRED_METADATA: tuple[str, ...] = (
    "npc_format",
    "graph",
    "model_kind",
    "model_id",
    "model_version",
    "features",
    "norm_min",
    "norm_max",
    "ds",
    "l_h",
    "l_f",
    "p",
    "d_model",
    "ctx_tokens",
    "config",
    "data_summary",
)
KNOWN_IDX = np.array([I_V, I_A, I_THETA])
PRED_IDX = np.array([I_T, I_S, I_F])
GRAPH_FILES = {"context": "context.onnx", "step": "step.onnx", "full": "full.onnx"}


def default_model_dir(kind: str = "nvformer") -> Path:
    """The shipped model: ``models/artifacts/<kind>`` next to this package (data only)."""
    return Path(__file__).resolve().parents[2] / "models" / "artifacts" / kind


@dataclass(frozen=True)
class Normalization:
    """Per-feature min/max (FEATURES order) from the training split: x' = (x - lo) / span."""

    lo: np.ndarray  # (6,) float64
    hi: np.ndarray  # (6,) float64

    def __post_init__(self) -> None:
        lo = np.asarray(self.lo, dtype=np.float64).reshape(-1)
        hi = np.asarray(self.hi, dtype=np.float64).reshape(-1)
        if lo.shape != (M,) or hi.shape != (M,):
            raise ModelError(f"normalisation needs {M} minima and maxima, got {lo.size}/{hi.size}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
            raise ModelError(f"normalisation statistics are not finite/ordered: {lo} {hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @property
    def span(self) -> np.ndarray:
        span = self.hi - self.lo
        return np.where(span > 0, span, 1.0)  # a constant feature maps to 0

    def normalize(self, x: np.ndarray, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        return ((x - self.lo[idx]) / self.span[idx]).astype(np.float32)

    def denormalize(self, y: np.ndarray, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        return y.astype(np.float64) * self.span[idx] + self.lo[idx]

    def to_dict(self) -> dict[str, list[float]]:
        return {"norm_min": self.lo.tolist(), "norm_max": self.hi.tolist()}


@dataclass(frozen=True)
class ModelInfo:
    """What a model directory's metadata says (validated)."""

    kind: str
    model_id: str
    version: str
    d_model: int
    ctx_tokens: int  # Sample Former output length (l_h / patch); 0 for baselines
    p: int
    l_h: int
    l_f: int
    norm: Normalization
    config: dict[str, Any]
    data_summary: dict[str, Any]
    split: bool  # True: context + step graphs (NVFormer); False: one step graph


def session_options(threads: int = 2, *, spinning: bool = True) -> Any:
    """onnxruntime options for the truck's 2 cores: all graph optimisations, sequential."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.intra_op_num_threads = max(1, threads)
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    if not spinning:  # a shared machine: do not burn the other tenants' cores
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return so


def _load_session(path: Path, threads: int, spinning: bool) -> Any:
    import onnxruntime as ort

    if not path.is_file():
        raise ModelError(f"model file missing: {path}")
    try:
        return ort.InferenceSession(
            os.fspath(path), sess_options=session_options(threads, spinning=spinning),
            providers=["CPUExecutionProvider"],
        )
    except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
        why = f"{type(exc).__name__}: {exc}"
        raise ModelError(f"{path}: not a loadable ONNX model ({why})") from exc


def _metadata(path: Path, session: Any) -> dict[str, Any]:
    raw = session.get_modelmeta().custom_metadata_map
    missing = [k for k in REQUIRED_METADATA if k not in raw]
    if missing:
        raise ModelError(f"{path}: metadata missing {missing} (not written by `npc export`?)")
    try:
        meta = {k: json.loads(raw[k]) for k in REQUIRED_METADATA}
    except json.JSONDecodeError as exc:
        raise ModelError(f"{path}: metadata is not JSON: {exc}") from exc
    if meta["npc_format"] != FORMAT:
        raise ModelError(f"{path}: format {meta['npc_format']!r}, expected {FORMAT!r}")
    return meta


def _check_io(
    path: Path, session: Any, inputs: dict[str, tuple], outputs: dict[str, tuple]
) -> None:
    """Names, ranks and static dims must match; None marks the dynamic candidate axis."""
    for kind, expected, actual in (
        ("input", inputs, session.get_inputs()),
        ("output", outputs, session.get_outputs()),
    ):
        got = {a.name: a for a in actual}
        if set(got) != set(expected):
            raise ModelError(f"{path}: {kind} names {sorted(got)}, expected {sorted(expected)}")
        for name, shape in expected.items():
            arg = got[name]
            if arg.type != "tensor(float)":
                raise ModelError(f"{path}: {kind} {name!r} is {arg.type}, expected tensor(float)")
            dims = list(arg.shape)
            ok = len(dims) == len(shape) and all(
                (want is None and not isinstance(have, int)) or have == want
                for have, want in zip(dims, shape, strict=False)
            )
            if not ok:
                raise ModelError(
                    f"{path}: {kind} {name!r} has shape {dims}, expected {list(shape)}"
                )


def _info(path: Path, meta: dict[str, Any], split: bool) -> ModelInfo:
    if tuple(meta["features"]) != FEATURES:
        raise ModelError(f"{path}: feature order {meta['features']}, gateway uses {list(FEATURES)}")
    for key, want in (("ds", DS), ("l_h", L_H), ("l_f", L_F), ("p", P)):
        if meta[key] != want:
            raise ModelError(f"{path}: {key} = {meta[key]}, the gateway's pipeline uses {want}")
    return ModelInfo(
        kind=str(meta["model_kind"]),
        model_id=str(meta["model_id"]),
        version=str(meta["model_version"]),
        d_model=int(meta["d_model"]),
        ctx_tokens=int(meta["ctx_tokens"]),
        p=int(meta["p"]),
        l_h=int(meta["l_h"]),
        l_f=int(meta["l_f"]),
        norm=Normalization(np.array(meta["norm_min"]), np.array(meta["norm_max"])),
        config=dict(meta["config"]),
        data_summary=dict(meta["data_summary"]),
        split=split,
    )


class OnnxPredictor:
    """``gateway.plan.predictor.Predictor`` on onnxruntime, physical units in and out.

    ``naive=True`` runs the unsplit ``full.onnx`` with every input tiled to the n
    candidates (the cost the split avoids); otherwise the cached context + shared step.
    """

    def __init__(
        self,
        model_dir: str | os.PathLike[str],
        *,
        threads: int = 2,
        naive: bool = False,
        spinning: bool = True,
    ) -> None:
        self.model_dir = Path(model_dir)
        if not self.model_dir.is_dir():
            raise ModelError(f"model directory missing: {self.model_dir}")
        self.naive = naive
        step_path = self.model_dir / GRAPH_FILES["step"]
        self._step = _load_session(step_path, threads, spinning)
        meta = _metadata(step_path, self._step)
        if meta["graph"] != "step":
            raise ModelError(f"{step_path}: graph is {meta['graph']!r}, expected 'step'")
        split = meta["model_kind"] == "nvformer"
        self.info = _info(step_path, meta, split)
        d, c, l_h, l_f, p = self.info.d_model, self.info.ctx_tokens, L_H, L_F, P
        self._context: Any = None
        self._full: Any = None
        if split:
            _check_io(
                step_path, self._step,
                {"ctx": (1, c, d), "latest": (1, l_h, M), "futures": (None, l_f, 3)},
                {"out": (None, l_f, 3)},
            )
            ctx_path = self.model_dir / GRAPH_FILES["context"]
            self._context = _load_session(ctx_path, threads, spinning)
            self._check_companion(ctx_path, self._context, "context")
            _check_io(ctx_path, self._context, {"samples": (1, p, l_h, M)}, {"ctx": (1, c, d)})
        else:
            _check_io(
                step_path, self._step,
                {"latest": (1, l_h, M), "futures": (None, l_f, 3)}, {"out": (None, l_f, 3)},
            )
        if naive:
            if not split:
                raise ModelError(f"{self.model_dir}: naive mode needs NVFormer's full.onnx")
            full_path = self.model_dir / GRAPH_FILES["full"]
            self._full = _load_session(full_path, threads, spinning)
            self._check_companion(full_path, self._full, "full")
            _check_io(
                full_path, self._full,
                {"samples": (None, p, l_h, M), "latest": (None, l_h, M), "futures": (None, l_f, 3)},
                {"out": (None, l_f, 3)},
            )
        self._ctx_key: bytes | None = None
        self._ctx_value: np.ndarray | None = None
        # the statistics tiled along the horizon: (n, l_f, 3) arrays are then scaled as
        # (n, l_f * 3) rows with a contiguous inner loop (the same float64 arithmetic as
        # Normalization.normalize/denormalize, a quarter of the time at n = 400)
        norm = self.info.norm
        self._in_lo = np.tile(norm.lo[KNOWN_IDX], L_F)  # (l_f * 3,)
        self._in_span = np.tile(norm.span[KNOWN_IDX], L_F)
        self._out_lo = np.tile(norm.lo[PRED_IDX], L_F)
        self._out_span = np.tile(norm.span[PRED_IDX], L_F)
        self.context_runs = 0  # Sample Former runs (refreshes), for tests and logs
        self.context_hits = 0  # predictions served from the cached context

    def _check_companion(self, path: Path, session: Any, graph: str) -> None:
        meta = _metadata(path, session)
        if meta["graph"] != graph:
            raise ModelError(f"{path}: graph is {meta['graph']!r}, expected {graph!r}")
        if meta["model_id"] != self.info.model_id:
            raise ModelError(
                f"{path}: model id {meta['model_id']} differs from step.onnx's "
                f"{self.info.model_id} (files from different exports)"
            )

    # -- inputs -------------------------------------------------------------------------
    @staticmethod
    def _check_shapes(samples: np.ndarray, latest: np.ndarray, futures: np.ndarray) -> None:
        if samples.shape != (P, L_H, M):
            raise ModelError(f"predict: samples must be ({P}, {L_H}, {M}), got {samples.shape}")
        if latest.shape != (L_H, M):
            raise ModelError(f"predict: latest must be ({L_H}, {M}), got {latest.shape}")
        if futures.ndim != 3 or futures.shape[1:] != (L_F, 3) or futures.shape[0] < 1:
            raise ModelError(f"predict: futures must be (n, {L_F}, 3), got {futures.shape}")

    def context(self, samples_norm: np.ndarray) -> np.ndarray:
        """Sample Former output for normalised samples (p, l_h, 6), cached by content."""
        key = hashlib.blake2b(samples_norm.tobytes(), digest_size=16).digest()
        if key == self._ctx_key and self._ctx_value is not None:
            self.context_hits += 1
            return self._ctx_value
        ctx = self._context.run(["ctx"], {"samples": samples_norm[None]})[0]
        self._ctx_key, self._ctx_value = key, ctx
        self.context_runs += 1
        return ctx

    def predict_normalized(
        self, samples: np.ndarray, latest: np.ndarray, futures: np.ndarray
    ) -> np.ndarray:
        """Normalised float32 in ((p,l_h,6), (l_h,6), (n,l_f,3)), normalised (n,l_f,3) out."""
        n = futures.shape[0]
        if self.naive:
            feeds = {
                "samples": np.ascontiguousarray(np.broadcast_to(samples, (n, *samples.shape))),
                "latest": np.ascontiguousarray(np.broadcast_to(latest, (n, *latest.shape))),
                "futures": futures,
            }
            return self._full.run(["out"], feeds)[0]
        feeds = {"latest": latest[None], "futures": futures}
        if self.info.split:
            feeds["ctx"] = self.context(samples)
        return self._step.run(["out"], feeds)[0]

    def predict(self, samples: np.ndarray, latest: np.ndarray, futures: np.ndarray) -> np.ndarray:
        """(p, l_h, 6), (l_h, 6), (n, l_f, 3) physical -> (n, l_f, 3) T [%], S [rpm], f [L]."""
        samples = np.asarray(samples)
        latest = np.asarray(latest)
        futures = np.asarray(futures)
        self._check_shapes(samples, latest, futures)
        norm = self.info.norm
        n = futures.shape[0]
        fut = np.subtract(futures.reshape(n, -1), self._in_lo)  # float64 (n, l_f * 3)
        np.divide(fut, self._in_span, out=fut)
        out = self.predict_normalized(
            norm.normalize(samples), norm.normalize(latest),
            fut.astype(np.float32).reshape(futures.shape),
        )
        phys = out.reshape(n, -1).astype(np.float64)  # (n, l_f * 3)
        phys *= self._out_span
        phys += self._out_lo
        return phys.reshape(out.shape)


def load_predictor(
    model_dir: str | os.PathLike[str] | None = None,
    *,
    threads: int = 2,
    naive: bool = False,
    spinning: bool = True,
) -> OnnxPredictor:
    """Load and validate a model directory (default: the shipped NVFormer)."""
    return OnnxPredictor(
        default_model_dir() if model_dir is None else model_dir,
        threads=threads, naive=naive, spinning=spinning,
    )
