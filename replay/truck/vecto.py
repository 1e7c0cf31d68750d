"""Readers for VECTO component files and driving cycles; VECTO truck -> TruckParams.

Formats (VECTO 3.x, JSON files may start with a UTF-8 byte order mark):
- ``.vecto`` job: ``Body.VehicleFile``, ``EngineFile``, ``GearboxFile``.
- ``.vveh`` vehicle: ``CurbWeight`` [kg], ``Loading`` [kg], ``CdA`` [m^2], ``rdyn`` [mm],
  ``AxleConfig.Axles[]`` (``Inertia`` [kgm^2], ``RRCISO``, ``FzISO`` [N],
  ``TwinTyres``, ``AxleWeightShare``), ``VehCat``.
- ``.veng`` engine: ``IdlingSpeed``, ``Inertia``, ``Displacement`` [ccm],
  ``FullLoadCurve`` (.vfld), ``FuelMap`` (.vmap).
- ``.vfld``: ``n [rpm], Mfull [Nm], Mdrag [Nm][, PT1 [s]]``.
- ``.vmap``: ``n [rpm], torque [Nm], fuel [g/h]`` scattered points in speed rows.
- ``.vgbx``: ``Gears[0]`` is the axle, then gears 1..n with ``Ratio`` and ``LossMap``
  (.vtlm); ``TracInt`` [s] traction interruption, ``ShiftTime`` [s], ``TqReserve`` [%].
- ``.vtlm``: ``input speed [rpm], input torque [Nm], torque loss [Nm][, eff]``.
- ``.vdri`` cycle: ``<s>,<v>,<grad>,<stop>`` per metre: distance [m], target speed
  [km/h], grade [%], stop time [s]. Altitude is the running sum of grade x step.

Loss maps are fitted (least squares) to our linear :class:`GearLoss` model and fuel
maps re-gridded onto a rectangle for bilinear lookup; the fit residuals are kept in
``TruckParams.meta`` so a poor fit is visible.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.errors import InputFormatError
from replay.truck.params import (
    Curve,
    EngineParams,
    FuelMap,
    G,
    GearboxParams,
    GearLoss,
    TruckParams,
)

FloatArray = NDArray[np.float64]
TRAILER_MASS_KG = 7500.0  # VECTO's generic semitrailer for a tractor (declaration mode)
TRAILER_RRC = 0.0055  # our assumption for the trailer tyres (not in the tractor files)
RRC_BETA = 0.9  # VECTO's load dependence: RRC = RRC_ISO * (Fz / Fz_ISO)^(beta - 1)
# generic axle load shares for a 4x2 tractor + 3-axle semitrailer when the file has none
DEFAULT_SHARES = (0.20, 0.25, 0.55)


# --- low-level readers ---------------------------------------------------------------------


def read_json(path: Path) -> dict[str, Any]:
    """A VECTO JSON file (BOM tolerated); returns its ``Body`` (or the whole object)."""
    try:
        obj = json.loads(Path(path).read_text(encoding="utf-8-sig"))
    except OSError as exc:
        raise InputFormatError(f"cannot read {path}: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise InputFormatError(f"{path}: not JSON ({exc})") from exc
    if not isinstance(obj, dict):
        raise InputFormatError(f"{path}: expected a JSON object")
    body = obj.get("Body", obj)
    if not isinstance(body, dict):
        raise InputFormatError(f"{path}: 'Body' is not an object")
    return body


def read_csv_table(path: Path, min_cols: int) -> FloatArray:
    """A VECTO CSV table (header line, ``#`` comments, BOM) as a float array."""
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputFormatError(f"cannot read {path}: {exc}") from exc
    rows: list[list[float]] = []
    header_seen = False
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        try:
            vals = [float(x) for x in row[:min_cols]]
        except ValueError:
            if not header_seen and not rows:
                header_seen = True  # the header line
                continue
            raise InputFormatError(f"{path}:{lineno}: not a number in {row!r}") from None
        if len(vals) < min_cols:
            raise InputFormatError(f"{path}:{lineno}: expected {min_cols} columns")
        rows.append(vals)
    if not rows:
        raise InputFormatError(f"{path}: no data rows")
    return np.asarray(rows, dtype=np.float64)


def read_vfld(path: Path) -> tuple[Curve, Curve, float]:
    """Full-load curve, drag curve, and the mean PT1 time constant [s] (0.6 if absent)."""
    t = read_csv_table(path, 3)
    order = np.argsort(t[:, 0])
    t = t[order]
    full = Curve(tuple(t[:, 0]), tuple(t[:, 1]))
    drag = Curve(tuple(t[:, 0]), tuple(t[:, 2]))
    pt1 = 0.6
    try:
        t4 = read_csv_table(path, 4)
        pt1 = float(np.mean(t4[:, 3]))
    except InputFormatError:
        pass
    return full, drag, pt1


def read_vmap(path: Path) -> FloatArray:
    """Fuel map points (n rpm, torque Nm, fuel g/h)."""
    return read_csv_table(path, 3)


def regrid_fuel_map(points: FloatArray, drag: Curve, torque_step: float = 100.0) -> FuelMap:
    """Scattered VECTO map rows (one torque sweep per speed) onto a rectangle.

    Per speed row the torque sweep is interpolated linearly (extrapolated with the last
    slope above the row's top, to keep the map continuous up to the grid's top); below
    the row's drag torque the flow is 0."""
    speeds = np.unique(points[:, 0])
    t_lo = min(float(points[:, 1].min()), min(drag.y)) - torque_step
    t_hi = float(points[:, 1].max()) + 2 * torque_step
    regular = np.arange(math.floor(t_lo / torque_step) * torque_step, t_hi, torque_step)
    torques = np.unique(np.concatenate([regular, points[:, 1]]))  # map points stay exact
    rows = []
    for n in speeds:
        pts = points[points[:, 0] == n]
        pts = pts[np.argsort(pts[:, 1])]
        tq, fu = pts[:, 1], pts[:, 2]
        if len(tq) < 2:
            raise InputFormatError(f"fuel map: speed row {n} rpm has fewer than 2 points")
        row = np.interp(torques, tq, fu)
        above = torques > tq[-1]
        slope = (fu[-1] - fu[-2]) / (tq[-1] - tq[-2])
        row[above] = fu[-1] + slope * (torques[above] - tq[-1])
        d = drag(float(n))
        row[torques <= min(d, tq[0])] = 0.0
        rows.append(tuple(float(x) for x in np.maximum(row, 0.0)))
    return FuelMap(tuple(float(s) for s in speeds), tuple(float(t) for t in torques), tuple(rows))


def read_vtlm(path: Path) -> FloatArray:
    """Transmission loss map points (input rpm, input torque Nm, loss Nm)."""
    return read_csv_table(path, 3)


def fit_gear_loss(
    points: FloatArray, max_rpm: float = 3000.0, max_torque: float | None = None
) -> tuple[GearLoss, float]:
    """Least-squares fit of ``c0 + c1 n + k_pos T+ + k_neg T-`` to a loss map; returns
    the model and the RMS residual [Nm] over the fitted region."""
    n, t, loss = points[:, 0], points[:, 1], points[:, 2]
    sel = n <= max_rpm
    if max_torque is not None:
        sel &= np.abs(t) <= max_torque
    n, t, loss = n[sel], t[sel], loss[sel]
    if len(n) < 4:
        raise InputFormatError("loss map: too few points to fit")
    a = np.column_stack([np.ones_like(n), n, np.maximum(t, 0.0), np.maximum(-t, 0.0)])
    coef, *_ = np.linalg.lstsq(a, loss, rcond=None)
    rms = float(np.sqrt(np.mean((a @ coef - loss) ** 2)))
    return GearLoss(float(coef[0]), float(coef[1]), float(coef[2]), float(coef[3])), rms


@dataclass(frozen=True, slots=True)
class DrivingCycle:
    """A distance-based VECTO cycle: per-row distance, target speed, grade, stop time."""

    s: FloatArray  # [m]
    v_kmh: FloatArray  # target speed [km/h]
    grade_pct: FloatArray  # [%]
    stop_s: FloatArray  # stop duration at this row [s]
    name: str = "cycle"

    @property
    def length(self) -> float:
        return float(self.s[-1] - self.s[0])

    def altitude(self) -> FloatArray:
        """Running sum of grade x step (m), starting at 0."""
        ds = np.diff(self.s)
        return np.concatenate([[0.0], np.cumsum(self.grade_pct[:-1] / 100.0 * ds)])

    def road(self) -> CycleRoad:
        return CycleRoad(self.s - self.s[0], self.altitude(), self.grade_pct / 100.0, self.name)


@dataclass(frozen=True, slots=True)
class CycleRoad:
    """Road of a cycle: grade constant from one row to the next, altitude linear."""

    s: FloatArray
    alt: FloatArray
    grade: FloatArray
    name: str = "cycle"
    meta: dict[str, object] = field(default_factory=dict)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def _index(self, s: ArrayLike) -> Any:
        return np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 1)

    def slope_at(self, s: ArrayLike) -> Any:
        g = np.arctan(self.grade[self._index(s)])
        return float(g) if np.ndim(g) == 0 else g

    def altitude_at(self, s: ArrayLike) -> Any:
        a = np.interp(s, self.s, self.alt)
        return float(a) if np.ndim(a) == 0 else a


