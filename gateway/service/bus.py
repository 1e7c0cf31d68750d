"""The one place that opens a CAN bus.

Bus options follow python-can's CLI conventions (``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``, ``--bus-kwargs key=value``, python-can config files) by reusing
``can.cli``, with one difference: ``--bus-kwargs`` takes only ``key=value`` tokens, so
positional arguments may follow it (``npc record --bus-kwargs port=43113 out.mcap``);
python-can's own action would swallow ``out.mcap`` and fail on it. That needs the
command line split before argparse sees it: :class:`ArgumentParser` does it
(:func:`split_bus_kwargs`), and ``npc`` parses with it. A vehicle uses
``-i socketcan -c can0``; without hardware use ``-i virtual`` (one process) or
``-i udp_multicast`` (across processes).
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Sequence
from typing import Any

import can
import can.cli
from can.util import cast_from_string

from gateway.errors import BusError

_KWARG = re.compile(r"^(?P<name>[_a-zA-Z][_a-zA-Z0-9]*)=(?P<value>\S*)$")


def _is_bus_kwargs_flag(token: str) -> bool:
    return token.startswith("--") and token.endswith("bus-kwargs") and "=" not in token


def split_bus_kwargs(argv: Sequence[str]) -> list[str]:
    """``--bus-kwargs a=1 b=2 out.mcap`` -> ``--bus-kwargs=a=1 --bus-kwargs=b=2 out.mcap``:
    each ``key=value`` token after a ``--[PREFIX-]bus-kwargs`` flag becomes its own
    option, so argparse hands the first other token to the positional arguments. A flag
    with no ``key=value`` after it is left alone (argparse then says what is missing)."""
    out: list[str] = []
    flag: str | None = None  # the bus-kwargs flag whose values are being read
    for i, token in enumerate(argv):
        if token == "--":
            return out + list(argv[i:])
        if flag is not None and _KWARG.match(token):
            out.append(f"{flag}={token}")
            continue
        flag = None
        if _is_bus_kwargs_flag(token) and i + 1 < len(argv) and _KWARG.match(argv[i + 1]):
            flag = token  # not kept: each of its values carries it
            continue
        out.append(token)
    return out


class ArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser that splits ``--bus-kwargs`` tokens first (:func:`split_bus_kwargs`);
    its subparsers are of the same class."""

    def parse_known_args(self, args: Sequence[str] | None = None,
                         namespace: argparse.Namespace | None = None
                         ) -> tuple[argparse.Namespace, list[str]]:
        import sys

        argv = sys.argv[1:] if args is None else args
        return super().parse_known_args(split_bus_kwargs(list(argv)), namespace)


class _BusKwargs(argparse.Action):
    """``--bus-kwargs key=value ...``, repeatable: each occurrence adds to the dict."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        kwargs = dict(getattr(namespace, self.dest, None) or {})
        for arg in values if isinstance(values, list) else [values]:
            match = _KWARG.match(str(arg))
            if match is None:
                raise argparse.ArgumentError(
                    self, f"Unable to parse bus keyword argument {arg!r}: expected "
                    "key=value (e.g. --bus-kwargs port=43113 receive_own_messages=True)")
            kwargs[match["name"]] = cast_from_string(match["value"])
        setattr(namespace, self.dest, kwargs)


def add_bus_arguments(parser: argparse.ArgumentParser, *, prefix: str | None = None) -> None:
    """Add python-can's standard bus options to ``parser`` (``--bus-kwargs`` repeatable
    and merged: see the module docstring)."""
    can.cli.add_bus_arguments(parser, prefix=prefix, group_title="bus options")
    dest = f"{prefix}_bus_kwargs" if prefix else "bus_kwargs"
    for action in parser._actions:  # python-can's action replaces, ours merges
        if action.dest == dest:
            action.__class__ = _BusKwargs


def open_bus_from_args(args: argparse.Namespace, *, prefix: str | None = None) -> can.BusABC:
    """Open the bus described by parsed ``add_bus_arguments`` options."""
    try:
        return can.cli.create_bus_from_namespace(args, prefix=prefix)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open CAN bus: {exc}") from exc


def open_bus(interface: str, channel: str | int | None = None, **kwargs: object) -> can.BusABC:
    """Open a bus by explicit parameters (tests, simulation rigs, configuration files)."""
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open CAN bus {interface}:{channel}: {exc}") from exc
