"""Reading CAN logs: candump text forms, and everything python-can's ``LogReader`` reads.

candump text, with or without the leading timestamp:
- log form: ``(1436509052.249713) can0 18FEF100#FF3417FCFF6800CF`` (also ``#R`` remote
  frames and ``##<flags><data>`` CAN FD), as written by ``candump -l``;
- display form: ``(000.005001)  can0  18FEDF00   [8]  8A A0 28 7D 7D FF FF F5``, as
  printed by ``candump -ta`` and used by the shared J1939 logs (python-can's
  ``LogReader`` does not read this variant).
Identifiers with more than three hex digits are 29-bit. A line that is neither is
counted in ``bad_lines`` and skipped; files that cannot be opened raise InputFormatError.
Every other extension (.asc .blf .trc .csv .mf4 .db, and .mcap through the entry point of
the MCAP part) goes to ``can.LogReader``, except that a ``.csv`` is sniffed first (python-can
CSV, Vehicle Spy CSV read here, Vector CSV refused in one line: see ``log_formats``) and a
``.trc``'s non-data records are counted in ``non_data``. A file python-can cannot read
fails with one line naming the format it was read as and the supported formats.
"""

from __future__ import annotations

import gzip
import logging
import re
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import can

from gateway.errors import InputFormatError
from gateway.service import log_formats

log = logging.getLogger(__name__)

TEXT_SUFFIXES = frozenset({".log", ".txt", ".candump", ".dump"})
CAN_ERR_FLAG = 0x20000000
MAX_BAD_SAMPLES = 5

_TS = r"(?:\(\s*(?P<t>[-+]?\d+(?:\.\d*)?)\s*\)\s+)?"
_HASH_RE = re.compile(
    _TS + r"(?P<ch>[^\s#]+)\s+(?P<id>[0-9A-Fa-f]{1,8})#(?P<fd>#[0-9A-Fa-f])?(?P<data>\S*)"
    r"(?:\s+[A-Za-z]\S*)?\s*$",
    re.ASCII,
)
_DISPLAY_RE = re.compile(
    _TS + r"(?P<ch>\S+)\s+(?P<id>[0-9A-Fa-f]{1,8})\s+\[(?P<dlc>\d{1,2})\]"
    r"(?P<data>(?:\s+[0-9A-Fa-f]{2})*)\s*(?P<remote>remote request)?\s*$",
    re.ASCII,
)