def read_vdri(path: Path | str) -> DrivingCycle:
    """A distance-based driving cycle ``<s>,<v>,<grad>,<stop>``."""
    path = Path(path)
    t = read_csv_table(path, 4)
    s = t[:, 0]
    if np.any(np.diff(s) <= 0):
        raise InputFormatError(f"{path}: distance column must increase strictly")
    if np.any(t[:, 1] < 0) or np.any(t[:, 3] < 0):
        raise InputFormatError(f"{path}: negative target speed or stop time")
    return DrivingCycle(s, t[:, 1].copy(), t[:, 2].copy(), t[:, 3].copy(), name=path.stem)


# --- truck assembly ------------------------------------------------------------------------


def _resolve_job(path: Path) -> tuple[Path, Path, Path]:
    """(vehicle, engine, gearbox) files for a job file, a directory, or a .vveh."""
    path = Path(path)
    if path.is_dir():
        jobs = sorted(path.glob("*.vecto"))
        if jobs:
            path = jobs[0]
        else:
            vehs = sorted(path.glob("*.vveh"))
            if not vehs:
                raise InputFormatError(f"{path}: no .vecto job or .vveh vehicle file")
            path = vehs[0]
    base = path.parent
    if path.suffix.lower() == ".vecto":
        job = read_json(path)
        try:
            return (base / job["VehicleFile"], base / job["EngineFile"], base / job["GearboxFile"])
        except KeyError as exc:
            raise InputFormatError(f"{path}: missing {exc}") from exc
    if path.suffix.lower() == ".vveh":
        stem = path.with_suffix("")
        return path, stem.with_suffix(".veng"), stem.with_suffix(".vgbx")
    raise InputFormatError(f"{path}: expected a directory, .vecto or .vveh file")


