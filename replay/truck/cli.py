"""``npc sim`` (the virtual truck on a J1939 bus) and ``npc fleet`` (training history).

``npc sim [--truck default|VECTO_DIR|FILE] [--road flat|SCENARIO|FILE] [--distance M]
[--mass KG] [--set-speed KMH] [--controller cc] [--fast | --realtime] [--record OUT.mcap]
[--json]``

- ``--fast`` (default): simulated time on an in-process python-can ``virtual`` bus with a
  monitor node that receives every frame; as fast as the CPU allows.
- ``--realtime``: the truck as its own process on the bus given by the bus options
  (``-i udp_multicast -c 239.74.163.2`` ...), paced by the wall clock, answering TSC1
  from a gateway in another process.

With ``--json`` the last line is a JSON summary: ``fuel_l_per_100km``, ``fuel_l``,
``distance_m``, ``duration_s``, ``mean_speed_mps``, ``realtime_factor`` and more.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
from dataclasses import replace
from pathlib import Path
from typing import Any

from gateway.errors import ConfigError
from replay.executors import add_executor_arguments, spec_from_args

log = logging.getLogger(__name__)

KMH = 1.0 / 3.6
SIM_CHANNEL = "npc-sim"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """The ``sim`` and ``fleet`` subcommands."""
    _register_sim(sub)
    _register_fleet(sub)


def _register_sim(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from gateway.service.bus import add_bus_arguments

    p = sub.add_parser(
        "sim",
        help="run the virtual truck on a J1939 bus",
        description="Run the virtual truck (plant + J1939 ECUs) on a road, in simulated "
        "time on an in-process virtual bus (--fast) or in real time as its own process on "
        "the bus given by the bus options (--realtime).",
    )
    _add_drive_arguments(p)
    _add_rig_arguments(p)
    add_bus_arguments(p)
    p.set_defaults(func=run_sim)


def _add_drive_arguments(p: argparse.ArgumentParser) -> None:
    """What is driven where: truck, road, distance, mass, speeds, who drives."""
    p.add_argument(
        "--truck",
        default="default",
        help="'default', a VECTO folder or .vecto file, or a truck JSON file",
    )
    p.add_argument(
        "--road",
        default="flat",
        help="'flat', 'demo', a scenario name (see --list-roads), or a .csv/.vdri",
    )
    p.add_argument("--list-roads", action="store_true", help="list the scenarios and exit")
    p.add_argument(
        "--distance",
        type=float,
        default=None,
        help="metres to drive (default: the road's length; flat: 10 km)",
    )
    p.add_argument("--mass", type=float, default=40000.0, help="gross combination mass [kg]")
    p.add_argument("--set-speed", type=float, default=80.0, help="cruise set speed [km/h]")
    p.add_argument(
        "--v0", type=float, default=None, help="initial speed [km/h] (default: the set speed)"
    )
    p.add_argument(
        "--controller",
        choices=("cc", "cycle"),
        default="cc",
        help="who drives: cc = the truck's cruise control at --set-speed; cycle = follow "
        "the target speeds and stops of a .vdri road (VECTO's driver)",
    )


def _add_rig_arguments(p: argparse.ArgumentParser) -> None:
    """How the rig runs: time mode, recording, steps, engine ECU settings, output."""
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--fast", action="store_true", help="simulated time (default)")
    mode.add_argument("--realtime", action="store_true", help="wall-clock time, own process")
    p.add_argument("--record", type=Path, default=None, help="record the bus to OUT.mcap")
    from replay.mcap.start_time import add_argument as add_start_time_argument

    add_start_time_argument(p, "--fast's recording (simulated time)")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the decoded J1939 channels live to Foxglove on "
                        "ws://127.0.0.1:PORT (default 8765; needs the [live] extra)")
    p.add_argument(
        "--dt",
        type=float,
        default=None,
        help="plant step [s] (default 0.02 with --fast, 0.01 with --realtime)",
    )
    p.add_argument(
        "--tick",
        type=float,
        default=None,
        help="bus service interval [s]: frames go out and TSC1 is read every tick "
        "(default: the plant step)",
    )
    p.add_argument(
        "--tsc1-timeout-ms",
        type=float,
        default=90.0,
        help="TSC1 timeout of the engine ECU [ms] (default 90)",
    )
    p.add_argument(
        "--tsc1-lockout",
        action="store_true",
        help="refuse a requester for the key cycle after a TSC1 timeout",
    )
    p.add_argument("--eec1-ms", type=float, default=20.0, help="EEC1 period [ms] (10..20)")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--no-noise", action="store_true", help="exact sensor values")
    p.add_argument("--json", action="store_true", help="JSON summary as the last line")
    add_world_argument(p)
    p.add_argument("--no-world", action="store_true",
                   help="no trip conditions at all (no wind, road state or ECU errors; the "
                   "ECU reports the true mass): the truck exactly as given, as npc demo's "
                   "simulated drives (overrides --world)")


def _register_fleet(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    f = sub.add_parser(
        "fleet",
        help="generate the fleet history (training data) like the paper's data set",
        description="Simulate 40 trucks x 160 trips on 4 generated routes (> 20,000 km; "
        "--paper: 4 trucks x 26 trips) in the trip conditions of --world K and write "
        "decoded-signal series (.npz per trip), MCAP logs and manifest.json.",
    )
    f.add_argument(
        "--out",
        type=Path,
        default=None,
        help="data folder (default data/fleet, or data/fleet-tiny with --tiny)",
    )
    f.add_argument("--tiny", action="store_true", help="3 short trips (tests, CI)")
    f.add_argument("--paper", action="store_true",
                   help="the paper-like fleet (4 trucks, 26 trips) instead of the world fleet "
                   "(40 trucks, 160 trips of 110-150 km, controller mix)")
    f.add_argument("--seed", type=int, default=0, help="fleet seed (routes, loads, drivers)")
    f.add_argument("--split", type=int, default=1,
                   help="N: the same km as 26 N trips of 1/N route each (more distinct trips)")
    f.add_argument("--workers", "--jobs", type=int, default=2,
                   help="worker processes, or CPUs of a local Ray (default 2)")
    add_executor_arguments(f)
    f.add_argument(
        "--mcap",
        choices=("none", "excerpt", "full"),
        default="excerpt",
        help="MCAP logs of the J1939 frames per trip (default: an excerpt)",
    )
    f.add_argument(
        "--excerpt-s",
        type=float,
        default=300.0,
        help="length of the MCAP excerpt from each trip's start [s]",
    )
    f.add_argument(
        "--trips", type=str, default=None, help="only these trip ids, e.g. 0,3,5 (default all)"
    )
    f.add_argument("--dry-run", action="store_true", help="print the plan and exit")
    add_world_argument(f)
    f.add_argument("--json", action="store_true", help="JSON summary as the last line")
    f.set_defaults(func=run_fleet)


def add_world_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", type=float, default=1.0, metavar="K",
                   help="spread scale of the trip conditions (replay.truck.world): 0 = every "
                   "truck as the PCC assumes it but the mass, 1 = public figures (default), "
                   "2 = harsh")


def load_truck(spec: str, mass_kg: float) -> Any:
    """A TruckParams from 'default', a VECTO folder/.vecto file, or our JSON file."""
    from replay.truck.params import TruckParams

    if spec == "default":
        return TruckParams.default(mass_kg)
    path = Path(spec)
    if not path.exists():
        raise ConfigError(f"--truck {spec!r}: no such file or folder (or use 'default')")
    if path.is_dir() or path.suffix.lower() == ".vecto":
        from replay.truck.vecto import load_vecto_truck

        return load_vecto_truck(Path(path), mass_kg=mass_kg)
    if path.suffix.lower() == ".json":
        return TruckParams.from_json(path, mass_kg=mass_kg)
    raise ConfigError(f"--truck {spec!r}: expected a VECTO folder, a .vecto or a .json file")


def load_road_spec(spec: str, distance_m: float | None) -> Any:
    """A RoadProfile from 'flat', a scenario name, 'demo', or a .csv/.vdri file."""
    from replay.truck.roads import RoadProfile, load_road
    from replay.truck.scenarios import load_scenario

    if spec == "flat":
        return RoadProfile.flat(max(distance_m or 10_000.0, 1.0) + 5_000.0)
    path = Path(spec)
    if path.suffix.lower() in (".csv", ".vdri"):
        if not path.exists():
            raise ConfigError(f"--road {spec!r}: no such file")
        return load_road(path)
    return load_scenario(spec)


class _TopGearStats:
    """Engine speed statistics per tick (the top-gear figure of the acceptance)."""

    def __init__(self, rig: Any, top: int) -> None:
        self.rig = rig
        self.top = top
        self.n = 0
        self.n_top = 0
        self.rpm_top = 0.0

    def __call__(self, t: float) -> None:
        st = self.rig.plant.state
        self.n += 1
        if st.gear == self.top:
            self.n_top += 1
            self.rpm_top += st.engine_rpm

    def summary(self) -> dict[str, float]:
        return {
            "top_gear_share": self.n_top / self.n if self.n else 0.0,
            "mean_rpm_top_gear": self.rpm_top / self.n_top if self.n_top else math.nan,
        }


def run_sim(args: argparse.Namespace) -> int:
    """``npc sim``: check the options, build truck, road, driver and rig, drive (fast or
    real time), report."""
    from replay.truck.cruise import CruiseController
    from replay.truck.rig import TruckRig
    from replay.truck.runners import run_realtime, run_simulated

    if args.list_roads:
        _list_roads()
        return 0
    if not 10.0 <= args.eec1_ms <= 20.0:
        raise ConfigError(f"--eec1-ms must be 10..20, got {args.eec1_ms}")
    if not 20.0 <= args.set_speed <= 110.0:
        raise ConfigError(f"--set-speed must be 20..110 km/h, got {args.set_speed}")
    params = load_truck(args.truck, args.mass)
    road = load_road_spec(args.road, args.distance)
    distance = (
        args.distance
        if args.distance is not None
        else (10_000.0 if args.road == "flat" else road.length)
    )
    if not distance > 0:
        raise ConfigError(f"--distance must be > 0, got {distance}")
    controller, v0 = _driver(args, params)
    cfg, tick = _rig_config(args)
    from replay.truck.world import draw_conditions

    cond = None if args.no_world else draw_conditions(args.world, args.seed, args.seed,
                                                      gross_mass_kg=params.gross_mass_kg)
    if cond is not None:
        params = cond.apply(params)
        cfg = replace(cfg, ecus=cond.ecu_config(cfg.ecus))
    rig = TruckRig(params, road, controller, cfg, v0=v0,
                   world=None if cond is None else cond.along(road))
    if v0 > 0 and isinstance(controller, CruiseController):
        controller.reset(rig.steady_torque_pct())  # rolling start: cruise already holding v0
    stats = _TopGearStats(rig, params.gearbox.n_gears)
    meta = {
        "source": "npc sim",
        "truck": params.name,
        "road": getattr(road, "name", args.road),
        "mass_kg": params.gross_mass_kg,
        "set_speed_kmh": args.set_speed,
    }
    if args.realtime:
        result, monitor = _run_realtime(args, rig, distance, meta, run_realtime, stats, tick)
    else:
        result, monitor = _run_fast(args, rig, distance, meta, run_simulated, stats, tick)
    summary = _sim_summary(args, params, road, rig, result, stats, monitor)
    summary["world"] = None if cond is None else cond.to_dict()
    _report_sim(args, summary)
    return 0


def _list_roads() -> None:
    """``npc sim --list-roads``: the scenarios and the built-in demo route."""
    from replay.truck.scenarios import DEMO, index

    for e in index():
        print(
            f"{e['name']:18s} {e['length_m']:8.0f} m  climb {e['climb_m']:6.1f} m  "
            f"max {e['max_grade_pct']:4.1f} %  {e['description']}"
        )
    print(f"{DEMO:18s} {10000:8.0f} m  built-in hilly demo route")


def _driver(args: argparse.Namespace, params: Any) -> tuple[Any, float]:
    """(who drives, initial speed [m/s]): the cruise control at --set-speed, or VECTO's
    cycle driver on a .vdri road (from standstill unless --v0)."""
    from replay.truck.cruise import CruiseController

    v_set = args.set_speed * KMH
    if args.controller != "cycle":
        v0 = v_set if args.v0 is None else args.v0 * KMH
        return CruiseController(v_set, mass_kg=params.gross_mass_kg), v0
    if Path(args.road).suffix.lower() != ".vdri":
        raise ConfigError("--controller cycle needs a .vdri --road")
    from replay.truck.driver import CycleDriver
    from replay.truck.vecto import read_vdri

    v0 = 0.0 if args.v0 is None else args.v0 * KMH
    return CycleDriver(params, read_vdri(Path(args.road))), v0


def _rig_config(args: argparse.Namespace) -> tuple[Any, float]:
    """(the rig's configuration, the bus tick [s]) from the options."""
    from replay.truck.ecus.nodes import EcuConfig
    from replay.truck.rig import RigConfig

    dt = args.dt if args.dt is not None else (0.01 if args.realtime else 0.02)
    tick = args.tick if args.tick is not None else (0.01 if args.realtime else dt)
    if not dt <= tick <= 1.0:
        raise ConfigError(f"--tick must be between the plant step ({dt} s) and 1 s, got {tick}")
    cfg = RigConfig(
        dt_s=dt,
        tsc1_timeout_s=args.tsc1_timeout_ms / 1000.0,
        tsc1_lockout_after_timeout=args.tsc1_lockout,
        ecus=EcuConfig(
            eec1_period_s=args.eec1_ms / 1000.0, seed=args.seed, noise=not args.no_noise
        ),
    )
    return cfg, tick


def _sim_summary(args: argparse.Namespace, params: Any, road: Any, rig: Any, result: Any,
                 stats: _TopGearStats, monitor: int | None) -> dict[str, Any]:
    """The drive's figures: the runner's summary, top gear, what ran and the bus count."""
    out: dict[str, Any] = result.summary()
    out.update(stats.summary())
    out.update(
        {
            "truck": params.name,
            "road": getattr(road, "name", args.road),
            "gross_mass_kg": params.gross_mass_kg,
            "set_speed_kmh": args.set_speed,
            "mode": "realtime" if args.realtime else "fast",
            "tsc1_faults": len(rig.arbiter.faults),
        }
    )
    if monitor is not None:
        out["frames_on_bus"] = monitor
    if args.record:
        out["record"] = str(args.record)
    return out


def _report_sim(args: argparse.Namespace, out: dict[str, Any]) -> None:
    """One line for people, and with --json the summary (non-finite as null)."""
    print(
        f"{out['distance_m'] / 1000:.2f} km in {out['duration_s']:.0f} s "
        f"({out['mean_speed_mps'] * 3.6:.1f} km/h): {out['fuel_l']:.3f} L = "
        f"{out['fuel_l_per_100km']:.2f} L/100 km; top gear {out['top_gear_share'] * 100:.0f} % "
        f"at {out['mean_rpm_top_gear']:.0f} rpm; {out['frames_sent']} frames, "
        f"{out['realtime_factor']:.0f}x real time"
    )
    if args.json:
        print(
            json.dumps(
                {
                    k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in out.items()
                }
            )
        )


def _open_sink(path: Path | None, meta: dict[str, Any], live: bool,
               foxglove: int | None = None, start_time_ns: int = 0) -> Any:
    sink = _open_file_sink(path, meta, live, start_time_ns)
    if foxglove is None:
        return sink
    from gateway.service.live_view import LiveRecorder, LiveView

    view = LiveView(foxglove)
    print(f"npc sim: Foxglove live view on {view.url}", flush=True)
    return LiveRecorder(sink, view, decode_frames=True)


def _open_file_sink(path: Path | None, meta: dict[str, Any], live: bool,
                    start_time_ns: int = 0) -> Any:
    if path is None:
        return None
    if live:
        from replay.mcap.recorder import Recorder

        return Recorder.open(path, metadata=meta)
    from replay.mcap.writer import RecordingWriter
    from replay.truck.ecus.frames import DBC_PATH

    return RecordingWriter.create(
        path, metadata={k: str(v) for k, v in meta.items()}, dbc_path=DBC_PATH,
        start_time_ns=start_time_ns,
    )


def _run_fast(
    args: argparse.Namespace,
    rig: Any,
    distance: float,
    meta: dict[str, Any],
    run_simulated: Any,
    stats: _TopGearStats,
    tick: float,
) -> tuple[Any, int]:
    from gateway.service.bus import open_bus

    channel = getattr(args, "channel", None) or SIM_CHANNEL
    bus = open_bus("virtual", channel, preserve_timestamps=True)
    monitor = open_bus("virtual", channel, preserve_timestamps=True)
    seen = 0

    k = 0

    def on_tick(t: float) -> None:
        nonlocal seen, k
        stats(t)
        k += 1
        if k % 8 == 0:  # the monitor node reads the bus every 8 ticks
            while monitor.recv(0.0) is not None:
                seen += 1

    sink = _open_sink(args.record, meta, live=False, foxglove=args.foxglove,
                      start_time_ns=args.start_time)
    try:
        result = run_simulated(
            rig, bus, distance_m=distance, sink=sink, on_tick=on_tick, tick_s=tick
        )
        while monitor.recv(0.0) is not None:
            seen += 1
    finally:
        if sink is not None:
            sink.close()
        bus.shutdown()
        monitor.shutdown()
    return result, seen


def _run_realtime(
    args: argparse.Namespace,
    rig: Any,
    distance: float,
    meta: dict[str, Any],
    run_realtime: Any,
    stats: _TopGearStats,
    tick: float,
) -> tuple[Any, None]:
    from gateway.service.bus import open_bus_from_args

    stop = False

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    old = signal.signal(signal.SIGTERM, on_signal)
    bus = open_bus_from_args(args)
    sink = _open_sink(args.record, meta, live=True, foxglove=args.foxglove)

    def should_stop() -> bool:
        stats(rig.t)
        return stop

    try:
        result = run_realtime(
            rig, bus, distance_m=distance, sink=sink, should_stop=should_stop, tick_s=tick
        )
    except KeyboardInterrupt:
        result = None
    finally:
        if sink is not None:
            sink.close()
        bus.shutdown()
        signal.signal(signal.SIGTERM, old)
    if result is None:
        raise KeyboardInterrupt
    return result, None


def run_fleet(args: argparse.Namespace) -> int:
    from replay.truck.fleet import DEFAULT_DATA_DIR, fleet_for_args, generate

    spec = fleet_for_args(args.tiny, args.paper, args.seed, args.split, args.world)
    out = args.out or (DEFAULT_DATA_DIR.with_name("fleet-tiny") if args.tiny else DEFAULT_DATA_DIR)
    trips = None
    if args.trips:
        try:
            trips = [int(x) for x in args.trips.split(",") if x.strip()]
        except ValueError as exc:
            raise ConfigError(f"--trips: expected ids like 0,3,5, got {args.trips!r}") from exc
    if args.dry_run:
        for tr in spec.trips:
            if trips is None or tr.trip_id in trips:
                print(
                    f"trip {tr.trip_id:2d}: truck {tr.truck_id} {tr.route}"
                    f"{' (reverse)' if tr.reverse else ''} {tr.distance_m / 1000:.0f} km "
                    f"{f'from {tr.start_m / 1000:.0f} km ' if tr.start_m else ''}"
                    f"{tr.gross_mass_kg / 1000:.1f} t driver {tr.driver_id} ({tr.style})"
                )
        print(f"total {spec.total_distance_m / 1000:.0f} km in {len(spec.trips)} trips")
        return 0
    try:
        where = spec_from_args(args, args.workers)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    res = generate(
        spec, out, workers=args.workers, mcap=args.mcap, excerpt_s=args.excerpt_s, trips=trips,
        executor=where,
    )
    tot = res.manifest["totals"]
    print(
        f"{tot['trips']} trips, {tot['distance_m'] / 1000:.1f} km, "
        f"{tot['fuel_l_per_100km']:.2f} L/100 km, in {res.wall_s:.1f} s "
        f"on {where.describe()} -> {out}"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "out": str(out),
                    "trips": tot["trips"],
                    "distance_km": tot["distance_m"] / 1000,
                    "fuel_l_per_100km": tot["fuel_l_per_100km"],
                    "wall_s": res.wall_s,
                    "workers": args.workers,
                    "mean_gross_mass_kg": tot["mean_gross_mass_kg"],
                    "gross_mass_range_kg": tot["gross_mass_range_kg"],
                    "pcc_plans": tot["pcc_plans"], "pcc_failures": tot["pcc_failures"],
                    "by_style": res.manifest["by_style"],
                }
            )
        )
    return 0
