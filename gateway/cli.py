"""The ``npc`` console script.

Subcommands are registered by the module that owns them: every module listed in
``COMMAND_MODULES`` exposes ``register(subparsers)`` and adds its own parsers, with
``set_defaults(func=handler)``. Handlers take the parsed namespace and return an exit
code. Heavy imports (torch, onnxruntime, matplotlib) stay inside handlers so that
``npc --help`` is fast and ``npc decode`` works without the training extras.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from gateway import __version__
from gateway.errors import NpcError

log = logging.getLogger("npc")

# Owners of subcommands, in help order. A module that is not present in this
# checkout (optional part) is skipped; any other import error is a real bug.
COMMAND_MODULES: tuple[str, ...] = (
    "gateway.decode_cli",
    "gateway.bench_cli",
    "replay.cli",
    "replay.sim_cli",
    "gateway.plan_cli",
    "models.cli",
    "gateway.runtime_cli",
    "replay.eval_cli",
    "replay.demo_cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="npc", description="Neural Predictive Control gateway for J1939 trucks"
    )
    parser.add_argument("--version", action="version", version=f"npc {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (repeatable)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.debug else (logging.INFO if args.verbose else logging.WARNING)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except NpcError as exc:
        if args.debug:
            raise
        print(f"npc {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except (OSError, ValueError) as exc:
        if args.debug:
            raise
        print(f"npc {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