def _need(d: dict[str, Any], key: str, where: Path) -> Any:
    if key not in d:
        raise InputFormatError(f"{where}: missing key {key!r}")
    return d[key]


def load_vecto_engine(path: Path) -> tuple[EngineParams, dict[str, Any]]:
    body = read_json(path)
    base = path.parent
    full, drag, pt1 = read_vfld(base / _need(body, "FullLoadCurve", path))
    points = read_vmap(base / _need(body, "FuelMap", path))
    fuel = regrid_fuel_map(points, drag)
    idle = float(_need(body, "IdlingSpeed", path))
    eng = EngineParams(
        full_load=full,
        drag=drag,
        fuel_map=fuel,
        idle_rpm=idle,
        max_rpm=float(full.x[-1]),
        inertia_kgm2=float(body.get("Inertia", 5.0)),
        reference_torque_nm=float(max(full.y)),
        torque_time_constant_s=0.2,
        displacement_l=float(body.get("Displacement", 0.0)) / 1000.0,
        name=str(body.get("ModelName", path.stem)),
    )
    meta = {
        "vfld_pt1_mean_s": pt1,
        "whtc": {k: body.get(f"WHTC-{k}") for k in ("Urban", "Rural", "Motorway")},
    }
    return eng, meta


def load_vecto_gearbox(path: Path) -> tuple[GearboxParams, dict[str, Any]]:
    body = read_json(path)
    base = path.parent
    gears = _need(body, "Gears", path)
    if not isinstance(gears, list) or len(gears) < 2:
        raise InputFormatError(f"{path}: 'Gears' needs the axle and at least one gear")
    fits: dict[str, float] = {}
    cache: dict[str, GearLoss] = {}

    def loss_of(entry: dict[str, Any], axle: bool) -> GearLoss:
        name = str(_need(entry, "LossMap", path))
        if name not in cache:
            pts = read_vtlm(base / name)
            model, rms = fit_gear_loss(pts, max_torque=None if axle else 3000.0)
            cache[name] = model
            fits[name] = rms
        return cache[name]

    axle = gears[0]
    ratios = tuple(float(_need(g, "Ratio", path)) for g in gears[1:])
    gb = GearboxParams(
        ratios=ratios,
        losses=tuple(loss_of(g, False) for g in gears[1:]),
        axle_ratio=float(_need(axle, "Ratio", path)),
        axle_loss=loss_of(axle, True),
        shift_time_s=float(body.get("TracInt", 1.0)),
        torque_reserve=float(body.get("TqReserve", 20.0)) / 100.0,
        shift_hold_s=max(2.0, float(body.get("ShiftTime", 2.0))),
        name=str(body.get("ModelName", path.stem)),
    )
    return gb, {"loss_fit_rms_nm": fits, "gearbox_type": body.get("GearboxType")}


