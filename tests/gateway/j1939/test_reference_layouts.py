"""The ten safety/world messages against known encodings from public J1939-71 references.

Each case is a frame built byte by byte from the layout a public source gives (byte and
bit positions count from 1 as in J1939-71; sources per message in ``dbc/README.md``) with
the physical values that layout means, so a wrong start bit, length, scale, offset or
SPN in ``dbc/npc_j1939.dbc`` fails here. Unused bytes are 0xFF (not available).
"""

from __future__ import annotations

import cantools
import pytest

from gateway.j1939.pgn_table import DEFAULT_DBC, PgnTable

# (message, data, {signal: physical value or None = not available})
CASES: list[tuple[str, bytes, dict[str, float | None]]] = [
    # EBC1: byte 1 bits 5-6 ABS active (563) = 01; byte 2 brake pedal 0.4 %/bit;
    # byte 5 engine retarder selection 0.4 %/bit; byte 6 bits 1-2 ABS fully operational;
    # byte 7 SA of the controlling device for brake control
    ("EBC1", bytes((0x10, 0x7D, 0xFF, 0xFF, 0x32, 0x01, 0x0B, 0xFF)),
     {"ASREngineControlActive": 0, "ASRBrakeControlActive": 0, "AntiLockBrakingActive": 1,
      "EBSBrakeSwitch": 0, "BrakePedalPosition": 50.0, "EngineRetarderSelection": 20.0,
      "ABSFullyOperational": 1, "EBSRedWarningSignal": 0,
      "SourceAddressOfControllingDeviceForBrakeControl": 11}),
    # EBC1: byte 1 bits 7-8 EBS brake switch (1121) = 01, the rest of byte 1 = 00
    ("EBC1", bytes((0x40, 0x00, 0xFF, 0xFF, 0x00, 0xFF, 0xFF, 0xFF)),
     {"AntiLockBrakingActive": 0, "EBSBrakeSwitch": 1, "BrakePedalPosition": 0.0}),
    # ETC1: byte 1 bits 1-2 driveline engaged (560) = 01, bits 5-6 shift in process (574)
    # = 01; bytes 2-3 output shaft speed 0x1F40 x 0.125 = 1000 rpm; bytes 6-7 input shaft
    # speed 0x2EE0 x 0.125 = 1500 rpm; byte 8 SA of the controlling device
    ("ETC1", bytes((0x11, 0x40, 0x1F, 0xFF, 0xFF, 0xE0, 0x2E, 0x03)),
     {"TransmissionDrivelineEngaged": 1, "TorqueConverterLockupEngaged": 0,
      "TransmissionShiftInProcess": 1, "TorqueConverterLockupTransitionInProcess": 0,
      "TransmissionOutputShaftSpeed": 1000.0, "PercentClutchSlip": None,
      "TransmissionInputShaftSpeed": 1500.0,
      "SourceAddressOfControllingDeviceForTransmissionControl": 3}),
    # ERC1: byte 1 bits 1-4 retarder torque mode; byte 2 actual retarder torque (520)
    # 75 - 125 = -50 %; byte 3 intended (1085) -25 %; byte 5 SA; byte 7 selection,
    # non-engine 0.4 %/bit; byte 8 actual maximum available retarder torque -125 %
    ("ERC1", bytes((0xF2, 0x4B, 0x64, 0xFF, 0x29, 0xFF, 0x7D, 0x00)),
     {"RetarderTorqueMode": 2, "ActualRetarderPercentTorque": -50,
      "IntendedRetarderPercentTorque": -25,
      "SourceAddressOfControllingDeviceForRetarderControl": 0x29,
      "DriversDemandRetarderPercentTorque": None, "RetarderSelectionNonEngine": 50.0,
      "ActualMaximumAvailableRetarderPercentTorque": -125}),
    # DM1: byte 1 = MIL (1213) bits 7-8, red stop (623) 5-6, amber (624) 3-4, protect
    # (987) 1-2: 0x44 = MIL on, amber on; DTC SPN 110 FMI 3 OC 5 CM 0 in bytes 3-6:
    # 6E 00 03 05 (SPN low 16 bits, SPN high 3 bits | FMI, CM << 7 | OC)
    ("DM1", bytes((0x44, 0xFF, 0x6E, 0x00, 0x03, 0x05, 0xFF, 0xFF)),
     {"ProtectLampStatus": 0, "AmberWarningLampStatus": 1, "RedStopLampStatus": 0,
      "MalfunctionIndicatorLampStatus": 1, "DTC1FailureModeIdentifier": 3,
      "DTC1OccurrenceCount": 5, "DTC1SPNConversionMethod": 0}),
    # DM1: red stop lamp only (0x10); DTC SPN 520200 = 0x7F008 (bytes 3-4: 08 F0), FMI 12,
    # OC 126, CM 1: byte 5 = (0x7 << 5) | 12 = 0xEC, byte 6 = 0x80 | 126 = 0xFE
    ("DM1", bytes((0x10, 0xFF, 0x08, 0xF0, 0xEC, 0xFE, 0xFF, 0xFF)),
     {"RedStopLampStatus": 1, "AmberWarningLampStatus": 0,
      "MalfunctionIndicatorLampStatus": 0, "DTC1FailureModeIdentifier": 12,
      "DTC1OccurrenceCount": 126, "DTC1SPNConversionMethod": 1}),
    # AMB: byte 1 barometric pressure (108) 200 x 0.5 = 100 kPa; bytes 4-5 ambient air
    # temperature (171) 0x24A0 x 0.03125 - 273 = 20 degC; byte 6 air inlet 0x41 - 40 = 25
    ("AMB", bytes((0xC8, 0xFF, 0xFF, 0xA0, 0x24, 0x41, 0xFF, 0xFF)),
     {"BarometricPressure": 100.0, "CabInteriorTemperature": None,
      "AmbientAirTemperature": 20.0, "EngineAirInletTemperature": 25,
      "RoadSurfaceTemperature": None}),
    # CVW: bytes 1-2 powered vehicle weight (1585) 1000 x 10 kg; bytes 3-4 gross
    # combination vehicle weight (1760) 4000 x 10 kg
    ("CVW", bytes((0xE8, 0x03, 0xA0, 0x0F, 0xFF, 0xFF, 0xFF, 0xFF)),
     {"PoweredVehicleWeight": 10000.0, "GrossCombinationVehicleWeight": 40000.0}),
    # EEC3: byte 1 nominal friction (514) 140 - 125 = 15 %; bytes 2-3 desired operating
    # speed 0x28A0 x 0.125 = 1300 rpm; byte 4 asymmetry 125; byte 5 parasitic losses 0 %;
    # bytes 6-7 exhaust gas mass flow 0x1388 x 0.2 = 1000 kg/h
    ("EEC3", bytes((0x8C, 0xA0, 0x28, 0x7D, 0x7D, 0x88, 0x13, 0xFF)),
     {"NominalFrictionPercentTorque": 15, "EnginesDesiredOperatingSpeed": 1300.0,
      "EnginesDesiredOperatingSpeedAsymmetryAdjustment": 125,
      "EstimatedEngineParasiticLossesPercentTorque": 0,
      "Aftertreatment1ExhaustGasMassFlowRate": 1000.0}),
    # ET1: byte 1 coolant (110) 0x80 - 40 = 88 degC; byte 2 fuel 0x50 - 40 = 40 degC;
    # bytes 3-4 oil 0x2EA0 x 0.03125 - 273 = 100 degC
    ("ET1", bytes((0x80, 0x50, 0xA0, 0x2E, 0xFF, 0xFF, 0xFF, 0xFF)),
     {"EngineCoolantTemperature": 88, "EngineFuelTemperature1": 40,
      "EngineOilTemperature1": 100.0, "EngineTurbochargerOilTemperature": None,
      "EngineIntercoolerTemperature": None}),
    # IC1: byte 2 intake manifold 1 pressure (102) 75 x 2 = 150 kPa; byte 3 intake
    # manifold 1 temperature 0x5A - 40 = 50 degC; byte 4 air inlet pressure 50 x 2 kPa
    ("IC1", bytes((0xFF, 0x4B, 0x5A, 0x32, 0xFF, 0xFF, 0xFF, 0xFF)),
     {"EngineDieselParticulateFilterInletPressure": None,
      "EngineIntakeManifold1Pressure": 150.0, "EngineIntakeManifold1Temperature": 50,
      "EngineAirInletPressure": 100.0, "EngineExhaustGasTemperature": None}),
    # VEP1: byte 1 net battery current 125 - 125 = 0 A; byte 2 alternator current 30 A;
    # bytes 3-4 charging system 0x0230 x 0.05 = 28 V; bytes 5-6 battery potential (168)
    # 0x0228 x 0.05 = 27.6 V; bytes 7-8 keyswitch 0x0226 x 0.05 = 27.5 V
    ("VEP1", bytes((0x7D, 0x1E, 0x30, 0x02, 0x28, 0x02, 0x26, 0x02)),
     {"NetBatteryCurrent": 0, "AlternatorCurrent": 30, "ChargingSystemPotential": 28.0,
      "BatteryPotentialPowerInput1": 27.6, "KeyswitchBatteryPotential": 27.5}),
]

