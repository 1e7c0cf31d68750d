"""Recording throughput (frames/s with decoded channels) and CPU share at a paced 4000 frames/s.

Figures:
- ``record_frames_per_s``: the writing core (``RecordingWriter``: raw frame JSON, decoded
  J1939 JSON, zstd chunks, indexes, file writes) fed frames and their decoded messages;
  decoding is measured by ``npc bench decode``, not here. Target >= 50,000.
- ``recorder_frames_per_s``: the same through the live ``Recorder`` (queue + writer thread).
- ``recorder_with_decode_frames_per_s``: the ``Recorder`` decoding frames itself, as
  ``npc record`` does.
- ``paced_cpu_share``: ``time.process_time`` / wall time of the whole process while a
  feeder offers ``--paced-rate`` frames/s to a decoding ``Recorder`` for
  ``--paced-seconds`` (feeder included); ``paced_writer_thread_cpu_share``: the writer
  thread alone (its CPU clock).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import can

from gateway.j1939.decode import FrameDecoder
from replay.mcap.recorder import Recorder
from replay.mcap.writer import RecordingWriter

SHARED_LOG = (
    Path(__file__).resolve().parents[3] / "shared" / "data" / "j1939-logs" / "normal.log"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=200_000, help="frames per throughput run")
    parser.add_argument("--log", type=Path, default=None, help="log to take frames from")
    parser.add_argument("--paced-rate", type=float, default=4000.0, help="frames/s offered")
    parser.add_argument("--paced-seconds", type=float, default=3.0)
    parser.add_argument("--repeat", type=int, default=3, help="best of N throughput runs")


def synthetic_frames() -> list[can.Message]:
    """One second of J1939-like traffic when no log is at hand (EEC1/EEC2/CCVS1/LFE1...)."""
    out: list[can.Message] = []
    spec = (
        (0x0CF00400, 0.01),
        (0x0CF00300, 0.05),
        (0x18FEF100, 0.1),
        (0x18FEF200, 0.1),
        (0x0CF00203, 0.01),
        (0x18F00500, 0.1),
        (0x18FEC100, 1.0),
    )
    for arbitration_id, period in spec:
        n = round(1.0 / period)
        for k in range(n):
            v = (k * 37) & 0xFF
            out.append(
                can.Message(
                    timestamp=k * period,
                    arbitration_id=arbitration_id,
                    data=bytes([v, 0x7D, 0x8C, v, 0x2A, 0x00, 0xFF, 0x8C]),
                )
            )
    out.sort(key=lambda m: m.timestamp)
    return out


def load_frames(log: Path | None, n: int) -> list[can.Message]:
    """``n`` frames: the log repeated with timestamps continuing (so time always advances)."""
    path = log if log is not None else (SHARED_LOG if SHARED_LOG.is_file() else None)
    if path is not None:
        from gateway.service.logs import read_log

        base = list(read_log(path))
    else:
        base = synthetic_frames()
    if not base:
        raise ValueError("no frames to benchmark with")
    span = base[-1].timestamp - base[0].timestamp + 0.001
    out: list[can.Message] = []
    k = 0
    while len(out) < n:
        for m in base:
            out.append(
                can.Message(
                    timestamp=m.timestamp + k * span,
                    arbitration_id=m.arbitration_id,
                    is_extended_id=m.is_extended_id,
                    data=m.data,
                    channel="can0",
                )
            )
            if len(out) == n:
                break
        k += 1
    return out


def _core(frames: list[can.Message], decoded: list[Any], path: Path) -> float:
    t0 = time.perf_counter()
    w = RecordingWriter.create(path, metadata={"bench": "record"})
    write_frame, write_decoded = w.write_frame, w.write_decoded
    for m, dm in zip(frames, decoded, strict=True):
        write_frame(m, "rx")
        if dm is not None:
            write_decoded(dm)
    w.close()
    return time.perf_counter() - t0


def _recorder(frames: list[can.Message], decoded: list[Any] | None, path: Path) -> float:
    t0 = time.perf_counter()
    rec = Recorder(
        path,
        queue_size=len(frames) * 2 + 10,
        min_free_bytes=0,
        decoder=None if decoded is not None else FrameDecoder(),
    )
    if decoded is None:
        for m in frames:
            rec.write_frame(m)
    else:
        for m, dm in zip(frames, decoded, strict=True):
            rec.write_frame(m)
            if dm is not None:
                rec.write_decoded(dm)
    stats = rec.close(timeout=600)
    elapsed = time.perf_counter() - t0
    if stats.dropped or stats.error:
        raise RuntimeError(f"benchmark recorder dropped frames: {stats}")
    return elapsed


def _paced(frames: list[can.Message], rate: float, seconds: float, path: Path) -> dict[str, float]:
    n = min(len(frames), int(rate * seconds))
    batch = max(1, int(rate / 100))  # 10 ms of frames per wake-up, like a socket read burst
    rec = Recorder(path, min_free_bytes=0, decoder=FrameDecoder())
    thread_clock = time.pthread_getcpuclockid(rec.thread.ident)  # type: ignore[arg-type]
    wall0, cpu0 = time.perf_counter(), time.process_time()
    thr0 = time.clock_gettime(thread_clock)
    i = 0
    while i < n:
        deadline = wall0 + i / rate
        delay = deadline - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        for m in frames[i : i + batch]:
            rec.write_frame(m)
        i += batch
    # let the writer catch up with the last batch before reading the clocks
    while rec.queued:
        time.sleep(0.005)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    thr = time.clock_gettime(thread_clock) - thr0
    stats = rec.close()
    return {
        "paced_rate_frames_per_s": n / wall,
        "paced_cpu_share": cpu / wall,
        "paced_writer_thread_cpu_share": thr / wall,
        "paced_dropped": stats.dropped,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    frames = load_frames(args.log, args.frames)
    decoder = FrameDecoder()
    decoded = [decoder.decode_message(m) for m in frames]
    n_decoded = sum(1 for d in decoded if d is not None)
    figures: dict[str, Any] = {"frames": len(frames), "decoded_messages": n_decoded}
    with tempfile.TemporaryDirectory(prefix="npc-bench-record-") as tmp:
        out = Path(tmp) / "bench.mcap"
        best = min(_core(frames, decoded, out) for _ in range(max(1, args.repeat)))
        figures["record_frames_per_s"] = len(frames) / best
        figures["file_bytes_per_frame"] = out.stat().st_size / len(frames)
        best = min(_recorder(frames, decoded, out) for _ in range(max(1, args.repeat)))
        figures["recorder_frames_per_s"] = len(frames) / best
        figures["recorder_with_decode_frames_per_s"] = len(frames) / _recorder(frames, None, out)
        figures.update(_paced(frames, args.paced_rate, args.paced_seconds, out))
    return figures
