"""Frames -> decoded messages and ``VehicleState``: the J1939 decoder.

``FrameDecoder.decode(t, arbitration_id, data)`` parses the identifier, finds the message
by PGN (whatever the priority and source address), extracts every signal with N/A and
error values as ``None``, reassembles multi-packet messages (TP.CM / TP.DT), verifies
TSC1 checksums, and updates ``state`` from trusted sources (``TrustConfig``). A value that
is missing in a frame from one source never overwrites a valid value from another.
Every frame is counted once: decoded, unknown PGN, transport, or rejected by reason.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gateway.j1939 import pgns
from gateway.j1939.ids import ID_MASK, PDU2_MIN_PF, build_id
from gateway.j1939.pgn_table import CompiledMessage, PgnTable
from gateway.j1939.transport import TpMessage, TransportReceiver
from gateway.j1939.trust import TrustConfig
from gateway.j1939.tsc1 import checksum_status
from gateway.j1939.validity import ValidityTracker
from gateway.state import Value, VehicleState

if TYPE_CHECKING:
    import can

__all__ = [
    "DecodeCounts",
    "DecodedMessage",
    "FrameDecoder",
    "TrustConfig",
]

KMH_TO_MPS = 1.0 / 3.6

# (PGN, signal, VehicleState field, factor, signal added before scaling or None)
STATE_MAP: tuple[tuple[int, str, str, float, str | None], ...] = (
    (pgns.EEC1, "EngineSpeed", "engine_speed_rpm", 1.0, None),
    (
        pgns.EEC1,
        "ActualEnginePercentTorque",
        "actual_torque_pct",
        1.0,
        "ActualEnginePercentTorqueFractional",
    ),
    (pgns.EEC1, "DriversDemandEnginePercentTorque", "drivers_demand_torque_pct", 1.0, None),
    (pgns.EEC1, "EngineTorqueMode", "torque_mode", 1.0, None),
    (pgns.EEC1, "SourceAddressOfControllingDevice", "controlling_sa", 1.0, None),
    (pgns.EEC2, "AcceleratorPedalPosition1", "accel_pedal_pct", 1.0, None),
    (pgns.EEC2, "EnginePercentLoadAtCurrentSpeed", "engine_load_pct", 1.0, None),
    (pgns.CCVS1, "WheelBasedVehicleSpeed", "wheel_speed_mps", KMH_TO_MPS, None),
    (pgns.CCVS1, "BrakeSwitch", "brake_switch", 1.0, None),
    (pgns.CCVS1, "ClutchSwitch", "clutch_switch", 1.0, None),
    (pgns.CCVS1, "ParkingBrakeSwitch", "parking_brake", 1.0, None),
    (pgns.CCVS1, "CruiseControlActive", "cruise_active", 1.0, None),
    (pgns.CCVS1, "CruiseControlSetSpeed", "cruise_set_speed_mps", KMH_TO_MPS, None),
    (pgns.LFE1, "EngineFuelRate", "fuel_rate_lph", 1.0, None),
    (pgns.VDHR, "HighResolutionTotalVehicleDistance", "total_distance_m", 1.0, None),
    (pgns.ETC2, "TransmissionCurrentGear", "current_gear", 1.0, None),
    (pgns.ETC2, "TransmissionSelectedGear", "selected_gear", 1.0, None),
    (pgns.ETC2, "TransmissionActualGearRatio", "gear_ratio", 1.0, None),
    (pgns.VDS, "Altitude", "altitude_m", 1.0, None),
    (pgns.VDS, "Pitch", "pitch_deg", 1.0, None),
    (pgns.EC1, "EngineReferenceTorque", "reference_torque_nm", 1.0, None),
    (pgns.EBC1, "BrakePedalPosition", "brake_pedal_pct", 1.0, None),
    (pgns.EBC1, "AntiLockBrakingActive", "abs_active", 1.0, None),
    (pgns.EBC1, "EBSBrakeSwitch", "ebs_brake_switch", 1.0, None),
    (pgns.EBC1, "EngineRetarderSelection", "engine_retarder_selection_pct", 1.0, None),
    (pgns.ETC1, "TransmissionShiftInProcess", "shift_in_process", 1.0, None),
    (pgns.ETC1, "TransmissionDrivelineEngaged", "driveline_engaged", 1.0, None),
    (pgns.ETC1, "TorqueConverterLockupEngaged", "torque_converter_lockup", 1.0, None),
    (pgns.ETC1, "TransmissionOutputShaftSpeed", "output_shaft_rpm", 1.0, None),
    (pgns.ETC1, "TransmissionInputShaftSpeed", "input_shaft_rpm", 1.0, None),
    (pgns.ERC1, "ActualRetarderPercentTorque", "retarder_torque_pct", 1.0, None),
    (pgns.ERC1, "RetarderSelectionNonEngine", "retarder_selection_pct", 1.0, None),
    (pgns.AMB, "BarometricPressure", "barometric_pressure_kpa", 1.0, None),
    (pgns.AMB, "AmbientAirTemperature", "ambient_temp_c", 1.0, None),
    (pgns.CVW, "GrossCombinationVehicleWeight", "gross_combination_weight_kg", 1.0, None),
    (pgns.CVW, "PoweredVehicleWeight", "powered_vehicle_weight_kg", 1.0, None),
    (pgns.EEC3, "NominalFrictionPercentTorque", "nominal_friction_pct", 1.0, None),
    (pgns.ET1, "EngineCoolantTemperature", "coolant_temp_c", 1.0, None),
    (pgns.IC1, "EngineIntakeManifold1Pressure", "intake_manifold_kpa", 1.0, None),
    (pgns.VEP1, "BatteryPotentialPowerInput1", "battery_voltage_v", 1.0, None),
)


@dataclass(slots=True)
class DecodedMessage:
    """One decoded J1939 message (a frame, or a reassembled multi-packet message)."""

    t: float
    arbitration_id: int
    pgn: int
    sa: int
    da: int | None
    name: str
    signals: dict[str, float | None]
    checksum_ok: bool | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "t": self.t,
            "id": self.arbitration_id,
            "pgn": self.pgn,
            "sa": self.sa,
            "da": self.da,
            "name": self.name,
            "signals": self.signals,
        }
        if self.pgn == pgns.TSC1:
            out["checksum_ok"] = self.checksum_ok
        return out


FRAME_REJECTS: tuple[str, ...] = (
    "not_extended",
    "bad_id",
    "empty",
    "too_long",
    "error_frame",
    "remote_frame",
    "short",  # DLC below the parameter group's length (J1939-21: malformed)
)
DM1_LAMPS: tuple[tuple[str, str], ...] = (  # DM1 signal -> combined VehicleState field
    ("ProtectLampStatus", "protect_lamp"),
    ("AmberWarningLampStatus", "amber_warning_lamp"),
    ("RedStopLampStatus", "red_stop_lamp"),
    ("MalfunctionIndicatorLampStatus", "malfunction_lamp"),
)
DM1_STALE_S = 3.0  # three missed 1 s DM1 broadcasts
DM1_SOURCES_KEPT = 254  # one entry per source address at most


@dataclass(slots=True)
class DecodeCounts:
    """Every frame lands in exactly one of decoded, unknown_pgn, transport, rejected."""

    frames: int = 0
    decoded: int = 0  # single-frame messages decoded
    unknown_pgn: int = 0  # single frames whose PGN the DBC does not define
    transport: int = 0  # TP.CM / TP.DT frames (see transport counts for their fate)
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FRAME_REJECTS, 0))
    reassembled: int = 0  # multi-packet messages completed
    reassembled_decoded: int = 0
    reassembled_unknown_pgn: int = 0
    checksum_failed: int = 0  # decoded TSC1 whose checksum did not verify
    short_by_pgn: dict[int, int] = field(default_factory=dict)  # "short" rejects per PGN

    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def accounted(self) -> int:
        return self.decoded + self.unknown_pgn + self.transport + self.rejected_total()

    @property
    def messages(self) -> int:
        """Decoded messages: single frames plus reassembled ones."""
        return self.decoded + self.reassembled_decoded

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "decoded": self.decoded,
            "unknown_pgn": self.unknown_pgn,
            "transport": self.transport,
            "rejected": {k: v for k, v in self.rejected.items() if v},
            "reassembled": self.reassembled,
            "reassembled_decoded": self.reassembled_decoded,
            "reassembled_unknown_pgn": self.reassembled_unknown_pgn,
            "checksum_failed": self.checksum_failed,
            "short_by_pgn": {str(k): v for k, v in sorted(self.short_by_pgn.items())},
            "messages": self.messages,
        }


class _Updater:
    """Writes one decoded signal into one VehicleState field."""

    __slots__ = ("add_index", "factor", "getter", "index")

    def __init__(self, index: int, getter: Any, factor: float, add_index: int) -> None:
        self.index = index
        self.getter = getter  # slot descriptor's __get__: state -> Value
        self.factor = factor
        self.add_index = add_index


class _Route:
    """What a PGN does to the state: trusted sources and field updaters."""

    __slots__ = ("allowed", "updaters")

    def __init__(self, allowed: frozenset[int] | None, updaters: tuple[_Updater, ...]) -> None:
        self.allowed = allowed
        self.updaters = updaters


class FrameDecoder:
    """J1939 frames -> ``DecodedMessage`` and in-place ``VehicleState`` updates."""

    def __init__(
        self,
        dbc_path: Path | None = None,
        trust: TrustConfig | None = None,
        state: VehicleState | None = None,
        *,
        table: PgnTable | None = None,
        transport: TransportReceiver | None = None,
        validity: ValidityTracker | None = None,
    ) -> None:
        self.table = table if table is not None else PgnTable.load(dbc_path)
        self.trust = trust if trust is not None else TrustConfig.default()
        self.state = state if state is not None else VehicleState()
        self.transport = transport if transport is not None else TransportReceiver()
        self.validity = (
            validity
            if validity is not None
            else ValidityTracker((m.pgn, m.name, m.cycle_time_s) for m in self.table)
        )
        self.counts = DecodeCounts()
        self._by_pgn = self.table.by_pgn
        self._routes = self._build_routes()
        self._dm1 = self._by_pgn.get(pgns.DM1)
        self._dm1_lamps: tuple[tuple[int, Any], ...] = ()
        if self._dm1 is not None:
            slots = type(self.state).__dict__
            self._dm1_lamps = tuple((self._dm1.index(sig), slots[attr].__get__)
                                    for sig, attr in DM1_LAMPS if sig in self._dm1.names)
        self._dm1_by_sa: dict[int, tuple[float, tuple[float | None, ...]]] = {}

    def _build_routes(self) -> dict[int, _Route]:
        slots = type(self.state).__dict__
        updaters: dict[int, list[_Updater]] = {}
        for pgn, signal, attr, factor, add in STATE_MAP:
            msg = self.table.get(pgn)
            if msg is None or signal not in msg.names:
                continue  # a custom DBC without this signal: nothing to update
            add_index = msg.index(add) if add is not None and add in msg.names else -1
            getter = slots[attr].__get__
            updaters.setdefault(pgn, []).append(
                _Updater(msg.index(signal), getter, factor, add_index)
            )
        routes: dict[int, _Route] = {}
        for msg in self.table:
            if self.trust.listed(msg.pgn):
                allowed = self.trust.sources[msg.pgn]
            elif msg.pgn in updaters:
                allowed = frozenset()  # state-bearing but trusted from nobody
            else:
                allowed = None  # no state: freshness from any source
            routes[msg.pgn] = _Route(allowed, tuple(updaters.get(msg.pgn, ())))
        return routes

    # -- decoding ----------------------------------------------------------------------
    def decode(
        self, t: float, arbitration_id: int, data: bytes, is_extended: bool = True
    ) -> DecodedMessage | None:
        """Decode one frame; None for unknown PGN, rejected, or TP not completing."""
        counts = self.counts
        counts.frames += 1
        if not is_extended:
            counts.rejected["not_extended"] += 1
            return None
        if not 0 <= arbitration_id <= ID_MASK:
            counts.rejected["bad_id"] += 1
            return None
        n = len(data)
        if n == 0:
            counts.rejected["empty"] += 1
            return None
        if n > 8:
            counts.rejected["too_long"] += 1
            return None
        self.state.t = t
        if ((arbitration_id >> 16) & 0xFF) < PDU2_MIN_PF:
            pgn = (arbitration_id >> 8) & 0x3FF00
            if pgn == pgns.TP_CM or pgn == pgns.TP_DT:
                counts.transport += 1
                done = self.transport.feed(t, arbitration_id, data)
                return None if done is None else self._reassembled(done)
            da: int | None = (arbitration_id >> 8) & 0xFF
        else:
            pgn = (arbitration_id >> 8) & 0x3FFFF
            da = None
        msg = self._by_pgn.get(pgn)
        if msg is None:
            counts.unknown_pgn += 1
            return None
        if n < msg.length <= 8:
            # a single-frame parameter group with a shorter DLC is malformed (J1939-21):
            # rejected, counted per PGN, never decoded (no request, no freshness)
            counts.rejected["short"] += 1
            short = counts.short_by_pgn
            short[pgn] = short.get(pgn, 0) + 1
            return None
        counts.decoded += 1
        return self._emit(t, arbitration_id, pgn, arbitration_id & 0xFF, da, msg, data)

    def _reassembled(self, tp: TpMessage) -> DecodedMessage | None:
        counts = self.counts
        counts.reassembled += 1
        msg = self._by_pgn.get(tp.pgn)
        if msg is None:
            counts.reassembled_unknown_pgn += 1
            return None
        counts.reassembled_decoded += 1
        da = tp.da if msg.pdu1 else None
        arbitration_id = build_id(tp.priority, tp.pgn, tp.sa, da)
        return self._emit(tp.t, arbitration_id, tp.pgn, tp.sa, da, msg, tp.data)

    def _emit(
        self,
        t: float,
        arbitration_id: int,
        pgn: int,
        sa: int,
        da: int | None,
        msg: CompiledMessage,
        data: bytes,
    ) -> DecodedMessage:
        values = msg.extract(data)
        route = self._routes[pgn]
        allowed = route.allowed
        if allowed is None or sa in allowed:
            self.validity.seen(pgn, t)
            if route.updaters:
                self._update(route.updaters, values, t, sa)
            if msg is self._dm1:
                self._update_lamps(values, t, sa)
        checksum_ok = None
        if pgn == pgns.TSC1:
            checksum_ok = checksum_status(arbitration_id, data)
            if checksum_ok is False:
                self.counts.checksum_failed += 1
        return DecodedMessage(
            t,
            arbitration_id,
            pgn,
            sa,
            da,
            msg.name,
            dict(zip(msg.names, values, strict=True)),
            checksum_ok,
        )

    def _update(
        self, updaters: tuple[_Updater, ...], values: list[float | None], t: float, sa: int
    ) -> None:
        state = self.state
        for u in updaters:
            target: Value = u.getter(state)
            v = values[u.index]
            if v is None:
                # missing from this source: only clears a value this source had set
                if target.sa == sa or target.value is None:
                    target.value = None
                    target.t = t
                    target.sa = sa
                continue
            if u.add_index >= 0:
                extra = values[u.add_index]
                if extra is not None:
                    v += extra
            target.value = v * u.factor if u.factor != 1.0 else float(v)
            target.t = t
            target.sa = sa

    def _update_lamps(self, values: list[float | None], t: float, sa: int) -> None:
        """DM1 lamps combined over every source: each ECU reports only its own, so a lamp
        is on (1) while any source's latest DM1 says on, off (0) when a source says off
        and none says on, None when no source reports it. A source's report counts for
        DM1_STALE_S after its latest DM1 (J1939-73 broadcasts DM1 once a second): a lamp
        from a source that went silent (or one stray frame) does not latch for ever."""
        by_sa = self._dm1_by_sa
        for old in [a for a, (ta, _) in by_sa.items() if ta < t - DM1_STALE_S]:
            del by_sa[old]
        if sa in by_sa or len(by_sa) < DM1_SOURCES_KEPT:
            by_sa[sa] = (t, tuple(values[i] for i, _ in self._dm1_lamps))
        state = self.state
        for k, (_, getter) in enumerate(self._dm1_lamps):
            seen = [v[k] for _, v in by_sa.values() if v[k] is not None]
            target: Value = getter(state)
            target.value = None if not seen else float(max(seen))
            target.t = t
            target.sa = sa

    def decode_message(self, msg: can.Message) -> DecodedMessage | None:
        """``decode`` for a python-can Message (error and remote frames are rejected)."""
        if msg.is_error_frame or msg.is_remote_frame:
            self.counts.frames += 1
            self.counts.rejected["error_frame" if msg.is_error_frame else "remote_frame"] += 1
            return None
        return self.decode(msg.timestamp, msg.arbitration_id, msg.data, msg.is_extended_id)

    def decode_all(self, messages: Iterable[can.Message]) -> list[DecodedMessage]:
        out: list[DecodedMessage] = []
        for m in messages:
            d = self.decode_message(m)
            if d is not None:
                out.append(d)
        return out

    def counts_dict(self) -> dict[str, Any]:
        """Frame counts plus transport-protocol counts (for summaries and logs)."""
        out = self.counts.as_dict()
        out["transport_detail"] = self.transport.counts.nonzero()
        return out