# SPN of each signal the gateway reads, as the SPN tables of J1939-71 give them
SPNS: dict[tuple[str, str], int] = {
    ("EBC1", "AntiLockBrakingActive"): 563,
    ("EBC1", "EBSBrakeSwitch"): 1121,
    ("EBC1", "BrakePedalPosition"): 521,
    ("EBC1", "EngineRetarderSelection"): 973,
    ("ETC1", "TransmissionDrivelineEngaged"): 560,
    ("ETC1", "TransmissionShiftInProcess"): 574,
    ("ETC1", "TransmissionOutputShaftSpeed"): 191,
    ("ETC1", "TransmissionInputShaftSpeed"): 161,
    ("ERC1", "ActualRetarderPercentTorque"): 520,
    ("ERC1", "RetarderSelectionNonEngine"): 1716,
    ("DM1", "ProtectLampStatus"): 987,
    ("DM1", "AmberWarningLampStatus"): 624,
    ("DM1", "RedStopLampStatus"): 623,
    ("DM1", "MalfunctionIndicatorLampStatus"): 1213,
    ("DM1", "DTC1FailureModeIdentifier"): 1215,
    ("DM1", "DTC1OccurrenceCount"): 1216,
    ("DM1", "DTC1SPNConversionMethod"): 1706,
    ("AMB", "BarometricPressure"): 108,
    ("AMB", "AmbientAirTemperature"): 171,
    ("CVW", "PoweredVehicleWeight"): 1585,
    ("CVW", "GrossCombinationVehicleWeight"): 1760,
    ("EEC3", "NominalFrictionPercentTorque"): 514,
    ("ET1", "EngineCoolantTemperature"): 110,
    ("IC1", "EngineIntakeManifold1Pressure"): 102,
    ("VEP1", "BatteryPotentialPowerInput1"): 168,
}


