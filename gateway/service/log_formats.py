"""Which CAN log format a file is, beyond its extension; the readers python-can lacks.

- ``.csv`` is sniffed from its first lines: python-can's own CSV (header
  ``timestamp,arbitration_id,...``) goes to ``can.LogReader``; a Vehicle Spy CSV export
  (a header row with ``Arb ID`` and byte columns ``B1``..``B8``) is read here; a Vector
  CANalyzer/CANoe CSV export is recognised and refused with one line naming the
  supported formats (its columns depend on the export settings, and the same
  measurement exports losslessly as .asc or .blf); anything else is refused the same way.
- ``.trc``: python-can's reader drops the non-data records (error frames, status,
  error-counter and event records) silently; ``CountingTRCReader`` counts them per
  record type so ``npc decode`` can report them.
"""

from __future__ import annotations

import csv
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import can
from can.io.trc import TRCFileVersion, TRCReader

from gateway.errors import InputFormatError

SUPPORTED = (
    "candump text (.log/.txt), Vector ASC (.asc), Vector BLF (.blf), PEAK TRC (.trc), "
    "python-can CSV (.csv), Vehicle Spy CSV (.csv), ASAM MF4 (.mf4), python-can SQLite "
    "(.db), MCAP (.mcap)"
)
SNIFF_BYTES = 8192
PYTHON_CAN_CSV = "python-can CSV"
VEHICLE_SPY_CSV = "Vehicle Spy CSV"
VECTOR_CSV = "Vector CANalyzer/CANoe CSV"
_VECTOR_MARKERS = ("canalyzer", "canoe", "vector")
_VECTOR_COLUMNS = ("time", "id")


def unsupported(path: Path, recognised: str, hint: str = "") -> InputFormatError:
    """The one-line error for a log we recognise but do not read."""
    tail = f"; {hint}" if hint else ""
    return InputFormatError(
        f"cannot read log {path}: recognised as {recognised}, which is not supported"
        f"{tail}; supported formats: {SUPPORTED}"
    )


def sniff_csv(path: Path) -> str:
    """PYTHON_CAN_CSV, VEHICLE_SPY_CSV or VECTOR_CSV; InputFormatError for anything else."""
    try:
        with path.open("rb") as fh:
            head = fh.read(SNIFF_BYTES)
    except OSError as exc:
        raise InputFormatError(f"cannot read log {path}: {exc}") from exc
    text = head.decode("latin-1")  # every byte decodes: the sniff never raises
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    lower = [ln.lower() for ln in lines]
    if lower and lower[0].replace(" ", "").startswith("timestamp,arbitration_id"):
        return PYTHON_CAN_CSV
    if any("vehicle spy" in ln for ln in lower) or any(_spy_header(ln) for ln in lower):
        return VEHICLE_SPY_CSV
    if any(m in ln for ln in lower[:20] for m in _VECTOR_MARKERS) or any(
        ";" in ln and all(c in ln for c in _VECTOR_COLUMNS) for ln in lower[:20]
    ):
        return VECTOR_CSV
    first = lines[0][:60] if lines else "(empty file)"
    raise unsupported(path, f"a CSV file of unknown layout (first line {first!r})")


def _spy_header(lower_line: str) -> bool:
    cells = [c.strip() for c in lower_line.split(",")]
    return "arb id" in cells and "b1" in cells


class VehicleSpyCsv:
    """Frames of a Vehicle Spy CSV export, found by the header row's column names.

    Needs ``Arb ID`` and ``B1``..``Bn``; uses ``Abs Time(Sec)`` (or the first column whose
    name starts with ``time``/``abs time``), ``Xtd`` and ``Remote`` where present. Rows
    that are not frames (network events, blank ids) are counted in ``bad_lines``.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.bad_lines = 0
        self.bad_samples: list[tuple[int, str]] = []

    def __iter__(self) -> Iterator[can.Message]:
        with self.path.open("r", encoding="latin-1", newline="") as fh:
            rows = csv.reader(fh)
            cols: dict[str, int] | None = None
            for lineno, row in enumerate(rows, 1):
                cells = [c.strip() for c in row]
                if cols is None:
                    if _spy_header(",".join(cells).lower()):
                        cols = {c.lower(): i for i, c in enumerate(cells)}
                    continue
                msg = _spy_row(cells, cols)
                if msg is None:
                    if any(cells):
                        self.bad_lines += 1
                        if len(self.bad_samples) < 5:
                            self.bad_samples.append((lineno, ",".join(row)[:120]))
                    continue
                yield msg
        if cols is None:
            raise unsupported(self.path, VEHICLE_SPY_CSV, "no header row with 'Arb ID'")


def _cell(cells: list[str], cols: dict[str, int], name: str) -> str:
    i = cols.get(name)
    return cells[i] if i is not None and i < len(cells) else ""


def _time_column(cols: dict[str, int]) -> str | None:
    for name in cols:
        if name.startswith(("abs time", "time")):
            return name
    return None


def _spy_row(cells: list[str], cols: dict[str, int]) -> can.Message | None:
    ident = _cell(cells, cols, "arb id").lower().removeprefix("0x").removesuffix("h")
    try:
        arbitration_id = int(ident, 16)
    except ValueError:
        return None
    xtd = _cell(cells, cols, "xtd").lower()
    extended = xtd in ("t", "true", "1", "x", "y", "yes") if xtd else len(ident) > 3
    limit = 0x1FFFFFFF if extended else 0x7FF
    if arbitration_id > limit:
        return None
    data = bytearray()
    for k in range(1, 9):
        byte = _cell(cells, cols, f"b{k}")
        if not byte:
            break
        try:
            data.append(int(byte, 16))
        except ValueError:
            return None
        if data[-1] > 0xFF:
            return None
    tname = _time_column(cols)
    try:
        t = float(_cell(cells, cols, tname)) if tname else 0.0
    except ValueError:
        return None
    remote = _cell(cells, cols, "remote").lower() in ("t", "true", "1", "x")
    return can.Message(
        timestamp=t, arbitration_id=arbitration_id, is_extended_id=extended,
        is_remote_frame=remote, data=b"" if remote else bytes(data), check=False,
    )


class CountingTRCReader(TRCReader):
    """python-can's TRC reader, counting the records it does not turn into frames.

    ``non_data`` maps the record type (``ER`` error frame, ``ST`` status, ``EC`` error
    counter change, ``EV`` event, ``bus info`` in v1.0, or the v1.x type word) to a count.
    """

    def __init__(self, file: str | Path) -> None:
        super().__init__(file)
        self.non_data: Counter[str] = Counter()

    def _parse_line(self, line: str) -> can.Message | None:
        msg = super()._parse_line(line)
        if msg is None:
            self.non_data[self._record_type(line)] += 1
        return msg

    def _record_type(self, line: str) -> str:
        cols = line.split()
        try:
            if self.file_version in (TRCFileVersion.V2_0, TRCFileVersion.V2_1):
                return cols[self.columns["T"]]
            if self.file_version == TRCFileVersion.V1_1:
                return cols[2]
            if self.file_version == TRCFileVersion.V1_3:
                return cols[3]
            return "bus info" if len(cols) > 2 and cols[2] == "FFFFFFFF" else "other"
        except (IndexError, KeyError):
            return "unparsed"
