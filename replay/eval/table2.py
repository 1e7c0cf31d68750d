"""Table II: every method on the evaluation scenarios at six target speeds, closed loop.

Protocol (the paper's simulation protocol, ``../shared/paper``):

* methods: ``pcc`` (physics DP on the 3 km look-ahead with an ECU-style mass estimate,
  nominal coefficients and a generic engine map: :mod:`gateway.plan.pcc`), ``pcc_rule``
  (the rule-based look-ahead cruise trucks ship, VECTO's PCC, on the same spec sheet and
  mass estimate: :mod:`gateway.plan.pcc_rule`), ``cc`` (the
  virtual truck's own cruise control at the target speed), ``oracle`` (the same DP with
  the true physics over the whole route: :mod:`replay.eval.oracle`), ``npc_nvformer``,
  ``npc_lstm``, ``npc_transformer`` (NPC with each shipped model), and the diagnostic
  ``npc_truth`` (NPC whose predictor is the plant's own physics,
  :mod:`replay.eval.truth`: what the planner loses with a perfect model). Every method but CC
  drives through the same ``GatewayCore`` (controller, supervisor, TSC1 frames) against
  the virtual truck in the in-process closed loop (:mod:`replay.eval.closed_loop`).
* roads: the 15 scenarios (``replay.truck.scenarios``), about 10 km each; optionally 10 km
  windows of the VECTO Long Haul cycle (altitude only), reported separately.
* targets: 19.44, 20.28, 21.11, 21.94, 22.78, 23.61 m/s.
* trucks: one per road, a sibling of the fleet's series (``TruckParams.vary`` with a
  seed no fleet truck has) at a load inside the fleet's range (17, 24, 31, 38, 45 t over
  the roads; ``--extrapolation``: 52 t), in the trip conditions of world K
  (``replay.truck.world``, seeds no fleet trip has). The PCC reads only the spec sheet and
  the ECU's mass estimate (8.5 % mean error, seeded per road: :func:`pcc_vehicle_model`);
  the oracle the true parameters and the trip's wind and road state.
* per road and method: fuel [L/100 km] over mean speed (distance / time) fitted by least
  squares (linear by default) and read at 21.5 m/s; speed difference = mean over the
  runs of |mean speed - target|; cost = F + 0.1 x speed difference; averages over the
  roads every available method completed; fuel saving against PCC and CC; gap to the
  oracle.

A method whose model artifact is missing or does not load is reported as missing with
the reason; nothing is ever filled in for it.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from replay.executors import ExecutorSpec, run_tasks

log = logging.getLogger(__name__)

METHODS: tuple[str, ...] = ("pcc", "pcc_rule", "cc", "oracle", "npc_nvformer", "npc_lstm",
                            "npc_transformer", "npc_truth", "pcc_truth")
NPC_KINDS: dict[str, str] = {"npc_nvformer": "nvformer", "npc_lstm": "lstm",
                             "npc_transformer": "transformer"}
TARGETS: tuple[float, ...] = (19.44, 20.28, 21.11, 21.94, 22.78, 23.61)
QUICK_TARGETS: tuple[float, ...] = (20.28, 22.78)
QUICK_SCENARIOS: tuple[str, ...] = ("crest", "mixed_hilly", "undulating_short")
V_READ = 21.5
W_SPEED = 0.1
# loads inside the fleet's range (15-49 t) spread over the roads; the extrapolation table
# drives outside it (12 t is below the series' empty mass of 15.1 t: 52 t only)
EVAL_MASSES_KG: tuple[float, ...] = (17_000.0, 24_000.0, 31_000.0, 38_000.0, 45_000.0)
EXTRAPOLATION_MASSES_KG: tuple[float, ...] = (52_000.0,)
TRUCK_SEED_BASE = 9_100  # fleet trucks use seeds 0..39 (paper_fleet): none of these
MASS_EST_SEED_BASE = 9_300
VECTO_WINDOW_M = 10_000.0
# every drive starts with this approach (``replay.truck.scenarios.approach_road``) on which the
# truck runs on its own cruise control and the gateway only listens: a scenario is a
# stretch of a trip, and NPC's sample primitives come from the trip's past (12 km give
# the sampler 9 distinct windows, its full p = 10 from the scenario's first km on). Only
# the scenario after it is measured.
APPROACH_M = 12_000.0
DEFAULT_VECTO_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "vecto"


# --- what one run is ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RunSpec:
    method: str
    road: str  # scenario name, or "vecto:<start_m>"
    v_target: float
    road_index: int  # which evaluation truck / mass estimate
    masses_kg: tuple[float, ...] = EVAL_MASSES_KG
    mass_error_pct: float = 8.5
    vary_pct: float = 3.0
    distance_m: float | None = None  # None: the whole road
    world_k: float = 0.0  # spread scale of the trip conditions (replay.truck.world)
    vecto_dir: str = str(DEFAULT_VECTO_DIR)
    series_dir: str | None = None  # write the run's series CSV here
    model_dir: str | None = None  # NPC model directory (None: the shipped one)
    models_root: str | None = None  # a directory with nvformer/, lstm/, transformer/
    approach_m: float = APPROACH_M  # 0: the scenario from a cold start
    # gateway configuration overrides (dotted keys, as ``npc run --set``) for every method
    # that drives through the gateway
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> str:
        return f"{self.method}_{self.road.replace(':', '-')}_{self.v_target:.2f}"


def eval_truck(road_index: int, masses_kg: Sequence[float] = EVAL_MASSES_KG,
               vary_pct: float = 3.0) -> Any:
    """The evaluation truck of road ``road_index``: a series sibling at its load."""
    from replay.truck.params import TruckParams

    mass = float(masses_kg[road_index % len(masses_kg)])
    return TruckParams.default().vary(TRUCK_SEED_BASE + road_index, vary_pct).with_gross_mass(
        mass)


def eval_conditions(road_index: int, params: Any, world_k: float,
                    mass_error_pct: float = 8.5) -> Any:
    """The trip conditions of road ``road_index``'s evaluation truck: its tyres, engine and
    ECU from the truck's seed, weather, wind, road state and the ECU's mass estimate from
    the road's (seeds no fleet trip uses; at K = 0 the mass estimate is today's)."""
    from replay.truck.world import draw_conditions

    return draw_conditions(world_k, TRUCK_SEED_BASE + road_index, MASS_EST_SEED_BASE + road_index,
                           gross_mass_kg=params.gross_mass_kg, mass_error_pct=mass_error_pct)


def pcc_vehicle_model(ecu: dict[str, Any]) -> Any:
    """What the evaluation's PCC knows: the spec sheet (``PccVehicleModel``'s nominal box
    trailer CdA, c_rr, standard air, generic engine) and the mass the ECU reports (CVW),
    from ``TripConditions.ecu_values()`` -- nothing of the plant's truth."""
    from gateway.plan.pcc import PccVehicleModel

    return PccVehicleModel(mass_kg=float(ecu["cvw_gross_mass_kg"]))


