"""The virtual truck's brake, transmission, diagnostic and world-condition messages.

What the gateway's supervisor relies on besides EEC1/CCVS1 (issue 20), with plausible
values from the plant's state:

- brakes, SA 0x0B: EBC1 (100 ms): brake pedal position and EBS brake switch from the
  service brake, ABS passive (the plant has no wheel slip), engine retarder selection 0;
- transmission, SA 0x03: ETC1 (20 ms here; the standard's 10 ms would add another 100
  frames a simulated second for no information the plant has): shift in process while
  the AMT shifts, driveline engaged when a gear is in, input and output shaft speeds;
- retarder, SA 0x29: ERC1 (100 ms): actual retarder torque (negative = braking) from the
  plant's retarder, selection;
- engine, SA 0x00: DM1 (1 s): every lamp off, no active DTC; AMB (1 s): the trip's
  barometric pressure and ambient temperature (``replay.truck.world``; 101.3 kPa and
  20 degC without); CVW (1 s): the ECU's own estimate of the gross combination weight
  (the world's, with its error; the true mass without); EEC3 (250 ms): nominal friction torque from
  the drag curve; ET1 (1 s) coolant 88 degC; IC1 (500 ms) boost from the load; VEP1 (1 s)
  27.6 V.

No noise is drawn here (the other messages' noise stream stays as it was).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from gateway.j1939 import pgns
from gateway.j1939.ids import build_id
from replay.truck.ecus.frames import packer
from replay.truck.params import TruckParams
from replay.truck.plant import PlantState

BRAKES_SA = 0x0B
TRANSMISSION_SA = 0x03
RETARDER_SA = 0x29
ENGINE_SA = 0x00
DM1_NO_FAULT = bytes((0x00, 0xFF, 0x00, 0x00, 0x00, 0x00, 0xFF, 0xFF))  # lamps off, no DTC


class SafetyFrames:
    """Schedules and packs the messages above; ``due`` appends what is due by ``t``."""

    def __init__(self, params: TruckParams, t0: float,
                 make: Callable[[float, int, bytes], Any], *,
                 mass_estimate_kg: float | None = None, ambient_c: float | None = None,
                 baro_kpa: float | None = None) -> None:
        self.params = params
        self._make = make  # replay.truck.ecus.nodes.Frame
        e = params.engine
        self._ref_nm = e.reference_torque_nm
        self.ebc1 = packer("EBC1", ("AntiLockBrakingActive", "EBSBrakeSwitch",
                                    "BrakePedalPosition", "EngineRetarderSelection",
                                    "ABSFullyOperational"))
        self.etc1 = packer("ETC1", ("TransmissionDrivelineEngaged", "TransmissionShiftInProcess",
                                    "TransmissionOutputShaftSpeed",
                                    "TransmissionInputShaftSpeed"))
        self.erc1 = packer("ERC1", ("ActualRetarderPercentTorque", "RetarderSelectionNonEngine"))
        self.amb = packer("AMB", ("BarometricPressure", "AmbientAirTemperature"))
        self.cvw = packer("CVW", ("PoweredVehicleWeight", "GrossCombinationVehicleWeight"))
        self.eec3 = packer("EEC3", ("NominalFrictionPercentTorque",))
        self.et1 = packer("ET1", ("EngineCoolantTemperature",))
        self.ic1 = packer("IC1", ("EngineIntakeManifold1Pressure",))
        self.vep1 = packer("VEP1", ("BatteryPotentialPowerInput1",))
        pid = build_id
        # payloads that never change in a run are packed once (what a real ECU would do
        # for parameters it does not measure): DM1, AMB, CVW, ET1, VEP1
        dm1 = DM1_NO_FAULT
        amb = self.amb.pack((101.3 if baro_kpa is None else baro_kpa,
                             20.0 if ambient_c is None else ambient_c))
        cvw = self.cvw.pack((params.tractor_mass_kg, params.gross_mass_kg
                             if mass_estimate_kg is None else mass_estimate_kg))
        et1 = self.et1.pack((88.0,))
        vep1 = self.vep1.pack((27.6,))
        # EEC3 / IC1 change slowly: re-packed only when their input changes
        self._eec3_key: float | None = None
        self._eec3_data = b""
        self._ic1_key: float | None = None
        self._ic1_data = b""
        # (next due time, period, identifier, maker)
        self._sched: list[list[Any]] = [
            [t0 + 0.017, 0.100, pid(6, pgns.EBC1, BRAKES_SA), self._ebc1],
            [t0 + 0.009, 0.020, pid(3, pgns.ETC1, TRANSMISSION_SA), self._etc1],
            [t0 + 0.033, 0.100, pid(6, pgns.ERC1, RETARDER_SA), self._erc1],
            [t0 + 0.211, 1.000, pid(6, pgns.DM1, ENGINE_SA), lambda st: dm1],
            [t0 + 0.307, 1.000, pid(6, pgns.AMB, ENGINE_SA), lambda st: amb],
            [t0 + 0.401, 1.000, pid(6, pgns.CVW, ENGINE_SA), lambda st: cvw],
            [t0 + 0.053, 0.250, pid(6, pgns.EEC3, ENGINE_SA), self._eec3],
            [t0 + 0.503, 1.000, pid(6, pgns.ET1, ENGINE_SA), lambda st: et1],
            [t0 + 0.121, 0.500, pid(6, pgns.IC1, ENGINE_SA), self._ic1],
            [t0 + 0.607, 1.000, pid(6, pgns.VEP1, ENGINE_SA), lambda st: vep1],
        ]
        self._next_t = min(e[0] for e in self._sched)

    def due(self, t: float, st: PlantState, out: list[Any]) -> None:
        if t < self._next_t:  # nothing due this tick: one comparison
            return
        make = self._make
        nxt = float("inf")
        for entry in self._sched:
            while entry[0] <= t:
                out.append(make(entry[0], entry[2], entry[3](st)))
                entry[0] += entry[1]
            if entry[0] < nxt:
                nxt = entry[0]
        self._next_t = nxt

    def _ebc1(self, st: PlantState) -> bytes:
        return self.ebc1.pack((0, 1 if st.brake > 0.0 else 0, 100.0 * st.brake, 0.0, 1))

    def _etc1(self, st: PlantState) -> bytes:
        # the output shaft turns with the wheels (through the axle), in gear or shifting
        out_rpm = max(st.v, 0.0) / self.params.wheel_radius_m \
            * self.params.gearbox.axle_ratio * 30.0 / math.pi
        return self.etc1.pack((1 if st.gear and st.clutch_engaged else 0,
                               1 if st.shifting else 0, out_rpm, st.engine_rpm))

    def _erc1(self, st: PlantState) -> bytes:
        return self.erc1.pack((-st.retarder_torque_pct, 100.0 * st.retarder))

    def _eec3(self, st: PlantState) -> bytes:
        e = self.params.engine
        rpm = max(st.engine_rpm, e.idle_rpm)
        if rpm != self._eec3_key:
            self._eec3_key = rpm
            self._eec3_data = self.eec3.pack((100.0 * abs(e.drag(rpm)) / self._ref_nm,))
        return self._eec3_data

    def _ic1(self, st: PlantState) -> bytes:
        load = max(0.0, st.engine_load_pct)
        if load != self._ic1_key:
            self._ic1_key = load
            self._ic1_data = self.ic1.pack((100.0 + 1.5 * load,))
        return self._ic1_data
