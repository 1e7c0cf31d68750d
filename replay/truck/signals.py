"""Bus-rate decoded-signal series from a simulated trip, and the frames that carry them.

The fleet's fast path does not build CAN frames for 20,000 km: from the plant's trace
(``replay.truck.simulate.Trace``, one row per plant step) it computes, per message, the
sample times at the message's bus rate (the rates and phases of ``replay.truck.ecus.nodes``), the
values the virtual ECU would measure then (linear interpolation of continuous signals,
zero-order hold of discrete ones, the same sensor noise model), quantised exactly as the
DBC encodes them and as ``gateway.j1939.decode`` decodes them. :func:`frames_from_series`
packs the same quantised samples into J1939 frames (for MCAP logs): decoding those
frames gives the series back bit for bit (the parity test).

A series dict maps ``"<msg>_t"`` to sample times and ``"<msg>_<signal>"`` to values
(NaN = not available), e.g. ``eec1_t``, ``eec1_engine_speed_rpm``, ``ccvs1_wheel_speed_mps``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gateway.j1939 import pgns
from gateway.j1939.ids import build_id
from replay.truck.ecus.frames import packer, quantize, signal
from replay.truck.ecus.nodes import (
    CAB_SA,
    CLAIM_WAIT_S,
    ENGINE_SA,
    KMH_PER_MPS,
    NAV_SA,
    TRANSMISSION_SA,
    EcuConfig,
    Frame,
    bam_frames,
    claim_frames,
)

F64 = NDArray[np.float64]

# message -> (period attribute of EcuConfig, phase after the claim wait [s]) as in ecus.py
_PHASES = {
    "eec1": ("eec1_period_s", 0.0),
    "eec2": ("eec2_period_s", 0.003),
    "lfe1": ("lfe1_period_s", 0.005),
    "ccvs1": ("ccvs1_period_s", 0.007),
    "ccvs1cab": ("ccvs1_period_s", 0.041),
    "etc2": ("etc2_period_s", 0.013),
    "vds": ("vds_period_s", 0.027),
    "vdhr": ("vdhr_period_s", 0.061),
}

# series key -> (DBC message, DBC signal, km/h -> m/s conversion of the decoded value)
SIGNALS: dict[str, tuple[str, str, float]] = {
    "eec1_torque_mode": ("EEC1", "EngineTorqueMode", 1.0),
    "eec1_demand_torque_pct": ("EEC1", "DriversDemandEnginePercentTorque", 1.0),
    "eec1_engine_speed_rpm": ("EEC1", "EngineSpeed", 1.0),
    "eec1_controlling_sa": ("EEC1", "SourceAddressOfControllingDevice", 1.0),
    "eec2_accel_pedal_pct": ("EEC2", "AcceleratorPedalPosition1", 1.0),
    "eec2_engine_load_pct": ("EEC2", "EnginePercentLoadAtCurrentSpeed", 1.0),
    "lfe1_fuel_rate_lph": ("LFE1", "EngineFuelRate", 1.0),
    "ccvs1_wheel_speed_mps": ("CCVS1", "WheelBasedVehicleSpeed", 1.0 / KMH_PER_MPS),
    "ccvs1_cruise_active": ("CCVS1", "CruiseControlActive", 1.0),
    "ccvs1_cruise_set_speed_mps": ("CCVS1", "CruiseControlSetSpeed", 1.0 / KMH_PER_MPS),
    "ccvs1cab_brake_switch": ("CCVS1", "BrakeSwitch", 1.0),
    "ccvs1cab_clutch_switch": ("CCVS1", "ClutchSwitch", 1.0),
    "etc2_selected_gear": ("ETC2", "TransmissionSelectedGear", 1.0),
    "etc2_gear_ratio": ("ETC2", "TransmissionActualGearRatio", 1.0),
    "etc2_current_gear": ("ETC2", "TransmissionCurrentGear", 1.0),
    "vds_altitude_m": ("VDS", "Altitude", 1.0),
    "vds_pitch_deg": ("VDS", "Pitch", 1.0),
    "vdhr_total_distance_m": ("VDHR", "HighResolutionTotalVehicleDistance", 1.0),
}
# the actual torque is SPN 513 (1 %) + SPN 4154 (0.125 %): one series, 1/8 % steps
TORQUE_KEY = "eec1_actual_torque_pct"


@dataclass(frozen=True, slots=True)
class TraceArrays:
    """The plant trace columns the series are made from (one row per plant step)."""

    t: F64
    s: F64
    v: F64
    engine_rpm: F64
    torque_pct: F64
    demand_pct: F64
    engine_load_pct: F64
    torque_mode: F64
    fuel_rate_lph: F64
    altitude_m: F64
    slope_rad: F64
    brake: F64
    clutch_pressed: F64
    gear: F64
    selected_gear: F64
    accel_pedal_pct: F64
    cruise_active: F64
    set_speed_mps: F64
    shifting: F64

    @staticmethod
    def from_mapping(arrays: Mapping[str, F64]) -> TraceArrays:
        names = TraceArrays.__dataclass_fields__
        return TraceArrays(**{k: np.asarray(arrays[k], dtype=np.float64) for k in names})


def _times(t_end: float, period: float, phase: float, t0: float) -> F64:
    start = t0 + CLAIM_WAIT_S + phase
    n = int(np.floor((t_end - start) / period + 1e-9)) + 1 if t_end >= start else 0
    return start + period * np.arange(max(n, 0), dtype=np.float64)


def _hold(tq: F64, t: F64, x: F64) -> F64:
    """Zero-order hold: the value of the last plant step at or before each time."""
    idx = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 1)
    return x[idx]


def _q(key: str, x: F64) -> F64:
    msg, sig, conv = SIGNALS[key]
    if conv != 1.0:
        return quantize(x / conv, signal(msg, sig)) * conv
    return quantize(x, signal(msg, sig))


def decoded_series(
    tr: TraceArrays,
    gear_ratios: tuple[float, ...],
    config: EcuConfig | None = None,
    seed: int = 0,
) -> dict[str, F64]:
    """The decoded bus signals of one trip at their bus rates (see module doc)."""
    cfg = config or EcuConfig()
    rng = np.random.default_rng(seed)
    noise = cfg.noise
    t0 = float(tr.t[0])
    t_end = float(tr.t[-1])
    out: dict[str, F64] = {}

    def times(name: str) -> F64:
        attr, phase = _PHASES[name]
        tt = _times(t_end, float(getattr(cfg, attr)), phase, t0)
        out[f"{name}_t"] = tt
        return tt

    def n(tt: F64, sigma: float) -> F64 | float:
        return rng.standard_normal(tt.size) * sigma if noise else 0.0

    # EEC1
    te = times("eec1")
    pct = np.interp(te, tr.t, tr.torque_pct) + n(te, cfg.torque_sigma_pct)
    pct = np.clip(np.floor(pct * 8.0 + 0.5) * 0.125, -125.0, 125.875)
    out[TORQUE_KEY] = pct
    rpm = np.interp(te, tr.t, tr.engine_rpm)
    rpm = np.where(rpm > 0, rpm + n(te, cfg.rpm_sigma), 0.0)
    out["eec1_engine_speed_rpm"] = _q("eec1_engine_speed_rpm", rpm)
    out["eec1_demand_torque_pct"] = _q("eec1_demand_torque_pct", _hold(te, tr.t, tr.demand_pct))
    out["eec1_torque_mode"] = _q("eec1_torque_mode", _hold(te, tr.t, tr.torque_mode))
    shifting = _hold(te, tr.t, tr.shifting) > 0  # the transmission controls the engine
    out["eec1_controlling_sa"] = np.where(shifting, float(TRANSMISSION_SA), float(ENGINE_SA))
    # EEC2
    t2 = times("eec2")
    ped = _hold(t2, tr.t, tr.accel_pedal_pct)
    out["eec2_accel_pedal_pct"] = _q("eec2_accel_pedal_pct", ped)
    out["eec2_engine_load_pct"] = _q(
        "eec2_engine_load_pct", np.interp(t2, tr.t, tr.engine_load_pct)
    )
    # LFE1
    tl = times("lfe1")
    fuel = np.interp(tl, tr.t, tr.fuel_rate_lph)
    fuel = np.where(fuel > 0, fuel * cfg.fuel_rate_scale * (1.0 + n(tl, cfg.fuel_sigma_rel)), 0.0)
    out["lfe1_fuel_rate_lph"] = _q("lfe1_fuel_rate_lph", fuel)
    # CCVS1 from the engine (speed, cruise) and from the cab controller (switches)
    tc = times("ccvs1")
    v = np.interp(tc, tr.t, tr.v)
    v = np.where(v > 0.05, v + n(tc, cfg.speed_sigma_mps), 0.0)
    out["ccvs1_wheel_speed_mps"] = _q("ccvs1_wheel_speed_mps", v)
    cruise = _hold(tc, tr.t, tr.cruise_active)
    out["ccvs1_cruise_active"] = _q("ccvs1_cruise_active", cruise)
    set_v = np.where(cruise > 0, _hold(tc, tr.t, tr.set_speed_mps), np.nan)
    out["ccvs1_cruise_set_speed_mps"] = _q("ccvs1_cruise_set_speed_mps", set_v)
    tk = times("ccvs1cab")
    out["ccvs1cab_brake_switch"] = (_hold(tk, tr.t, tr.brake) > 0).astype(np.float64)
    out["ccvs1cab_clutch_switch"] = (_hold(tk, tr.t, tr.clutch_pressed) > 0).astype(np.float64)
    # ETC2
    tg = times("etc2")
    sel = _hold(tg, tr.t, tr.selected_gear)
    cur = _hold(tg, tr.t, tr.gear)
    ratios = np.asarray((np.nan, *gear_ratios))
    ratio = np.where(cur > 0, ratios[np.clip(sel.astype(np.int64), 0, len(gear_ratios))], np.nan)
    out["etc2_selected_gear"] = _q("etc2_selected_gear", sel)
    out["etc2_gear_ratio"] = _q("etc2_gear_ratio", ratio)
    out["etc2_current_gear"] = _q("etc2_current_gear", cur)
    # VDS
    tv = times("vds")
    alt = np.interp(tv, tr.t, tr.altitude_m) + n(tv, cfg.altitude_sigma_m)
    pitch = np.degrees(np.interp(tv, tr.t, tr.slope_rad)) + n(tv, cfg.pitch_sigma_deg)
    out["vds_altitude_m"] = _q("vds_altitude_m", alt)
    out["vds_pitch_deg"] = _q("vds_pitch_deg", pitch)
    # VDHR
    th = times("vdhr")
    dist = cfg.odometer0_m + np.interp(th, tr.t, tr.s) - tr.s[0]
    out["vdhr_total_distance_m"] = _q("vdhr_total_distance_m", dist)
    return out


# ---------------------------------------------------------------------------------- frames
class _Packers:
    def __init__(self) -> None:
        self.eec1 = packer(
            "EEC1",
            (
                "EngineTorqueMode",
                "ActualEnginePercentTorqueFractional",
                "DriversDemandEnginePercentTorque",
                "ActualEnginePercentTorque",
                "EngineSpeed",
                "SourceAddressOfControllingDevice",
            ),
        )
        self.eec2 = packer("EEC2", ("AcceleratorPedalPosition1", "EnginePercentLoadAtCurrentSpeed"))
        self.lfe1 = packer("LFE1", ("EngineFuelRate",))
        self.ccvs1 = packer(
            "CCVS1", ("WheelBasedVehicleSpeed", "CruiseControlActive", "CruiseControlSetSpeed")
        )
        self.ccvs1cab = packer("CCVS1", ("BrakeSwitch", "ClutchSwitch"))
        self.etc2 = packer(
            "ETC2",
            ("TransmissionSelectedGear", "TransmissionActualGearRatio", "TransmissionCurrentGear"),
        )
        self.vds = packer("VDS", ("Altitude", "Pitch"))
        self.vdhr = packer("VDHR", ("HighResolutionTotalVehicleDistance",))


def _opt(x: float) -> float | None:
    return None if x != x else x


# one message's frames: (sample times, 29-bit identifier, sample index -> payload); an
# identifier < 0 marks prebuilt frames (index -> Frame)
_Stream = tuple[F64, int, Callable[[int], Any]]


def _message_streams(s: Mapping[str, F64], pk: _Packers) -> list[_Stream]:
    """One stream per broadcast message, in the rig's send order (it breaks ties between
    equal times). The columns are bound once: no dict lookups per frame."""
    kmh = KMH_PER_MPS
    mode, tq, dem, rpm, csa = (s[k] for k in ("eec1_torque_mode", TORQUE_KEY,
                                              "eec1_demand_torque_pct",
                                              "eec1_engine_speed_rpm", "eec1_controlling_sa"))
    ped, load, fuel = s["eec2_accel_pedal_pct"], s["eec2_engine_load_pct"], s["lfe1_fuel_rate_lph"]
    wheel, cc, cc_set = (s[k] for k in ("ccvs1_wheel_speed_mps", "ccvs1_cruise_active",
                                        "ccvs1_cruise_set_speed_mps"))
    brk, clu = s["ccvs1cab_brake_switch"], s["ccvs1cab_clutch_switch"]
    sel, ratio, cur = s["etc2_selected_gear"], s["etc2_gear_ratio"], s["etc2_current_gear"]
    alt, pitch, odo = s["vds_altitude_m"], s["vds_pitch_deg"], s["vdhr_total_distance_m"]
    return [
        (s["eec1_t"], build_id(3, pgns.EEC1, ENGINE_SA), lambda i: pk.eec1.pack(
            (mode[i], tq[i] - np.floor(tq[i]), dem[i], np.floor(tq[i]), rpm[i], csa[i]))),
        (s["eec2_t"], build_id(3, pgns.EEC2, ENGINE_SA), lambda i: pk.eec2.pack((ped[i], load[i]))),
        (s["lfe1_t"], build_id(6, pgns.LFE1, ENGINE_SA), lambda i: pk.lfe1.pack((fuel[i],))),
        (s["ccvs1_t"], build_id(6, pgns.CCVS1, ENGINE_SA), lambda i: pk.ccvs1.pack(
            (wheel[i] * kmh, cc[i], _opt(cc_set[i] * kmh)))),
        (s["ccvs1cab_t"], build_id(6, pgns.CCVS1, CAB_SA),
         lambda i: pk.ccvs1cab.pack((brk[i], clu[i]))),
        (s["etc2_t"], build_id(6, pgns.ETC2, TRANSMISSION_SA),
         lambda i: pk.etc2.pack((sel[i], _opt(ratio[i]), cur[i]))),
        (s["vds_t"], build_id(6, pgns.VDS, NAV_SA), lambda i: pk.vds.pack((alt[i], pitch[i]))),
        (s["vdhr_t"], build_id(6, pgns.VDHR, ENGINE_SA), lambda i: pk.vdhr.pack((odo[i],))),
    ]


def _claim_and_ec1_stream(series: Mapping[str, F64], ec1: bytes, period_s: float) -> _Stream:
    """The nodes' address claims at the start and EC1 by BAM every ``period_s``."""
    t0 = float(series["eec1_t"][0]) - CLAIM_WAIT_S
    t_last = float(series["eec1_t"][-1])
    extra = claim_frames(t0)
    tb = t0 + CLAIM_WAIT_S + 0.5
    while tb <= t_last:
        extra.extend(bam_frames(tb, pgns.EC1, ec1, ENGINE_SA))
        tb += period_s
    return np.array([f.t for f in extra]), -1, extra.__getitem__