def pcc_mass_estimate(road_index: int, true_mass_kg: float, error_pct: float) -> float:
    from gateway.plan.pcc import estimate_mass

    return estimate_mass(true_mass_kg, error_pct, seed=MASS_EST_SEED_BASE + road_index)


def load_road(name: str, vecto_dir: str | Path = DEFAULT_VECTO_DIR) -> Any:
    """A scenario by name, or ``vecto:<start_m>``: a 10 km window of Long Haul (altitude
    only: the cycle's target speeds and stops are not used)."""
    from replay.truck.roads import RoadProfile

    if name.startswith("vecto:"):
        from replay.truck.roads import load_vdri

        start = float(name.split(":", 1)[1])
        cyc = load_vdri(Path(vecto_dir) / "Long_Haul.vdri")
        sec = cyc.section(start, min(start + VECTO_WINDOW_M, cyc.length), name=name)
        return RoadProfile(sec.s, sec.altitude, sec.grade, None, name, {})
    from replay.truck.scenarios import load_scenario

    return load_scenario(name)


def with_approach(scenario: Any, approach_m: float) -> Any:
    """The road a drive runs on: the first ``approach_m`` of the approach road, then the
    scenario (``approach_m`` 0: the scenario alone)."""
    if approach_m < 0.0:
        raise ValueError(f"approach must be >= 0 m, got {approach_m}")
    if approach_m == 0.0:
        return scenario
    from replay.truck.scenarios import approach_road

    lead = approach_road()
    if approach_m > lead.length:
        raise ValueError(f"approach {approach_m:.0f} m is longer than the approach road "
                         f"({lead.length:.0f} m)")
    return lead.section(0.0, approach_m).then(scenario)


