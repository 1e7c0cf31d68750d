"""``npc decode LOG [--json] [--dbc PATH] [--all]``: decode a CAN log with our DBC.

Default output is a readable table, one decoded message per line; ``--json`` prints one
JSON object per decoded message (``t, id, pgn, sa, da, name, signals`` and, for TSC1,
``checksum_ok``). A multi-packet message appears once, when reassembled. ``--all`` also
prints the frames that were not decoded (unknown PGN, transport, rejected). The counts go
to stderr at the end: decoded, unknown PGN, transport, rejected by reason; they add up to
the frames read.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, TextIO

FLOAT_DIGITS = 6
# units that are labels rather than physical units: not repeated after every value
_LABEL_UNITS = frozenset(
    {
        "enum",
        "state",
        "address",
        "count",
        "checksum",
        "flag",
        "bitfield",
        "code",
        "instance",
        "id",
        "gear",
        "ratio",
        "ascii",
        "pgn",
    }
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "decode",
        help="decode a J1939 CAN log (candump, asc, blf, trc, csv, mcap)",
        description="Decode a J1939 CAN log with the project's DBC (or --dbc). Counts of "
        "decoded, unknown-PGN, transport and rejected frames go to stderr.",
    )
    p.add_argument("log", type=Path, metavar="LOG", help="CAN log file")
    p.add_argument("--json", action="store_true", help="one JSON object per decoded message")
    p.add_argument(
        "--dbc", type=Path, default=None, metavar="PATH",
        help="DBC file (default: dbc/npc_j1939.dbc)",
    )
    p.add_argument("--all", action="store_true", help="also print frames that were not decoded")
    p.set_defaults(func=run)


def _clean(value: float | None) -> float | None:
    if isinstance(value, float):
        return round(value, FLOAT_DIGITS)
    return value


def _fmt_value(value: float | None, unit: str | None) -> str:
    if value is None:
        return "-"
    text = f"{value:.{FLOAT_DIGITS}g}" if isinstance(value, float) else str(value)
    return f"{text} {unit}" if unit and unit not in _LABEL_UNITS else text


class _Printer:
    def __init__(self, out: TextIO, *, as_json: bool, units: dict[str, dict[str, str | None]]):
        self.out = out
        self.as_json = as_json
        self.units = units

    def decoded(self, d: Any) -> None:
        if self.as_json:
            obj = d.to_json()
            obj["signals"] = {k: _clean(v) for k, v in d.signals.items()}
            self.out.write(json.dumps(obj) + "\n")
            return
        units = self.units.get(d.name, {})
        da = "--" if d.da is None else f"{d.da:02X}"
        sigs = "  ".join(f"{k}={_fmt_value(v, units.get(k))}" for k, v in d.signals.items())
        extra = ""
        if d.checksum_ok is not None or d.name == "TSC1":
            extra = f"  checksum_ok={d.checksum_ok}"
        self.out.write(
            f"{d.t:12.6f}  {d.arbitration_id:08X}  {d.name:<14} sa={d.sa:02X} da={da}  "
            f"{sigs}{extra}\n"
        )

    def other(self, t: float, arbitration_id: int, data: bytes, kind: str, reason: str) -> None:
        pgn = (arbitration_id >> 8) & (
            0x3FF00 if ((arbitration_id >> 16) & 0xFF) < 240 else 0x3FFFF
        )
        if self.as_json:
            obj = {
                "t": t,
                "id": arbitration_id,
                "pgn": pgn,
                "sa": arbitration_id & 0xFF,
                "kind": kind,
                "reason": reason or None,
                "data": bytes(data).hex(),
            }
            self.out.write(json.dumps(obj) + "\n")
            return
        label = f"<{kind}{': ' + reason if reason else ''}>"
        self.out.write(
            f"{t:12.6f}  {arbitration_id:08X}  {label:<14} pgn={pgn} sa={arbitration_id & 0xFF:02X}"
            f"  [{len(data)}] {bytes(data).hex(' ').upper()}\n"
        )


def run(args: argparse.Namespace) -> int:
    from gateway.errors import InputFormatError
    from gateway.j1939.decode import FrameDecoder
    from gateway.service.logs import read_log

    decoder = FrameDecoder(dbc_path=args.dbc)
    frames = read_log(args.log)
    units = {m.name: {f.name: f.unit for f in m.fields} for m in decoder.table}
    printer = _Printer(sys.stdout, as_json=args.json, units=units)
    counts = decoder.counts
    show_all = args.all
    try:
        for msg in frames:
            if show_all:
                before = (counts.unknown_pgn, counts.transport, dict(counts.rejected))
            d = decoder.decode_message(msg)
            if d is not None:
                printer.decoded(d)
            elif show_all:
                kind, reason = _fate(counts, before)
                printer.other(msg.timestamp, msg.arbitration_id, msg.data, kind, reason)
    except BrokenPipeError:
        # the reader went away (e.g. `| head`): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    sys.stdout.flush()
    if frames.frames == 0 and frames.bad_lines:
        raise InputFormatError(
            f"{args.log}: no CAN frames found ({frames.bad_lines} unreadable lines; first: "
            f"line {frames.bad_samples[0][0]}: {frames.bad_samples[0][1]!r})"
        )
    _summary(decoder, frames, sys.stderr)
    return 0


def _fate(counts: Any, before: tuple[int, int, dict[str, int]]) -> tuple[str, str]:
    unknown, transport, rejected = before
    if counts.unknown_pgn != unknown:
        return "unknown_pgn", ""
    if counts.transport != transport:
        return "transport", ""
    for reason, n in counts.rejected.items():
        if n != rejected.get(reason, 0):
            return "rejected", reason
    return "rejected", "unknown"


def _summary(decoder: Any, frames: Any, err: TextIO) -> None:
    c = decoder.counts
    rejected = ", ".join(f"{k}={v}" for k, v in c.rejected.items() if v) or "none"
    err.write(
        f"frames read {c.frames}: decoded {c.decoded}, unknown PGN {c.unknown_pgn}, "
        f"transport {c.transport}, rejected {c.rejected_total()} ({rejected}); "
        f"accounted {c.accounted()}\n"
    )
    err.write(
        f"multi-packet: reassembled {c.reassembled} (decoded {c.reassembled_decoded}, "
        f"unknown PGN {c.reassembled_unknown_pgn}); messages out {c.messages}; "
        f"TSC1 checksum failures {c.checksum_failed}\n"
    )
    if c.short_by_pgn:
        names = {m.pgn: m.name for m in decoder.table}
        err.write("short frames (DLC below the PG length) per PGN: " + ", ".join(
            f"{names.get(pgn, '?')} ({pgn})={n}" for pgn, n in sorted(c.short_by_pgn.items()))
            + "\n")
    tp = decoder.transport.counts.nonzero()
    if tp:
        err.write("transport: " + ", ".join(f"{k}={v}" for k, v in tp.items()) + "\n")
    if frames.non_data:
        err.write(f"log ({frames.format}): non-data records skipped: " + ", ".join(
            f"{k}={v}" for k, v in sorted(frames.non_data.items())) + "\n")
    if frames.bad_lines or frames.truncated:
        first = frames.bad_samples[0] if frames.bad_samples else None
        err.write(
            f"log: {frames.bad_lines} unreadable lines skipped"
            + (f" (first: line {first[0]}: {first[1]!r})" if first else "")
            + (f"; stopped early: {frames.truncated}" if frames.truncated else "")
            + "\n"
        )
