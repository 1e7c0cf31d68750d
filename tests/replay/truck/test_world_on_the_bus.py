"""The trip's world as the truck's ECUs report it: CVW and AMB through the DBC and the
gateway's decoder, and the PCC's mass is that estimate, not the truth."""

from __future__ import annotations

import pytest

from gateway.j1939.decode import FrameDecoder
from replay.truck.ecus.nodes import EcuConfig
from replay.truck.params import TruckParams
from replay.truck.plant import GradeRoad
from replay.truck.rig import RigConfig, TruckRig
from replay.truck.world import draw_conditions


def _decoded_state(params: TruckParams, ecus: EcuConfig, seconds: float = 3.0):
    from replay.truck.cruise import CruiseController

    rig = TruckRig(params, GradeRoad(0.0), CruiseController(22.0, mass_kg=params.gross_mass_kg),
                   RigConfig(ecus=ecus), v0=22.0)
    dec = FrameDecoder()
    t = 0.0
    while t < seconds:
        t += 0.01
        for f in rig.step(t):
            dec.decode(f.t, f.arbitration_id, f.data)
    return dec.state


def test_cvw_and_amb_carry_the_ecus_estimate_and_the_weather():
    params = TruckParams.default(36_000.0)
    st = _decoded_state(params, EcuConfig(gross_mass_estimate_kg=33_210.0, ambient_c=-7.5,
                                          baro_kpa=95.5, noise=False))
    assert st.gross_combination_weight_kg.value == pytest.approx(33_210.0, abs=10.0)
    assert st.ambient_temp_c.value == pytest.approx(-7.5, abs=0.05)
    assert st.barometric_pressure_kpa.value == pytest.approx(95.5, abs=0.5)


def test_without_a_world_the_bus_carries_the_true_mass_and_standard_air():
    params = TruckParams.default(36_000.0)
    st = _decoded_state(params, EcuConfig(noise=False))
    assert st.gross_combination_weight_kg.value == pytest.approx(36_000.0, abs=10.0)
    assert st.ambient_temp_c.value == pytest.approx(20.0, abs=0.05)


def test_a_drawn_trip_puts_its_ecu_values_on_the_bus():
    cond = draw_conditions(1.0, 3, 17, gross_mass_kg=31_000.0)
    params = cond.apply(TruckParams.default(31_000.0))
    st = _decoded_state(params, cond.ecu_config(EcuConfig(noise=False)))
    ecu = cond.ecu_values()
    assert st.gross_combination_weight_kg.value == pytest.approx(ecu["cvw_gross_mass_kg"],
                                                                abs=10.0)
    assert st.gross_combination_weight_kg.value != pytest.approx(params.gross_mass_kg, abs=10.0)
    assert st.ambient_temp_c.value == pytest.approx(ecu["amb_ambient_c"], abs=0.05)
