"""The demo: NPC against plain cruise control on the built-in hilly 10 km route.

``run_demo(out_dir, ...)``: the default 40 t truck (``TruckParams.default``) on the
demo route (``replay.truck.scenarios.demo_route``), first driven by the gateway (NPC with the
shipped model; the same ``GatewayCore`` as ``npc run``), then the same drive on the
truck's own cruise control at the same set speed, and by the physics-model PCC baseline
(``gateway.plan.pcc``: spec-sheet model, the operator's 40 t as its mass). Writes
``npc.mcap``, ``cc.mcap``, ``pcc.mcap``, ``summary.json`` and ``comparison.png``
(altitude, speed, torque and cumulative fuel over distance for each, like the paper's
Fig. 7). Cruise control also drives at the set speed whose mean speed equals NPC's
(``cc_equal_speed``, found in a few ~2 s runs, not recorded): CC runs over its set speed
on descents, so at the same set speed it is faster than NPC, and fuel at equal mean
speed is the figure that does not reward driving slower. ``comparison.meets_target``
is the product's claim at the same set speed: at least 2 % less fuel than CC at a mean
speed within 0.2 m/s of CC's (or faster).

* Simulated time (default): truck and gateway in one process (``replay.eval.closed_loop``).
* ``realtime=True``: truck (``npc sim --realtime --no-world``: the same bare truck as
  the simulated drives) and gateway (``npc run`` with the demo's settings) as separate
  processes over ``udp_multicast`` on a group/port unique to the run; the gateway's
  recording is ``npc.mcap`` (its TSC1 frames are checked: checksum, counter, period).
  The cruise-control and PCC baselines are always simulated.

The NPC drive keeps cruise control's arrival (:data:`DEMO_SETTINGS`; ``overrides``,
``npc demo --set``, change it), since the claim is against cruise control at the same
set speed.

Without a shipped model the demo stops with a clear message; ``predictor="test-double"``
runs the loop with the physics test double instead, and every output says so.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import ModelError, NpcError

log = logging.getLogger(__name__)

TARGET_MPS = 22.0  # NPC target = cruise set speed (79.2 km/h)
MASS_KG = 40_000.0
KMH = 3.6


def _truck(mass_kg: float = MASS_KG) -> Any:
    from replay.truck.params import TruckParams

    return TruckParams.default(mass_kg)


def _rig(params: Any, road: Any, v: float, seed: int = 0) -> Any:
    from replay.truck.cruise import CruiseController
    from replay.truck.ecus.nodes import EcuConfig
    from replay.truck.rig import RigConfig, TruckRig

    cfg = RigConfig(dt_s=0.02, ecus=EcuConfig(seed=seed))
    return TruckRig(params, road, CruiseController(v, mass_kg=params.gross_mass_kg), cfg, v0=v)


def load_demo_predictor(kind: str) -> tuple[Any, str]:
    """The predictor for the demo and a label; ModelError when the shipped model is absent."""
    if kind == "test-double":
        from gateway.plan.testing import PhysicsTestDoublePredictor

        return PhysicsTestDoublePredictor(), "TEST DOUBLE (physics stand-in, not the NPC model)"
    from gateway.plan.predict import default_model_dir, load_predictor

    d = default_model_dir()
    if not (d / "step.onnx").is_file():
        raise ModelError(
            f"the shipped model is missing ({d}/step.onnx): NPC cannot run. Train and "
            "export it (`npc train`, `npc export`), or run `npc demo --predictor "
            "test-double` to exercise the loop with the physics test double (not NPC)")
    p = load_predictor(d, threads=1, spinning=False)
    return p, f"onnx {p.info.kind} {p.info.model_id[:8]} ({d.name})"


# what the demo's NPC drive sets beyond the gateway's defaults: it replaces the truck's
# cruise control at the same set speed, so it keeps cruise control's arrival (which rides
# over the set speed downhill) rather than the target speed's: every second a candidate
# would leave the trip behind cruise control's time at the look-ahead's end costs the
# price of time once more (README "demo", docs/EVALUATION.md "Arriving when cruise
# control would": the price and the alternatives measured)
DEMO_SETTINGS: dict[str, Any] = {"planner.arrival": "cruise", "planner.arrival_price": 1.0}


def demo_config(target: float = TARGET_MPS, predictor: str = "onnx",
                overrides: Mapping[str, Any] | None = None) -> Any:
    """The gateway's configuration for the demo's NPC drive: the defaults, the target,
    the predictor, :data:`DEMO_SETTINGS`, then ``overrides`` (``npc demo --set``)."""
    from gateway.service.config import load_config

    return load_config(None, {"planner.target_speed_mps": target,
                              "planner.predictor": predictor, **DEMO_SETTINGS,
                              **dict(overrides or {})})


def _recording_meta(kind: str, label: str, distance: float) -> dict[str, str]:
    return {"source": "npc demo", "run": kind, "predictor": label, "road": "demo",
            "distance_m": str(distance), "mass_kg": str(MASS_KG)}


def run_fast(out: Path, distance: float, predictor_kind: str,
             start_time_ns: int = 0, overrides: Mapping[str, Any] | None = None
             ) -> dict[str, Any]:
    from gateway.j1939.pgn_table import DEFAULT_DBC
    from gateway.service.core import GatewayCore
    from replay.eval.closed_loop import route_from_road, run_closed_loop
    from replay.mcap.writer import RecordingWriter
    from replay.truck.scenarios import demo_route

    predictor, label = load_demo_predictor(predictor_kind)
    road = demo_route()
    params = _truck()
    config = demo_config(TARGET_MPS, predictor_kind, overrides)
    core = GatewayCore(config, predictor, route_from_road(road))
    w = RecordingWriter.create(out / "npc.mcap", metadata=_recording_meta("npc", label,
                                                                          distance),
                               dbc_path=DEFAULT_DBC, start_time_ns=start_time_ns)
    try:
        npc = run_closed_loop(_rig(params, road, TARGET_MPS), core, distance_m=distance,
                              sink=w)
    finally:
        w.close()
    cc, cc_series = run_cc(out, distance, start_time_ns)
    pcc, pcc_series = run_pcc(out, distance, start_time_ns)
    s_npc = npc.summary()
    s_npc.update({"predictor": label, "events": len(npc.events)})
    return {"npc": s_npc, "cc": cc, "pcc": pcc,
            "_series": {"npc": npc.series.arrays(), "cc": cc_series, "pcc": pcc_series}}


def run_pcc(out: Path, distance: float, start_time_ns: int = 0
            ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The PCC baseline on the same drive (simulated time, through the same core)."""
    from gateway.j1939.pgn_table import DEFAULT_DBC
    from gateway.plan.pcc import build_planner
    from gateway.service.config import load_config
    from gateway.service.core import GatewayCore
    from replay.eval.closed_loop import route_from_road, run_closed_loop
    from replay.mcap.writer import RecordingWriter
    from replay.truck.scenarios import demo_route

    road = demo_route()
    config = load_config(None, {"planner.target_speed_mps": TARGET_MPS})  # as shipped
    core = GatewayCore(config, None, route_from_road(road), planner_factory=build_planner)
    w = RecordingWriter.create(out / "pcc.mcap", metadata=_recording_meta("pcc", "pcc",
                                                                          distance),
                               dbc_path=DEFAULT_DBC, start_time_ns=start_time_ns)
    try:
        pcc = run_closed_loop(_rig(_truck(), road, TARGET_MPS), core, distance_m=distance,
                              sink=w)
    finally:
        w.close()
    s = pcc.summary()
    s["controller"] = (f"PCC (spec-sheet physics DP, mass "
                       f"{config.planner.pcc_mass_kg / 1000:.0f} t) at {TARGET_MPS * KMH:.1f} km/h")
    return s, pcc.series.arrays()


