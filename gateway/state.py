"""Vehicle state: the one-way contract between decoding and everything after it.

``frames -> VehicleState`` is done by ``gateway.j1939.decode`` (the J1939 decoder updates the
state in place as frames arrive); the accumulator, supervisor and controller only read
it. Every value is in SI-ish physical units, ``None`` when missing (never sent, N/A or
error), and carries the time and source address it came from. Freshness is per message
and is data (see ``gateway.j1939.validity``), so a consumer can ask "is this fresh at t?".
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(slots=True)
class Value:
    """One signal value with where and when it came from."""

    value: float | None = None
    t: float = float("-inf")  # bus time [s] of the frame that set it
    sa: int | None = None  # source address of that frame


@dataclass(slots=True)
class VehicleState:
    """Latest trusted values from the bus, updated in place by the decoder."""

    # EEC1 (engine, SA 0x00 by default)
    engine_speed_rpm: Value = field(default_factory=Value)
    actual_torque_pct: Value = field(default_factory=Value)  # SPN 513 + 4154 [%]
    drivers_demand_torque_pct: Value = field(default_factory=Value)  # SPN 512 [%]
    torque_mode: Value = field(default_factory=Value)  # SPN 899 enum
    controlling_sa: Value = field(default_factory=Value)  # SPN 1483 address
    # EEC2
    accel_pedal_pct: Value = field(default_factory=Value)  # SPN 91 [%]
    engine_load_pct: Value = field(default_factory=Value)  # SPN 92 [%]
    # CCVS1 (vehicle, SA 0x00/0x17/... by configuration)
    wheel_speed_mps: Value = field(default_factory=Value)  # SPN 84 converted to m/s
    brake_switch: Value = field(default_factory=Value)  # SPN 597: 0 released, 1 pressed
    clutch_switch: Value = field(default_factory=Value)  # SPN 598: 0 released, 1 pressed
    parking_brake: Value = field(default_factory=Value)  # SPN 70
    # bus time of the last frame that reported the service brake pressed (CCVS1 SPN 597
    # or EBC1 SPN 1121 = 1; set by the gateway core): a press stays seen for the
    # supervisor's brake_hold_s even if a later frame says released before it looks
    brake_pressed_t: float = float("-inf")
    # TSC1 (PGN 0) to the engine asking for an override (SPN 695 not 00): the bus time of
    # each source address's latest such frame (set by the gateway core); a frame from that
    # address with mode 00 ends its control and removes it (at most 256 entries)
    tsc1_override_t: dict[int, float] = field(default_factory=dict)
    cruise_active: Value = field(default_factory=Value)  # SPN 595: 0 off, 1 active
    cruise_set_speed_mps: Value = field(default_factory=Value)  # SPN 86 converted to m/s
    # LFE1
    fuel_rate_lph: Value = field(default_factory=Value)  # SPN 183 [L/h]
    # VDHR
    total_distance_m: Value = field(default_factory=Value)  # SPN 917 [m]
    # ETC2 (transmission, SA 0x03)
    current_gear: Value = field(default_factory=Value)  # SPN 523
    selected_gear: Value = field(default_factory=Value)  # SPN 524
    gear_ratio: Value = field(default_factory=Value)  # SPN 526
    # VDS
    altitude_m: Value = field(default_factory=Value)  # SPN 580 [m]
    pitch_deg: Value = field(default_factory=Value)  # SPN 583 [deg]
    # EC1 (multi-packet)
    reference_torque_nm: Value = field(default_factory=Value)  # SPN 544 [Nm]
    # EBC1 (brake controller, SA 0x0B; the engine and cab controller fill parts)
    brake_pedal_pct: Value = field(default_factory=Value)  # SPN 521 [%]
    abs_active: Value = field(default_factory=Value)  # SPN 563: 0 passive, 1 active
    ebs_brake_switch: Value = field(default_factory=Value)  # SPN 1121: 0 released, 1 pressed
    engine_retarder_selection_pct: Value = field(default_factory=Value)  # SPN 973 [%]
    # ETC1 (transmission, SA 0x03)
    shift_in_process: Value = field(default_factory=Value)  # SPN 574: 1 = shifting
    driveline_engaged: Value = field(default_factory=Value)  # SPN 560
    torque_converter_lockup: Value = field(default_factory=Value)  # SPN 573
    output_shaft_rpm: Value = field(default_factory=Value)  # SPN 191 [rpm]
    input_shaft_rpm: Value = field(default_factory=Value)  # SPN 161 [rpm]
    # ERC1 (retarder, SA 0x29 / 0x0F / 0x10)
    retarder_torque_pct: Value = field(default_factory=Value)  # SPN 520 [%], < 0 braking
    retarder_selection_pct: Value = field(default_factory=Value)  # SPN 1716 [%]
    # DM1 lamps, combined over every source (on if any source's latest DM1 says on)
    protect_lamp: Value = field(default_factory=Value)  # SPN 987
    amber_warning_lamp: Value = field(default_factory=Value)  # SPN 624
    red_stop_lamp: Value = field(default_factory=Value)  # SPN 623
    malfunction_lamp: Value = field(default_factory=Value)  # SPN 1213
    # AMB (world conditions)
    barometric_pressure_kpa: Value = field(default_factory=Value)  # SPN 108 [kPa]
    ambient_temp_c: Value = field(default_factory=Value)  # SPN 171 [degC]
    # CVW
    gross_combination_weight_kg: Value = field(default_factory=Value)  # SPN 1760 [kg]
    powered_vehicle_weight_kg: Value = field(default_factory=Value)  # SPN 1585 [kg]
    # EEC3, ET1, IC1 (engine), VEP1
    nominal_friction_pct: Value = field(default_factory=Value)  # SPN 514 [%]
    coolant_temp_c: Value = field(default_factory=Value)  # SPN 110 [degC]
    intake_manifold_kpa: Value = field(default_factory=Value)  # SPN 102 [kPa]
    battery_voltage_v: Value = field(default_factory=Value)  # SPN 168 [V]
    # last bus time seen by the decoder [s]
    t: float = float("-inf")

    def torque_nm(self) -> float | None:
        """Actual engine torque in Nm, when both percent torque and EC1 are known."""
        pct, ref = self.actual_torque_pct.value, self.reference_torque_nm.value
        if pct is None or ref is None:
            return None
        return pct / 100.0 * ref
