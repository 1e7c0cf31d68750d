"""Bus-health supervision: is the bus carrying what the truck's own nodes send?

``BusHealth.on_frame(t, arbitration_id, known)`` counts every received frame in fixed
windows of ``window_s``; at the end of each window the rates are compared with limits
derived from what a truck's nodes send (the reference truck, ``normal.log``: at most
100 frames/s per identifier, about 760 frames/s in all, no high-priority frame of an
unknown PGN, no error frames):

* ``max_id_fps``: frames/s of one identifier (the fastest J1939 message is 10 ms);
* ``max_total_fps``: frames/s in all;
* ``max_unknown_hp_fps``: frames/s at priority 0-2 whose PGN the DBC does not define;
* ``max_error_fps``: error frames/s;
* ``max_ids``: distinct identifiers in one window (random-identifier fuzzing); the per-ID
  table is bounded by it, so memory stays bounded whatever the traffic.

A window over any limit makes the bus *flooded* (``flooded``, with ``detail`` naming
the limit and the identifier); it is normal again after one full window within every
limit. The supervisor then waits ``reengage_after_s`` as after any other condition.
Time is an argument; no clocks here. The per-frame work is one dict update by integer.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class BusHealthConfig:
    window_s: float = 0.5
    max_id_fps: float = 250.0  # 2.5x the fastest message (10 ms)
    max_total_fps: float = 1400.0  # normal.log peaks at 755/s; 250 kbit/s carries ~1850/s
    max_unknown_hp_fps: float = 20.0
    max_error_fps: float = 10.0
    max_ids: int = 600  # normal.log has about 60 identifiers

    def __post_init__(self) -> None:
        if not (self.window_s > 0 and self.max_id_fps > 0 and self.max_total_fps > 0
                and self.max_unknown_hp_fps >= 0 and self.max_error_fps >= 0
                and self.max_ids > 0):
            raise ValueError(f"invalid BusHealthConfig: {self}")


@dataclass(slots=True)
class BusHealthCounts:
    windows: int = 0
    flooded_windows: int = 0
    floods: int = 0  # normal -> flooded transitions
    error_frames: int = 0


class BusHealth:
    """Frame rates per identifier and in all, against limits (see the module docstring)."""

    def __init__(self, config: BusHealthConfig | None = None) -> None:
        self.config = c = config or BusHealthConfig()
        self._lim_id = int(c.max_id_fps * c.window_s)
        self._lim_total = int(c.max_total_fps * c.window_s)
        self._lim_hp = int(c.max_unknown_hp_fps * c.window_s)
        self._lim_err = int(c.max_error_fps * c.window_s)
        self._start: float | None = None
        self._per_id: dict[int, int] = {}
        self._total = 0
        self._hp = 0
        self._err = 0
        self._ids_overflow = False
        self.flooded = False
        self.detail = ""
        self.since: float | None = None  # start of the current flood
        self.counts = BusHealthCounts()

    def on_frame(self, t: float, arbitration_id: int, known: bool) -> None:
        """One received data frame (``known``: its PGN is in the DBC)."""
        self._roll(t)
        self._total += 1
        per = self._per_id
        n = per.get(arbitration_id)
        if n is not None:
            per[arbitration_id] = n + 1
        elif len(per) < self.config.max_ids:
            per[arbitration_id] = 1
        else:
            self._ids_overflow = True
        if not known and (arbitration_id >> 26) < 3:
            self._hp += 1

    def on_error_frame(self, t: float) -> None:
        self._roll(t)
        self._err += 1
        self.counts.error_frames += 1

    def poll(self, t: float) -> bool:
        """Close windows that ended by ``t``; True while flooded."""
        self._roll(t)
        return self.flooded

    def _roll(self, t: float) -> None:
        start = self._start
        if start is None:
            self._start = t
            return
        w = self.config.window_s
        if t < start + w:
            return
        self._close(start)
        # windows without any frame since: a quiet bus is a normal one
        gaps = int((t - start) // w)
        if gaps > 1:
            self._close(start + w)
        self._start = start + gaps * w

    def _close(self, start: float) -> None:
        self.counts.windows += 1
        why = self._verdict()
        self._per_id.clear()
        self._total = self._hp = self._err = 0
        self._ids_overflow = False
        if why:
            self.counts.flooded_windows += 1
            if not self.flooded:
                self.counts.floods += 1
                self.since = start
            self.flooded, self.detail = True, why
        elif self.flooded:
            self.flooded, self.detail, self.since = False, "", None

    def _verdict(self) -> str:
        w = self.config.window_s
        if self._total > self._lim_total:
            return f"{self._total / w:.0f} frames/s in all"
        if self._per_id:
            aid, n = max(self._per_id.items(), key=lambda kv: kv[1])
            if n > self._lim_id:
                return f"{n / w:.0f} frames/s of ID 0x{aid:08X}"
        if self._ids_overflow:
            return f"more than {self.config.max_ids} identifiers in {w:g} s"
        if self._hp > self._lim_hp:
            return f"{self._hp / w:.0f} frames/s of unknown high-priority traffic"
        if self._err > self._lim_err:
            return f"{self._err / w:.0f} error frames/s"
        return ""

    def status(self) -> dict[str, object]:
        return {"bus_flooded": self.flooded, "bus_flood_detail": self.detail or None,
                "bus_floods": self.counts.floods}
