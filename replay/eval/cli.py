"""``npc eval`` (Table II, closed loop), ``npc demo`` (NPC vs cruise control) and
``npc diagnose planner`` (where the planner loses: ``replay.eval.diagnose``).

``npc eval [--quick] [--json] [--out DIR] [--jobs N] [--executor local|ray
[--ray-address ADDR]] [--vecto]``:

Every method (PCC, CC, oracle, NPC with NVFormer / LSTM / Transformer) on the 15
evaluation scenarios at six target speeds (``replay.eval.table2`` has the protocol). Prints a
markdown table and writes it with ``runs.csv``, one series CSV per run, one plot per
road and a summary plot to DIR. ``--vecto`` adds the same comparison on 10 km windows
of the VECTO Long Haul cycle (when ``../shared/data/vecto`` is there), reported
separately. With ``--json`` the last line is ``{"methods": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from replay.executors import add_executor_arguments, spec_from_args


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    _register_eval(sub)
    _register_demo(sub)
    _register_diagnose(sub)


def _register_eval(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("eval", help="Table II: PCC, CC, oracle and NPC in the closed loop")
    p.add_argument("--quick", action="store_true",
                   help="a subset: 3 scenarios x 2 target speeds (CI size)")
    p.add_argument("--json", action="store_true", help="last line: JSON summary")
    p.add_argument("--out", type=Path, default=Path("out/eval"),
                   help="output directory (default out/eval)")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    add_executor_arguments(p)
    p.add_argument("--methods", default=None,
                   help="comma-separated subset of pcc,pcc_rule,cc,oracle,npc_nvformer,"
                        "npc_lstm,npc_transformer,npc_truth (npc_truth: NPC with the plant's "
                        "own physics as its model, a diagnostic)")
    p.add_argument("--scenarios", default=None, help="comma-separated scenario names")
    p.add_argument("--speeds", default=None, help="comma-separated target speeds [m/s]")
    p.add_argument("--distance", type=float, default=None,
                   help="drive only the first M metres of each road")
    p.add_argument("--fit", choices=("auto", "linear", "quadratic"), default="auto",
                   help="fuel-over-speed least-squares fit read at 21.5 m/s (default auto: "
                        "quadratic with >= 5 target speeds, else linear)")
    p.add_argument("--mass-error-pct", type=float, default=8.5,
                   help="mean error of the ECU's mass estimate the PCC reads (default 8.5 %%)")
    p.add_argument("--world", type=float, default=1.0, metavar="K",
                   help="spread scale of the trip conditions (replay.truck.world): 0 = every "
                   "truck as the PCC assumes it but the mass, 1 = public figures (default), "
                   "2 = harsh")
    p.add_argument("--sensitivity", action="store_true",
                   help="the quick roads at world K = 0, 0.5, 1, 2: fuel and cost per method "
                   "and the oracle's headroom over PCC at each K")
    p.add_argument("--extrapolation", action="store_true",
                   help="the loads outside the fleet's range (52 t) instead of 17-45 t")
    p.add_argument("--vecto", action="store_true",
                   help="also the VECTO Long Haul 10 km windows (reported separately)")
    p.add_argument("--vecto-only", action="store_true", help="only the VECTO windows")
    p.add_argument("--vecto-dir", type=Path, default=None,
                   help="VECTO data directory (default ../shared/data/vecto)")
    p.add_argument("--models-dir", type=Path, default=None,
                   help="directory with nvformer/, lstm/, transformer/ model artifacts "
                        "(default: the shipped models/artifacts)")
    p.add_argument("--approach", type=float, default=None, metavar="M",
                   help="metres driven before each scenario on the truck's own cruise "
                        "control while the gateway only listens (its trip history); not "
                        "measured (default 12000; 0 = start the scenario cold)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="gateway configuration override for every method that drives "
                        "through the gateway, as in npc run (e.g. planner.indifference=0); "
                        "repeatable")
    p.add_argument("--from-runs", type=Path, nargs="+", default=None, metavar="DIR",
                   help="drive nothing: read the table from the runs.csv of earlier "
                        "`npc eval --out DIR` folders, a method's runs from the last DIR "
                        "that has it (one method re-run joins the others' runs)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


FIT_DEGREES = {"auto": 0, "linear": 1, "quadratic": 2}  # --fit -> polynomial degree


def _csv(text: str | None, conv=str) -> tuple:
    if not text:
        return ()
    return tuple(conv(x.strip()) for x in text.split(",") if x.strip())


def run(args: argparse.Namespace) -> int:
    """``npc eval``: check the options, build the evaluation, run it, print and write."""
    from replay.eval import table2 as ev

    if args.from_runs:
        from replay.eval.reread import reread

        res = reread(args.from_runs, args.out,
                     FIT_DEGREES[args.fit],
                     f"Table II (re-read from {len(args.from_runs)} evaluations)")
        print(res.table)
        print(f"wrote {args.out}/table.md, summary.json, runs.csv, sources.txt")
        if args.json:
            print(json.dumps(res.to_json()))
        return 0
    cfg = _eval_config(args, ev)
    if args.sensitivity:
        sens = ev.sensitivity(cfg, args.out)
        print(sens["table"])
        print(f"wrote {args.out}/sensitivity.md, sensitivity.json, k*/")
        if args.json:
            print(json.dumps({k: v for k, v in sens.items() if k != "table"}))
        return 0
    doc: dict = {}
    if not args.vecto_only:
        n_roads = len(cfg.roads) if cfg.roads else 15
        res = ev.evaluate(cfg, args.out, f"Table II ({n_roads} scenarios)" if not args.quick
                          else "Table II, quick subset")
        print(res.table)
        print(f"wrote {args.out}/table.md, runs.csv, runs/, plots/, summary.png "
              f"({res.wall_s / 60:.1f} min)")
        doc = res.to_json()
    if args.vecto or args.vecto_only:
        doc = _vecto(args, cfg, ev, doc)
    if args.json:
        print(json.dumps(doc))
    return 0


def _eval_config(args: argparse.Namespace, ev: Any) -> Any:
    """The ``EvalConfig`` of the options; a bad option is a ``ConfigError`` before any drive."""
    from gateway.errors import ConfigError
    from gateway.service.config import load_config
    from gateway.service.run_cli import parse_override

    methods = _csv(args.methods) or ev.METHODS
    bad = [m for m in methods if m not in ev.METHODS]
    if bad:
        raise ConfigError(f"unknown method(s) {', '.join(bad)}; known: {', '.join(ev.METHODS)}")
    if not (math.isfinite(args.world) and args.world >= 0.0):
        raise ConfigError(f"--world must be >= 0, got {args.world}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    try:
        where = spec_from_args(args, args.jobs)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    if args.approach is not None:
        from replay.truck.scenarios import approach_road

        longest = approach_road().length
        if not 0.0 <= args.approach <= longest:
            raise ConfigError(f"--approach must be 0..{longest:.0f} m, got {args.approach}")
    overrides = tuple(parse_override(o) for o in args.overrides)
    load_config(None, dict(overrides))  # a bad key or value fails here, before any drive
    cfg = ev.EvalConfig(
        methods=tuple(methods), roads=_csv(args.scenarios),
        targets=_csv(args.speeds, float) or ev.TARGETS, mass_error_pct=args.mass_error_pct,
        distance_m=args.distance, jobs=args.jobs, executor=where.kind,
        ray_address=where.ray_address, world_k=args.world,
        masses_kg=ev.EXTRAPOLATION_MASSES_KG if args.extrapolation else ev.EVAL_MASSES_KG,
        approach_m=ev.APPROACH_M if args.approach is None else args.approach,
        overrides=overrides,
        degree=FIT_DEGREES[args.fit],
        plots=not args.no_plots, progress=not args.no_progress,
        vecto_dir=str(args.vecto_dir or ev.DEFAULT_VECTO_DIR),
        models_root=None if args.models_dir is None else str(args.models_dir),
    )
    if args.quick:
        cfg = ev.quick_config(cfg)
        if args.speeds:
            cfg = replace(cfg, targets=_csv(args.speeds, float))
    if cfg.roads:
        from replay.truck.scenarios import scenario_names

        unknown = [r for r in cfg.roads if r not in scenario_names()]
        if unknown:
            raise ConfigError(f"unknown scenario(s) {', '.join(unknown)}; known: "
                              f"{', '.join(scenario_names())}")
    return cfg


def _vecto(args: argparse.Namespace, cfg: Any, ev: Any, doc: dict) -> dict:
    """``--vecto``: the same comparison on 10 km windows of VECTO's Long Haul cycle."""
    vdir = Path(cfg.vecto_dir)
    if not (vdir / "Long_Haul.vdri").exists():
        print(f"VECTO comparison skipped: {vdir / 'Long_Haul.vdri'} not found")
        doc["vecto"] = {"skipped": f"{vdir} not found"}
        return doc
    windows = tuple(ev.vecto_windows(vdir))
    if args.quick:
        windows = windows[:2]
    vres = ev.evaluate(replace(cfg, roads=windows), args.out / "vecto",
                       "VECTO Long Haul, 10 km windows")
    print(vres.table)
    doc["vecto"] = vres.to_json()["methods"]
    if args.vecto_only:
        doc = {"methods": vres.to_json()["methods"]}
    return doc


