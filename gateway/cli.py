"""The ``npc`` console script.

Subcommands are plugins, found the way python-can finds its interfaces and log formats:
every module named in the entry point group ``npc.commands`` (``pyproject.toml``) exposes
``register(subparsers)`` and adds its own parsers, with ``set_defaults(func=handler)``.
So the gateway package never imports ``replay`` or ``models``: their commands register
themselves. Handlers take the parsed namespace and return an exit code. Heavy imports
(torch, onnxruntime, matplotlib) stay inside handlers so that ``npc --help`` is fast and
``npc decode`` works without the training extras.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from importlib.metadata import EntryPoint, entry_points

from gateway.errors import NpcError
from gateway.service.about import VersionAction
from gateway.service.bus import ArgumentParser

log = logging.getLogger("npc")

COMMAND_PLUGINS = "npc.commands"


def command_plugins() -> list[EntryPoint]:
    """The installed command modules, by entry point name (the help lists them so)."""
    found = sorted(entry_points(group=COMMAND_PLUGINS), key=lambda ep: ep.name)
    if not found:
        raise NpcError(f"no npc commands are installed (entry point group {COMMAND_PLUGINS!r} "
                       "is empty): install the package, e.g. `pip install -e .`")
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(  # --bus-kwargs key=value only (gateway.service.bus)
        prog="npc", description="Neural Predictive Control gateway for J1939 trucks"
    )
    parser.add_argument("--version", action=VersionAction)
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (repeatable)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for plugin in command_plugins():
        try:
            module = plugin.load()
        except ModuleNotFoundError as exc:
            if exc.name == plugin.value:  # an optional part absent from this installation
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
