"""Subcommands owned by the recording/replay part: record, play, convert, info, recover."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType

from gateway.errors import ConfigError
from replay.mcap.start_time import add_argument as add_start_time_argument


def register(sub: argparse._SubParsersAction) -> None:
    from gateway.service.bus import add_bus_arguments

    p = sub.add_parser(
        "record",
        help="record a CAN bus to MCAP (raw frames + decoded J1939 channels)",
        description="Record a bus to an MCAP file Foxglove opens directly. Killing the "
        "recorder loses at most about a second; SIGINT/SIGTERM finish the file cleanly.",
    )
    p.add_argument("out", type=Path, metavar="OUT.mcap", nargs="?", default=None,
                   help="the recording (or -f/--file OUT.mcap, as python -m can.logger)")
    p.add_argument("-f", "--file", dest="out_file", type=Path, default=None,
                   metavar="OUT.mcap", help="the recording (instead of the positional OUT)")
    p.add_argument("--raw", action="store_true", help="raw frames only, no decoded channels")
    p.add_argument("--dbc", type=Path, default=None, help="DBC to decode with and attach")
    p.add_argument("--vehicle-id", default="", help="stored in the recording's metadata")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument("--max-frames", type=int, default=None, help="stop after N frames")
    p.add_argument(
        "--flush-interval", type=float, default=0.25, help="cut a chunk every S seconds (0.25)"
    )
    add_bus_arguments(p)
    p.set_defaults(func=_record)

    p = sub.add_parser(
        "play",
        help="play a log onto a bus with its recorded timing",
        description="Play any log `npc decode` reads onto a bus, on absolute deadlines.",
    )
    p.add_argument("log", type=Path, metavar="FILE")
    p.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    p.add_argument("--fast", action="store_true", help="no pacing: send back to back")
    p.add_argument("--loop", action="store_true", help="repeat until interrupted")
    p.add_argument(
        "--skip", type=float, default=60.0, help="shorten idle gaps longer than S seconds (60)"
    )
    add_bus_arguments(p)
    p.set_defaults(func=_play)

    p = sub.add_parser(
        "convert",
        help="convert between .mcap and python-can log formats",
        description="Convert IN to OUT by suffix: .mcap, .log (candump), .asc, .blf, .csv, "
        ".trc; IN may also be the candump display form of the shared logs.",
    )
    p.add_argument("src", type=Path, metavar="IN")
    p.add_argument("dst", type=Path, metavar="OUT")
    p.add_argument("--raw", action="store_true", help=".mcap output without decoded channels")
    p.add_argument("--vehicle-id", default="", help="stored in .mcap metadata")
    p.add_argument("--bitrate", type=int, default=None, help="bus bitrate for .mcap metadata")
    add_start_time_argument(p, "a log with relative timestamps written to .mcap")
    p.set_defaults(func=_convert)

    p = sub.add_parser("info", help="summarise an MCAP recording (channels, load, damage)")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="one JSON object instead of text")
    p.set_defaults(func=_info)

    p = sub.add_parser("recover", help="rewrite a damaged MCAP recording into a valid one")
    p.add_argument("src", type=Path, metavar="IN")
    p.add_argument("dst", type=Path, metavar="OUT")
    p.set_defaults(func=_recover)


class _StopFlag:
    """SIGINT/SIGTERM end a live command cleanly (the file gets its footer)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._old: dict[int, object] = {}

    def __enter__(self) -> _StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.event.set()

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)  # type: ignore[arg-type]


def _record(args: argparse.Namespace) -> int:
    from gateway import __version__
    from gateway.service.bus import open_bus_from_args
    from replay.mcap.can_plugin import default_dbc
    from replay.mcap.recorder import Recorder

    if (args.out is None) == (args.out_file is None):
        raise ConfigError("name the output once: OUT.mcap or -f/--file OUT.mcap"
                          + ("" if args.out is None else
                             f" (got both {args.out} and {args.out_file})"))
    args.out = args.out or args.out_file
    decoder = None
    dbc = args.dbc
    if not args.raw:
        from gateway.j1939.decode import FrameDecoder

        dbc = dbc or default_dbc()
        decoder = FrameDecoder(dbc_path=dbc)
    # python-can leaves unset bus options out of the namespace
    interface = getattr(args, "interface", None)
    channel = getattr(args, "channel", None)
    bitrate = getattr(args, "bitrate", None)
    bus_desc = f"{interface or 'default'}:{channel or ''}"
    metadata = {
        "software_version": __version__,
        "bus": bus_desc,
        "bitrate": bitrate or "",
        "vehicle_id": args.vehicle_id,
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    recorder = Recorder.open(
        args.out,
        metadata=metadata,
        dbc_path=dbc,
        decoder=decoder,
        flush_interval_s=args.flush_interval,
    )
    frames = 0
    try:
        bus = open_bus_from_args(args)
    except BaseException:
        recorder.close()
        raise
    t_end = None if args.duration is None else time.monotonic() + args.duration
    print(f"recording {bus_desc} to {args.out} (Ctrl-C to stop)", flush=True)
    try:
        with _StopFlag() as stop:
            while not stop.event.is_set():
                msg = bus.recv(0.1)
                if msg is not None:
                    recorder.write_frame(msg, "rx")
                    frames += 1
                    if args.max_frames is not None and frames >= args.max_frames:
                        break
                if t_end is not None and time.monotonic() >= t_end:
                    break
    finally:
        bus.shutdown()
        stats = recorder.close()
    print(
        f"recorded {stats.frames} frames, {stats.decoded} decoded messages, "
        f"{stats.dropped} dropped, {stats.bytes_written} bytes to {args.out}"
    )
    if stats.error:
        print(f"npc record: error: {stats.error}", file=sys.stderr)
        return 1
    return 0


def _play(args: argparse.Namespace) -> int:
    from gateway.service.bus import open_bus_from_args
    from replay.mcap.player import play
    from replay.mcap.replay import replay_frames

    if not args.log.is_file():
        raise ConfigError(f"no such log file: {args.log}")
    if not args.rate > 0:
        raise ConfigError(f"--rate must be > 0, got {args.rate}")
    bus = open_bus_from_args(args)
    try:
        with _StopFlag() as stop:
            stats = play(
                lambda: replay_frames(args.log),
                bus,
                rate=args.rate,
                fast=args.fast,
                loop=args.loop,
                skip_s=args.skip if args.skip > 0 else None,
                stop=stop.event,
            )
    finally:
        bus.shutdown()
    print(f"sent {stats.sent} frames ({stats.send_errors} send errors, {stats.loops} passes)")
    return 0 if stats.send_errors == 0 else 1


def _convert(args: argparse.Namespace) -> int:
    from replay.mcap.convert import convert

    stats = convert(
        args.src, args.dst, raw=args.raw, vehicle_id=args.vehicle_id, bitrate=args.bitrate,
        start_time_ns=args.start_time,
    )
    span = (stats.last_t or 0.0) - (stats.first_t or 0.0)
    print(f"converted {stats.frames} frames ({span:.3f} s) from {args.src} to {args.dst}")
    return 0


def _info(args: argparse.Namespace) -> int:
    from replay.mcap.info import inspect

    info = inspect(args.file)
    if args.json:
        print(json.dumps(info.as_dict()))
    else:
        for line in info.lines():
            print(line)
    return 1 if info.damage else 0


def _recover(args: argparse.Namespace) -> int:
    from replay.mcap.recover import recover

    report = recover(args.src, args.dst)
    for line in report.lines():
        print(line)
    print(f"wrote {args.dst}")
    return 0
