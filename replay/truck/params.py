"""Truck parameter sets: engine, gearbox, vehicle; the project's default truck.

Everything is in SI units except engine speed [rpm] and fuel [g/h], which follow the
way engine data is published. A truck is a :class:`TruckParams`; it is loaded from our
own JSON parameter file (``replay/truck/data/default_truck.json``), built from VECTO
component files (:func:`replay.truck.vecto.load_vecto_truck`), or made by
:meth:`TruckParams.default` from the published figures in the design notes with our
own analytic fuel-map model (:func:`willans_fuel_map`).
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
import random
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from gateway.errors import ConfigError, InputFormatError

G = 9.81  # [m/s^2]
DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_TRUCK_FILE = DATA_DIR / "default_truck.json"


@dataclass(frozen=True, slots=True)
class Curve:
    """Piecewise-linear y(x) over strictly increasing x; clamped beyond the ends."""

    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.x) != len(self.y) or len(self.x) < 2:
            raise InputFormatError("curve needs at least two (x, y) points of equal count")
        if any(b <= a for a, b in zip(self.x, self.x[1:], strict=False)):
            raise InputFormatError("curve x values must increase strictly")

    def __call__(self, x: float) -> float:
        xs = self.x
        if x <= xs[0]:
            return self.y[0]
        if x >= xs[-1]:
            return self.y[-1]
        i = bisect.bisect_right(xs, x) - 1
        x0 = xs[i]
        y0 = self.y[i]
        return y0 + (self.y[i + 1] - y0) * (x - x0) / (xs[i + 1] - x0)

    @staticmethod
    def of(points: Sequence[Sequence[float]]) -> Curve:
        return Curve(tuple(float(p[0]) for p in points), tuple(float(p[1]) for p in points))


@dataclass(frozen=True, slots=True)
class FuelMap:
    """Fuel mass flow [g/h] on a rectangular grid speed [rpm] x torque [Nm], bilinear.

    Speeds and torques beyond the grid are clamped to its edges. Torques at or below
    the drag curve give zero flow (fuel cut) -- the builders put 0 there.
    """

    speeds: tuple[float, ...]
    torques: tuple[float, ...]
    gph: tuple[tuple[float, ...], ...]  # gph[i_speed][i_torque]

    def __post_init__(self) -> None:
        if len(self.gph) != len(self.speeds) or any(len(r) != len(self.torques) for r in self.gph):
            raise InputFormatError("fuel map grid shape does not match its axes")
        for axis in (self.speeds, self.torques):
            if len(axis) < 2 or any(b <= a for a, b in itertools.pairwise(axis)):
                raise InputFormatError("fuel map axes must have >= 2 strictly increasing values")

    def __call__(self, rpm: float, torque_nm: float) -> float:
        sp = self.speeds
        tq = self.torques
        if rpm <= sp[0]:
            i, fx = 0, 0.0
        elif rpm >= sp[-1]:
            i, fx = len(sp) - 2, 1.0
        else:
            i = bisect.bisect_right(sp, rpm) - 1
            fx = (rpm - sp[i]) / (sp[i + 1] - sp[i])
        if torque_nm <= tq[0]:
            j, fy = 0, 0.0
        elif torque_nm >= tq[-1]:
            j, fy = len(tq) - 2, 1.0
        else:
            j = bisect.bisect_right(tq, torque_nm) - 1
            fy = (torque_nm - tq[j]) / (tq[j + 1] - tq[j])
        r0 = self.gph[i]
        r1 = self.gph[i + 1]
        a = r0[j] + (r0[j + 1] - r0[j]) * fy
        b = r1[j] + (r1[j + 1] - r1[j]) * fy
        return max(0.0, a + (b - a) * fx)


@dataclass(frozen=True, slots=True)
class GearLoss:
    """Torque loss of a gear stage referred to its input [Nm]:
    ``c0 + c1 * n_in + k_pos * T_in`` when driving, ``c0 + c1 * n_in + k_neg * |T_in|``
    when the wheels drive the engine. The loss always opposes forward rotation."""

    c0_nm: float = 0.0
    c1_nm_per_rpm: float = 0.0
    k_pos: float = 0.0
    k_neg: float = 0.0

    def loss(self, rpm_in: float, torque_in: float) -> float:
        k = self.k_pos if torque_in >= 0.0 else -self.k_neg
        return self.c0_nm + self.c1_nm_per_rpm * rpm_in + k * torque_in

    def efficiency_at(self, rpm_in: float, torque_in: float) -> float:
        """Output/input power ratio at a driving point (torque_in > 0)."""
        return (torque_in - self.loss(rpm_in, torque_in)) / torque_in


@dataclass(frozen=True, slots=True)
class EngineParams:
    """Diesel engine: curves over speed, fuel map, inertia, torque dynamics."""

    full_load: Curve  # max brake torque [Nm] over rpm
    drag: Curve  # motoring torque [Nm] (negative) over rpm
    fuel_map: FuelMap
    idle_rpm: float = 560.0
    max_rpm: float = 2100.0  # end of the full-load curve (high-idle governor cut-in)
    inertia_kgm2: float = 5.15
    reference_torque_nm: float = 2300.0  # SPN 544: 100 % for percent torques
    torque_time_constant_s: float = 0.2  # first-order torque build-up
    displacement_l: float = 12.7
    name: str = "engine"

    def max_power_kw(self) -> tuple[float, float]:
        """(power [kW], at rpm) -- the peak of the full-load curve, on a 10 rpm grid."""
        best = (0.0, 0.0)
        n = self.idle_rpm
        while n <= self.max_rpm:
            p = self.full_load(n) * n * math.pi / 30.0 / 1000.0
            if p > best[0]:
                best = (p, n)
            n += 10.0
        return best

    def bsfc_g_per_kwh(self, rpm: float, torque_nm: float) -> float:
        p_kw = torque_nm * rpm * math.pi / 30.0 / 1000.0
        return self.fuel_map(rpm, torque_nm) / p_kw if p_kw > 0 else math.inf


@dataclass(frozen=True, slots=True)
class GearboxParams:
    """Automated manual transmission, final drive and shift strategy constants."""

    ratios: tuple[float, ...]  # gear 1 .. n
    losses: tuple[GearLoss, ...]  # one per gear
    axle_ratio: float
    axle_loss: GearLoss
    shift_time_s: float = 1.0  # traction interruption per shift
    torque_reserve: float = 0.2  # upshift only if the next gear keeps this reserve
    shift_hold_s: float = 3.0  # minimum time between two ordinary shifts
    n_low_base_rpm: float = 850.0  # lowest economic speed at zero load ...
    n_low_full_rpm: float = 1200.0  # ... and at full load (linear in between)
    shift_hysteresis_rpm: float = 60.0
    n_up_max_rpm: float = 1850.0  # always upshift above this speed
    max_skip: int = 3  # gears skipped at most per upshift
    name: str = "gearbox"

    def __post_init__(self) -> None:
        if len(self.ratios) != len(self.losses) or not self.ratios:
            raise InputFormatError("gearbox needs one loss model per gear ratio")
        if any(b >= a for a, b in zip(self.ratios, self.ratios[1:], strict=False)):
            raise InputFormatError("gear ratios must decrease from 1st to top gear")

    @property
    def n_gears(self) -> int:
        return len(self.ratios)


@dataclass(frozen=True, slots=True)
class TruckParams:
    """One truck (tractor + semitrailer + payload) as a set of physical parameters."""

    engine: EngineParams
    gearbox: GearboxParams
    tractor_mass_kg: float = 7600.0
    trailer_mass_kg: float = 7500.0
    payload_kg: float = 24900.0
    cda_m2: float = 5.8
    c_rr: float = 0.006
    air_density: float = 1.188
    wheel_radius_m: float = 0.488
    wheel_inertia_kgm2: float = 90.0  # all wheels of tractor and trailer together
    aux_power_kw: float = 4.4
    retarder_max_force_n: float = 22000.0  # at the wheels, low speed limit
    retarder_max_power_kw: float = 380.0
    max_brake_decel: float = 6.0  # service brake at full pedal [m/s^2]
    fuel_density_kg_m3: float = 836.0
    fuel_lhv_mj_per_kg: float = 42.7
    name: str = "truck"
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    # --- masses ---------------------------------------------------------------------
    @property
    def empty_mass_kg(self) -> float:
        return self.tractor_mass_kg + self.trailer_mass_kg

    @property
    def gross_mass_kg(self) -> float:
        return self.tractor_mass_kg + self.trailer_mass_kg + self.payload_kg

    def with_gross_mass(self, mass_kg: float) -> TruckParams:
        """The same truck loaded to ``mass_kg`` gross (payload = gross - empty)."""
        payload = float(mass_kg) - self.empty_mass_kg
        if not math.isfinite(payload) or payload < -1e-6:
            raise ConfigError(
                f"gross mass {mass_kg:.0f} kg is below the empty mass "
                f"{self.empty_mass_kg:.0f} kg of {self.name!r}"
            )
        if mass_kg > 60000.0:
            raise ConfigError(f"gross mass {mass_kg:.0f} kg is beyond 60 t")
        return replace(self, payload_kg=max(0.0, payload))

    def vary(self, seed: int, pct: float = 3.0) -> TruckParams:
        """A sibling of the same series: CdA, c_rr, aux power, fuel-map scale, wheel
        radius and tractor mass varied by up to +/- ``pct`` % (uniform, seeded)."""
        rng = random.Random(seed)
        f = pct / 100.0

        def jitter(x: float, scale: float = 1.0) -> float:
            return x * (1.0 + rng.uniform(-f, f) * scale)

        fm = self.engine.fuel_map
        k_fuel = 1.0 + rng.uniform(-f, f) * 0.5
        fuel_map = FuelMap(
            fm.speeds, fm.torques, tuple(tuple(g * k_fuel for g in r) for r in fm.gph)
        )
        engine = replace(self.engine, fuel_map=fuel_map)
        return replace(
            self,
            engine=engine,
            cda_m2=jitter(self.cda_m2),
            c_rr=jitter(self.c_rr),
            aux_power_kw=jitter(self.aux_power_kw, 2.0),
            wheel_radius_m=jitter(self.wheel_radius_m, 0.3),
            tractor_mass_kg=jitter(self.tractor_mass_kg, 0.5),
            name=f"{self.name}~{seed}",
            meta={**self.meta, "vary_seed": seed, "vary_pct": pct, "fuel_scale": k_fuel},
        )

    # --- derived --------------------------------------------------------------------
    def overall_ratio(self, gear: int) -> float:
        return self.gearbox.ratios[gear - 1] * self.gearbox.axle_ratio

    def engine_rpm_at(self, v_mps: float, gear: int) -> float:
        return v_mps / self.wheel_radius_m * self.overall_ratio(gear) * 30.0 / math.pi

    def gph_to_lph(self, gph: float) -> float:
        return gph / self.fuel_density_kg_m3

    # --- construction ---------------------------------------------------------------
    @staticmethod
    def default(mass_kg: float = 40000.0) -> TruckParams:
        """The project's default 40 t long-haul truck from our parameter file."""
        return load_truck_json(DEFAULT_TRUCK_FILE).with_gross_mass(mass_kg)

    @staticmethod
    def from_json(path: str | Path, mass_kg: float | None = None) -> TruckParams:
        truck = load_truck_json(Path(path))
        return truck if mass_kg is None else truck.with_gross_mass(mass_kg)

    def to_dict(self) -> dict[str, Any]:
        return _params_to_dict(self)