def vecto_rolling_resistance(
    axles: list[dict[str, Any]], mass_kg: float, trailer: bool
) -> float:
    """Vehicle RRC as VECTO weights it: per axle ``RRC_ISO (Fz/Fz_ISO)^(beta-1)``
    weighted by axle load share; a semitrailer's axles get ``TRAILER_RRC``."""
    shares = [float(a.get("AxleWeightShare", 0.0)) for a in axles]
    entries: list[tuple[float, float, float, int]] = []  # share, rrc_iso, fz_iso, wheels
    if sum(shares) <= 0.0:
        tractor_share = DEFAULT_SHARES[0] + DEFAULT_SHARES[1] if trailer else 1.0
        base = [DEFAULT_SHARES[0], DEFAULT_SHARES[1]] if len(axles) == 2 else [1.0] * len(axles)
        tot = sum(base)
        shares = [b / tot * tractor_share for b in base]
    for a, sh in zip(axles, shares, strict=True):
        wheels = 4 if a.get("TwinTyres") else 2
        entries.append((sh, float(a.get("RRCISO", 0.006)), float(a.get("FzISO", 31300.0)), wheels))
    if trailer:
        rest = 1.0 - sum(e[0] for e in entries)
        if rest > 0:
            entries.append((rest, TRAILER_RRC, 37500.0, 6))
    total = sum(e[0] for e in entries)
    crr = 0.0
    for share, rrc, fz_iso, wheels in entries:
        fz = share / total * mass_kg * G / wheels
        crr += share / total * rrc * (fz / fz_iso) ** (RRC_BETA - 1.0)
    return crr


def load_vecto_truck(
    path: Path | str, mass_kg: float | None = None, *, aux_power_kw: float = 4.4,
    trailer_mass_kg: float | None = None,
) -> TruckParams:
    """Build a :class:`TruckParams` from a VECTO job (dir, .vecto or .vveh).

    ``mass_kg`` is the gross combination mass (default: curb + trailer + ``Loading``).
    A ``Tractor`` gets VECTO's generic semitrailer (7.5 t) unless told otherwise."""
    veh_path, eng_path, gbx_path = _resolve_job(Path(path))
    veh = read_json(veh_path)
    engine, eng_meta = load_vecto_engine(eng_path)
    gearbox, gb_meta = load_vecto_gearbox(gbx_path)
    is_tractor = str(veh.get("VehCat", "")).lower() == "tractor"
    if trailer_mass_kg is None:
        trailer_mass_kg = TRAILER_MASS_KG if is_tractor else 0.0
    curb = float(_need(veh, "CurbWeight", veh_path)) + float(veh.get("CurbWeightExtra", 0.0))
    loading = float(veh.get("Loading", 0.0))
    gross = curb + trailer_mass_kg + loading if mass_kg is None else float(mass_kg)
    axles = list(_need(_need(veh, "AxleConfig", veh_path), "Axles", veh_path))
    crr = vecto_rolling_resistance(axles, gross, trailer=trailer_mass_kg > 0.0)
    wheel_inertia = sum(float(a.get("Inertia", 0.0)) for a in axles)
    if trailer_mass_kg > 0.0 and axles:
        wheel_inertia += 3 * float(axles[-1].get("Inertia", 0.0))  # trailer axles
    rdyn_mm = float(_need(veh, "rdyn", veh_path))
    truck = TruckParams(
        engine=engine,
        gearbox=gearbox,
        tractor_mass_kg=curb,
        trailer_mass_kg=trailer_mass_kg,
        payload_kg=0.0,
        cda_m2=float(_need(veh, "CdA", veh_path)),
        c_rr=crr,
        wheel_radius_m=rdyn_mm / 1000.0 if rdyn_mm > 10.0 else rdyn_mm,
        wheel_inertia_kgm2=wheel_inertia,
        aux_power_kw=aux_power_kw,
        name=str(engine.name),
        meta={"source": str(veh_path.parent), **eng_meta, **gb_meta, "c_rr_at_kg": gross},
    )
    return truck.with_gross_mass(gross)