# the gateway's figures of a closed-loop summary: none on a drive without it
GATEWAY_KEYS = ("tsc1_frames", "release_frames", "plans", "plan_failures", "engaged_share")


def cc_drive(distance: float, set_speed: float, sink: Any = None
             ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The truck alone on its cruise control at ``set_speed`` on the demo route (recorded
    to ``sink`` when given): summary (without the gateway's keys) and series."""
    from replay.eval.closed_loop import run_closed_loop
    from replay.truck.scenarios import demo_route

    cc = run_closed_loop(_rig(_truck(), demo_route(), set_speed), None, distance_m=distance,
                         sink=sink, record_decoded=False)
    s = {k: v for k, v in cc.summary().items() if k not in GATEWAY_KEYS}
    s["controller"] = f"cruise control at {set_speed * KMH:.1f} km/h"
    return s, cc.series.arrays()


def run_cc(out: Path, distance: float, start_time_ns: int = 0
           ) -> tuple[dict[str, Any], dict[str, Any]]:
    from gateway.j1939.pgn_table import DEFAULT_DBC
    from replay.mcap.writer import RecordingWriter

    w = RecordingWriter.create(out / "cc.mcap", metadata=_recording_meta("cc", "none",
                                                                         distance),
                               dbc_path=DEFAULT_DBC, start_time_ns=start_time_ns)
    try:
        return cc_drive(distance, TARGET_MPS, sink=w)
    finally:
        w.close()


EQUAL_SPEED_TOL_MPS = 0.02  # how close the equal-speed cruise control's mean speed gets
TARGET_SAVING_PCT = 2.0  # the product's claim: at least this much less fuel than CC ...
TARGET_SPEED_TOL_MPS = 0.2  # ... at a mean speed within this of CC's (or faster)


def run_cc_equal_speed(distance: float, mean_speed: float, cc_at_target: dict[str, Any],
                       max_runs: int = 6) -> tuple[dict[str, Any], dict[str, Any]]:
    """Cruise control at the set speed whose mean speed on this drive equals
    ``mean_speed`` (NPC's): fuel compared at equal mean speed, the reading rule of
    Table II. CC's mean speed rises monotonically with its set speed; the secant
    method from the run at the target set speed finds it in 2-4 runs of ~2 s."""
    if max_runs < 1:
        raise ValueError(f"max_runs must be >= 1, got {max_runs}")
    pts = [(TARGET_MPS, cc_at_target["mean_speed_mps"])]
    set_v = TARGET_MPS + (mean_speed - pts[0][1])
    best: tuple[float, dict[str, Any], dict[str, Any]] | None = None
    for _ in range(max_runs):
        s, series = cc_drive(distance, set_v)
        pts.append((set_v, s["mean_speed_mps"]))
        if best is None or abs(s["mean_speed_mps"] - mean_speed) < abs(
                best[1]["mean_speed_mps"] - mean_speed):
            best = (set_v, s, series)
        if abs(s["mean_speed_mps"] - mean_speed) <= EQUAL_SPEED_TOL_MPS:
            break
        (x0, y0), (x1, y1) = pts[-2], pts[-1]
        slope = (y1 - y0) / (x1 - x0) if abs(x1 - x0) > 1e-6 and abs(y1 - y0) > 1e-6 else 1.0
        set_v = x1 + (mean_speed - y1) / max(slope, 0.2)
    if best is None:  # not reached: max_runs >= 1 drives at least once
        raise NpcError("cruise control at equal speed: no run")
    set_v, s, series = best
    s = {k: s[k] for k in ("fuel_l_per_100km", "fuel_l", "distance_m", "duration_s",
                           "mean_speed_mps")}
    s.update({"set_speed_mps": set_v, "runs": len(pts) - 1,
              "controller": f"cruise control at {set_v * KMH:.1f} km/h (NPC's mean speed)"})
    return s, series


# -- separate processes in real time ----------------------------------------------------------
def toml_setting(key: str, value: Any) -> str:
    """``KEY=VALUE`` for ``npc run --set`` (the value as TOML)."""
    if isinstance(value, bool):
        return f"{key}={'true' if value else 'false'}"
    if isinstance(value, str):
        return f"{key}={json.dumps(value)}"
    return f"{key}={value!r}"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


def unique_bus_args() -> list[str]:
    group = f"239.74.{random.randint(1, 250)}.{random.randint(1, 250)}"
    return ["-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={free_udp_port()}"]


def write_route_csv(road: Any, path: Path) -> None:
    from replay.eval.closed_loop import write_route_csv_rows

    path.write_text(write_route_csv_rows(road), encoding="utf-8")


def npc_command() -> list[str]:
    return [sys.executable, "-m", "gateway"]


def run_realtime(out: Path, distance: float, predictor_kind: str,
                 start_time_ns: int = 0, overrides: Mapping[str, Any] | None = None
                 ) -> dict[str, Any]:
    from replay.truck.scenarios import demo_route

    if predictor_kind != "test-double":
        load_demo_predictor(predictor_kind)  # fail early, clearly, before any process
    road = demo_route()
    route = out / "route.csv"
    write_route_csv(road, route)
    bus = unique_bus_args()
    gw_cmd = [*npc_command(), "-v", "run", "--route", str(route), "--record",
              str(out / "npc.mcap"), "--target-speed", str(TARGET_MPS),
              "--set", f'planner.predictor="{predictor_kind}"',
              *(a for k, v in {**DEMO_SETTINGS, **dict(overrides or {})}.items()
                for a in ("--set", toml_setting(k, v))),
              *bus]
    # the truck of the simulated drives (_rig): no trip conditions, so that NPC here and
    # the simulated cruise control and PCC drive the same truck
    sim_cmd = [*npc_command(), "sim", "--realtime", "--road", "demo", "--distance",
               str(distance), "--set-speed", f"{TARGET_MPS * KMH:.4f}", "--no-world",
               "--json", *bus]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    gw_log = (out / "gateway.log").open("w")
    gw = subprocess.Popen(gw_cmd, stdout=gw_log, stderr=subprocess.STDOUT, env=env)
    try:
        time.sleep(1.0)  # the gateway listens before the truck starts
        sim = subprocess.run(sim_cmd, capture_output=True, text=True, env=env,
                             timeout=distance / 10.0 + 120.0)
    finally:
        if gw.poll() is None:
            gw.send_signal(signal.SIGTERM)
        try:
            gw.wait(30)
        except subprocess.TimeoutExpired:
            gw.kill()
        gw_log.close()
    if sim.returncode != 0:
        raise NpcError(f"truck process failed ({sim.returncode}): {sim.stderr[-500:]}")
    truck = json.loads(sim.stdout.strip().splitlines()[-1])
    label = load_demo_predictor(predictor_kind)[1]
    npc = {k: truck[k] for k in ("fuel_l_per_100km", "fuel_l", "distance_m", "duration_s",
                                 "mean_speed_mps")}
    npc.update({"predictor": label, "mode": "realtime, separate processes over udp_multicast",
                "gateway_exit_code": gw.returncode, "tsc1": check_tsc1(out / "npc.mcap")})
    cc, cc_series = run_cc(out, distance, start_time_ns)
    pcc, pcc_series = run_pcc(out, distance, start_time_ns)
    return {"npc": npc, "cc": cc, "pcc": pcc,
            "_series": {"npc": series_from_recording(out / "npc.mcap"), "cc": cc_series,
                        "pcc": pcc_series}}


def check_tsc1(path: Path) -> dict[str, Any]:
    """Checksums, counters and period of every TSC1 frame the gateway sent."""
    from gateway.j1939.tsc1 import checksum_status
    from replay.eval.closed_loop import recorded_outputs

    frames = recorded_outputs(path).tsc1
    if not frames:
        return {"frames": 0}
    t = np.array([f[0] for f in frames], dtype=np.int64) / 1e9
    bad_sum = sum(1 for f in frames if checksum_status(f[1], f[2]) is not True)
    counters = [f[2][7] & 0x0F for f in frames]
    bad_ctr = sum(1 for a, b in itertools.pairwise(counters) if b != (a + 1) % 8)
    periods = np.diff(t)
    # the period while sending: gaps longer than 50 ms are disengaged stretches
    active = periods[periods < 0.05]
    err = np.abs(active - 0.01) if active.size else np.zeros(1)
    return {"frames": len(frames), "checksum_faults": bad_sum, "counter_faults": bad_ctr,
            "period_mean_ms": float(active.mean() * 1e3) if active.size else math.nan,
            "period_p99_err_ms": float(np.percentile(err, 99) * 1e3),
            "period_max_err_ms": float(err.max() * 1e3), "gaps_over_50ms": int(
                np.count_nonzero(periods >= 0.05))}


def series_from_recording(path: Path) -> dict[str, np.ndarray]:
    """Speed, torque, fuel and altitude over distance from a recording's decoded channels."""
    from replay.mcap.reader import McapRecording

    cols: dict[str, list[tuple[float, float]]] = {"v": [], "torque_pct": [], "fuel": [],
                                                   "alt": []}
    with McapRecording(path) as rec:
        for name, ns, obj in rec.decoded(strict=False):
            t = ns / 1e9
            if name == "CCVS1" and obj.get("sa") == 0 and obj.get("WheelBasedVehicleSpeed") \
                    is not None:
                cols["v"].append((t, obj["WheelBasedVehicleSpeed"] / KMH))
            elif name == "EEC1" and obj.get("ActualEnginePercentTorque") is not None:
                cols["torque_pct"].append((t, obj["ActualEnginePercentTorque"]))
            elif name == "LFE1" and obj.get("EngineFuelRate") is not None:
                cols["fuel"].append((t, obj["EngineFuelRate"]))
            elif name == "VDS" and obj.get("Altitude") is not None:
                cols["alt"].append((t, obj["Altitude"]))
    if len(cols["v"]) < 2:
        return {}
    tv = np.array(cols["v"])
    grid = np.arange(tv[0, 0], tv[-1, 0], 0.1)
    v = np.interp(grid, tv[:, 0], tv[:, 1])
    s = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)))

    def on_grid(key: str) -> np.ndarray:
        a = np.array(cols[key]) if cols[key] else np.zeros((2, 2))
        return np.interp(grid, a[:, 0], a[:, 1])

    fuel_rate = on_grid("fuel")
    fuel = np.concatenate(([0.0], np.cumsum(0.5 * (fuel_rate[1:] + fuel_rate[:-1]) * 0.1
                                            / 3600.0)))
    return {"t": grid - grid[0], "s": s, "v": v, "torque_pct": on_grid("torque_pct"),
            "fuel_l": fuel, "altitude_m": on_grid("alt")}


