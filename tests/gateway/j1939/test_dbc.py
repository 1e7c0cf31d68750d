"""Our DBC: loads with cantools, J1939 attributes, an SPN, unit and range on every signal."""

from __future__ import annotations

import cantools
import pytest

from gateway.j1939.pgn_table import DEFAULT_DBC, PgnTable

ISSUE_NAMES = {
    "EEC1": [
        "EngineSpeed",
        "ActualEnginePercentTorque",
        "DriversDemandEnginePercentTorque",
        "SourceAddressOfControllingDevice",
    ],
    "CCVS1": ["WheelBasedVehicleSpeed", "BrakeSwitch", "ClutchSwitch", "CruiseControlActive"],
    "LFE1": ["EngineFuelRate"],
    "VDHR": ["HighResolutionTotalVehicleDistance"],
    "ETC2": ["TransmissionCurrentGear"],
    "EEC2": ["AcceleratorPedalPosition1"],
    "EC1": ["EngineReferenceTorque"],
    "VDS": ["Altitude", "Pitch"],
    "TSC1": [
        "EngineOverrideControlMode",
        "EngineRequestedSpeedSpeedLimit",
        "EngineRequestedTorqueTorqueLimit",
        "TSC1TransmissionRate",
        "TSC1ControlPurpose",
        "MessageCounter",
        "MessageChecksum",
    ],
}
PGNS = {
    "EEC1": 61444,
    "EEC2": 61443,
    "CCVS1": 65265,
    "LFE1": 65266,
    "VDHR": 65217,
    "ETC2": 61445,
    "VDS": 65256,
    "EC1": 65251,
    "TSC1": 0,
    "AddressClaimed": 60928,
}


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DEFAULT_DBC), strict=True)


def test_protocol_and_frame_format(db: cantools.database.can.Database) -> None:
    assert db.dbc.attributes["ProtocolType"].value == "J1939"
    for m in db.messages:
        assert m.is_extended_frame, m.name
        assert m.protocol == "j1939", m.name  # VFrameFormat J1939PG
        assert int(m.dbc.attributes["PGN"].value) == cantools.j1939.pgn_from_frame_id(m.frame_id)


def test_required_messages_and_pgns(db: cantools.database.can.Database) -> None:
    for name, pgn in PGNS.items():
        m = db.get_message_by_name(name)
        assert cantools.j1939.pgn_from_frame_id(m.frame_id) == pgn
    assert db.get_message_by_name("EC1").length == 39
    ref = db.get_message_by_name("EC1").get_signal_by_name("EngineReferenceTorque")
    assert (ref.start, ref.length, ref.unit) == (19 * 8, 16, "Nm")  # bytes 20-21


@pytest.mark.parametrize(
    ("message", "signal"), [(m, s) for m, ss in ISSUE_NAMES.items() for s in ss]
)
def test_digital_annex_names(db: cantools.database.can.Database, message: str, signal: str) -> None:
    db.get_message_by_name(message).get_signal_by_name(signal)


def test_every_signal_has_spn_unit_and_range(db: cantools.database.can.Database) -> None:
    spns: set[int] = set()
    for m in db.messages:
        for s in m.signals:
            spn = int(s.dbc.attributes["SPN"].value)
            assert spn > 0, (m.name, s.name)
            assert spn not in spns, f"SPN {spn} twice"
            spns.add(spn)
            assert s.unit, (m.name, s.name)
            assert s.minimum is not None and s.maximum is not None, (m.name, s.name)
            assert s.minimum < s.maximum
            assert s.byte_order == "little_endian"


def test_ranges_match_the_valid_raw_range() -> None:
    """The DBC's physical maximum is what the largest valid raw value decodes to."""
    table = PgnTable.load()
    for m in table:
        for f in m.fields:
            top = f.valid_max * f.scale + f.offset
            assert f.maximum is not None and f.minimum is not None
            assert f.minimum == pytest.approx(f.offset, abs=1e-9), (m.name, f.name)
            assert f.maximum <= top + 1e-6 * max(1.0, abs(top)), (m.name, f.name)