# --- our own fuel-map model --------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class WillansModel:
    """Analytic fuel model: ``m_dot = b(n) * omega * (T0(n) + T + k * T^2)``.

    ``b(n) = b0 * (1 + gamma * ((n - n_opt) / 1000)^2)`` is a marginal specific
    consumption [g/kWh], ``T0(n) = t0 + t1 * n`` the zero-output friction/pumping
    torque the fuel must cover [Nm], ``k`` [1/Nm] the rise of marginal consumption at
    high load. BSFC is lowest at ``T = sqrt(T0/k)``.
    """

    b0_g_per_kwh: float = 149.0
    gamma: float = 0.12
    n_opt_rpm: float = 1250.0
    t0_nm: float = 112.0
    t1_nm_per_rpm: float = 0.045
    k_per_nm: float = 7.6e-5

    def gph(self, rpm: float, torque_nm: float, drag_nm: float) -> float:
        if torque_nm <= drag_nm:
            return 0.0
        omega = rpm * math.pi / 30.0
        b = self.b0_g_per_kwh * (1.0 + self.gamma * ((rpm - self.n_opt_rpm) / 1000.0) ** 2)
        t0 = self.t0_nm + self.t1_nm_per_rpm * rpm
        tp = max(torque_nm, 0.0)
        fired = b * omega * (t0 + tp + self.k_per_nm * tp * tp) / 1000.0
        if torque_nm >= 0.0:
            return fired
        # between the drag curve (fuel cut) and zero torque: linear, like a map would be
        return fired * (torque_nm - drag_nm) / (-drag_nm)


