"""``npc bench [NAME] [--json]``: the project's benchmarks, each owned by its module.

Benchmarks are plugins (entry point group ``npc.benchmarks`` in ``pyproject.toml``; the
recording and replay benchmarks live with ``replay``, which the gateway never imports).
Every benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> dict`` of
figures (plain numbers and strings). ``npc bench NAME --json`` prints the figures as a
JSON object on its last line; ``npc bench`` with no name runs every benchmark present.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from collections.abc import Callable
from functools import cache
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from gateway.errors import ConfigError

BENCHMARK_PLUGINS = "npc.benchmarks"
FIRST = "machine"  # the reference the timings depend on: always run and listed first


@cache
def benchmarks() -> dict[str, str]:
    """name -> module owning it, as installed (``machine`` first, then by name)."""
    found = {ep.name: ep.value for ep in
             sorted(entry_points(group=BENCHMARK_PLUGINS), key=lambda ep: ep.name)}
    ordered = {FIRST: found.pop(FIRST)} if FIRST in found else {}
    return ordered | found

README_START = "<!-- npc bench: start -->"
README_END = "<!-- npc bench: end -->"


def _load(name: str) -> Any | None:
    import importlib

    module_name = benchmarks().get(name)
    if module_name is None:
        return None
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            return None
        raise


def machine_name() -> str:
    from gateway.bench.machine import cpu_model

    return f"{cpu_model()}, {platform.machine()}, Python {platform.python_version()}"


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("bench", help="run benchmarks and print their figures")
    bench_sub = parser.add_subparsers(dest="bench_name", metavar="NAME")
    parser.add_argument("--json", action="store_true", help="last line: JSON figures")
    parser.add_argument("--readme", metavar="PATH", default=None,
                        help="write the table of all figures into PATH (README.md) between "
                             f"the markers {README_START!r} and {README_END!r}")
    parser.set_defaults(func=_run_all)
    for name in benchmarks():
        module = _load(name)
        if module is None:
            continue
        p = bench_sub.add_parser(name, help=(module.__doc__ or name).strip().splitlines()[0])
        p.add_argument("--json", action="store_true", help="last line: JSON figures")
        module.add_arguments(p)
        p.set_defaults(func=_make_runner(name))


def _make_runner(name: str) -> Callable[[argparse.Namespace], int]:
    def runner(args: argparse.Namespace) -> int:
        module = _load(name)
        if module is None:
            raise ConfigError(f"benchmark {name!r} is not available in this installation")
        figures = module.run(args)
        _print(name, figures, as_json=args.json)
        return 0

    return runner


def _print(name: str, figures: dict[str, Any], *, as_json: bool) -> None:
    for key, value in figures.items():
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"{name:>8}  {key:<28} {text}", file=sys.stderr if as_json else sys.stdout)
    if as_json:
        print(json.dumps(figures))


def _run_all(args: argparse.Namespace) -> int:
    results: dict[str, dict[str, Any]] = {}
    for name in benchmarks():
        module = _load(name)
        if module is None:
            continue
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        figures = module.run(parser.parse_args([]))
        results[name] = figures
        _print(name, figures, as_json=args.json)
    if args.readme:
        write_readme_table(args.readme, results)
    if args.json:
        print(json.dumps({"machine": machine_name(), "benchmarks": results}))
    return 0


def markdown_table(results: dict[str, dict[str, Any]]) -> str:
    """One markdown table of every benchmark's figures, with the machine named."""
    lines = [f"Machine: {machine_name()}, {os.cpu_count()} CPUs; `npc bench --readme README.md`.",
             "", "| benchmark | figure | value |", "|---|---|---|"]
    for name, figures in results.items():
        for key, value in figures.items():
            text = f"{value:.4g}" if isinstance(value, float) else str(value)
            lines.append(f"| {name} | {key} | {text} |")
    return "\n".join(lines)


def write_readme_table(path: str, results: dict[str, dict[str, Any]]) -> None:
    """Replace the text between the README markers with the table (markers must exist)."""
    readme = Path(path)
    text = readme.read_text(encoding="utf-8")
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        raise ConfigError(f"{path}: expected the markers {README_START!r} and {README_END!r}")
    body = text[: start + len(README_START)] + "\n" + markdown_table(results) + "\n"
    readme.write_text(body + text[end:], encoding="utf-8")