def frames_from_series(
    series: Mapping[str, F64],
    t_from: float = -np.inf,
    t_to: float = np.inf,
    ec1: bytes | None = None,
    ec1_period_s: float = 5.0,
) -> Iterator[Frame]:
    """The J1939 frames carrying the series' samples in ``[t_from, t_to)``, in time order;
    with ``ec1`` (see ``replay.truck.ecus.nodes.ec1_payload``) also the nodes' address claims at the
    start and EC1 by BAM every ``ec1_period_s``, as the rig sends them."""
    pk = _Packers()
    streams = _message_streams(series, pk)
    if ec1 is not None:
        streams.append(_claim_and_ec1_stream(series, ec1, ec1_period_s))
    # merge the streams in time order
    all_t = np.concatenate([tt for tt, _, _ in streams])
    which = np.concatenate([np.full(tt.size, k) for k, (tt, _, _) in enumerate(streams)])
    index = np.concatenate([np.arange(tt.size) for tt, _, _ in streams])
    order = np.argsort(all_t, kind="stable")
    sel = order[(all_t[order] >= t_from) & (all_t[order] < t_to)]
    for j in sel.tolist():
        _, aid, build = streams[which[j]]
        if aid < 0:  # prebuilt frames (claims, BAM)
            yield build(int(index[j]))
        else:
            yield Frame(float(all_t[j]), aid, build(int(index[j])))
