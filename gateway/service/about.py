"""What this gateway is and what it started with: ``npc --version`` and the ``npc run``
start-up screen (bus, address claim, model, route, active or passive).

Pure formatting over what the caller hands in (configuration, core, predictor); the DBC
hash and the shipped model's id are read from files, never from onnxruntime, so
``npc --version`` stays fast and works without the model's runtime.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def dbc_digest(path: Path) -> str:
    """The first 12 hex digits of the DBC file's SHA-256 (what the decoder was built from)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def shipped_model_id(model_dir: Path) -> str:
    """``model_version (id model_id)`` of a model directory's summary.json, or why not."""
    try:
        s = json.loads((model_dir / "summary.json").read_text())
        return f"{s['model_version']} (id {s['model_id']})"
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"none ({model_dir}: {type(exc).__name__})"


def version_text() -> str:
    """Three lines: the package version, the DBC's hash, the shipped model's id."""
    from gateway import __version__
    from gateway.j1939.pgn_table import DEFAULT_DBC
    from gateway.plan.predict import default_model_dir

    try:
        dbc = f"{DEFAULT_DBC.name} sha256 {dbc_digest(DEFAULT_DBC)}"
    except OSError as exc:
        dbc = f"{DEFAULT_DBC}: {exc.strerror or exc}"
    return (f"npc {__version__}\n"
            f"dbc {dbc}\n"
            f"model {shipped_model_id(default_model_dir())}")


class VersionAction(argparse.Action):
    """``--version``: print :func:`version_text` (computed only when asked) and exit."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0,
                         help=help or "show the version, the DBC's hash and the model's id")

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        import sys

        sys.stdout.write(version_text() + "\n")  # stdout, as argparse's own version action
        parser.exit()


# --- npc run's start-up screen ----------------------------------------------------------------


def _model_line(config: Any, core: Any) -> str:
    planner = config.planner
    if planner.planner in ("pcc", "pcc_rule"):
        return f"none (planner {planner.planner}: no learned model)"
    if planner.predictor == "test-double":
        return "TEST DOUBLE (physics stand-in, not NPC)"
    info = getattr(getattr(core, "predictor", None), "info", None)
    if info is None:
        return "not loaded"
    where = planner.model_dir or "shipped"
    return f"{info.version} (id {info.model_id}, {where})"


def _route_line(config: Any, core: Any) -> str:
    route = getattr(core, "route", None)
    if route is None:
        return "not loaded" + (f" ({config.planner.route})" if config.planner.route else "")
    s = route.s
    return (f"{config.planner.route}: {(s[-1] - s[0]) / 1000:.1f} km, {len(s)} points, "
            f"start offset {config.planner.route_offset_m:.0f} m")


def start_lines(config: Any, core: Any, reasons: Sequence[str],
                recording: str | None = None, live_view: str | None = None) -> list[str]:
    """The start-up screen before the bus runs, its last line ``npc run: ACTIVE ...`` or
    ``npc run: PASSIVE ...: reasons`` (the address claim's result follows: claim_line)."""
    from gateway import __version__

    bus = config.bus
    rate = f", {bus.bitrate} bit/s" if bus.bitrate else ""
    kwargs = f", {bus.kwargs}" if getattr(bus, "kwargs", None) else ""
    where = f"{bus.interface}:{bus.channel}"
    if reasons:
        mode = f"npc run: PASSIVE on {where}: {'; '.join(reasons)}"
    else:
        double = (" with the TEST DOUBLE predictor"
                  if config.planner.predictor == "test-double" else "")
        mode = (f"npc run: ACTIVE{double} on {where} (SA "
                f"0x{config.identity.source_address:02X}, planner {config.planner.planner}, "
                f"target {config.planner.target_speed_mps:.2f} m/s)")
    lines = [f"npc run {__version__}",
             f"  bus        {where}{rate}{kwargs}",
             f"  address    claiming 0x{config.identity.source_address:02X} (result below)",
             f"  model      {_model_line(config, core)}",
             f"  route      {_route_line(config, core)}"]
    if recording:
        lines.append(f"  recording  {recording}")
    if live_view:
        lines.append(f"  foxglove   {live_view}")
    lines.append(mode)
    return lines


def claim_line(core: Any) -> str:
    """The address claim's result, once it has one (J1939-81: 250 ms after the claim)."""
    claimer = core.claimer
    state = claimer.state.value
    if claimer.address is not None and state == "claimed":
        return f"npc run: address 0x{claimer.address:02X} claimed"
    if state == "cannot_claim":
        return "npc run: address CANNOT BE CLAIMED (no TSC1 will be sent)"
    return f"npc run: address claim {state}"