@pytest.fixture(scope="module")
def table() -> PgnTable:
    return PgnTable.load()


@pytest.mark.parametrize(("name", "data", "expected"), CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_known_encoding(table: PgnTable, name: str, data: bytes,
                        expected: dict[str, float | None]) -> None:
    got = table.by_name(name).decode(data)
    for sig, want in expected.items():
        if want is None:
            assert got[sig] is None, f"{name}.{sig}: {got[sig]} for not available"
        else:
            assert got[sig] == pytest.approx(want, abs=1e-9), f"{name}.{sig}"


def test_spn_numbers() -> None:
    db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    for (msg, sig), spn in SPNS.items():
        s = db.get_message_by_name(msg).get_signal_by_name(sig)
        assert s.dbc is not None
        assert s.dbc.attributes["SPN"].value == spn, f"{msg}.{sig}"


def test_dm1_dtc_matches_python_can_j1939_packing() -> None:
    """The DTC packing of python-can-j1939 (``DTC.dtc``: SPN low 16 bits, SPN bits 16-18
    << 21, FMI << 16, OC << 24, CM << 31, little-endian in bytes 3-6) decodes to the same
    FMI / OC / CM through our DM1."""
    table = PgnTable.load()
    dm1 = table.by_name("DM1")
    for spn, fmi, oc in ((110, 3, 5), (520200, 12, 126), (0x7FFFF, 31, 0)):
        dtc = (spn & 0xFFFF) | ((spn & 0x70000) << 5) | ((fmi & 0x1F) << 16) | (oc << 24)
        data = bytes((0x00, 0xFF)) + dtc.to_bytes(4, "little") + b"\xff\xff"
        got = dm1.decode(data)
        assert got["DTC1FailureModeIdentifier"] == fmi  # every FMI 0-31 is a code
        assert got["DTC1OccurrenceCount"] == oc
        assert got["DTC1SPNConversionMethod"] == 0
