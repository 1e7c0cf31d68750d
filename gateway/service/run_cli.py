"""``npc run``: the gateway service on a vehicle (or against the virtual truck).

``npc run [--config npc.toml] [--set KEY=VALUE ...] [bus options] [--planner npc|pcc]
[--model DIR] [--route FILE] [--record PATH] [--target-speed MPS] [--duration S]``

Start-up: configuration (TOML + ``--set`` overrides + flags; a bad value fails here,
naming the key), the bus (python-can options; unknown interfaces fail at once, a bus
that cannot open yet is retried with back-off), the recording (an unwritable path fails
at start), the model (loaded and validated with one prediction) and the route. An
unusable model or route does not stop the gateway: it runs *passive* (decodes and
records, never sends TSC1) and says why. Then the address claim and the runtime
(``gateway.service.runtime``). SIGINT/SIGTERM: control is handed back (override mode 00), the
recording is flushed and closed, exit 0.

The start-up pieces (bus, model, route, recorder, core) are built by
``gateway.service.startup``. Recording: the recorder comes from the installed recorder
plugin (``npc.recorders``; the gateway never imports ``replay``) and is handed to the
runtime (dependency injection). ``recording.path`` may be a file or a directory; in a
directory files are named by start time and rotated every ``recording.rotate_mb``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from gateway.errors import BusError, ConfigError, ModelError, NpcError
from gateway.service.about import claim_line, start_lines
from gateway.service.config import GatewayConfig, load_config
from gateway.service.startup import build_core, open_configured_bus, open_recorder

log = logging.getLogger("npc.run")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from gateway.service.bus import add_bus_arguments

    p = sub.add_parser("run", help="run the NPC gateway on a CAN bus",
                       description=__doc__.split("\n\n")[1] if __doc__ else None)
    p.add_argument("--config", type=Path, default=None, help="TOML configuration file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key (dotted, TOML value), repeatable")
    p.add_argument("--planner", choices=("npc", "pcc", "pcc_rule"), default=None,
                   help="planner (default: planner.planner of the configuration)")
    p.add_argument("--model", default=None, help="model directory (planner.model_dir)")
    p.add_argument("--route", default=None, help="route CSV s,z[,speed_limit] (planner.route)")
    p.add_argument("--route-offset", type=float, default=None,
                   help="route distance at start [m] (planner.route_offset_m)")
    p.add_argument("--target-speed", type=float, default=None,
                   help="target speed [m/s] (planner.target_speed_mps)")
    p.add_argument("--record", default=None, help="MCAP file or directory (recording.path)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (tests); default: until a signal")
    p.add_argument("--planner-in-thread", action="store_true",
                   help="plan in a thread of this process instead of a planner process "
                   "(debugging; planning then delays the 10 ms sender by the GIL)")
    p.add_argument("--status-interval", type=float, default=1.0, help="status log period [s]")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the recording's channels live to Foxglove on "
                        "ws://127.0.0.1:PORT (default 8765; needs the [live] extra)")
    add_bus_arguments(p)
    p.set_defaults(func=run_gateway)


# -- configuration -------------------------------------------------------------------------
def parse_override(text: str) -> tuple[str, Any]:
    import tomllib

    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, e.g. bus.channel=\"can0\"")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word is a string
    return key.strip(), value


def config_from_args(args: argparse.Namespace) -> GatewayConfig:
    overrides: dict[str, Any] = dict(parse_override(o) for o in args.overrides)
    flag_keys = {"planner": "planner.planner", "model": "planner.model_dir",
                 "route": "planner.route", "route_offset": "planner.route_offset_m",
                 "target_speed": "planner.target_speed_mps", "record": "recording.path"}
    for attr, key in flag_keys.items():
        value = getattr(args, attr, None)
        if value is not None:
            overrides[key] = value
    for attr, key in (("interface", "bus.interface"), ("channel", "bus.channel"),
                      ("bitrate", "bus.bitrate")):
        if hasattr(args, attr) and getattr(args, attr) is not None:
            overrides[key] = getattr(args, attr)
    if getattr(args, "bus_kwargs", None):
        overrides["bus.kwargs"] = dict(args.bus_kwargs)
    return load_config(args.config, overrides)


def run_gateway(args: argparse.Namespace) -> int:
    from gateway import __version__
    from gateway.service.runtime import GatewayRuntime

    config = config_from_args(args)
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        log.warning("signal %d: handing control back and stopping", signum)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        core, reasons = build_core(config)
        recorder = None
        if config.recording.path:
            meta: dict[str, object] = {
                "source": "npc run", "software_version": __version__,
                "bus": f"{config.bus.interface}:{config.bus.channel}",
                "bitrate": config.bus.bitrate or "", "vehicle_id": config.recording.vehicle_id,
                "planner": config.planner.planner, "route": config.planner.route,
                "passive": "; ".join(reasons)}
            recorder = open_recorder(config, meta)
        live_url = None
        if args.foxglove is not None:
            from gateway.service.core import SCHEMAS
            from gateway.service.live_view import LiveRecorder, LiveView

            try:
                view = LiveView(args.foxglove, channels=SCHEMAS)
            except BaseException:
                if recorder is not None:
                    recorder.close()
                raise
            recorder, live_url = LiveRecorder(recorder, view), view.url
        bus = _open_with_retry(config, stop)
        if bus is None:
            if recorder is not None:
                recorder.close()
            return 0
        if reasons:
            log.warning("PASSIVE (decode and record only, no TSC1 will be sent): %s",
                        "; ".join(reasons))
        recording = (str(getattr(recorder, "path", config.recording.path))
                     if config.recording.path else None)
        print("\n".join(start_lines(config, core, reasons, recording, live_url)), flush=True)
        proc = None
        if not reasons and config.runtime.planner_process and not args.planner_in_thread:
            from gateway.service.planner_process import PlannerProcess, planner_spec

            try:
                proc = PlannerProcess(planner_spec(config, core))
            except NpcError as exc:
                bus.shutdown()
                if recorder is not None:
                    recorder.close()
                raise ModelError(f"planner process: {exc}") from exc
            log.info("planner process %d runs %s", proc.proc.pid, proc.name)
        runtime = GatewayRuntime(core, bus, recorder=recorder, planner_process=proc,
                                 sender_rt_priority=config.runtime.sender_rt_priority or None,
                                 helper_rt_priority=config.runtime.helper_rt_priority or None,
                                 bus_factory=lambda: open_configured_bus(config),
                                 status_interval_s=args.status_interval,
                                 bus_name=str(config.bus.channel),
                                 status_callback=_ClaimReport(core))
        rc = runtime.run(stop, duration_s=args.duration)
        s = runtime.sender.stats
        print(f"npc run: stopped; {s.sent} TSC1 frames sent, {runtime.stats.rx_frames} frames "
              f"received, {s.missed} send slots missed", flush=True)
        return rc
    finally:
        for s, h in old.items():
            signal.signal(s, h)


class _ClaimReport:
    """Status callback: prints the address claim's result once it has one (the first
    status comes after the 250 ms of J1939-81), and again when it changes."""

    def __init__(self, core: Any) -> None:
        self.core, self.said = core, ""

    def __call__(self, status: dict[str, Any]) -> None:
        line = claim_line(self.core)
        if line != self.said:
            self.said = line
            print(line, flush=True)


def _open_with_retry(config: GatewayConfig, stop: threading.Event) -> Any:
    backoff = 0.5
    while True:
        try:
            return open_configured_bus(config)
        except BusError as exc:
            log.error("%s; retrying in %.1f s", exc, backoff)
            print(f"npc run: bus not available ({exc}); retrying in {backoff:.1f} s",
                  file=sys.stderr, flush=True)
        if stop.wait(backoff):
            return None
        backoff = min(backoff * 2.0, 10.0)