def vecto_windows(vecto_dir: str | Path = DEFAULT_VECTO_DIR) -> list[str]:
    from replay.truck.roads import load_vdri

    cyc = load_vdri(Path(vecto_dir) / "Long_Haul.vdri")
    n = int(cyc.length // VECTO_WINDOW_M)
    return [f"vecto:{k * VECTO_WINDOW_M:.0f}" for k in range(n)]


# --- running -----------------------------------------------------------------------------------

_PREDICTORS: dict[str, Any] = {}


def npc_model_dir(method: str, model_dir: str | None = None,
                  models_root: str | None = None) -> Path:
    """The model of an NPC method: ``model_dir``, else ``models_root/<kind>``, else the
    shipped ``models/artifacts/<kind>``."""
    from gateway.plan.predict import default_model_dir

    if model_dir:
        return Path(model_dir)
    if models_root:
        return Path(models_root) / NPC_KINDS[method]
    return default_model_dir(NPC_KINDS[method])


def _predictor(method: str, model_dir: str | None, models_root: str | None = None) -> Any:
    path = npc_model_dir(method, model_dir, models_root)
    key = str(path)
    if key not in _PREDICTORS:
        from gateway.plan.predict import load_predictor

        _PREDICTORS[key] = load_predictor(path, threads=1, spinning=False)
    return _PREDICTORS[key]


def check_method(method: str, model_dir: str | None = None,
                 models_root: str | None = None) -> str | None:
    """None when ``method`` can run here, else why not (for NPC: the model artifact)."""
    if method not in NPC_KINDS:
        return None if method in METHODS else f"unknown method {method!r}"
    path = npc_model_dir(method, model_dir, models_root)
    if not path.exists():
        return f"model artifact {path} is missing"
    try:
        _predictor(method, model_dir, models_root)
    except Exception as exc:  # any load failure means: not available, say why
        return f"model artifact {path} does not load: {type(exc).__name__}: {exc}"
    return None


def run_one(spec: RunSpec) -> dict[str, Any]:
    """One closed-loop drive; a dict row for ``runs.csv`` (never raises: errors are rows)."""
    t_wall = time.perf_counter()
    row: dict[str, Any] = {"method": spec.method, "road": spec.road,
                           "v_target": spec.v_target, "status": "ok", "detail": ""}
    try:
        row.update(_run(spec))
    except Exception as exc:  # a failing run is reported, never silently dropped
        log.exception("run %s failed", spec.key)
        row["status"] = "error"
        row["detail"] = f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - t_wall
    return row


def _run(spec: RunSpec) -> dict[str, Any]:
    from gateway.service.config import load_config, with_target
    from gateway.service.core import GatewayCore
    from replay.eval.closed_loop import route_from_road, run_closed_loop
    from replay.truck.cruise import CruiseController
    from replay.truck.ecus.nodes import EcuConfig
    from replay.truck.rig import RigConfig, TruckRig

    scenario = load_road(spec.road, spec.vecto_dir)
    params = eval_truck(spec.road_index, spec.masses_kg, spec.vary_pct)
    vt = float(spec.v_target)
    distance = (scenario.length if spec.distance_m is None
                else min(spec.distance_m, scenario.length))
    approach = float(spec.approach_m)
    road = with_approach(scenario, approach)
    cond = eval_conditions(spec.road_index, params, spec.world_k, spec.mass_error_pct)
    params = cond.apply(params)
    world = cond.along(road)
    rig = TruckRig(params, road, CruiseController(vt, mass_kg=params.gross_mass_kg),
                   RigConfig(ecus=cond.ecu_config(EcuConfig())), v0=vt, world=world)
    out: dict[str, Any] = {"mass_kg": params.gross_mass_kg, "truck": params.name,
                           **{f"world_{k}": v for k, v in cond.to_dict().items()}}
    core = None
    if spec.method != "cc":
        config = with_target(load_config(None, dict(spec.overrides)), vt)
        # the mass a gateway is told is the one the truck's ECU reports (CVW), for every
        # planner that uses one (PCC's model, NPC's physics seeds)
        config = replace(config, planner=replace(
            config.planner, pcc_mass_kg=float(cond.ecu_values()["cvw_gross_mass_kg"])))
        route = route_from_road(road)
        if spec.method in ("pcc", "pcc_rule"):
            from gateway.plan import pcc, pcc_rule

            build = pcc.build_planner if spec.method == "pcc" else pcc_rule.build_planner
            model = pcc_vehicle_model(cond.ecu_values())
            out["est_mass_kg"] = model.mass_kg
            core = GatewayCore(config, None, route,
                               planner_factory=lambda c, tr: build(c, tr, model))
        elif spec.method == "oracle":
            from replay.eval.oracle import (
                OraclePlanner,
                route_slopes,
                solve_oracle,
                world_grade,
            )

            theta = route_slopes(scenario.altitude_at, distance)
            if world is not None:  # the trip's actual wind and road state
                theta = theta + world_grade(world, params, vt, approach, theta.size)
            sol = solve_oracle(params, theta, vt, vt)
            out["oracle_dp_l_per_100km"] = sol.fuel_l_per_100km
            out["oracle_dp_mean_speed_mps"] = sol.mean_speed_mps
            out["oracle_dp_forced_moves"] = int((~sol.trajectory.feasible).sum())
            core = GatewayCore(config, None, route,
                               planner_factory=lambda c, tr: OraclePlanner(
                                   params, sol, tr, s_offset_m=approach))
        elif spec.method == "pcc_truth":  # the PCC DP on the plant's own driveline
            from gateway.plan import pcc
            from replay.eval.oracle import TrueDriveline

            true_model = TrueDriveline(params)
            core = GatewayCore(config, None, route, planner_factory=lambda c, tr: (
                pcc.PccPlanner.from_gateway_config(c, tr, true_model)))  # type: ignore[arg-type]
        elif spec.method == "npc_truth":
            from replay.eval.truth import TruthPredictor

            core = GatewayCore(config, TruthPredictor(params), route)
        else:
            core = GatewayCore(config, _predictor(spec.method, spec.model_dir, spec.models_root),
                               route)
            out["model"] = str(npc_model_dir(spec.method, spec.model_dir, spec.models_root))
        if core.passive:
            raise RuntimeError(f"gateway is passive: {core.passive_reason}")
    res = run_closed_loop(rig, core, distance_m=approach + distance, plan_from_m=approach)
    summ = res.summary()
    out.update({
        "fuel_l": res.fuel_l, "distance_m": res.distance_m, "duration_s": res.sim_s,
        "mean_speed_mps": summ["mean_speed_mps"],
        "fuel_l_per_100km": summ["fuel_l_per_100km"],
        "engaged_share": summ["engaged_share"], "plans": res.plans,
        "plan_failures": res.plan_failures, "stop_reason": res.stop_reason,
        "disengagements": sum(1 for e in res.events if e.get("to") == "releasing"
                              and e.get("reason") != "controller_release"),
        "disengage_reasons": ";".join(sorted({str(e.get("reason")) for e in res.events
                                              if e.get("to") == "releasing"
                                              and e.get("reason") != "controller_release"})),
    })
    if spec.series_dir is not None:
        write_series(Path(spec.series_dir) / f"{spec.key}.csv", res.series.arrays())
    return out


def write_series(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(arrays)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        cols = [np.asarray(arrays[k]) for k in keys]
        for i in range(len(cols[0]) if cols else 0):
            w.writerow([_fmt(c[i]) for c in cols])


def _fmt(x: Any) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(int(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.6g}"


def run_all(specs: Sequence[RunSpec], jobs: int = 2, progress: bool = True,
            executor: ExecutorSpec | None = None) -> list[dict[str, Any]]:
    """Every run, with a progress bar: on ``executor`` (default: ``jobs`` local processes,
    in this one when ``jobs`` is 1)."""
    from tqdm import tqdm

    order = sorted(specs, key=_expected_cost, reverse=True)  # long ones first
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(order), desc="npc eval", unit="run", disable=not progress,
               dynamic_ncols=True)
    where = executor or ExecutorSpec("local", max(1, jobs))
    try:  # workers stop with this process (SIGTERM included: replay.executors)
        for row in run_tasks(run_one, order, where, maxtasksperchild=40):
            rows.append(row)
            bar.update(1)
    finally:
        bar.close()
    key = {s.key: i for i, s in enumerate(specs)}
    rows.sort(key=lambda r: key.get(RunSpec(r["method"], r["road"], r["v_target"], 0).key, 0))
    return rows


def _expected_cost(spec: RunSpec) -> float:
    return {"cc": 1.0, "oracle": 4.0, "pcc_rule": 4.0, "pcc": 6.0}.get(spec.method, 8.0)


# --- the numbers ---------------------------------------------------------------------------------


def fit_at(speeds: Sequence[float], fuels: Sequence[float], v_read: float = V_READ,
           degree: int = 1) -> float:
    """Least-squares polynomial fuel(mean speed) read at ``v_read`` (degree lowered to
    what the points support; one point: its value). ``degree`` 0 = auto: quadratic with
    five or more distinct speeds (fuel over speed is convex), else linear."""
    x = np.asarray(speeds, dtype=np.float64)
    y = np.asarray(fuels, dtype=np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size == 0:
        return math.nan
    distinct = np.unique(np.round(x, 6)).size
    if degree <= 0:  # auto: a parabola once there are enough speeds to pin one down
        degree = 2 if distinct >= 5 else 1
    deg = min(int(degree), distinct - 1)
    if deg <= 0:
        return float(y.mean())
    coef = np.polyfit(x, y, deg)
    return float(np.polyval(coef, v_read))


@dataclass(slots=True)
class MethodSummary:
    fuel_l_per_100km: float | None = None
    speed_diff: float | None = None
    cost: float | None = None
    speed_bias: float | None = None  # mean of (mean speed - target), signed
    saving_vs_pcc_pct: float | None = None
    saving_vs_cc_pct: float | None = None
    gap_to_oracle_pct: float | None = None
    roads: int = 0
    runs: int = 0
    failed_runs: int = 0
    engaged_share: float | None = None
    # the supervisor's hand-backs (disengagements but the controller's own releases)
    # summed over the runs of the averaged roads, and of those runs the ones that handed
    # back to the truck's retarder at least once; None where runs made no plan (no
    # gateway drove: CC) or did not record them
    handbacks: int | None = None
    retarder_runs: int | None = None
    missing: str | None = None
    per_road: dict[str, dict[str, Any]] = field(default_factory=dict)
    # roads read off the reading speed ({road: speed}) and roads left out of the averages
    # because no speed was reached by every method (``read_speeds``)
    read_off: dict[str, float] = field(default_factory=dict)
    unread_roads: list[str] = field(default_factory=list)
    # against cruise control at the same target (its set speed), run by run on the
    # common roads, not read at a common speed: what a driver who swaps CC for this
    # method sees (mean fuel saving [%], mean speed difference [m/s], pairs)
    same_set_saving_vs_cc_pct: float | None = None
    same_set_speed_vs_cc_mps: float | None = None
    same_set_pairs: int = 0


def read_speeds(per: dict[str, dict[str, list[dict[str, Any]]]], methods: Sequence[str],
                v_read: float = V_READ) -> dict[str, float | None]:
    """Per road the mean speed its fuel is read at: ``v_read`` where every method's runs
    reached speeds on both sides of it, else the speed nearest ``v_read`` that every
    method's runs bracket (a road whose targets cannot be held, e.g. a long climb that
    no truck crests at the target, is read where the trucks actually drove, not at a
    fitted parabola's extrapolation); None where no speed is bracketed by every method
    (the road is then left out of the averages and named)."""
    roads = sorted({road for m in methods for road in per.get(m, {})})
    out: dict[str, float | None] = {}
    for road in roads:
        spans = [(min(v), max(v)) for m in methods if road in per.get(m, {})
                 for v in [[float(r["mean_speed_mps"]) for r in per[m][road]]]]
        lo, hi = max(a for a, _ in spans), min(b for _, b in spans)
        out[road] = None if lo > hi + 1e-9 else float(min(max(v_read, lo), hi))
    return out


def aggregate(rows: Iterable[dict[str, Any]], methods: Sequence[str] = METHODS,
              v_read: float = V_READ, degree: int = 1,
              missing: dict[str, str] | None = None) -> dict[str, MethodSummary]:
    """Per method: fitted fuel per road read at the road's speed (:func:`read_speeds`),
    then averages over the roads that every available method completed and that have
    a speed every method reached (so that the averages compare like with like)."""
    missing = dict(missing or {})
    rows = list(rows)
    out: dict[str, MethodSummary] = {m: MethodSummary(missing=missing.get(m)) for m in methods}
    per: dict[str, dict[str, list[dict[str, Any]]]] = {m: {} for m in methods}
    for r in rows:
        m = r["method"]
        if m not in per:
            continue
        if r.get("status") != "ok":
            out[m].failed_runs += 1
            continue
        per[m].setdefault(r["road"], []).append(r)
    reading = read_speeds(per, [m for m in methods if m not in PSEUDO_METHODS
                                and out[m].missing is None], v_read)
    for m in methods:
        s = out[m]
        for road, rs in per[m].items():
            v = [float(r["mean_speed_mps"]) for r in rs]
            f = [float(r["fuel_l_per_100km"]) for r in rs]
            diff = [abs(float(r["mean_speed_mps"]) - float(r["v_target"])) for r in rs]
            bias = [float(r["mean_speed_mps"]) - float(r["v_target"]) for r in rs]
            at = reading.get(road, v_read)
            s.per_road[road] = {"fuel": fit_at(v, f, v_read if at is None else at, degree),
                                "read_at_mps": at,
                                "speed_diff": float(np.mean(diff)),
                                "speed_bias": float(np.mean(bias)), "runs": len(rs),
                                "engaged": float(np.mean([float(r.get("engaged_share") or 0.0)
                                                          for r in rs])),
                                **_handbacks(rs)}
            s.runs += len(rs)
        s.unread_roads = sorted(r for r in s.per_road if reading.get(r, v_read) is None)
        s.read_off = {r: float(at) for r in s.per_road
                      if (at := reading.get(r, v_read)) is not None and abs(at - v_read) > 1e-9}
    available = [m for m in methods if out[m].missing is None and out[m].per_road]
    for m in methods:
        if out[m].missing is None and not out[m].per_road:
            out[m].missing = "no completed runs"
    real = [m for m in available if m not in PSEUDO_METHODS]
    common = sorted(set.intersection(*(set(out[m].per_road) for m in real))) if real else []
    common = [r for r in common if reading.get(r, v_read) is not None]
    for m in available:
        s = out[m]
        lacking = [r for r in common if r not in s.per_road]
        if lacking:  # a derived figure on fewer roads would not compare: say so instead
            s.missing = f"not available on {len(lacking)} of {len(common)} roads " \
                        f"({', '.join(lacking[:4])}{', ...' if len(lacking) > 4 else ''})"
            continue
        pr = [s.per_road[r] for r in common]
        if not pr:
            continue
        s.roads = len(pr)
        s.fuel_l_per_100km = float(np.mean([p["fuel"] for p in pr]))
        s.speed_diff = float(np.mean([p["speed_diff"] for p in pr]))
        s.speed_bias = float(np.mean([p["speed_bias"] for p in pr]))
        s.cost = s.fuel_l_per_100km + W_SPEED * s.speed_diff
        s.engaged_share = float(np.mean([p["engaged"] for p in pr]))
        if all(p["handbacks"] is not None for p in pr):
            s.handbacks = sum(p["handbacks"] for p in pr)
            s.retarder_runs = sum(p["retarder_runs"] for p in pr)

    def fuel(m: str) -> float | None:
        return out[m].fuel_l_per_100km if m in out else None

    for m in available:
        s = out[m]
        if s.fuel_l_per_100km is None or s.missing is not None:
            continue
        for ref, attr in (("pcc", "saving_vs_pcc_pct"), ("cc", "saving_vs_cc_pct")):
            fr = fuel(ref)
            if fr:
                setattr(s, attr, 100.0 * (fr - s.fuel_l_per_100km) / fr)
        fo = fuel("oracle")
        if fo:
            s.gap_to_oracle_pct = 100.0 * (s.fuel_l_per_100km - fo) / fo
    if "cc" in available:
        for m in available:
            if m != "cc" and m not in PSEUDO_METHODS and out[m].missing is None:
                same_set_speed(out[m], per[m], per["cc"], common)
    return out


def same_set_speed(s: MethodSummary, runs: dict[str, list[dict[str, Any]]],
                   cc: dict[str, list[dict[str, Any]]], roads: Sequence[str]) -> None:
    """``s``'s figures against cruise control at the same target on ``roads``: its runs
    paired with CC's by (road, target); the mean fuel saving and speed difference."""
    cc_at = {(road, float(r["v_target"])): r for road in roads for r in cc.get(road, [])}
    saving, dv = [], []
    for road in roads:
        for r in runs.get(road, []):
            c = cc_at.get((road, float(r["v_target"])))
            if c is None or not float(c["fuel_l_per_100km"]) > 0:
                continue
            fc = float(c["fuel_l_per_100km"])
            saving.append(100.0 * (fc - float(r["fuel_l_per_100km"])) / fc)
            dv.append(float(r["mean_speed_mps"]) - float(c["mean_speed_mps"]))
    if saving:
        s.same_set_saving_vs_cc_pct = float(np.mean(saving))
        s.same_set_speed_vs_cc_mps = float(np.mean(dv))
        s.same_set_pairs = len(saving)


LABELS = {"pcc": "PCC", "pcc_rule": "Rule-based PCC (VECTO-style)", "cc": "CC",
          "oracle": "Oracle (true model, whole route)",
          "oracle_dp": "Oracle DP bound (its own model, not driven)",
          "npc_nvformer": "NPC NVFormer", "npc_lstm": "NPC LSTM",
          "npc_transformer": "NPC Transformer",
          "npc_truth": "NPC with the true physics (diagnostic)",
          "pcc_truth": "PCC's 3 km DP with the true physics (diagnostic)"}


PSEUDO_METHODS = ("oracle_dp",)  # derived figures: they never narrow the common roads


def _handbacks(rs: Sequence[dict[str, Any]]) -> dict[str, int | None]:
    """Hand-backs summed over runs, and runs with a retarder hand-back (None where a run
    made no plan, so nothing drove that could hand back: CC; or did not record them:
    runs from before the column)."""
    if any(str(r.get("disengagements", "")).strip() == ""
           or not float(r.get("plans") or 0) for r in rs):
        return {"handbacks": None, "retarder_runs": None}
    return {"handbacks": sum(int(float(r["disengagements"])) for r in rs),
            "retarder_runs": sum("retarder_active" in str(r.get("disengage_reasons") or "")
                                 for r in rs)}


def oracle_dp_rows(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The oracle's own prediction per run (the DP optimum in the true model, before the
    closed loop's controller, AMT and supervisor have their say) as pseudo-runs."""
    out = []
    for r in rows:
        if r["method"] == "oracle" and r.get("status") == "ok" \
                and r.get("oracle_dp_l_per_100km") not in (None, "") \
                and not int(r.get("oracle_dp_forced_moves") or 0):  # a bound it can drive
            out.append({"method": "oracle_dp", "road": r["road"], "v_target": r["v_target"],
                        "status": "ok", "mean_speed_mps": r["oracle_dp_mean_speed_mps"],
                        "fuel_l_per_100km": r["oracle_dp_l_per_100km"],
                        "engaged_share": 1.0})
    return out


def _n(x: float | None, fmt: str = "{:.2f}") -> str:
    return "-" if x is None or not math.isfinite(x) else fmt.format(x)


def markdown_table(summary: dict[str, MethodSummary], title: str = "") -> str:
    lines = []
    if title:
        lines += [f"### {title}", ""]
    lines += ["| Method | Fuel [L/100km] | Speed diff. [m/s] | Cost | Saving vs PCC [%] | "
              "Saving vs CC [%] | Gap to oracle [%] | Engaged | Hand-backs (retarder runs) | "
              "Roads | Runs |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for m, s in summary.items():
        if s.missing is not None:
            lines.append(f"| {LABELS.get(m, m)} | missing: {s.missing} | | | | | | | | | |")
            continue
        back = "-" if s.handbacks is None else f"{s.handbacks} ({s.retarder_runs})"
        lines.append(
            f"| {LABELS.get(m, m)} | {_n(s.fuel_l_per_100km)} | {_n(s.speed_diff)} | "
            f"{_n(s.cost)} | {_n(s.saving_vs_pcc_pct)} | {_n(s.saving_vs_cc_pct)} | "
            f"{_n(s.gap_to_oracle_pct)} | {_n(s.engaged_share, '{:.0%}')} | {back} | "
            f"{s.roads} | {s.runs}{f' ({s.failed_runs} failed)' if s.failed_runs else ''} |")
    lines += reading_notes(summary)
    return "\n".join(lines) + "\n"


def reading_notes(summary: dict[str, MethodSummary]) -> list[str]:
    """The table's footnotes: roads read off the reading speed, roads left out."""
    ref = next((s for s in summary.values() if s.missing is None and s.per_road), None)
    if ref is None:
        return []
    notes = []
    if ref.read_off:
        at = ", ".join(f"{r} at {v:.2f} m/s" for r, v in sorted(ref.read_off.items()))
        notes.append(f"Read where every method drove (the targets were not held): {at}.")
    if ref.unread_roads:
        notes.append("Left out of the averages (no mean speed that every method reached): "
                     + ", ".join(ref.unread_roads) + ".")
    same = [f"{LABELS.get(m, m)} {s.same_set_saving_vs_cc_pct:+.2f} % at "
            f"{s.same_set_speed_vs_cc_mps:+.2f} m/s" for m, s in summary.items()
            if s.same_set_saving_vs_cc_pct is not None and s.same_set_speed_vs_cc_mps is not None]
    if same:
        pairs = max(s.same_set_pairs for s in summary.values())
        notes.append("Against cruise control at the same set speed (run by run, fuel saving "
                     f"at mean speed difference, {pairs} runs each): " + "; ".join(same) + ".")
    return ["", *notes] if notes else []


def json_methods(summary: dict[str, MethodSummary]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for m, s in summary.items():
        d: dict[str, Any] = {"fuel_l_per_100km": s.fuel_l_per_100km,
                             "speed_diff": s.speed_diff, "cost": s.cost}
        if s.missing is not None:
            d["missing"] = s.missing
        else:
            d.update({"saving_vs_pcc_pct": s.saving_vs_pcc_pct,
                      "saving_vs_cc_pct": s.saving_vs_cc_pct,
                      "gap_to_oracle_pct": s.gap_to_oracle_pct, "roads": s.roads,
                      "runs": s.runs, "failed_runs": s.failed_runs,
                      "handbacks": s.handbacks, "retarder_runs": s.retarder_runs,
                      "read_off": s.read_off, "unread_roads": s.unread_roads,
                      "same_set_saving_vs_cc_pct": s.same_set_saving_vs_cc_pct,
                      "same_set_speed_vs_cc_mps": s.same_set_speed_vs_cc_mps,
                      "same_set_pairs": s.same_set_pairs})
        out[m] = d
    return out


# --- outputs ---------------------------------------------------------------------------


def write_runs_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})


def plot_roads(out_dir: Path, rows: Sequence[dict[str, Any]], summary: dict[str, MethodSummary],
               v_read: float = V_READ, degree: int = 1,
               road_loader: Callable[[str], Any] | None = None) -> list[Path]:
    """One figure per road: altitude, and fuel over mean speed with each method's fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    roads = sorted({r["road"] for r in rows if r.get("status") == "ok"})
    paths = []
    for road in roads:
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
        if road_loader is not None:
            prof = road_loader(road)
            ax0.plot(np.asarray(prof.s) / 1000.0, prof.altitude, color="0.3")
        ax0.set_xlabel("distance [km]")
        ax0.set_ylabel("altitude [m]")
        ax0.set_title(road)
        for m, s in summary.items():
            rs = [r for r in rows if r["method"] == m and r["road"] == road
                  and r.get("status") == "ok"]
            if not rs:
                continue
            x = np.array([float(r["mean_speed_mps"]) for r in rs])
            y = np.array([float(r["fuel_l_per_100km"]) for r in rs])
            pts = ax1.plot(x, y, "o", label=LABELS.get(m, m))[0]
            nd = np.unique(np.round(x, 6)).size
            deg = min(degree if degree > 0 else (2 if nd >= 5 else 1), nd - 1)
            if deg >= 1:
                xx = np.linspace(min(x.min(), v_read), max(x.max(), v_read), 50)
                ax1.plot(xx, np.polyval(np.polyfit(x, y, deg), xx), "-",
                         color=pts.get_color(), lw=1)
            f = s.per_road.get(road, {}).get("fuel")
            if f is not None and math.isfinite(f):
                ax1.plot([v_read], [f], "x", color=pts.get_color(), ms=9)
        ax1.axvline(v_read, color="0.6", ls=":", lw=1)
        ax1.set_xlabel("mean speed [m/s]")
        ax1.set_ylabel("fuel [L/100 km]")
        ax1.legend(fontsize=7)
        fig.tight_layout()
        p = out_dir / f"{road.replace(':', '-')}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths


def plot_summary(path: Path, summary: dict[str, MethodSummary], title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = [m for m, s in summary.items() if s.fuel_l_per_100km is not None]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4))
    labels = [LABELS.get(m, m).split(" (")[0] for m in ms]
    ax0.bar(labels, [summary[m].fuel_l_per_100km for m in ms], color="tab:blue")
    ax0.set_ylabel("fuel at 21.5 m/s [L/100 km]")
    lo = min((summary[m].fuel_l_per_100km or 0.0) for m in ms) if ms else 0.0
    ax0.set_ylim(lo * 0.95, None)
    ax1.bar(labels, [summary[m].speed_diff for m in ms], color="tab:orange")
    ax1.set_ylabel("speed difference [m/s]")
    for ax in (ax0, ax1):
        ax.tick_params(axis="x", rotation=30, labelsize=8)
    missing = [m for m, s in summary.items() if s.missing is not None]
    fig.suptitle(title + (f"  (missing: {', '.join(missing)})" if missing else ""), fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# --- the whole evaluation ------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EvalConfig:
    methods: tuple[str, ...] = METHODS
    roads: tuple[str, ...] = ()  # () = the 15 scenarios
    targets: tuple[float, ...] = TARGETS
    masses_kg: tuple[float, ...] = EVAL_MASSES_KG
    mass_error_pct: float = 8.5
    world_k: float = 1.0  # spread scale of the trip conditions (replay.truck.world)
    distance_m: float | None = None
    approach_m: float = APPROACH_M
    overrides: tuple[tuple[str, Any], ...] = ()  # gateway configuration (``--set``)
    jobs: int = 2
    executor: str = "local"  # or "ray" (replay.executors)
    ray_address: str | None = None
    degree: int = 0  # 0 = auto (quadratic with >= 5 speeds, else linear)
    v_read: float = V_READ
    vecto_dir: str = str(DEFAULT_VECTO_DIR)
    model_dir: str | None = None  # one model directory for every NPC method (tests)
    models_root: str | None = None  # nvformer/, lstm/, transformer/ (default: shipped)
    write_series: bool = True
    plots: bool = True
    progress: bool = True


@dataclass(slots=True)
class EvalResult:
    title: str
    rows: list[dict[str, Any]]
    summary: dict[str, MethodSummary]
    table: str
    wall_s: float
    config: EvalConfig

    def to_json(self) -> dict[str, Any]:
        js = json_methods(self.summary)
        extra = {m: js.pop(m) for m in list(js) if m not in self.config.methods}
        return {"methods": js, **extra, "world_k": self.config.world_k}


def specs_for(cfg: EvalConfig, roads: Sequence[str], methods: Sequence[str],
              series_dir: Path | None) -> list[RunSpec]:
    from replay.truck.scenarios import scenario_names

    names = scenario_names()
    # a scenario keeps its truck (index in the full list) when a subset is run
    return [RunSpec(m, road, float(v), names.index(road) if road in names else i,
                    cfg.masses_kg, cfg.mass_error_pct, world_k=cfg.world_k,
                    approach_m=cfg.approach_m,
                    overrides=cfg.overrides,
                    distance_m=cfg.distance_m, vecto_dir=cfg.vecto_dir,
                    series_dir=None if series_dir is None else str(series_dir),
                    model_dir=cfg.model_dir, models_root=cfg.models_root)
            for i, road in enumerate(roads) for v in cfg.targets for m in methods]


def evaluate(cfg: EvalConfig, out_dir: Path | None, title: str = "Table II") -> EvalResult:
    from replay.truck.scenarios import scenario_names

    t0 = time.perf_counter()
    roads = list(cfg.roads) or list(scenario_names())
    missing = {m: why for m in cfg.methods
               if (why := check_method(m, cfg.model_dir, cfg.models_root))}
    runnable = [m for m in cfg.methods if m not in missing]
    series_dir = out_dir / "runs" if (out_dir is not None and cfg.write_series) else None
    specs = specs_for(cfg, roads, runnable, series_dir)
    rows = run_all(specs, cfg.jobs, cfg.progress,
                   ExecutorSpec(cfg.executor, cfg.jobs, cfg.ray_address))
    methods = list(cfg.methods)
    if "oracle" in runnable:
        methods.insert(methods.index("oracle") + 1, "oracle_dp")
    summary = aggregate(rows + oracle_dp_rows(rows), methods, cfg.v_read, cfg.degree, missing)
    wall = time.perf_counter() - t0
    table = markdown_table(summary, title)
    res = EvalResult(title, rows, summary, table, wall, cfg)
    if out_dir is not None:
        write_outputs(out_dir, res)
    return res


def write_outputs(out_dir: Path, res: EvalResult) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = res.config
    write_runs_csv(out_dir / "runs.csv", res.rows)
    head = (f"{res.title}: {len({r['road'] for r in res.rows})} roads x "
            f"{len(cfg.targets)} target speeds, fuel read at {cfg.v_read} m/s "
            f"({_fit_name(cfg.degree, len(cfg.targets))} least-squares fit), "
            f"masses {', '.join(f'{m / 1000:.0f} t' for m in cfg.masses_kg)}, world K = "
            f"{cfg.world_k:g}, ECU mass estimate error {cfg.mass_error_pct} %; "
            + (f"{res.wall_s / 60:.1f} min wall\n\n" if res.wall_s > 0
               else "re-read from earlier runs (sources.txt)\n\n"))
    (out_dir / "table.md").write_text(head + res.table)
    doc = {"title": res.title, "config": asdict(cfg), "wall_s": res.wall_s,
           **res.to_json(),
           "per_road": {m: s.per_road for m, s in res.summary.items()}}
    (out_dir / "summary.json").write_text(json.dumps(doc, indent=1, default=str))
    if cfg.plots:
        plot_roads(out_dir / "plots", res.rows, res.summary, cfg.v_read, cfg.degree,
                   lambda name: load_road(name, cfg.vecto_dir))
        plot_summary(out_dir / "summary.png", res.summary, res.title)


def _fit_name(degree: int, n_targets: int) -> str:
    if degree <= 0:
        degree = 2 if n_targets >= 5 else 1
    return {1: "linear", 2: "quadratic"}.get(degree, f"degree-{degree}")


def quick_config(cfg: EvalConfig) -> EvalConfig:
    return replace(cfg, roads=cfg.roads or QUICK_SCENARIOS, targets=QUICK_TARGETS)


# --- sensitivity to the world's spread ------------------------------------------------------

SENSITIVITY_KS: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)


def sensitivity(cfg: EvalConfig, out_dir: Path | None,
                ks: Sequence[float] = SENSITIVITY_KS) -> dict[str, Any]:
    """The quick evaluation at each world scale K: fuel and cost of every method, and the
    oracle's headroom over PCC [%] (how wrong PCC's model must be before learning pays).
    -> {"ks", "methods": {m: {K: {fuel, cost}}}, "oracle_headroom_pct": {K: %},
    "table": markdown}."""
    base = quick_config(cfg)
    per: dict[str, dict[str, dict[str, float | None]]] = {m: {} for m in base.methods}
    headroom: dict[str, float | None] = {}
    for k in ks:
        sub = None if out_dir is None else out_dir / f"k{k:g}"
        res = evaluate(replace(base, world_k=float(k)), sub, f"quick, world K = {k:g}")
        for m in base.methods:
            s = res.summary[m]
            per[m][f"{k:g}"] = {"fuel": s.fuel_l_per_100km, "cost": s.cost}
        fp, fo = res.summary.get("pcc"), res.summary.get("oracle")
        headroom[f"{k:g}"] = (100.0 * (fp.fuel_l_per_100km - fo.fuel_l_per_100km)
                              / fp.fuel_l_per_100km
                              if fp and fo and fp.fuel_l_per_100km and fo.fuel_l_per_100km
                              else None)
    cols = [f"{k:g}" for k in ks]
    lines = ["| Method | " + " | ".join(f"K={c} fuel / cost" for c in cols) + " |",
             "|---|" + "---:|" * len(cols)]
    for m in base.methods:
        cells = [f"{_n(per[m][c]['fuel'])} / {_n(per[m][c]['cost'])}" for c in cols]
        lines.append(f"| {LABELS.get(m, m)} | " + " | ".join(cells) + " |")
    lines.append("| Oracle headroom over PCC [%] | "
                 + " | ".join(_n(headroom[c]) for c in cols) + " |")
    doc = {"ks": list(ks), "methods": per, "oracle_headroom_pct": headroom,
           "table": "\n".join(lines) + "\n"}
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "sensitivity.md").write_text(doc["table"])
        (out_dir / "sensitivity.json").write_text(json.dumps(doc, indent=1))
    return doc
