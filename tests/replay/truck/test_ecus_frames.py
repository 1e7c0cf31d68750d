"""The rig's DBC-compiled frame packers agree with cantools and never send N/A by accident."""

from __future__ import annotations

import random

import pytest

from replay.truck.ecus.frames import load_dbc, max_raw, packer, quantize, signal

MESSAGES = ("EEC1", "EEC2", "CCVS1", "LFE1", "VDHR", "ETC2", "VDS", "EC1")


@pytest.mark.parametrize("name", MESSAGES)
def test_pack_matches_cantools(name: str) -> None:
    db = load_dbc()
    msg = db.get_message_by_name(name)
    sigs = [s for s in msg.signals if s.length >= 2]
    p = packer(name, [s.name for s in sigs])
    rng = random.Random(7)
    for _ in range(50):
        raws = [rng.randint(0, max_raw(s)) for s in sigs]
        phys = [r * float(s.scale) + float(s.offset) for r, s in zip(raws, sigs, strict=True)]
        expected = msg.encode(
            dict(zip([s.name for s in sigs], phys, strict=True)),
            scaling=True,
            strict=False,
            padding=True,
        )
        got = p.pack(phys)
        assert got == p.pack_reference(phys)
        # cantools pads unused bits with ones when padding=True, as we do (N/A)
        assert got == bytes(expected), name


def test_none_and_nan_are_not_available_and_clamped() -> None:
    p = packer("CCVS1", ["WheelBasedVehicleSpeed", "BrakeSwitch"])
    data = p.pack([None, float("nan")])
    assert data == b"\xff" * 8
    data = p.pack([1e9, 7])  # clamped into the valid range, never N/A
    assert data[1:3] == (0xFAFF).to_bytes(2, "little")
    assert (data[3] >> 4) & 3 == 1  # the DBC's maximum (pressed), never error/N/A
    assert p.pack([-5.0, 0])[1:3] == b"\x00\x00"


def test_pack_raw_na_on_purpose() -> None:
    p = packer("EEC1", ["EngineTorqueMode", "EngineSpeed"])
    assert p.pack_raw([0xF, 0xFFFF]) == b"\xff" * 8


def test_quantize_is_pack_then_decode() -> None:
    import numpy as np

    db = load_dbc()
    msg = db.get_message_by_name("EEC1")
    sig = signal("EEC1", "EngineSpeed")
    x = np.array([0.0, 1234.56, 1234.5625, 9000.0, -3.0])
    q = quantize(x, sig)
    p = packer("EEC1", ["EngineSpeed"])
    for xi, qi in zip(x, q, strict=True):
        dec = msg.decode(p.pack([float(xi)]), decode_choices=False)["EngineSpeed"]
        assert dec == qi
    assert np.isnan(quantize([np.nan], sig)[0])
