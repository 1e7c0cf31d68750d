"""Table II re-read from earlier evaluations' runs: ``npc eval --from-runs DIR [DIR ...]``.

Each ``DIR`` is an ``npc eval`` output (its ``runs.csv``: one row per drive). A method's
runs come whole from the last ``DIR`` that has any of them, so one method re-run (a new
model: ``npc eval --methods npc_nvformer --models-dir ...``) joins the other methods' runs
without driving them again, and the table is read by the same rule (each road at the
speed every method reached, the same fit) as if all had run together. Runs of different
worlds, ECU mass errors, roads or target speeds do not compare: that is an error, not a
table.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gateway.errors import ConfigError, InputFormatError


def read_runs(dirs: Sequence[Path]) -> tuple[list[dict[str, Any]], dict[str, Path]]:
    """The runs of every method (from the last directory that has the method) and where
    each method's runs came from."""
    by_method: dict[str, list[dict[str, Any]]] = {}
    source: dict[str, Path] = {}
    for d in dirs:
        path = Path(d) / "runs.csv"
        if not path.is_file():
            raise InputFormatError(f"{path}: no runs.csv (not an `npc eval` output folder?)")
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows or not {"method", "road", "v_target", "status"} <= set(rows[0]):
            raise InputFormatError(f"{path}: expected the runs of `npc eval` (method, road, "
                                   f"v_target, status, ...), got columns "
                                   f"{sorted(rows[0]) if rows else 'none'}")
        fresh: dict[str, list[dict[str, Any]]] = {}
        for r in rows:
            fresh.setdefault(r["method"], []).append(r)
        by_method.update(fresh)
        source.update({m: Path(d) for m in fresh})
    return [r for rs in by_method.values() for r in rs], source


def _one(rows: Sequence[dict[str, Any]], key: str, what: str) -> str:
    values = {str(r.get(key, "")) for r in rows}
    if len(values) != 1:
        raise ConfigError(f"--from-runs: the runs are of different {what} "
                          f"({', '.join(sorted(values))}): they do not make one table")
    return values.pop()


def reread(dirs: Sequence[Path], out_dir: Path | None, degree: int = 0,
           title: str = "Table II") -> Any:
    """The ``EvalResult`` of the runs in ``dirs`` (see the module docstring); written to
    ``out_dir`` (table.md, summary.json, runs.csv of the merged runs) when given."""
    from replay.eval import table2 as ev

    rows, source = read_runs(dirs)
    world = float(_one(rows, "world_k", "worlds (world_k)"))
    mass_error = _one(rows, "world_mass_error_pct", "ECU mass errors (--mass-error-pct)")
    methods = [m for m in ev.METHODS if m in source]
    unknown = sorted(set(source) - set(ev.METHODS))
    if unknown:
        raise InputFormatError(f"--from-runs: unknown method(s) {', '.join(unknown)}")
    grid = {m: sorted({(r["road"], float(r["v_target"])) for r in rows if r["method"] == m})
            for m in methods}
    first = grid[methods[0]]
    for m in methods[1:]:
        if grid[m] != first:
            raise ConfigError(f"--from-runs: {m} ({source[m]}) drove other roads or target "
                              f"speeds than {methods[0]} ({source[methods[0]]})")
    roads = tuple(dict.fromkeys(r for r, _ in first))
    targets = tuple(sorted({v for _, v in first}))
    cfg = ev.EvalConfig(methods=tuple(methods), roads=roads, targets=targets, world_k=world,
                        mass_error_pct=float(mass_error) if mass_error else 8.5,
                        degree=degree, plots=False, write_series=False, progress=False)
    table_methods = list(methods)
    if "oracle" in methods:
        table_methods.insert(table_methods.index("oracle") + 1, "oracle_dp")
    summary = ev.aggregate(rows + ev.oracle_dp_rows(rows), table_methods, cfg.v_read,
                           cfg.degree)
    res = ev.EvalResult(title, rows, summary, ev.markdown_table(summary, title), 0.0, cfg)
    if out_dir is not None:
        ev.write_outputs(out_dir, res)
        (out_dir / "sources.txt").write_text(
            "".join(f"{m}: {source[m]}\n" for m in methods))
    return res
