"""Decode throughput: identifier parsing, PGN lookup, decoding, N/A handling, state update.

Frames come from ``../shared/data/j1939-logs/normal.log`` when present (real traffic,
parsed once before timing), else from a generated frame set with the same message mix.
The figure is frames per second through ``FrameDecoder.decode`` on one core.
"""

from __future__ import annotations

import argparse
import random
import time
from pathlib import Path
from typing import Any

from gateway.errors import ConfigError
from gateway.j1939 import pgns
from gateway.j1939.ids import build_id, pgn_of
from gateway.j1939.tsc1 import encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command

DEFAULT_LOG = (
    Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "j1939-logs" / "normal.log"
)
TARGET_FRAMES_PER_S = 50_000

Frame = tuple[float, int, bytes]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--log", type=Path, default=None, help="frames from this log")
    parser.add_argument(
        "--generated", action="store_true", help="use the generated frame set, not a log"
    )
    parser.add_argument("--frames", type=int, default=200_000, help="frames to time")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument("--dbc", type=Path, default=None, help="DBC file")


def generated_frames(n: int = 20_000, seed: int = 1) -> list[Frame]:
    """A deterministic frame set with the message mix of real traffic (about 30 % of the
    frames are PGNs the DBC defines, the rest other PGNs; BAM EC1 every 5 s)."""
    rng = random.Random(seed)
    frames: list[Frame] = []
    t = 0.0
    counter = 0
    tsc1_cmd = Tsc1Command(OverrideMode.SPEED_TORQUE_LIMIT, speed_rpm=1800.0, torque_pct=80.0)
    ec1 = bytes(
        [
            0xA8,
            0x16,
            0xB1,
            0x30,
            0x52,
            0xC2,
            0xE8,
            0x1C,
            0xB9,
            0x60,
            0x22,
            0xC7,
            0xC0,
            0x44,
            0xCB,
            0x80,
            0x57,
            0xFF,
            0xFF,
            0x55,
            0x04,
            0x38,
            0x5E,
            0x14,
            0x46,
            0xFA,
            0x7D,
            0xC7,
            0x80,
            0x57,
            0x86,
            0x00,
            0xF7,
            0x02,
        ]
    )
    known = [
        (build_id(3, pgns.EEC1, 0x00), 4),
        (build_id(3, pgns.EEC2, 0x00), 2),
        (build_id(3, pgns.EEC2, 0x31), 1),
        (build_id(6, pgns.CCVS1, 0x00), 1),
        (build_id(6, pgns.CCVS1, 0x31), 1),
        (build_id(6, pgns.LFE1, 0x00), 1),
        (build_id(6, pgns.ETC2, 0x03), 1),
    ]
    known_ids = [i for i, w in known for _ in range(w)]
    while len(frames) < n:
        t += 0.0015
        r = rng.random()
        if r < 0.3:
            arb = rng.choice(known_ids)
            data = bytes(rng.randrange(0, 0xFB) for _ in range(8))
        elif r < 0.32:
            arb, data = encode_tsc1(tsc1_cmd, counter, sa=0x03)
            counter = (counter + 1) % 8
        else:
            pf = rng.choice((0xF0, 0xFE, 0xFD, 0xFC, 0xE0))
            arb = (6 << 26) | (pf << 16) | (rng.randrange(256) << 8) | rng.randrange(0x40)
            data = bytes(rng.randrange(256) for _ in range(8))
        frames.append((t, arb, data))
        if len(frames) % 3000 == 0:  # one BAM EC1
            cm = build_id(7, pgns.TP_CM, 0x00, 0xFF)
            dt = build_id(7, pgns.TP_DT, 0x00, 0xFF)
            frames.append((t, cm, bytes([32, len(ec1), 0, 5, 0xFF, 0xE3, 0xFE, 0x00])))
            for seq in range(1, 6):
                chunk = ec1[(seq - 1) * 7 : seq * 7].ljust(7, b"\xff")
                t += 0.05
                frames.append((t, dt, bytes([seq]) + chunk))
    return frames


def log_frames(path: Path) -> list[Frame]:
    from gateway.service.logs import read_log

    return [
        (m.timestamp, m.arbitration_id, bytes(m.data))
        for m in read_log(path)
        if m.is_extended_id and not m.is_error_frame and not m.is_remote_frame
    ]


def run(args: argparse.Namespace) -> dict[str, Any]:
    from gateway.j1939.decode import FrameDecoder
    from gateway.j1939.pgn_table import PgnTable

    log_path = args.log if args.log is not None else DEFAULT_LOG
    if not args.generated and log_path.is_file():
        frames = log_frames(log_path)
        source = log_path.name
    else:
        frames = generated_frames()
        source = "generated"
    if not frames:
        raise ConfigError(f"no frames to time in {log_path}")
    table = PgnTable.load(args.dbc)
    # the same loop over only the single frames the DBC defines (every one decoded,
    # N/A-checked and, from trusted sources, written to the state): the worst case
    known = [f for f in frames if pgn_of(f[1]) in table and pgn_of(f[1]) not in _TP]
    fps, done, best, decoded = _time(FrameDecoder, table, frames, args.frames, args.repeats)
    known_fps, *_ = _time(FrameDecoder, table, known, args.frames, args.repeats)
    return {
        "frames_per_s": round(fps),
        "us_per_frame": round(1e6 / fps, 3),
        "known_pgn_frames_per_s": round(known_fps),
        "frames": done,
        "seconds": round(best, 4),
        "messages_decoded": decoded,
        "source": source,
        "target_frames_per_s": TARGET_FRAMES_PER_S,
        "meets_target": int(min(fps, known_fps) >= TARGET_FRAMES_PER_S),
    }


_TP = (pgns.TP_CM, pgns.TP_DT)


def _time(
    decoder_cls: Any, table: Any, frames: list[Frame], n_frames: int, repeats: int
) -> tuple[float, int, float, int]:
    """Best-of-``repeats`` frames/s of ``FrameDecoder.decode`` over ``frames`` (cycled,
    with time shifted forward on every pass so the bus clock never goes back)."""
    span = (frames[-1][0] - frames[0][0]) + 0.01
    best = float("inf")
    done = decoded = 0
    for _ in range(max(1, repeats)):
        decoder = decoder_cls(table=table)
        decode = decoder.decode
        done = 0
        shift = 0.0
        start = time.perf_counter()
        while done < n_frames:
            for t, arb, data in frames:
                decode(t + shift, arb, data)
            done += len(frames)
            shift += span
        best = min(best, time.perf_counter() - start)
        decoded = decoder.counts.messages
    return done / best, done, best, decoded
