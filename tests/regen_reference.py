"""Regenerate the replay-regression reference: ``python -m tests.regen_reference``.

Drives the virtual truck with the gateway (``GatewayCore`` with the physics test double
``gateway.plan.testing.PhysicsTestDoublePredictor``, the default configuration at 22 m/s,
the demo route) for ``DISTANCE_M`` in the simulated closed loop and records everything
(frames both ways, decoded messages, primitives, plans, supervisor events, the tick grid)
to ``tests/data/closed_loop_reference.mcap``. ``tests/replay/eval/test_closed_loop_regression.py``
replays the received frames through a fresh core and requires the same plans and TSC1
frames bit for bit. Run this after an intended change of the gateway's behaviour
(pipeline, supervisor, controller, decoder) and commit the new file.
"""

from __future__ import annotations

import sys
from pathlib import Path

REFERENCE = Path(__file__).resolve().parent / "data" / "closed_loop_reference.mcap"
DISTANCE_M = 600.0
TARGET_MPS = 22.0


def make_core():
    from gateway.plan.testing import PhysicsTestDoublePredictor
    from gateway.service.config import load_config
    from gateway.service.core import GatewayCore
    from replay.eval.closed_loop import route_from_road
    from replay.truck.scenarios import demo_route

    cfg = load_config(None, {"planner.target_speed_mps": TARGET_MPS})
    return GatewayCore(cfg, PhysicsTestDoublePredictor(), route_from_road(demo_route()))


def record(path: Path = REFERENCE, distance_m: float = DISTANCE_M) -> dict:
    from gateway.j1939.pgn_table import DEFAULT_DBC
    from replay.eval.closed_loop import run_closed_loop
    from replay.mcap.writer import RecordingWriter
    from replay.truck.cruise import CruiseController
    from replay.truck.ecus.nodes import EcuConfig
    from replay.truck.params import TruckParams
    from replay.truck.rig import RigConfig, TruckRig
    from replay.truck.scenarios import demo_route

    params = TruckParams.default(40_000.0)
    rig = TruckRig(params, demo_route(), CruiseController(TARGET_MPS, mass_kg=40_000.0),
                   RigConfig(dt_s=0.01, ecus=EcuConfig(seed=7)), v0=TARGET_MPS)
    path.parent.mkdir(parents=True, exist_ok=True)
    w = RecordingWriter.create(path, metadata={"source": "tests.regen_reference",
                                               "predictor": "test-double"},
                               dbc_path=DEFAULT_DBC)
    try:
        res = run_closed_loop(rig, make_core(), distance_m=distance_m, sink=w,
                              record_decoded=False)
    finally:
        w.close()
    return res.summary()


def main() -> int:
    summary = record()
    print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size / 1024:.0f} KiB): "
          f"{summary['plans']} plans, {summary['tsc1_frames']} TSC1 frames")
    return 0


if __name__ == "__main__":
    sys.exit(main())
