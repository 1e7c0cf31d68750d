"""The one place that opens a CAN bus.

Bus options follow python-can's CLI conventions (``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``, ``--bus-kwargs key=value``, python-can config files) by reusing
``can.cli``. A vehicle uses ``-i socketcan -c can0``; without hardware use
``-i virtual`` (one process) or ``-i udp_multicast`` (across processes).
"""

from __future__ import annotations

import argparse

import can
import can.cli

from gateway.errors import BusError


def add_bus_arguments(parser: argparse.ArgumentParser, *, prefix: str | None = None) -> None:
    """Add python-can's standard bus options to ``parser``."""
    can.cli.add_bus_arguments(parser, prefix=prefix, group_title="bus options")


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