def test_facts_sheet_layout(db: cantools.database.can.Database) -> None:
    expect = {
        ("EEC1", "EngineTorqueMode"): (0, 4, 1, 0),
        ("EEC1", "ActualEnginePercentTorqueFractional"): (4, 4, 0.125, 0),
        ("EEC1", "DriversDemandEnginePercentTorque"): (8, 8, 1, -125),
        ("EEC1", "ActualEnginePercentTorque"): (16, 8, 1, -125),
        ("EEC1", "EngineSpeed"): (24, 16, 0.125, 0),
        ("EEC1", "SourceAddressOfControllingDevice"): (40, 8, 1, 0),
        ("EEC2", "AcceleratorPedalPosition1"): (8, 8, 0.4, 0),
        ("EEC2", "EnginePercentLoadAtCurrentSpeed"): (16, 8, 1, 0),
        ("CCVS1", "ParkingBrakeSwitch"): (2, 2, 1, 0),
        ("CCVS1", "WheelBasedVehicleSpeed"): (8, 16, 1 / 256, 0),
        ("CCVS1", "CruiseControlActive"): (24, 2, 1, 0),
        ("CCVS1", "BrakeSwitch"): (28, 2, 1, 0),
        ("CCVS1", "ClutchSwitch"): (30, 2, 1, 0),
        ("CCVS1", "CruiseControlSetSpeed"): (40, 8, 1, 0),
        ("LFE1", "EngineFuelRate"): (0, 16, 0.05, 0),
        ("LFE1", "EngineInstantaneousFuelEconomy"): (16, 16, 1 / 512, 0),
        ("VDHR", "HighResolutionTotalVehicleDistance"): (0, 32, 5, 0),
        ("ETC2", "TransmissionSelectedGear"): (0, 8, 1, -125),
        ("ETC2", "TransmissionActualGearRatio"): (8, 16, 0.001, 0),
        ("ETC2", "TransmissionCurrentGear"): (24, 8, 1, -125),
        ("VDS", "Pitch"): (32, 16, 1 / 128, -200),
        ("VDS", "Altitude"): (48, 16, 0.125, -2500),
        ("TSC1", "EngineOverrideControlMode"): (0, 2, 1, 0),
        ("TSC1", "EngineRequestedSpeedControlConditions"): (2, 2, 1, 0),
        ("TSC1", "OverrideControlModePriority"): (4, 2, 1, 0),
        ("TSC1", "EngineRequestedSpeedSpeedLimit"): (8, 16, 0.125, 0),
        ("TSC1", "EngineRequestedTorqueTorqueLimit"): (24, 8, 1, -125),
        ("TSC1", "TSC1TransmissionRate"): (32, 3, 1, 0),
        ("TSC1", "TSC1ControlPurpose"): (35, 5, 1, 0),
        ("TSC1", "EngineRequestedTorqueFractional"): (40, 4, 0.125, 0),
        ("TSC1", "MessageCounter"): (56, 4, 1, 0),
        ("TSC1", "MessageChecksum"): (60, 4, 1, 0),
        ("AddressClaimed", "IdentityNumber"): (0, 21, 1, 0),
        ("AddressClaimed", "ManufacturerCode"): (21, 11, 1, 0),
        ("AddressClaimed", "ECUInstance"): (32, 3, 1, 0),
        ("AddressClaimed", "FunctionInstance"): (35, 5, 1, 0),
        ("AddressClaimed", "Function"): (40, 8, 1, 0),
        ("AddressClaimed", "VehicleSystem"): (49, 7, 1, 0),
        ("AddressClaimed", "VehicleSystemInstance"): (56, 4, 1, 0),
        ("AddressClaimed", "IndustryGroup"): (60, 3, 1, 0),
        ("AddressClaimed", "ArbitraryAddressCapable"): (63, 1, 1, 0),
    }
    for (msg, sig), (start, length, scale, offset) in expect.items():
        s = db.get_message_by_name(msg).get_signal_by_name(sig)
        assert (s.start, s.length) == (start, length), (msg, sig)
        assert s.scale == pytest.approx(scale) and s.offset == offset, (msg, sig)
