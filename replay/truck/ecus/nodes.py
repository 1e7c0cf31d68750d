"""Virtual J1939 ECUs of the simulated truck: what they broadcast and how they listen.

Like the reference truck (``../shared/data/j1939-logs/normal.log``):

- engine ECU, SA 0x00: claims its address (J1939-81) and waits 250 ms, then sends
  EEC1 (20 ms by default, 10-20 ms), EEC2 (50 ms), LFE1 (100 ms), CCVS1 with the wheel
  speed and the cruise state (100 ms; brake and clutch switch N/A, as on that truck),
  VDHR (1 s) and EC1 by BAM every 5 s; honours TSC1 (see ``replay.truck.ecus.tsc1``).
- transmission ECU, SA 0x03: ETC2 (100 ms), current gear 0 (neutral) while shifting.
- cab controller, SA 0x31: CCVS1 with the brake, clutch and parking brake switches and
  the wheel speed N/A (100 ms).
- navigation unit, SA 0x1C: VDS with altitude, pitch and GPS speed (100 ms).

Values are quantised as the DBC says (``replay.truck.ecus.frames``) with realistic sensor
noise (crank speed jitter, wheel speed ripple, fuel rate, GPS altitude); fields a real
truck does not fill are sent as N/A. A frame is ``Frame(t, arbitration_id, data)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gateway.j1939 import pgns
from gateway.j1939.address_claim import Name, address_claimed_frame
from gateway.j1939.ids import build_id
from gateway.j1939.tsc1 import encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from replay.truck.ecus.frames import packer
from replay.truck.ecus.safety_frames import SafetyFrames
from replay.truck.params import TruckParams
from replay.truck.plant import PlantState

KMH_PER_MPS = 3.6
ENGINE_SA = 0x00
TRANSMISSION_SA = 0x03
CAB_SA = 0x31
NAV_SA = 0x1C
CLAIM_WAIT_S = 0.25  # J1939-81: wait after claiming before other traffic
BAM_PACKET_GAP_S = 0.05  # J1939-21: 50-200 ms between BAM data packets


class Frame(NamedTuple):
    """One CAN frame the rig sends: bus time [s], 29-bit identifier, payload."""

    t: float
    arbitration_id: int
    data: bytes


@dataclass(frozen=True, slots=True)
class EcuConfig:
    """Rates, addresses and noise of the virtual ECUs."""

    eec1_period_s: float = 0.020
    eec2_period_s: float = 0.050
    lfe1_period_s: float = 0.100
    ccvs1_period_s: float = 0.100
    etc2_period_s: float = 0.100
    vds_period_s: float = 0.100
    vdhr_period_s: float = 1.0
    ec1_period_s: float = 5.0
    cab_ccvs1: bool = True  # the cab controller's CCVS1 (brake/clutch switches)
    # the transmission asks the engine for speed control by TSC1 (10 ms) while it shifts
    # and releases it afterwards, counter/checksum N/A as the reference truck's does
    transmission_tsc1: bool = True
    # the brake, transmission, retarder, diagnostic and world-condition messages
    safety_frames: bool = True
    noise: bool = True
    seed: int = 0
    odometer0_m: float = 412_345_000.0  # the truck's total distance at key-on
    # 1-sigma sensor noise
    rpm_sigma: float = 1.5
    torque_sigma_pct: float = 0.4
    speed_sigma_mps: float = 0.025
    fuel_sigma_rel: float = 0.01
    altitude_sigma_m: float = 0.5
    pitch_sigma_deg: float = 0.12
    # the trip's world as the ECUs report it (``replay.truck.world.TripConditions``):
    # LFE1's fuel rate is the true rate x this scale (an ECU's report is off by -5..+7 %);
    # the engine's own gross-mass estimate (CVW, PGN 65136) and ambient temperature /
    # barometric pressure (AMB, PGN 65269) for the ECUs to broadcast (None: not known)
    fuel_rate_scale: float = 1.0
    gross_mass_estimate_kg: float | None = None
    ambient_c: float | None = None
    baro_kpa: float | None = None


class _Noise:
    """Cheap seeded standard normals for the hot loop (drawn in blocks)."""

    __slots__ = ("_buf", "_i", "_rng", "enabled")

    def __init__(self, seed: int, enabled: bool) -> None:
        self._rng = np.random.default_rng(seed)
        self.enabled = enabled
        self._buf: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        if not self.enabled:
            return 0.0
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(4096).tolist()
            self._i = 0
        x = self._buf[self._i]
        self._i += 1
        return x


class _Periodic:
    """A periodic message: next due time and period."""

    __slots__ = ("arbitration_id", "next_t", "period")

    def __init__(self, arbitration_id: int, period: float, phase: float) -> None:
        self.arbitration_id = arbitration_id
        self.period = period
        self.next_t = phase


def bam_frames(
    t: float,
    pgn: int,
    payload: bytes,
    sa: int,
    priority: int = 7,
    gap_s: float = BAM_PACKET_GAP_S,
) -> list[Frame]:
    """A J1939-21 broadcast announce (TP.CM BAM) and its TP.DT packets, spaced ``gap_s``.

    The last packet is padded with 0xFF. Raises ValueError beyond 1785 bytes.
    """
    n = len(payload)
    if not 9 <= n <= 1785:
        raise ValueError(f"BAM carries 9..1785 bytes, got {n}")
    packets = (n + 6) // 7
    cm_id = build_id(priority, pgns.TP_CM, sa, 0xFF)
    dt_id = build_id(priority, pgns.TP_DT, sa, 0xFF)
    cm = bytes((0x20, n & 0xFF, n >> 8, packets, 0xFF, pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16))
    out = [Frame(t, cm_id, cm)]
    for k in range(packets):
        chunk = payload[7 * k : 7 * k + 7]
        out.append(
            Frame(t + gap_s * (k + 1), dt_id, bytes((k + 1,)) + chunk + b"\xff" * (7 - len(chunk)))
        )
    return out


def ec1_payload(params: TruckParams) -> bytes:
    """The engine configuration message EC1 (39 bytes) for a truck: idle point, high
    idle, reference torque (SPN 544), inertia; everything else not available."""
    ec1 = packer(
        "EC1",
        (
            "EngineSpeedAtIdlePoint1",
            "EnginePercentTorqueAtIdlePoint1",
            "EngineSpeedAtHighIdlePoint6",
            "EngineReferenceTorque",
            "EngineMomentOfInertia",
            "SupportVariableRateTSC1Message",
        ),
    )
    e = params.engine
    ref = e.reference_torque_nm
    return ec1.pack(
        (
            e.idle_rpm,
            100.0 * e.full_load(e.idle_rpm) / ref,
            e.max_rpm + 50.0,
            ref,
            e.inertia_kgm2,
            0,
        )
    )


# NAMEs of the virtual nodes (J1939-81): on-highway industry group, the development
# manufacturer code, functions 0 engine, 3 transmission, 49 cab controller, 28 navigation
MANUFACTURER = 0x7FF
NODES: tuple[tuple[int, int], ...] = (  # (source address, NAME function)
    (ENGINE_SA, 0),
    (TRANSMISSION_SA, 3),
    (CAB_SA, 49),
    (NAV_SA, 28),
)


def node_name(function: int, sa: int) -> Name:
    """The NAME of one virtual node (not arbitrary-address capable, like real ECUs)."""
    return Name(
        identity_number=0x1000 + sa,
        manufacturer_code=MANUFACTURER,
        function=function,
        industry_group=1,
        arbitrary_address_capable=False,
    )


def claim_frames(t: float) -> list[Frame]:
    """Every virtual node's Address Claimed frame (what the rig sends at start)."""
    out = []
    for sa, fn in NODES:
        aid, data = address_claimed_frame(node_name(fn, sa), sa)
        out.append(Frame(t, aid, data))
    return out