def willans_fuel_map(
    model: WillansModel,
    full_load: Curve,
    drag: Curve,
    speeds: Sequence[float],
    torques: Sequence[float],
) -> FuelMap:
    """Tabulate the analytic model on a grid (torques above full load extrapolate)."""
    rows = tuple(tuple(round(model.gph(n, t, drag(n)), 1) for t in torques) for n in speeds)
    return FuelMap(tuple(float(s) for s in speeds), tuple(float(t) for t in torques), rows)


# --- JSON parameter files ----------------------------------------------------------------


def _params_to_dict(p: TruckParams) -> dict[str, Any]:
    d = asdict(p)
    d.pop("meta", None)
    return d


def _need(d: dict[str, Any], key: str, where: str) -> Any:
    if key not in d:
        raise InputFormatError(f"{where}: missing key {key!r}")
    return d[key]


def _curve(obj: Any, where: str) -> Curve:
    try:
        if isinstance(obj, dict):
            return Curve(tuple(map(float, obj["x"])), tuple(map(float, obj["y"])))
        return Curve.of(obj)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputFormatError(f"{where}: bad curve ({exc})") from exc


def _loss(obj: Any, where: str) -> GearLoss:
    try:
        return GearLoss(**{k: float(v) for k, v in obj.items()})
    except (TypeError, ValueError, AttributeError) as exc:
        raise InputFormatError(f"{where}: bad gear loss ({exc})") from exc


