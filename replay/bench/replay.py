"""Fast replay through the decode path (frames/s) and playback timing error at --rate 1.

Figures:
- ``replay_decode_frames_per_s``: ``replay.mcap.replay.replay_decode`` over an .mcap recording
  (read, JSON parse, base64, ``FrameDecoder.decode`` with state updates). Target >= 100,000.
- ``read_frames_per_s``: reading the frames alone (no decoder);
  ``decoder_frames_per_s``: ``FrameDecoder.decode`` alone on in-memory frames. The slower
  of the two bounds the replay.
- ``play_error_p50_ms`` / ``p99`` / ``max``: lateness of frames on a virtual bus at rate 1,
  from the bus's own send timestamps against start + recorded offset. Target p99 <= 2 ms.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import can

from gateway.j1939.decode import FrameDecoder
from gateway.service.bus import open_bus
from replay.bench.record import load_frames
from replay.mcap.player import play
from replay.mcap.replay import frame_tuples, replay_decode
from replay.mcap.writer import RecordingWriter


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=200_000, help="frames in the recording")
    parser.add_argument("--log", type=Path, default=None, help="log to take frames from")
    parser.add_argument("--play-seconds", type=float, default=3.0, help="timing run length")
    parser.add_argument("--repeat", type=int, default=3, help="best of N throughput runs")


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return 0.0
    k = min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))
    return ordered[k]


def _timing(frames: list[can.Message], seconds: float) -> dict[str, float]:
    t_first = frames[0].timestamp
    msgs = [m for m in frames if m.timestamp - t_first <= seconds]
    stamps: list[float] = []
    # the virtual bus stamps each frame in send(); the receiving side just queues it, so
    # the stamps are read after playback and no second thread competes with the player
    with open_bus("virtual", "npc-bench-play") as tx, open_bus("virtual", "npc-bench-play") as rx:
        stats = play(lambda: msgs, tx, rate=1.0, keep_lateness=True)
        while (m := rx.recv(0.1)) is not None:
            stamps.append(m.timestamp)
    rel = [m.timestamp - t_first for m in msgs[: len(stamps)]]
    offsets = [s - r for s, r in zip(stamps, rel, strict=True)]
    base = min(offsets)
    errors_ms = [(o - base) * 1e3 for o in offsets]
    return {
        "play_frames": len(stamps),
        "play_error_p50_ms": _percentile(errors_ms, 0.50),
        "play_error_p99_ms": _percentile(errors_ms, 0.99),
        "play_error_max_ms": max(errors_ms, default=0.0),
        "play_player_lateness_p99_ms": _percentile(stats.lateness_s, 0.99) * 1e3,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    # timing first, in a small heap: a big heap's full GC passes would show up as
    # playback jitter of this benchmark process, not of `npc play`
    figures: dict[str, Any] = _timing(load_frames(args.log, 10_000), args.play_seconds)
    frames = load_frames(args.log, args.frames)
    figures["frames"] = len(frames)
    with tempfile.TemporaryDirectory(prefix="npc-bench-replay-") as tmp:
        path = Path(tmp) / "replay.mcap"
        decoder = FrameDecoder()
        w = RecordingWriter.create(path, metadata={"bench": "replay"})
        for m in frames:
            w.write_frame(m, "rx")
            dm = decoder.decode_message(m)
            if dm is not None:
                w.write_decoded(dm)
        w.close()
        best = float("inf")
        decoded = 0
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            result = replay_decode(path)
            best = min(best, time.perf_counter() - t0)
            decoded = result.decoded
        figures["replay_decode_frames_per_s"] = len(frames) / best
        figures["replay_decoded_messages"] = decoded
        best = float("inf")
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            n = sum(1 for _ in frame_tuples(path))
            best = min(best, time.perf_counter() - t0)
        figures["read_frames_per_s"] = n / best
        tuples = list(frame_tuples(path))
    best = float("inf")
    for _ in range(max(1, args.repeat)):
        dec = FrameDecoder()
        decode = dec.decode
        t0 = time.perf_counter()
        for t, arbitration_id, data, is_ext, _special in tuples:
            decode(t, arbitration_id, data, is_ext)
        best = min(best, time.perf_counter() - t0)
    figures["decoder_frames_per_s"] = len(tuples) / best
    return figures
