"""``npc demo [--out DIR] [--realtime] [--distance M] [--predictor onnx|test-double]``."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "demo", help="NPC vs cruise control on the built-in hilly route",
        description="The default 40 t truck on the built-in hilly 10 km route, driven by "
        "the gateway (NPC with the shipped model), then on plain cruise control. Writes "
        "DIR/npc.mcap, DIR/cc.mcap, DIR/summary.json, DIR/comparison.png.")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument("--realtime", action="store_true",
                   help="truck and gateway as separate processes over udp_multicast")
    p.add_argument("--distance", type=float, default=10_000.0, help="metres to drive")
    p.add_argument("--predictor", choices=("onnx", "test-double"), default="onnx",
                   help="onnx = the shipped model (default); test-double = a physics "
                   "stand-in to exercise the loop when no model is shipped (not NPC)")
    p.add_argument("--json", action="store_true", help="summary JSON as the last line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from replay.demo import format_comparison, run_demo

    res = run_demo(args.out, distance=args.distance, realtime=args.realtime,
                   predictor=args.predictor)
    print(format_comparison(res))
    print(f"wrote {args.out}/npc.mcap, cc.mcap, summary.json, comparison.png")
    if args.json:
        print(json.dumps(json.loads((args.out / "summary.json").read_text())))
    return 0