class LogFrames:
    """Iterator of ``can.Message`` from a log file, with counts of what was read.

    ``frames``: messages produced, ``lines``: text lines seen (text formats),
    ``bad_lines``: lines that were not a frame, ``bad_samples``: the first few of them.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputFormatError(f"cannot read log {self.path}: no such file")
        self.frames = 0
        self.lines = 0
        self.bad_lines = 0
        self.bad_samples: list[tuple[int, str]] = []
        self.truncated: str | None = None  # why a binary log stopped early
        self.non_data: dict[str, int] = {}  # .trc records that are not frames, per type
        self.format = "candump text"
        suffixes = [s.lower() for s in self.path.suffixes]
        self._gz = bool(suffixes) and suffixes[-1] == ".gz"
        if self._gz:
            inner = suffixes[-2] if len(suffixes) > 1 else ""
        else:
            inner = suffixes[-1] if suffixes else ""
        self.text = inner in TEXT_SUFFIXES or inner == ""
        self._iter = self._read_text() if self.text else self._read_python_can()

    def __iter__(self) -> Iterator[can.Message]:
        return self

    def __next__(self) -> can.Message:
        return next(self._iter)

    def counts(self) -> dict[str, int]:
        return {"lines": self.lines, "frames": self.frames, "bad_lines": self.bad_lines}

    # -- candump text ------------------------------------------------------------------
    def _open_text(self) -> IO[str]:
        try:
            if self._gz:
                return gzip.open(self.path, "rt", encoding="utf-8", errors="replace")
            return self.path.open("r", encoding="utf-8", errors="replace")
        except OSError as exc:
            raise InputFormatError(f"cannot read log {self.path}: {exc}") from exc

    def _bad(self, lineno: int, line: str) -> None:
        self.bad_lines += 1
        if len(self.bad_samples) < MAX_BAD_SAMPLES:
            self.bad_samples.append((lineno, line.rstrip()[:120]))

    def _read_text(self) -> Iterator[can.Message]:
        with self._open_text() as fh:
            try:
                for lineno, line in enumerate(fh, 1):
                    self.lines += 1
                    stripped = line.strip()
                    if not stripped or stripped.startswith(("#", "//", ";")):
                        continue
                    msg = parse_candump_line(stripped)
                    if msg is None:
                        self._bad(lineno, line)
                        continue
                    self.frames += 1
                    yield msg
            except (OSError, EOFError, gzip.BadGzipFile) as exc:
                raise InputFormatError(f"cannot read log {self.path}: {exc}") from exc

    # -- python-can formats ------------------------------------------------------------
    def _open_python_can(self) -> Any:
        suffix = self.path.suffix.lower()
        self.format = f"{suffix or 'no extension'} (python-can)"
        if suffix == ".csv":
            self.format = log_formats.sniff_csv(self.path)
            if self.format == log_formats.VECTOR_CSV:
                raise log_formats.unsupported(
                    self.path, self.format, "export the measurement as .asc or .blf")
            if self.format == log_formats.VEHICLE_SPY_CSV:
                return None
        try:
            if suffix == ".trc":
                self.format = "PEAK TRC"
                return log_formats.CountingTRCReader(self.path)
            return can.LogReader(self.path)
        except Exception as exc:  # a reader failing on a damaged header
            raise self._format_error(exc) from exc

    def _format_error(self, exc: BaseException) -> InputFormatError:
        return InputFormatError(
            f"cannot read log {self.path}: not a readable {self.format} log "
            f"({type(exc).__name__}: {exc}); supported formats: {log_formats.SUPPORTED}")

    def _read_vehicle_spy(self) -> Iterator[can.Message]:
        spy = log_formats.VehicleSpyCsv(self.path)
        try:
            for msg in spy:
                self.frames += 1
                yield msg
        finally:
            self.bad_lines += spy.bad_lines
            self.bad_samples.extend(spy.bad_samples[: MAX_BAD_SAMPLES])

    def _read_python_can(self) -> Iterator[can.Message]:
        reader = self._open_python_can()
        if reader is None:
            yield from self._read_vehicle_spy()
            return
        try:
            yield from self._iterate_reader(reader)
        finally:
            non_data = getattr(reader, "non_data", None)
            if non_data:
                self.non_data = dict(non_data)

    def _iterate_reader(self, reader: Any) -> Iterator[can.Message]:
        with reader:
            it = iter(reader)
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    return
                except Exception as exc:  # damaged content: stop, count, say why
                    if self.frames == 0:
                        raise self._format_error(exc) from exc
                    self.bad_lines += 1
                    self.truncated = f"{type(exc).__name__}: {exc}"
                    log.warning("%s: stopped after %d frames: %s", self.path, self.frames, exc)
                    return
                self.frames += 1
                yield msg


def read_log(path: Path | str) -> LogFrames:
    """Open a CAN log; iterate it for ``can.Message`` (see ``LogFrames`` for counts)."""
    return LogFrames(path)


def parse_candump_line(line: str) -> can.Message | None:
    """One candump text line (log or display form) -> Message, or None if it is not one."""
    line = line.strip()
    if "#" in line:
        m = _HASH_RE.match(line)
        if m is None:
            return None
        return _from_hash(m)
    m = _DISPLAY_RE.match(line)
    if m is None:
        return None
    return _from_display(m)


def _ident(text: str) -> tuple[int, bool, bool] | None:
    """(arbitration id, extended, error frame) from the candump id field."""
    value = int(text, 16)
    if value >> 30:
        return None  # candump never prints the EFF/RTR flag bits
    extended = len(text) > 3
    if not extended and value > 0x7FF:
        return None
    if extended and value & CAN_ERR_FLAG:
        return value & 0x1FFFFFFF, True, True
    if value > 0x1FFFFFFF:
        return None
    return value, extended, False


def _from_hash(m: re.Match[str]) -> can.Message | None:
    ident = _ident(m["id"])
    if ident is None:
        return None
    arbitration_id, extended, error = ident
    payload = m["data"]
    t = float(m["t"]) if m["t"] is not None else 0.0
    if m["fd"] is None and payload[:1] in ("R", "r"):
        dlc_text = payload[1:]
        # ASCII digits only: str.isdigit() also accepts e.g. '¹', which int() refuses
        if dlc_text and not (dlc_text.isascii() and dlc_text.isdigit()
                             and int(dlc_text) <= 8):
            return None
        return can.Message(
            timestamp=t,
            arbitration_id=arbitration_id,
            is_extended_id=extended,
            is_remote_frame=True,
            dlc=int(dlc_text or 0),
            channel=m["ch"],
        )
    if len(payload) % 2 or len(payload) > 128:
        return None
    try:
        data = bytes.fromhex(payload)
    except ValueError:
        return None
    fd = m["fd"] is not None
    if not fd and len(data) > 8:
        return None
    return can.Message(
        timestamp=t,
        arbitration_id=arbitration_id,
        is_extended_id=extended,
        is_error_frame=error,
        data=data,
        is_fd=fd,
        channel=m["ch"],
        bitrate_switch=fd and bool(int(m["fd"][1], 16) & 1),
        check=False,
    )


def _from_display(m: re.Match[str]) -> can.Message | None:
    ident = _ident(m["id"])
    if ident is None:
        return None
    arbitration_id, extended, error = ident
    dlc = int(m["dlc"])
    t = float(m["t"]) if m["t"] is not None else 0.0
    if m["remote"]:
        if m["data"].strip() or dlc > 8:
            return None
        return can.Message(
            timestamp=t,
            arbitration_id=arbitration_id,
            is_extended_id=extended,
            is_remote_frame=True,
            dlc=dlc,
            channel=m["ch"],
        )
    data = bytes.fromhex("".join(m["data"].split()))
    if len(data) != dlc or dlc > 64:
        return None
    return can.Message(
        timestamp=t,
        arbitration_id=arbitration_id,
        is_extended_id=extended,
        is_error_frame=error,
        data=data,
        is_fd=dlc > 8,
        channel=m["ch"],
        check=False,
    )
