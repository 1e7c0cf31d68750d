"""How the virtual engine ECU honours TSC1 (Torque/Speed Control 1), like a real engine.

Pure logic, time as an argument. One request is kept per requester source address:

- override modes (SPN 695): 0 no override (hands control back), 1 speed control, 2 torque
  control, 3 speed/torque limit.
- control requests (modes 1 and 2) compete by override priority (SPN 897, 0 highest ...
  3 lowest); on a tie the requester that already has control keeps it. Any control
  request overrides the driver's pedal and cruise demand, except that a priority-3
  (lowest) torque request does not stop the driver from asking for more with the pedal
  (the usual rule for ACC/PCC-like systems).
- limit requests (mode 3) from every requester apply at once on top of whoever
  controls: the lowest torque limit and the lowest speed limit win.
- every request must be refreshed within ``timeout_s`` (default 90 ms); on silence the
  engine drops it, returns to driver/cruise control and records a :class:`Tsc1Fault`.
  With ``lockout_after_timeout`` the requester is then refused for the rest of the key
  cycle (one vendor's documented behaviour).
- message counter (SPN 4206) and checksum (SPN 4207) are checked when present: a repeated
  counter or a bad checksum is dropped and counted; 0xF in either field means "not
  available" and the frame is honoured without that check.

:meth:`Tsc1Arbiter.resolve` gives the :class:`replay.truck.engine.EngineDemand` for the
engine model: the override in force, the SPN 899 code to report while it is in force and
the source address of the controlling device (SPN 1483 in EEC1). The engine model runs
the speed governor, applies limits and lag, and falls back to the driver's mode when a
limit does not bind.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from replay.truck.engine import DemandSource, EngineDemand, TorqueMode

# SPN 899 codes the engine's TorqueMode does not name
ABS_CONTROL = 7
PTO_GOVERNOR = 3

# requester source address -> torque mode reported while it controls the engine
_MODE_BY_SA: dict[int, int] = {
    0x03: TorqueMode.TRANSMISSION,
    0x04: TorqueMode.TRANSMISSION,
    0x0B: ABS_CONTROL,
    0x0F: TorqueMode.BRAKING_SYSTEM,
    0x10: TorqueMode.BRAKING_SYSTEM,
}
# TSC1 control purpose (SPN 3350) -> torque mode, for other requesters
_MODE_BY_PURPOSE: dict[int, int] = {
    0: TorqueMode.PEDAL,
    1: TorqueMode.CRUISE,
    2: PTO_GOVERNOR,
    3: TorqueMode.ROAD_SPEED_GOVERNOR,
}

NA4 = 0xF  # a 4-bit field that is not available


@dataclass(frozen=True, slots=True)
class Tsc1Fault:
    """A recorded TSC1 fault (what a real engine stores as a diagnostic event)."""

    t: float
    sa: int
    kind: str  # "timeout"


@dataclass(slots=True)
class _Request:
    sa: int
    cmd: Tsc1Command
    t_first: float
    t_last: float


@dataclass(slots=True)
class Tsc1Counts:
    accepted: int = 0
    released: int = 0
    checksum: int = 0
    counter_repeat: int = 0
    counter_invalid: int = 0
    locked_out: int = 0
    wrong_destination: int = 0
    timeouts: int = 0


@dataclass(slots=True)
class Tsc1Arbiter:
    """Keeps the active TSC1 requests and resolves them against the driver's demand."""

    own_sa: int = 0x00
    timeout_s: float = 0.090
    lockout_after_timeout: bool = False
    counts: Tsc1Counts = field(default_factory=Tsc1Counts)
    faults: list[Tsc1Fault] = field(default_factory=list)
    _requests: dict[int, _Request] = field(default_factory=dict)
    _last_counter: dict[int, int] = field(default_factory=dict)
    _locked: set[int] = field(default_factory=set)
    _controller_sa: int | None = None

    # ------------------------------------------------------------------ receive
    def receive(
        self,
        t: float,
        sa: int,
        cmd: Tsc1Command,
        counter: int | None = None,
        checksum_ok: bool | None = None,
        da: int | None = None,
    ) -> bool:
        """Take one TSC1 frame (already decoded). Returns whether it was honoured.

        ``counter`` None or 0xF and ``checksum_ok`` None mean the field was not available.
        """
        if da is not None and da not in (self.own_sa, 0xFF):
            self.counts.wrong_destination += 1
            return False
        if sa in self._locked:
            self.counts.locked_out += 1
            return False
        if checksum_ok is False:
            self.counts.checksum += 1
            return False
        if counter is not None and counter != NA4:
            if counter > 7:
                self.counts.counter_invalid += 1
                return False
            if self._last_counter.get(sa) == counter:
                self.counts.counter_repeat += 1
                return False
            self._last_counter[sa] = counter
        self.expire(t)
        if cmd.mode == OverrideMode.NO_OVERRIDE:
            if self._requests.pop(sa, None) is not None:
                self.counts.released += 1
            if self._controller_sa == sa:
                self._controller_sa = None
            return True
        old = self._requests.get(sa)
        if old is None or old.cmd.mode != cmd.mode:
            self._requests[sa] = _Request(sa, cmd, t, t)
        else:
            old.cmd = cmd
            old.t_last = t
        self.counts.accepted += 1
        return True

    def expire(self, t: float) -> None:
        """Drop requests not refreshed within the timeout and record a fault for each."""
        for sa in [sa for sa, r in self._requests.items() if t - r.t_last > self.timeout_s]:
            del self._requests[sa]
            self.faults.append(Tsc1Fault(t, sa, "timeout"))
            self.counts.timeouts += 1
            self._last_counter.pop(sa, None)
            if self._controller_sa == sa:
                self._controller_sa = None
            if self.lockout_after_timeout:
                self._locked.add(sa)

    def key_cycle(self) -> None:
        """A new key cycle: forget requests, lockouts and counters (faults stay recorded)."""
        self._requests.clear()
        self._locked.clear()
        self._last_counter.clear()
        self._controller_sa = None

    @property
    def active(self) -> dict[int, Tsc1Command]:
        return {sa: r.cmd for sa, r in self._requests.items()}

    # ------------------------------------------------------------------ resolve
    def resolve(
        self, t: float, driver_pct: float, source: DemandSource, pedal_active: bool = False
    ) -> EngineDemand:
        """The engine demand at time t: the driver's/cruise demand ``driver_pct`` [% of
        reference torque] from ``source``, combined with the active TSC1 requests.

        The winning control request (speed or torque) becomes the override; torque limits
        of every mode-3 requester cap it (the lowest wins). With no control request the
        limits alone go to the engine as a speed/torque limit override. ``pedal_active``:
        the demand comes from the accelerator pedal, so the driver may out-ask a
        lowest-priority torque request. The engine (``replay.truck.engine``) runs the speed
        governor, applies the limits and reports the torque mode it ends up in.
        """
        if not self._requests:  # the usual case: nobody asks
            self._controller_sa = None
            return EngineDemand(driver_pct, source, controlling_sa=self.own_sa)
        self.expire(t)
        demand = EngineDemand(driver_pct=driver_pct, source=source, controlling_sa=self.own_sa)
        torque_lim: float | None = None
        speed_lim: float | None = None
        lim_sa = self.own_sa
        for r in self._requests.values():
            if r.cmd.mode != OverrideMode.SPEED_TORQUE_LIMIT:
                continue
            tq, sp = r.cmd.torque_pct, r.cmd.speed_rpm
            if tq is not None and (torque_lim is None or tq < torque_lim):
                torque_lim, lim_sa = tq, r.sa
            if sp is not None and (speed_lim is None or sp < speed_lim):
                speed_lim = sp
                if torque_lim is None:
                    lim_sa = r.sa
        winner = self._control_winner()
        self._controller_sa = None if winner is None else winner.sa
        if winner is not None:
            cmd = winner.cmd
            if (
                cmd.mode == OverrideMode.TORQUE_CONTROL
                and cmd.priority >= 3
                and pedal_active
                and cmd.torque_pct is not None
                and driver_pct > cmd.torque_pct
            ):
                winner = None  # the driver out-asks a lowest-priority torque request
        if winner is not None:
            cmd = winner.cmd
            demand.override = cmd.mode
            demand.speed_rpm = cmd.speed_rpm
            demand.torque_pct = cmd.torque_pct
            if cmd.mode == OverrideMode.TORQUE_CONTROL and torque_lim is not None:
                base = cmd.torque_pct if cmd.torque_pct is not None else driver_pct
                demand.torque_pct = min(base, torque_lim)
            demand.override_mode_code = int(self._mode_for(winner))
            demand.controlling_sa = winner.sa
        elif torque_lim is not None or speed_lim is not None:
            demand.override = OverrideMode.SPEED_TORQUE_LIMIT
            demand.torque_pct = torque_lim
            demand.speed_rpm = speed_lim
            demand.override_mode_code = int(TorqueMode.TORQUE_LIMITING)
            demand.controlling_sa = lim_sa
        return demand

    def _control_winner(self) -> _Request | None:
        best: _Request | None = None
        for r in self._requests.values():
            if r.cmd.mode not in (OverrideMode.SPEED_CONTROL, OverrideMode.TORQUE_CONTROL):
                continue
            if best is None:
                best = r
                continue
            # higher priority wins; on a tie the holder keeps control, else the earlier one
            if r.cmd.priority < best.cmd.priority or (
                r.cmd.priority == best.cmd.priority
                and (
                    r.sa == self._controller_sa
                    or (best.sa != self._controller_sa and r.t_first < best.t_first)
                )
            ):
                best = r
        return best

    @staticmethod
    def _mode_for(r: _Request) -> int:
        mode = _MODE_BY_SA.get(r.sa)
        if mode is not None:
            return int(mode)
        return int(_MODE_BY_PURPOSE.get(r.cmd.control_purpose, TorqueMode.OTHER))
