"""Table I split by trip condition (``npc evaluate --by-condition``): where a model is weak.

The windows of the trips no model trained on (test split and held-out truck together)
are grouped by their trip's condition, as the fleet manifest records it
(``replay.truck.fleet``: ``gross_mass_kg``, ``world.ambient_c``, ``world.wind_mean_mps``,
``style``), into the bands of :data:`BANDS`; each band gets the MAE of torque, engine
speed and fuel per model. The bands are read from the manifest, not from the window set,
so a data set whose windows carry no conditions (recorded logs) is refused with a clear
error instead of giving one band of everything.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import InputFormatError


@dataclass(frozen=True, slots=True)
class Band:
    """A numeric condition cut into labelled ranges at ``edges`` (lower edge inclusive)."""

    key: str  # the condition's name in :func:`trip_conditions`
    edges: tuple[float, ...]
    labels: tuple[str, ...]  # len(edges) + 1

    def label(self, value: float) -> str:
        return self.labels[int(np.searchsorted(np.asarray(self.edges), value, side="right"))]


# the paper's loads span 17.7-51.85 t; ambient -20..+35 degC; mean wind ~3 m/s (Weibull)
BANDS: dict[str, Band] = {
    "load": Band("gross_mass_kg", (25_000.0, 35_000.0), ("< 25 t", "25-35 t", ">= 35 t")),
    "temperature": Band("ambient_c", (5.0, 20.0), ("< 5 C", "5-20 C", ">= 20 C")),
    "wind": Band("wind_mean_mps", (2.5, 4.0), ("< 2.5 m/s", "2.5-4 m/s", ">= 4 m/s")),
}
DRIVER = "driver"  # the categorical band: the trip's controller (fleet.STYLES)
MAE = ("torque_mae", "speed_mae", "fuel_mae")


def trip_conditions(data: Path) -> dict[str, dict[str, Any]]:
    """Trip name -> {gross_mass_kg, ambient_c, wind_mean_mps, style} from the fleet
    manifest: ``data/manifest.json``, or beside ``data`` when it is a window cache file
    (``load_windows`` keeps those in the fleet directory)."""
    data = Path(data)
    path = (data if data.is_dir() else data.parent) / "manifest.json"
    if not path.is_file():
        raise InputFormatError(f"{data}: --by-condition needs a fleet manifest (manifest.json "
                               "from `npc fleet`); recorded logs carry no trip conditions")
    out: dict[str, dict[str, Any]] = {}
    for entry in json.loads(path.read_text()).get("trips", []):
        world = entry.get("world") or {}
        out[str(entry["name"])] = {
            "gross_mass_kg": entry.get("gross_mass_kg"),
            "ambient_c": world.get("ambient_c"),
            "wind_mean_mps": world.get("wind_mean_mps"),
            "style": entry.get("style", "random"),
        }
    return out


def trip_labels(trips: list[dict[str, Any]], conditions: dict[str, dict[str, Any]]
                ) -> dict[str, list[str | None]]:
    """Band name -> the label of each trip of a window set (None: condition unknown)."""
    out: dict[str, list[str | None]] = {b: [] for b in (*BANDS, DRIVER)}
    for trip in trips:
        cond = conditions.get(str(trip.get("name")), {})
        for name, band in BANDS.items():
            value = cond.get(band.key)
            out[name].append(None if value is None else band.label(float(value)))
        out[DRIVER].append(cond.get("style"))
    return out


def split_by_condition(pred: dict[str, np.ndarray], truth: np.ndarray,
                       trip_of_window: np.ndarray, labels: dict[str, list[str | None]]
                       ) -> dict[str, dict[str, dict[str, Any]]]:
    """{band: {label: {"windows", "trips", kind: {torque_mae, speed_mae, fuel_mae}}}}.

    ``pred[kind]`` and ``truth`` are (W, l_f, 3) in physical units for the same windows;
    ``trip_of_window`` (W,) indexes the trips ``labels`` describe."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for band, per_trip in labels.items():
        names = np.array([lab if lab is not None else "" for lab in per_trip], dtype=object)
        win_labels = names[trip_of_window] if trip_of_window.size else names[:0]
        rows: dict[str, dict[str, Any]] = {}
        for lab in _ordered(band, set(win_labels) - {""}):
            mask = win_labels == lab
            row: dict[str, Any] = {"windows": int(mask.sum()),
                                   "trips": int(np.unique(trip_of_window[mask]).size)}
            for kind, p in pred.items():
                err = np.abs(p[mask] - truth[mask]).reshape(-1, 3).mean(axis=0)
                row[kind] = dict(zip(MAE, (float(e) for e in err), strict=True))
            rows[lab] = row
        out[band] = rows
    return out


def _ordered(band: str, labels: set[str]) -> list[str]:
    order = BANDS[band].labels if band in BANDS else tuple(sorted(labels))
    return [lab for lab in order if lab in labels]


def mean_over_runs(runs: list[dict[str, dict[str, dict[str, Any]]]]
                   ) -> dict[str, dict[str, dict[str, Any]]]:
    """Per band, label and kind the mean MAE over the runs (same data, other seeds)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for band, rows in runs[0].items():
        out[band] = {}
        for lab, row in rows.items():
            merged: dict[str, Any] = {"windows": row["windows"], "trips": row["trips"]}
            for kind, fig in row.items():
                if isinstance(fig, dict):
                    merged[kind] = {f: float(np.mean([r[band][lab][kind][f] for r in runs]))
                                    for f in fig}
            out[band][lab] = merged
    return out


def format_by_condition(table: dict[str, dict[str, dict[str, Any]]], title: str = "") -> str:
    """One block per band: a row per (label, model), and where NVFormer is best."""
    where = "test split and held-out truck" + (f", {title}" if title else "")
    lines = [f"Table I by trip condition ({where})"]
    head = (f"{'band':<10} {'condition':<11} {'trips':>5} {'windows':>7}  {'model':<12} "
            f"{'T MAE [%]':>10} {'S MAE [rpm]':>12} {'f MAE x1e-3':>12}")
    for band, rows in table.items():
        lines += ["", head]
        best = 0
        for lab, row in rows.items():
            kinds = [k for k in ("lstm", "transformer", "nvformer") if k in row]
            for kind in kinds:
                f = row[kind]
                lines.append(f"{band:<10} {lab:<11} {row['trips']:>5} {row['windows']:>7}  "
                             f"{kind:<12} {f['torque_mae']:>10.3f} {f['speed_mae']:>12.2f} "
                             f"{f['fuel_mae'] * 1e3:>12.3f}")
            if "nvformer" in row and len(kinds) > 1:
                best += sum(all(row["nvformer"][m] < row[k][m] for k in kinds if k != "nvformer")
                            for m in MAE)
        n = 3 * len(rows)
        lines.append(f"{band}: nvformer better than both baselines on {best} of {n} figures")
    return "\n".join(lines)
