"""J1939-21 transport protocol, receive side: BAM and RTS/CTS reassembly.

Sessions are kept per source address (BAM, to the global address) and per source and
destination pair (RTS/CTS). The receiver watches every session on the bus; for sessions
addressed to ``own_address`` it also answers (CTS, end-of-message acknowledgement, abort)
by queueing frames in ``pending_tx`` for whoever owns the bus. Time is an argument.

Bounds, so hostile traffic (BAM floods, connection exhaustion, bogus CTS, sequence gaps)
never grows memory: at most ``max_sessions`` open sessions and ``max_per_source`` per
source address, messages of at most 1785 bytes (255 packets of 7), a bounded transmit
queue, and a fixed set of counters. Every rejected frame is counted by reason.

Timeouts (J1939-21): T1 750 ms between data packets, T2 1250 ms after a CTS until data,
T3 1250 ms after the last packet of a window until the next CTS / acknowledgement, T4
1050 ms after a CTS(0) "hold" until the next CTS. A session that passes its deadline is
dropped (and, if it was ours, aborted) the next time it or the table is touched.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum

from gateway.j1939 import pgns
from gateway.j1939.ids import GLOBAL_ADDRESS, build_id

MAX_SIZE = 1785  # bytes: 255 packets x 7
BYTES_PER_PACKET = 7

CM_RTS = 16
CM_CTS = 17
CM_EOMA = 19
CM_BAM = 32
CM_ABORT = 255

T1 = 0.750
T2 = 1.250
T3 = 1.250
T4 = 1.050

TP_PRIORITY = 7


class AbortReason(IntEnum):
    """TP.Conn_Abort reasons (J1939-21)."""

    BUSY = 1  # already in a session, cannot support another
    RESOURCES = 2  # system resources needed for another task
    TIMEOUT = 3
    CTS_DURING_TRANSFER = 4
    RETRANSMIT_LIMIT = 5
    UNEXPECTED_DT = 6
    BAD_SEQUENCE = 7
    DUPLICATE_SEQUENCE = 8
    TOO_LARGE = 9


class _State(IntEnum):
    WAIT_CTS = 0  # RTS/CTS: waiting for the responder's (next) CTS
    WAIT_DT = 1  # receiving data packets
    HOLD = 2  # responder sent CTS(0): connection held open


# Rejection reasons (frames dropped) and session events, all pre-declared so the
# counter dicts have a fixed size whatever the traffic.
REJECT_REASONS: tuple[str, ...] = (
    "bad_length",
    "bad_control",
    "bad_size",
    "too_large",
    "bad_packet_count",
    "bad_pgn",
    "bam_not_global",
    "rts_to_global",
    "session_limit",
    "source_session_limit",
    "cts_no_session",
    "cts_wrong_pgn",
    "bogus_cts",
    "cts_during_transfer",
    "dt_no_session",
    "dt_unexpected",
    "duplicate_dt",
    "sequence_gap",
    "dt_outside_window",
)
EVENTS: tuple[str, ...] = (
    "bam_started",
    "rts_started",
    "completed",
    "bam_replaced",
    "rts_replaced",
    "timeout",
    "aborted",
    "abort_no_session",
    "eoma",
    "eoma_incomplete",
    "dropped_gap",
    "tx_dropped",
)


@dataclass(frozen=True, slots=True)
class TpMessage:
    """A reassembled multi-packet message."""

    t: float  # time of the last data packet
    pgn: int
    sa: int
    da: int  # GLOBAL_ADDRESS (0xFF) for BAM
    data: bytes
    priority: int  # priority of the connection-management frame
    bam: bool


@dataclass(slots=True)
class _Session:
    bam: bool
    sa: int
    da: int
    pgn: int
    size: int
    packets: int
    priority: int
    started: float
    deadline: float
    buf: bytearray
    next_seq: int = 1  # next expected sequence number (all before it received)
    window_end: int = 0  # last sequence number allowed by the current CTS (RTS/CTS)
    max_per_cts: int = 255
    state: _State = _State.WAIT_DT
    own: bool = False  # we are the responder


@dataclass(slots=True)
class TpCounts:
    frames: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    events: dict[str, int] = field(default_factory=lambda: dict.fromkeys(EVENTS, 0))

    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def nonzero(self) -> dict[str, int]:
        out = {k: v for k, v in self.rejected.items() if v}
        out.update({k: v for k, v in self.events.items() if v})
        return out


def _cm_pgn(data: bytes) -> int:
    return data[5] | (data[6] << 8) | (data[7] << 16)


class TransportReceiver:
    """Reassembles TP.CM / TP.DT traffic into ``TpMessage``; bounded in memory and time."""

    def __init__(
        self,
        *,
        own_address: int | None = None,
        max_sessions: int = 32,
        max_per_source: int = 4,
        max_size: int = MAX_SIZE,
        cts_window: int = 16,
        t1: float = T1,
        t2: float = T2,
        t3: float = T3,
        t4: float = T4,
        tx_queue: int = 64,
    ) -> None:
        if not 1 <= max_size <= MAX_SIZE:
            raise ValueError(f"max_size must be 1..{MAX_SIZE}")
        if max_sessions < 1 or max_per_source < 1 or not 1 <= cts_window <= 255:
            raise ValueError("session bounds and CTS window must be positive (window <= 255)")
        self.own_address = own_address
        self.max_sessions = max_sessions
        self.max_per_source = max_per_source
        self.max_size = max_size
        self.cts_window = cts_window
        self.t1, self.t2, self.t3, self.t4 = t1, t2, t3, t4
        self._sessions: dict[int, _Session] = {}  # key sa<<8 | da
        self._per_source: dict[int, int] = {}
        self.pending_tx: deque[tuple[int, bytes]] = deque(maxlen=tx_queue)
        self.counts = TpCounts()

    # -- public ------------------------------------------------------------------------
    @property
    def active_sessions(self) -> int:
        return len(self._sessions)

    def buffered_bytes(self) -> int:
        """Bytes held by open sessions (bounded by max_sessions x max_size)."""
        return sum(len(s.buf) for s in self._sessions.values())

    def expire(self, t: float) -> int:
        """Drop every session whose deadline has passed; returns how many."""
        late = [k for k, s in self._sessions.items() if s.deadline < t]
        for key in late:
            self._timeout(key)
        return len(late)

    def feed(self, t: float, arbitration_id: int, data: bytes) -> TpMessage | None:
        """One TP.CM or TP.DT frame; returns the message it completes, if any."""
        self.counts.frames += 1
        pgn = (arbitration_id >> 8) & 0x3FF00
        sa = arbitration_id & 0xFF
        da = (arbitration_id >> 8) & 0xFF
        if pgn == pgns.TP_DT:
            return self._data(t, sa, da, data)
        if pgn == pgns.TP_CM:
            self._control(t, (arbitration_id >> 26) & 0x7, sa, da, data)
            return None
        self._reject("bad_pgn")
        return None

    # -- internals ---------------------------------------------------------------------
    def _reject(self, reason: str) -> None:
        self.counts.rejected[reason] += 1

    def _event(self, name: str) -> None:
        self.counts.events[name] += 1

    def _send(self, dest: int, data: bytes) -> None:
        if self.own_address is None:
            return
        if len(self.pending_tx) == self.pending_tx.maxlen:
            self._event("tx_dropped")
        self.pending_tx.append((build_id(TP_PRIORITY, pgns.TP_CM, self.own_address, dest), data))

    def _abort(self, s: _Session, reason: AbortReason) -> None:
        if s.own:
            self._send_abort(s.sa, reason, s.pgn)

    def _send_abort(self, dest: int, reason: AbortReason, pgn: int) -> None:
        """TP.Conn_Abort for ``pgn`` to ``dest`` (only when we are the destination)."""
        self._send(dest, bytes((CM_ABORT, reason, 0xFF, 0xFF, 0xFF,
                                pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16)))

    def _remove(self, key: int) -> _Session:
        s = self._sessions.pop(key)
        left = self._per_source[s.sa] - 1
        if left:
            self._per_source[s.sa] = left
        else:
            del self._per_source[s.sa]
        return s

    def _timeout(self, key: int) -> None:
        s = self._remove(key)
        self._event("timeout")
        self._abort(s, AbortReason.TIMEOUT)

    def _live(self, t: float, key: int) -> _Session | None:
        """The session under ``key`` unless it has timed out (then it is dropped)."""
        s = self._sessions.get(key)
        if s is not None and s.deadline < t:
            self._timeout(key)
            return None
        return s

    def _control(self, t: float, priority: int, sa: int, da: int, data: bytes) -> None:
        if len(data) != 8:
            self._reject("bad_length")
            return
        control = data[0]
        if control in (CM_BAM, CM_RTS):
            self._announce(t, priority, sa, da, data, bam=control == CM_BAM)
        elif control == CM_CTS:
            self._cts(t, sa, da, data)
        elif control == CM_EOMA:
            s = self._live(t, (da << 8) | sa)
            if s is None or s.bam:
                self._event("eoma")
            else:
                self._remove((da << 8) | sa)
                self._event("eoma_incomplete")
        elif control == CM_ABORT:
            for key in ((sa << 8) | da, (da << 8) | sa):
                s = self._sessions.get(key)
                if s is not None and not s.bam:
                    self._remove(key)
                    self._event("aborted")
                    return
            self._event("abort_no_session")
        else:
            self._reject("bad_control")

    def _announce(
        self, t: float, priority: int, sa: int, da: int, data: bytes, *, bam: bool
    ) -> None:
        if bam and da != GLOBAL_ADDRESS:
            self._reject("bam_not_global")
            return
        if not bam and da == GLOBAL_ADDRESS:
            self._reject("rts_to_global")
            return
        size = data[1] | (data[2] << 8)
        packets = data[3]
        pgn = _cm_pgn(data)
        own = not bam and self.own_address is not None and da == self.own_address
        if size == 0:
            self._reject("bad_size")
            return
        if size > self.max_size:
            self._reject("too_large")
            if own:
                self._send_abort(sa, AbortReason.TOO_LARGE, pgn)
            return
        if packets != (size + BYTES_PER_PACKET - 1) // BYTES_PER_PACKET:
            self._reject("bad_packet_count")
            return
        if pgn > 0x3FFFF or pgn in (pgns.TP_CM, pgns.TP_DT):
            self._reject("bad_pgn")
            return
        key = (sa << 8) | da
        if key in self._sessions:
            self._remove(key)
            self._event("bam_replaced" if bam else "rts_replaced")
        if len(self._sessions) >= self.max_sessions:
            self.expire(t)
            if len(self._sessions) >= self.max_sessions:
                self._reject("session_limit")
                if own:
                    self._send_abort(sa, AbortReason.RESOURCES, pgn)
                return
        if self._per_source.get(sa, 0) >= self.max_per_source:
            self.expire(t)
            if self._per_source.get(sa, 0) >= self.max_per_source:
                self._reject("source_session_limit")
                if own:
                    self._send_abort(sa, AbortReason.BUSY, pgn)
                return
        s = _Session(
            bam=bam,
            sa=sa,
            da=da,
            pgn=pgn,
            size=size,
            packets=packets,
            priority=priority,
            started=t,
            deadline=t + (self.t1 if bam else self.t3),
            buf=bytearray(packets * BYTES_PER_PACKET),
            state=_State.WAIT_DT if bam else _State.WAIT_CTS,
            max_per_cts=255 if bam else (data[4] or 255),
            own=own,
        )
        self._sessions[key] = s
        self._per_source[sa] = self._per_source.get(sa, 0) + 1
        self._event("bam_started" if bam else "rts_started")
        if bam:
            s.window_end = packets
        elif own:
            self._grant(t, s)

    def _grant(self, t: float, s: _Session) -> None:
        """As responder: send a CTS for the next window of packets."""
        count = min(s.packets - s.next_seq + 1, s.max_per_cts, self.cts_window)
        s.window_end = s.next_seq + count - 1
        s.state = _State.WAIT_DT
        s.deadline = t + self.t2
        pgn = s.pgn
        self._send(
            s.sa,
            bytes(
                (CM_CTS, count, s.next_seq, 0xFF, 0xFF, pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16)
            ),
        )

    def _cts(self, t: float, sa: int, da: int, data: bytes) -> None:
        # A CTS goes from the responder (SA) to the originator (DA).
        key = (da << 8) | sa
        s = self._live(t, key)
        if s is None or s.bam:
            self._reject("cts_no_session")
            return
        if _cm_pgn(data) != s.pgn:
            self._reject("cts_wrong_pgn")
            return
        count, next_seq = data[1], data[2]
        if count == 0:
            s.state = _State.HOLD
            s.deadline = t + self.t4
            return
        if s.state == _State.WAIT_DT and s.next_seq <= s.window_end:
            self._reject("cts_during_transfer")
            return
        if not 1 <= next_seq <= s.next_seq or next_seq + count - 1 > s.packets:
            self._reject("bogus_cts")
            return
        s.next_seq = next_seq
        s.window_end = next_seq + count - 1
        s.state = _State.WAIT_DT
        s.deadline = t + self.t2

    def _data(self, t: float, sa: int, da: int, data: bytes) -> TpMessage | None:
        key = (sa << 8) | da
        s = self._live(t, key)
        if s is None:
            self._reject("dt_no_session")
            return None
        n = len(data)
        seq = data[0] if n else 0
        if n < 2 or (n != 8 and seq != s.packets):
            self._reject("bad_length")
            return None
        if s.state != _State.WAIT_DT:
            self._reject("dt_unexpected")
            if s.own:
                self._abort(s, AbortReason.UNEXPECTED_DT)
                self._remove(key)
            return None
        if seq != s.next_seq:
            if 1 <= seq < s.next_seq:
                self._reject("duplicate_dt")
                return None
            if not s.bam and seq > s.window_end:
                self._reject("dt_outside_window")
                return None
            self._reject("sequence_gap")
            self._event("dropped_gap")
            self._abort(s, AbortReason.BAD_SEQUENCE)
            self._remove(key)
            return None
        offset = (seq - 1) * BYTES_PER_PACKET
        chunk = data[1:8]
        s.buf[offset : offset + len(chunk)] = chunk
        s.next_seq = seq + 1
        if seq == s.packets:
            if n - 1 < s.size - offset:
                self._reject("bad_length")  # last packet too short for the announced size
                self._remove(key)
                return None
            self._remove(key)
            self._event("completed")
            if s.own:
                pgn = s.pgn
                self._send(
                    sa,
                    bytes(
                        (
                            CM_EOMA,
                            s.size & 0xFF,
                            s.size >> 8,
                            s.packets,
                            0xFF,
                            pgn & 0xFF,
                            (pgn >> 8) & 0xFF,
                            pgn >> 16,
                        )
                    ),
                )
            return TpMessage(t, s.pgn, sa, s.da, bytes(s.buf[: s.size]), s.priority, s.bam)
        if seq == s.window_end and not s.bam:
            s.state = _State.WAIT_CTS
            s.deadline = t + self.t3
            if s.own:
                self._grant(t, s)
        else:
            s.deadline = t + self.t1
        return None