# -- outputs -----------------------------------------------------------------------------------
def plot_comparison(series: dict[str, dict[str, np.ndarray]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    styles = {"npc": ("NPC", "tab:blue", "-"), "cc": ("cruise control", "tab:orange", "-"),
              "pcc": ("PCC", "tab:green", "-"),
              "cc_equal_speed": ("cruise control, NPC's mean speed", "tab:orange", ":")}
    for key, (label, color, ls) in styles.items():
        d = series.get(key) or {}
        if "s" not in d or len(d["s"]) == 0:
            continue
        s = np.asarray(d["s"]) / 1000.0
        if key == "cc" or "npc" not in series:
            axes[0].plot(s, d["altitude_m"], color="0.3")
        axes[1].plot(s, np.asarray(d["v"]) * KMH, label=label, color=color, lw=1.2, ls=ls)
        if key != "cc_equal_speed":  # torque: three lines are already dense
            axes[2].plot(s, d["torque_pct"], label=label, color=color, lw=0.8)
        axes[3].plot(s, d["fuel_l"], label=label, color=color, lw=1.2, ls=ls)
    axes[0].set_ylabel("altitude [m]")
    axes[1].set_ylabel("speed [km/h]")
    axes[2].set_ylabel("torque [%]")
    axes[3].set_ylabel("fuel [L]")
    axes[3].set_xlabel("distance [km]")
    for ax in axes[1:]:
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].grid(alpha=0.3)
    axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def saving_pct(f_ref: float, f: float) -> float:
    """How much less fuel ``f`` is than ``f_ref`` [%] (NaN without a reference)."""
    return (f_ref - f) / f_ref * 100.0 if f_ref else math.nan


def compare(npc: dict[str, Any], cc: dict[str, Any], pcc: dict[str, Any] | None = None,
            cc_equal: dict[str, Any] | None = None) -> dict[str, Any]:
    f_n, f_c = npc["fuel_l_per_100km"], cc["fuel_l_per_100km"]
    dv = npc["mean_speed_mps"] - cc["mean_speed_mps"]
    saving = saving_pct(f_c, f_n)
    out = {"fuel_saving_pct": saving,
           "speed_diff_mps": dv,
           "npc_better": bool(f_n < f_c and dv >= -1.0),
           # the claim at the same set speed: >= 2 % less fuel within 0.2 m/s (or faster)
           "meets_target": bool(saving >= TARGET_SAVING_PCT and dv >= -TARGET_SPEED_TOL_MPS)}
    if cc_equal is not None:
        out["fuel_saving_equal_speed_pct"] = saving_pct(cc_equal["fuel_l_per_100km"], f_n)
        out["speed_diff_equal_speed_mps"] = npc["mean_speed_mps"] - cc_equal["mean_speed_mps"]
    if pcc is not None:
        f_p = pcc["fuel_l_per_100km"]
        out["fuel_saving_vs_pcc_pct"] = saving_pct(f_p, f_n)
        out["speed_diff_vs_pcc_mps"] = npc["mean_speed_mps"] - pcc["mean_speed_mps"]
        out["pcc_saving_vs_cc_pct"] = saving_pct(f_c, f_p)
    return out


def run_demo(out: Path, *, distance: float = 10_000.0, realtime: bool = False,
             predictor: str = "onnx", start_time_ns: int = 0,
             overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``overrides``: gateway configuration for the NPC drive only (PCC and cruise
    control drive as shipped); checked before anything drives."""
    if not 500.0 <= distance <= 10_000.0:
        raise NpcError(f"--distance must be 500..10000 m (the demo route is 10 km), "
                       f"got {distance}")
    demo_config(TARGET_MPS, predictor, overrides)  # a bad key or value fails here
    out.mkdir(parents=True, exist_ok=True)
    res = (run_realtime if realtime else run_fast)(out, distance, predictor, start_time_ns,
                                                   overrides)
    series = res.pop("_series")
    res["cc_equal_speed"], series["cc_equal_speed"] = run_cc_equal_speed(
        distance, res["npc"]["mean_speed_mps"], res["cc"])
    res["comparison"] = compare(res["npc"], res["cc"], res.get("pcc"), res["cc_equal_speed"])
    res["route"] = {"name": "demo", "distance_m": distance, "truck": "default 40 t",
                    "target_speed_mps": TARGET_MPS}
    res["npc_settings"] = {**DEMO_SETTINGS, **dict(overrides or {})}
    (out / "summary.json").write_text(json.dumps(_clean(res), indent=2) + "\n")
    pred = res["npc"]["predictor"]
    plot_comparison(series, out / "comparison.png",
                    f"NPC ({pred}) vs cruise control and PCC, demo route "
                    f"{distance / 1000:.1f} km")
    return res


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def format_comparison(res: dict[str, Any]) -> str:
    n, c, cmp_ = res["npc"], res["cc"], res["comparison"]
    lines = [
        f"NPC predictor: {n['predictor']}",
        f"{'':16s}{'fuel L/100km':>14s}{'mean m/s':>10s}{'duration s':>12s}",
        f"{'NPC':16s}{n['fuel_l_per_100km']:14.2f}{n['mean_speed_mps']:10.2f}"
        f"{n['duration_s']:12.1f}",
        f"{'cruise control':16s}{c['fuel_l_per_100km']:14.2f}{c['mean_speed_mps']:10.2f}"
        f"{c['duration_s']:12.1f}",
    ]
    if "pcc" in res:
        p = res["pcc"]
        lines.append(f"{'PCC':16s}{p['fuel_l_per_100km']:14.2f}{p['mean_speed_mps']:10.2f}"
                     f"{p['duration_s']:12.1f}")
    if "cc_equal_speed" in res:
        e = res["cc_equal_speed"]
        lines.append(f"{'CC, equal speed':16s}{e['fuel_l_per_100km']:14.2f}"
                     f"{e['mean_speed_mps']:10.2f}{e['duration_s']:12.1f}"
                     f"  (set {e['set_speed_mps'] * KMH:.1f} km/h)")
    lines += [
        f"fuel saving {cmp_['fuel_saving_pct']:+.2f} %, mean speed "
        f"{cmp_['speed_diff_mps']:+.2f} m/s: "
        + ("NPC uses less fuel within 1 m/s of CC's mean speed" if cmp_["npc_better"]
           else "NPC does NOT beat cruise control on this drive"),
        f"target (>= {TARGET_SAVING_PCT:g} % less fuel within {TARGET_SPEED_TOL_MPS:g} m/s "
        f"of CC's mean speed, same set speed): "
        + ("met" if cmp_["meets_target"] else "NOT met"),
    ]
    if "fuel_saving_equal_speed_pct" in cmp_:
        lines.append(f"at equal mean speed (CC set to NPC's mean speed): NPC fuel saving "
                     f"{cmp_['fuel_saving_equal_speed_pct']:+.2f} %, mean speed "
                     f"{cmp_['speed_diff_equal_speed_mps']:+.2f} m/s")
    if "fuel_saving_vs_pcc_pct" in cmp_:
        lines.append(f"against PCC: NPC fuel saving {cmp_['fuel_saving_vs_pcc_pct']:+.2f} %, "
                     f"mean speed {cmp_['speed_diff_vs_pcc_mps']:+.2f} m/s (PCC saves "
                     f"{cmp_['pcc_saving_vs_cc_pct']:+.2f} % against cruise control)")
    if "tsc1" in n:
        t = n["tsc1"]
        if t.get("frames"):
            lines.append(f"TSC1: {t['frames']} frames, {t['checksum_faults']} checksum and "
                         f"{t['counter_faults']} counter faults, period "
                         f"{t['period_mean_ms']:.3f} ms, p99 error {t['period_p99_err_ms']:.3f} ms")
        else:
            lines.append("TSC1: the gateway sent no frames")
    return "\n".join(lines)