_Send = Callable[[float, PlantState, list[Frame]], None]


class TruckEcus:
    """The broadcasting side of the virtual ECUs, fed with the plant's state.

    ``due(t, state, extra)`` appends every frame due in ``(t_prev, t]`` to a list; the
    frames carry their scheduled times. Time is an argument: no clocks here.
    """

    def __init__(
        self, params: TruckParams, config: EcuConfig | None = None, start_t: float = 0.0
    ) -> None:
        self.cfg = cfg = config or EcuConfig()
        self.params = params
        self._noise = _Noise(cfg.seed, cfg.noise)
        self._ref_nm = params.engine.reference_torque_nm
        self._make_packers()
        self.ec1_payload = ec1_payload(params)
        self._make_schedule(start_t + CLAIM_WAIT_S)
        self._cruise: tuple[float | None, bool] = (None, False)  # (set speed, enabled) of due
        self._trip0: float | None = None
        self._pending: list[Frame] = []  # BAM data packets not yet due
        self._tsc1_next = -1.0  # next transmission TSC1 while shifting
        self._tsc1_active = False
        # EBC1, ETC1, ERC1, DM1, AMB, CVW, EEC3, ET1, IC1, VEP1 (replay.truck.ecus.safety_frames)
        self.safety = (SafetyFrames(params, start_t + CLAIM_WAIT_S, Frame,
                                    mass_estimate_kg=cfg.gross_mass_estimate_kg,
                                    ambient_c=cfg.ambient_c, baro_kpa=cfg.baro_kpa)
                       if cfg.safety_frames else None)

    def _make_packers(self) -> None:
        """One DBC packer per broadcast message, for the signals the ECUs fill."""
        self.eec1 = packer(
            "EEC1",
            (
                "EngineTorqueMode",
                "ActualEnginePercentTorqueFractional",
                "DriversDemandEnginePercentTorque",
                "ActualEnginePercentTorque",
                "EngineSpeed",
                "SourceAddressOfControllingDevice",
                "EngineDemandPercentTorque",
            ),
        )
        self.eec2 = packer(
            "EEC2",
            (
                "AcceleratorPedal1LowIdleSwitch",
                "AcceleratorPedalKickdownSwitch",
                "AcceleratorPedalPosition1",
                "EnginePercentLoadAtCurrentSpeed",
            ),
        )
        self.lfe1 = packer(
            "LFE1",
            ("EngineFuelRate", "EngineInstantaneousFuelEconomy", "EngineAverageFuelEconomy"),
        )
        self.ccvs1_engine = packer(
            "CCVS1",
            (
                "WheelBasedVehicleSpeed",
                "CruiseControlActive",
                "CruiseControlEnableSwitch",
                "CruiseControlSetSpeed",
                "CruiseControlStates",
            ),
        )
        self.ccvs1_cab = packer("CCVS1", ("ParkingBrakeSwitch", "BrakeSwitch", "ClutchSwitch"))
        self.vdhr = packer(
            "VDHR", ("HighResolutionTotalVehicleDistance", "HighResolutionTripDistance")
        )
        self.etc2 = packer(
            "ETC2",
            ("TransmissionSelectedGear", "TransmissionActualGearRatio", "TransmissionCurrentGear"),
        )
        self.vds = packer("VDS", ("NavigationBasedVehicleSpeed", "Pitch", "Altitude"))

    def _make_schedule(self, t0: float) -> None:
        """Each periodic message's identifier, period and first time (staggered after
        the address claim at ``t0`` as on the reference truck)."""
        cfg, pid = self.cfg, build_id
        self._eec1 = _Periodic(pid(3, pgns.EEC1, ENGINE_SA), cfg.eec1_period_s, t0)
        self._eec2 = _Periodic(pid(3, pgns.EEC2, ENGINE_SA), cfg.eec2_period_s, t0 + 0.003)
        self._lfe1 = _Periodic(pid(6, pgns.LFE1, ENGINE_SA), cfg.lfe1_period_s, t0 + 0.005)
        self._ccvs1 = _Periodic(pid(6, pgns.CCVS1, ENGINE_SA), cfg.ccvs1_period_s, t0 + 0.007)
        self._ccvs1c = _Periodic(pid(6, pgns.CCVS1, CAB_SA), cfg.ccvs1_period_s, t0 + 0.041)
        self._etc2 = _Periodic(pid(6, pgns.ETC2, TRANSMISSION_SA), cfg.etc2_period_s, t0 + 0.013)
        self._vds = _Periodic(pid(6, pgns.VDS, NAV_SA), cfg.vds_period_s, t0 + 0.027)
        self._vdhr = _Periodic(pid(6, pgns.VDHR, ENGINE_SA), cfg.vdhr_period_s, t0 + 0.061)
        self._ec1 = _Periodic(0, cfg.ec1_period_s, t0 + 0.5)
        # the periodic messages in send order, each with the step that sends it
        self._broadcasts: tuple[tuple[_Periodic, _Send], ...] = (
            (self._eec1, self._send_eec1),
            (self._eec2, self._send_eec2),
            (self._lfe1, self._send_lfe1),
            (self._ccvs1, self._send_engine_ccvs1),
            (self._ccvs1c, self._send_cab_ccvs1),
            (self._etc2, self._send_etc2),
            (self._vds, self._send_vds),
            (self._vdhr, self._send_vdhr),
        )

    # ------------------------------------------------------------------ broadcast
    def due(
        self,
        t: float,
        st: PlantState,
        cruise_set_mps: float | None,
        cruise_enabled: bool,
        out: list[Frame],
    ) -> None:
        """Append every frame due at or before ``t`` (from the state ``st`` at t).

        One step per message group, in this order (it fixes the frames' order on the bus
        and the noise draws): the periodic messages of ``_broadcasts``, the
        transmission's TSC1 while it shifts, the safety and condition messages
        (``safety_frames``), EC1 by BAM. Runs every simulated tick: the
        due checks are inline, so a message with nothing due costs no call.
        """
        self._cruise = (cruise_set_mps, cruise_enabled)
        for p, send in self._broadcasts:
            if p.next_t <= t:
                send(t, st, out)
        if self.cfg.transmission_tsc1 and (st.shifting or self._tsc1_active):
            self._transmission_tsc1(t, st, out)
        if self.safety is not None:
            self.safety.due(t, st, out)
        if self._ec1.next_t <= t:
            self._announce_ec1(t)
        if self._pending and self._pending[0].t <= t:
            self._send_pending(t, out)

    def _send_eec1(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """EEC1 (engine): torque mode, actual/demand torque, crank speed with jitter, and
        the controlling source address (the transmission's while it shifts)."""
        nz, cfg, p = self._noise, self.cfg, self._eec1
        while p.next_t <= t:
            # SPN 513 (1 %) + SPN 4154 (0.125 %): split the value rounded to 1/8 %
            pct = math.floor((st.torque_pct + cfg.torque_sigma_pct * nz()) * 8.0 + 0.5) * 0.125
            whole = math.floor(pct)
            rpm = st.engine_rpm + cfg.rpm_sigma * nz() if st.engine_rpm > 0 else 0.0
            out.append(
                Frame(
                    p.next_t,
                    p.arbitration_id,
                    self.eec1.pack(
                        (
                            st.torque_mode,
                            pct - whole,
                            st.demand_pct,
                            whole,
                            rpm,
                            TRANSMISSION_SA if st.shifting else st.controlling_sa,
                            st.torque_pct,
                        )
                    ),
                )
            )
            p.next_t += p.period

    def _send_eec2(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """EEC2 (engine): accelerator pedal, its low-idle switch, load at current speed."""
        p = self._eec2
        while p.next_t <= t:
            ped = st.accel_pedal_pct
            data = self.eec2.pack((1 if ped <= 0.0 else 0, 0, ped, st.engine_load_pct))
            out.append(Frame(p.next_t, p.arbitration_id, data))
            p.next_t += p.period

    def _send_lfe1(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """LFE1 (engine): fuel rate with noise, instantaneous and average fuel economy."""
        cfg, nz, p = self.cfg, self._noise, self._lfe1
        while p.next_t <= t:
            fuel = (st.fuel_rate_lph * cfg.fuel_rate_scale * (1.0 + cfg.fuel_sigma_rel * nz())
                    if st.fuel_rate_lph else 0.0)
            kmh = st.v * KMH_PER_MPS
            inst = kmh / fuel if fuel > 0.05 else 1e9  # clamped to the top valid value
            if self._trip0 is None:
                self._trip0 = st.s
            avg = ((st.s - self._trip0) / 1000.0 / (st.fuel_l * cfg.fuel_rate_scale)
                   if st.fuel_l > 1e-3 else None)
            out.append(Frame(p.next_t, p.arbitration_id, self.lfe1.pack((fuel, inst, avg))))
            p.next_t += p.period

    def _send_engine_ccvs1(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """CCVS1 from the engine: wheel speed with ripple and the cruise control state."""
        cfg, nz, p = self.cfg, self._noise, self._ccvs1
        cruise_set_mps, cruise_enabled = self._cruise
        while p.next_t <= t:
            v = st.v + cfg.speed_sigma_mps * nz() if st.v > 0.05 else 0.0
            set_kmh = None if cruise_set_mps is None else cruise_set_mps * KMH_PER_MPS
            cruise = 1 if st.cruise_active else 0
            data = self.ccvs1_engine.pack(
                (v * KMH_PER_MPS, cruise, 1 if cruise_enabled else 0, set_kmh, cruise)
            )
            out.append(Frame(p.next_t, p.arbitration_id, data))
            p.next_t += p.period

    def _send_cab_ccvs1(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """CCVS1 from the cab controller: parking brake, brake and clutch switches (its
        schedule runs on even when ``cab_ccvs1`` is off, sending nothing)."""
        p = self._ccvs1c
        while p.next_t <= t:
            if self.cfg.cab_ccvs1:
                brake = 1 if st.brake > 0.0 else 0
                data = self.ccvs1_cab.pack((0, brake, 1 if st.clutch_pressed else 0))
                out.append(Frame(p.next_t, p.arbitration_id, data))
            p.next_t += p.period

    def _send_etc2(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """ETC2 (transmission): selected and current gear (0 while shifting), ratio."""
        p = self._etc2
        while p.next_t <= t:
            ratio = st.gear_ratio if st.gear else None
            data = self.etc2.pack((st.selected_gear, ratio, st.gear))
            out.append(Frame(p.next_t, p.arbitration_id, data))
            p.next_t += p.period

    def _send_vds(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """VDS (navigation): GPS speed, pitch and altitude, each with sensor noise."""
        cfg, nz, p = self.cfg, self._noise, self._vds
        while p.next_t <= t:
            pitch = math.degrees(st.slope_rad) + cfg.pitch_sigma_deg * nz()
            alt = st.altitude_m + cfg.altitude_sigma_m * nz()
            gps = max(0.0, st.v + 0.05 * nz()) * KMH_PER_MPS
            out.append(Frame(p.next_t, p.arbitration_id, self.vds.pack((gps, pitch, alt))))
            p.next_t += p.period

    def _send_vdhr(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """VDHR (engine): total vehicle distance (odometer) and trip distance."""
        p = self._vdhr
        while p.next_t <= t:
            if self._trip0 is None:
                self._trip0 = st.s
            total = self.cfg.odometer0_m + st.s
            data = self.vdhr.pack((total, st.s - self._trip0))
            out.append(Frame(p.next_t, p.arbitration_id, data))
            p.next_t += p.period

    def _announce_ec1(self, t: float) -> None:
        """EC1 by BAM: queue the announce and its data packets, sent as they fall due."""
        p = self._ec1
        while p.next_t <= t:
            self._pending.extend(bam_frames(p.next_t, pgns.EC1, self.ec1_payload, ENGINE_SA))
            p.next_t += p.period

    def _send_pending(self, t: float, out: list[Frame]) -> None:
        """Move the queued BAM frames due at or before ``t`` to ``out``."""
        k = 0
        while k < len(self._pending) and self._pending[k].t <= t:
            k += 1
        out.extend(self._pending[:k])
        del self._pending[:k]

    def _transmission_tsc1(self, t: float, st: PlantState, out: list[Frame]) -> None:
        """TSC1 from the transmission (SA 0x03) to the engine while a shift runs: speed
        control at priority 1 to the synchronisation speed, then one release frame."""
        if st.shifting:
            if not self._tsc1_active:
                self._tsc1_active = True
                self._tsc1_next = t
            cmd = Tsc1Command(
                OverrideMode.SPEED_CONTROL,
                speed_rpm=max(0.0, st.engine_rpm),
                priority=1,
                control_purpose=31,
            )
            while self._tsc1_next <= t:
                aid, data = encode_tsc1(cmd, 0, TRANSMISSION_SA, da=ENGINE_SA)
                out.append(Frame(self._tsc1_next, aid, data[:7] + b"\xff"))
                self._tsc1_next += 0.010
        else:
            self._tsc1_active = False
            aid, data = encode_tsc1(Tsc1Command.release(), 0, TRANSMISSION_SA, da=ENGINE_SA)
            out.append(Frame(t, aid, data[:7] + b"\xff"))