# -- npc demo ----------------------------------------------------------------------------------
def _register_demo(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """``npc demo [--out DIR] [--realtime] [--distance M] [--predictor onnx|test-double]``."""
    p = sub.add_parser(
        "demo", help="NPC vs cruise control and PCC on the built-in hilly route",
        description="The default 40 t truck on the built-in hilly 10 km route, driven by "
        "the gateway (NPC with the shipped model), then on plain cruise control, then by "
        "the PCC baseline. Writes "
        "DIR/npc.mcap, DIR/cc.mcap, DIR/pcc.mcap (the PCC baseline), DIR/summary.json, "
        "DIR/comparison.png.")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument("--realtime", action="store_true",
                   help="truck and gateway as separate processes over udp_multicast")
    p.add_argument("--distance", type=float, default=10_000.0, help="metres to drive")
    p.add_argument("--predictor", choices=("onnx", "test-double"), default="onnx",
                   help="onnx = the shipped model (default); test-double = a physics "
                   "stand-in to exercise the loop when no model is shipped (not NPC)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="gateway configuration override for the NPC drive, as in npc run "
                   "(e.g. planner.arrival=\"target\"); PCC and cruise control drive as "
                   "shipped; repeatable")
    p.add_argument("--json", action="store_true", help="summary JSON as the last line")
    from replay.mcap.start_time import add_argument as add_start_time_argument

    add_start_time_argument(p, "the simulated drives' recordings (with --realtime: cc.mcap; "
                            "npc.mcap is the gateway's, on its own clock)")
    p.set_defaults(func=run_demo_command)


def run_demo_command(args: argparse.Namespace) -> int:
    import json

    from gateway.service.run_cli import parse_override
    from replay.eval.demo import format_comparison, run_demo

    res = run_demo(args.out, distance=args.distance, realtime=args.realtime,
                   predictor=args.predictor, start_time_ns=args.start_time,
                   overrides=dict(parse_override(o) for o in args.overrides))
    print(format_comparison(res))
    print(f"wrote {args.out}/npc.mcap, cc.mcap, pcc.mcap, summary.json, comparison.png")
    if args.json:
        print(json.dumps(json.loads((args.out / "summary.json").read_text())))
    return 0


# -- npc diagnose planner -----------------------------------------------------------------------
def _register_diagnose(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "diagnose", help="where the planner loses: regret decomposition of NPC's choices",
        description="Drive NPC over the evaluation roads and, at its planning states, split "
        "what it loses into model regret (per model), the candidate family's gap to a DP "
        "with the true model, the indifference band and tracking (replay.eval.diagnose).")
    what = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    q = what.add_parser("planner", help="regret decomposition at closed-loop planning states")
    q.add_argument("--roads", default=None, help="comma-separated scenarios (default: all 15)")
    q.add_argument("--distance", type=float, default=3000.0,
                   help="metres of each road driven after the approach (default 3000)")
    q.add_argument("--every", type=int, default=4,
                   help="keep every n-th 50 m planning state (default 4)")
    q.add_argument("--approach", type=float, default=None,
                   help="approach before each road [m] (default: Table II's)")
    q.add_argument("--world", type=float, default=1.0, metavar="K",
                   help="trip conditions' spread scale, as npc eval --world (default 1)")
    q.add_argument("--models-root", default=None,
                   help="a directory with nvformer/, lstm/, transformer/ (default: shipped)")
    q.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help='gateway configuration override for the drives and the costs, '
                        'repeatable (e.g. planner.cost="paper" planner.physics_seeds=false: '
                        'the paper\'s planner)')
    q.add_argument("--bound-margin", type=float, default=None, metavar="M/S",
                   help="how far inside the supervisor's speed window the family gap's DP "
                        "stays below the target (default 0.3, the oracle's)")
    q.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    add_executor_arguments(q)
    q.add_argument("--out", type=Path, default=None,
                   help="write states.csv, table.md and summary.json here")
    q.add_argument("--json", action="store_true", help="last line: JSON summary")
    q.add_argument("--no-progress", dest="progress", action="store_false")
    q.set_defaults(func=run_diagnose_command)
    f = what.add_parser("feedforward", help="the model's torque (the controller's "
                        "feed-forward) against the physics' on the plans NPC picks",
                        description="Drive NPC on the demo route and compare, on every "
                        "plan it picks, the predictor's engine torque with the physics "
                        "seeds' spec-sheet model's (replay.eval.feedforward).")
    f.add_argument("--distance", type=float, default=10_000.0,
                   help="metres of the demo route (default 10000)")
    f.add_argument("--predictor", choices=("onnx", "test-double"), default="onnx",
                   help="onnx = the shipped model (default)")
    f.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="gateway configuration override, repeatable")
    f.add_argument("--json", action="store_true", help="last line: JSON figures")
    f.set_defaults(func=run_feedforward_command)