def truck_from_dict(d: dict[str, Any], where: str = "truck") -> TruckParams:
    """Build a truck from the JSON structure (see ``data/default_truck.json``)."""
    try:
        e = _need(d, "engine", where)
        full = _curve(_need(e, "full_load", where + ".engine"), where + ".engine.full_load")
        drag = _curve(_need(e, "drag", where + ".engine"), where + ".engine.drag")
        fm = _need(e, "fuel_map", where + ".engine")
        if "willans" in fm:
            fuel = willans_fuel_map(
                WillansModel(**fm["willans"]), full, drag, fm["speeds"], fm["torques"]
            )
        else:
            fuel = FuelMap(
                tuple(map(float, fm["speeds"])),
                tuple(map(float, fm["torques"])),
                tuple(tuple(map(float, r)) for r in fm["gph"]),
            )
        engine_kw = {k: v for k, v in e.items() if k not in ("full_load", "drag", "fuel_map")}
        engine = EngineParams(full_load=full, drag=drag, fuel_map=fuel, **engine_kw)
        gb = _need(d, "gearbox", where)
        ratios = tuple(map(float, _need(gb, "ratios", where + ".gearbox")))
        raw_losses = _need(gb, "losses", where + ".gearbox")
        if isinstance(raw_losses, dict):  # one model for all gears, optional direct gear
            losses = tuple(
                _loss(raw_losses.get("direct", raw_losses["indirect"]), where)
                if abs(r - 1.0) < 1e-9
                else _loss(raw_losses["indirect"], where)
                for r in ratios
            )
        else:
            losses = tuple(_loss(x, where) for x in raw_losses)
        gb_kw = {k: v for k, v in gb.items() if k not in ("ratios", "losses", "axle_loss")}
        gearbox = GearboxParams(
            ratios=ratios,
            losses=losses,
            axle_loss=_loss(_need(gb, "axle_loss", where + ".gearbox"), where),
            **gb_kw,
        )
        top = {k: v for k, v in d.items() if k not in ("engine", "gearbox", "comment")}
        return TruckParams(engine=engine, gearbox=gearbox, **top)
    except TypeError as exc:  # unknown / missing keyword
        raise InputFormatError(f"{where}: {exc}") from exc


def load_truck_json(path: Path) -> TruckParams:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputFormatError(f"cannot read truck file {path}: {exc}") from exc
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputFormatError(f"{path}: not JSON ({exc})") from exc
    if not isinstance(d, dict):
        raise InputFormatError(f"{path}: expected a JSON object")
    return truck_from_dict(d, where=str(path))
