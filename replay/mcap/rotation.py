"""Where ``npc run`` records: one MCAP file, or a directory of files rotated by size.

``open_recording`` is the gateway's recorder plugin (entry point group ``npc.recorders``,
name ``mcap``): the gateway asks for a recorder through that registry and never imports
this package. ``recording.path`` may be a file or a directory; in a directory files are
named by start time and a new one starts every ``recording.rotate_mb``.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

from replay.mcap.recorder import Recorder

log = logging.getLogger(__name__)


def open_recording(path: str | Path, *, metadata: dict[str, object], rotate_mb: int,
                   dbc_path: Path | None = None) -> Recorder | RotatingRecorder:
    """A recorder for ``path``: rotated files in a directory (or a path ending in ``/``),
    else one MCAP file. Fails at start on a path that cannot be written."""
    target = Path(path)
    if target.is_dir() or str(path).endswith("/"):
        target.mkdir(parents=True, exist_ok=True)
        return RotatingRecorder(target, rotate_mb, metadata, dbc_path)
    return Recorder.open(target, metadata=metadata, dbc_path=dbc_path)


class RotatingRecorder:
    """A ``Recorder`` that starts a new file in ``directory`` every ``rotate_mb``."""

    def __init__(self, directory: Path, rotate_mb: int, metadata: dict[str, object],
                 dbc_path: Path | None = None) -> None:
        self.directory = directory
        self.dbc_path = dbc_path
        self.rotate_bytes = max(1, rotate_mb) * 1024 * 1024
        self.metadata = metadata
        self.files: list[Path] = []
        self._lock = threading.Lock()
        self._rec = self._open()

    def _open(self) -> Recorder:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        path = self.directory / f"npc-{stamp}-{len(self.files):03d}.mcap"
        rec = Recorder.open(path, metadata=self.metadata, dbc_path=self.dbc_path)
        self.files.append(path)
        log.info("recording to %s", path)
        return rec

    @property
    def path(self) -> Path:
        return self.files[-1]

    def write_frame(self, msg: Any, direction: str = "rx") -> None:
        self._rec.write_frame(msg, direction)

    def write_decoded(self, dm: Any) -> None:
        self._rec.write_decoded(dm)

    def write_json(self, topic: str, schema_name: str, schema: Any, obj: Any,
                   log_time_ns: int) -> None:
        self._rec.write_json(topic, schema_name, schema, obj, log_time_ns)
        if topic == "/gateway/status":  # once a second: the place to check the size
            self._maybe_rotate()

    def _maybe_rotate(self) -> None:
        with self._lock:
            if self._rec.stats().bytes_written < self.rotate_bytes:
                return
            old = self._rec
            self._rec = self._open()
        old.close()

    def stats(self) -> Any:
        return self._rec.stats()

    @property
    def thread(self) -> Any:
        return self._rec.thread

    def close(self) -> Any:
        return self._rec.close()