def run_diagnose_command(args: argparse.Namespace) -> int:
    from gateway.errors import ConfigError
    from gateway.service.config import load_config
    from gateway.service.run_cli import parse_override
    from replay.eval import diagnose as dg

    overrides = tuple(parse_override(o) for o in args.overrides)
    load_config(None, dict(overrides))  # a bad key or value fails here, before any drive
    specs = dg.default_specs(_csv(args.roads) or None, distance_m=args.distance,
                             every=args.every, approach_m=args.approach,
                             models_root=args.models_root, world_k=args.world,
                             overrides=overrides,
                             bound_margin_mps=(dg.BOUND_MARGIN_MPS if args.bound_margin is None
                                               else args.bound_margin))
    try:
        where = spec_from_args(args, args.jobs)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    rows = dg.run_all(specs, jobs=args.jobs, progress=args.progress, executor=where)
    d = dg.aggregate(rows)
    table = dg.markdown(d)
    print(f"npc diagnose planner: {d.states} states on {len(specs)} roads "
          f"(models {', '.join(d.models)})")
    print(table)
    if args.out is not None:
        dg.write_outputs(args.out, rows, d, table)
        print(f"wrote {args.out}/states.csv, table.md, summary.json")
    if args.json:
        print(json.dumps(d.to_json()))
    return 0


def run_feedforward_command(args: argparse.Namespace) -> int:
    from gateway.errors import ConfigError
    from gateway.service.config import load_config
    from gateway.service.run_cli import parse_override
    from replay.eval import feedforward as ffw

    if not args.distance > 0:
        raise ConfigError(f"--distance must be > 0 m, got {args.distance}")
    overrides = dict(parse_override(o) for o in args.overrides)
    load_config(None, overrides)  # a bad key or value fails here, before the drive
    try:
        figures = ffw.run(args.distance, overrides, args.predictor)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    print(f"npc diagnose feedforward: the demo route, {args.distance:.0f} m")
    print(ffw.describe(figures))
    if args.json:
        print(json.dumps(figures.to_json()))
    return 0
