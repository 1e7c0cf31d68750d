"""Crash-safe live recording for the gateway and ``npc record``.

The receive loop calls ``Recorder.write_frame`` (and ``write_decoded`` / ``write_json``),
which only appends to a bounded queue: it never blocks and never does I/O. A writer
thread drains the queue into a ``RecordingWriter`` (the writing core, which takes all
data as arguments) and cuts a chunk every ``flush_interval_s`` of wall time, so a
SIGKILL loses at most that much plus what was still queued. If the thread ever falls
behind, frames are dropped and counted (``stats().dropped``), never the bus loop slowed.

Problems that can be seen at start are errors at start: a missing or unwritable directory,
a path that cannot be opened, too little free disk space. A disk that fills up mid-drive
stops the recording cleanly (the file is finished and stays valid) and is reported in
``stats().error``; the gateway keeps running.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import shutil
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import can

from gateway.errors import RecordingError
from replay.mcap import schema as ms
from replay.mcap.writer import RecordingWriter

if TYPE_CHECKING:
    from gateway.j1939.decode import DecodedMessage, FrameDecoder

log = logging.getLogger(__name__)

_FRAME, _DECODED, _JSON = 0, 1, 2
MIB = 1 << 20


@dataclass(slots=True)
class RecorderStats:
    frames: int = 0
    decoded: int = 0
    json_messages: int = 0
    dropped: int = 0  # queue full or recording failed
    bytes_written: int = 0
    chunks: int = 0
    error: str | None = None


def check_writable(path: Path, min_free_bytes: int) -> None:
    """Raise RecordingError if a recording cannot start at ``path``."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise RecordingError(f"cannot record to {path}: it is a directory")
    if not parent.is_dir():
        raise RecordingError(f"cannot record to {path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RecordingError(f"cannot record to {path}: directory {parent} is not writable")
    try:
        free = shutil.disk_usage(parent).free
    except OSError as exc:
        raise RecordingError(f"cannot record to {path}: {exc.strerror or exc}") from exc
    if free < min_free_bytes:
        raise RecordingError(
            f"cannot record to {path}: only {free / MIB:.1f} MiB free on its disk, "
            f"at least {min_free_bytes / MIB:.0f} MiB required"
        )


class Recorder:
    """Bounded-queue recorder with a writer thread (see the module docstring)."""

    def __init__(
        self,
        path: Path | str,
        *,
        metadata: Mapping[str, object] | None = None,
        dbc_path: Path | None = None,
        decoder: FrameDecoder | None = None,
        queue_size: int = 50_000,
        flush_interval_s: float = 0.25,
        fsync_interval_s: float = 5.0,
        min_free_bytes: int = 64 * MIB,
        chunk_size: int = 256 * 1024,
        start: bool = True,
    ) -> None:
        self.path = Path(path)
        self.min_free_bytes = int(min_free_bytes)
        self.flush_interval_s = float(flush_interval_s)
        self.fsync_interval_s = float(fsync_interval_s)
        self.queue_size = int(queue_size)
        self._decoder = decoder
        check_writable(self.path, self.min_free_bytes)
        try:
            stream = self.path.open("wb")
        except OSError as exc:
            raise RecordingError(f"cannot record to {self.path}: {exc.strerror or exc}") from exc
        try:
            meta = {k: str(v) for k, v in (metadata or {}).items()}
            self._writer = RecordingWriter(
                stream,
                metadata=meta,
                dbc_path=dbc_path,
                chunk_size=chunk_size,
                owns_stream=True,
            )
            self._writer.flush()
        except OSError as exc:
            with contextlib.suppress(OSError):
                stream.close()
            with contextlib.suppress(OSError):
                if self.path.is_file():
                    self.path.unlink()  # a few header bytes are no recording
            raise RecordingError(f"cannot record to {self.path}: {exc.strerror or exc}") from exc
        self._queue: collections.deque[tuple[int, Any, Any]] = collections.deque()
        self._dropped_full = 0
        self._dropped_failed = 0
        self._failed = False
        self._error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="npc-recorder", daemon=True)
        if start:
            self._thread.start()

    def start(self) -> None:
        """Start the writer thread (for ``start=False``: queue first, then write)."""
        if self._thread.ident is None and not self._stop.is_set():
            self._thread.start()

    @classmethod
    def open(
        cls, path: Path | str, metadata: Mapping[str, object] | None = None, **kwargs: Any
    ) -> Recorder:
        """Start recording to ``path`` (raises RecordingError when that cannot work)."""
        return cls(path, metadata=metadata, **kwargs)

    # -- producer side: called from the receive loop, never blocks -------------------------
    def write_frame(self, msg: can.Message, direction: str = "rx") -> None:
        q = self._queue
        if len(q) >= self.queue_size or self._failed:
            self._dropped_full += 1
            return
        q.append((_FRAME, msg, direction))

    def write_decoded(self, dm: DecodedMessage) -> None:
        q = self._queue
        if len(q) >= self.queue_size or self._failed:
            self._dropped_full += 1
            return
        q.append((_DECODED, dm, None))

    def write_json(
        self,
        topic: str,
        schema_name: str,
        schema: Mapping[str, Any],
        obj: Mapping[str, Any],
        log_time_ns: int,
    ) -> None:
        q = self._queue
        if len(q) >= self.queue_size or self._failed:
            self._dropped_full += 1
            return
        q.append((_JSON, (topic, schema_name, schema, obj, log_time_ns), None))

    # -- writer thread ----------------------------------------------------------------------
    def _run(self) -> None:
        q = self._queue
        writer = self._writer
        decoder = self._decoder
        monotonic = time.monotonic
        last_flush = last_fsync = last_disk = monotonic()
        try:
            while True:
                n = 0
                while q and not self._failed:
                    kind, obj, extra = q.popleft()
                    if kind == _FRAME:
                        writer.write_frame(obj, extra)
                        if decoder is not None:
                            dm = decoder.decode_message(obj)
                            if dm is not None:
                                writer.write_decoded(dm)
                    elif kind == _DECODED:
                        writer.write_decoded(obj)
                    else:
                        writer.write_json(*obj)
                    n += 1
                    if n >= 2048:  # keep flushing on time even under a flood
                        break
                now = monotonic()
                if writer.pending_messages and now - last_flush >= self.flush_interval_s:
                    writer.flush()
                    last_flush = now
                    if self.fsync_interval_s > 0 and now - last_fsync >= self.fsync_interval_s:
                        writer.fsync()  # power loss, not only SIGKILL
                        last_fsync = now
                if now - last_disk >= 2.0:
                    last_disk = now
                    self._check_disk()
                if self._failed:
                    self._dropped_failed += len(q)
                    q.clear()
                if not q:
                    if self._stop.is_set():
                        break
                    self._stop.wait(0.01)
        except OSError as exc:
            self._fail(f"recording to {self.path} failed: {exc.strerror or exc}")
        except Exception as exc:  # never take the gateway down with the recorder
            log.exception("recorder thread failed")
            self._fail(f"recording to {self.path} failed: {exc}")
        finally:
            self._finish()

    def _check_disk(self) -> None:
        try:
            free = shutil.disk_usage(self.path.parent).free
        except OSError:
            return
        if free < self.min_free_bytes // 4:
            self._fail(
                f"recording to {self.path} stopped: only {free / MIB:.1f} MiB left on the disk"
            )

    def _fail(self, message: str) -> None:
        if self._error is None:
            self._error = message
            log.error("%s", message)
        self._failed = True

    def _finish(self) -> None:
        writer = self._writer
        try:
            writer.add_metadata(
                ms.RECORDER_STATS_METADATA,
                {
                    "frames": writer.frames,
                    "decoded": writer.decoded,
                    "json_messages": writer.json_messages,
                    "dropped": self._dropped_full + self._dropped_failed,
                    "error": self._error or "",
                },
            )
            writer.close()
        except OSError as exc:
            self._fail(f"recording to {self.path}: could not finish the file: {exc}")
            with contextlib.suppress(OSError):
                writer.abort()

    # -- control ----------------------------------------------------------------------------
    def stats(self) -> RecorderStats:
        w = self._writer
        return RecorderStats(
            frames=w.frames,
            decoded=w.decoded,
            json_messages=w.json_messages,
            dropped=self._dropped_full + self._dropped_failed,
            bytes_written=w.bytes_written,
            chunks=w.chunks,
            error=self._error,
        )

    @property
    def thread(self) -> threading.Thread:
        """The writer thread (benchmarks read its CPU clock)."""
        return self._thread

    @property
    def queued(self) -> int:
        return len(self._queue)

    def close(self, timeout: float | None = 30.0) -> RecorderStats:
        """Write what is queued, finish the file, stop the thread; returns the stats."""
        if not self._thread.is_alive() and self._thread.ident is None:
            self._thread.start()  # never started: write what was queued, then finish
        self._stop.set()
        self._thread.join(timeout)
        self._failed = True  # later writes are counted as dropped, not queued forever
        if self._thread.is_alive():
            self._fail(f"recording to {self.path}: writer did not finish within {timeout} s")
        return self.stats()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
