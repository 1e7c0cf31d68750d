"""How the predictor's torque, the controller's feed-forward, compares with the physics'.

``npc diagnose feedforward``: drive NPC on the demo route (the demo's truck, the shipped
model, the gateway's configuration with ``overrides``) and, for every plan it picks,
compare the predictor's engine torque per segment with the physics seeds' spec-sheet
model's on the same profile (``Planner.physics_predictions``, where it can drive the
segment). The controller coasts at 0 % where the plan's torque is at or below
``COAST_PCT`` (``ControllerConfig.coast_threshold_pct``): a model that puts a coasting
segment above it keeps fuel flowing where the plan means none (docs/EVALUATION.md, "The
feed-forward").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from gateway.control.controller import ControllerConfig

COAST_PCT = ControllerConfig().coast_threshold_pct


@dataclass(frozen=True, slots=True)
class FeedforwardFigures:
    plans: int
    segments: int  # segments of the picked plans the physics can drive
    physics_coast_share: float  # of those, where the physics' torque is <= COAST_PCT
    model_coast_share: float  # where the model's is
    missed_coast_share: float  # of the physics' coasting segments, the model's above it
    model_on_coast_median_pct: float  # the model's torque there: median, p90
    model_on_coast_p90_pct: float
    bias_elsewhere_pct: float  # model - physics where the physics does not coast
    mae_elsewhere_pct: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def compare(model_t: np.ndarray, physics_t: np.ndarray, plans: int,
            coast_pct: float = COAST_PCT) -> FeedforwardFigures:
    """Figures from the picked plans' torques [%] (flat arrays; NaN physics = not driven)."""
    ok = np.isfinite(physics_t) & np.isfinite(model_t)
    m, p = np.asarray(model_t, float)[ok], np.asarray(physics_t, float)[ok]
    if m.size == 0:
        raise ValueError("no segment the physics can drive: nothing to compare")
    coast = p <= coast_pct
    on = m[coast] if coast.any() else np.array([np.nan])
    off = ~coast
    return FeedforwardFigures(
        plans=int(plans), segments=int(m.size), physics_coast_share=float(coast.mean()),
        model_coast_share=float((m <= coast_pct).mean()),
        missed_coast_share=float((on > coast_pct).mean()) if coast.any() else float("nan"),
        model_on_coast_median_pct=float(np.median(on)),
        model_on_coast_p90_pct=float(np.percentile(on, 90)),
        bias_elsewhere_pct=float(np.mean(m[off] - p[off])) if off.any() else float("nan"),
        mae_elsewhere_pct=float(np.mean(np.abs(m[off] - p[off]))) if off.any()
        else float("nan"))


def run(distance_m: float = 10_000.0, overrides: Mapping[str, Any] | None = None,
        predictor_kind: str = "onnx") -> FeedforwardFigures:
    """Drive the demo route and compare the picked plans' torques."""
    from gateway.service.config import load_config
    from gateway.service.core import GatewayCore
    from replay.eval import demo
    from replay.eval.closed_loop import route_from_road, run_closed_loop
    from replay.truck.scenarios import demo_route

    predictor, _ = demo.load_demo_predictor(predictor_kind)
    road = demo_route()
    config = load_config(None, {"planner.target_speed_mps": demo.TARGET_MPS,
                                "planner.predictor": predictor_kind,
                                **dict(overrides or {})})
    core = GatewayCore(config, predictor, route_from_road(road))
    planner = core.planner
    if planner.seeds is None:
        raise ValueError("the planner has no physics seeds' model to compare with")
    model_t: list[np.ndarray] = []
    physics_t: list[np.ndarray] = []
    step = planner.step

    def capture(t: float, store: Any, v_now: float | None = None, **kw: Any) -> Any:
        st = step(t, store, v_now, **kw)
        k = st.plan.index
        phys = planner.physics_predictions(st.futures.futures[k:k + 1], st.plan.v_start,
                                           kw.get("mass_kg"))[0]
        model_t.append(np.asarray(st.predictions[k, :, 0], dtype=np.float64))
        physics_t.append(phys[:, 0])
        return st

    planner.step = capture  # type: ignore[method-assign]
    run_closed_loop(demo._rig(demo._truck(), road, demo.TARGET_MPS), core,
                    distance_m=distance_m)
    if not model_t:
        raise ValueError("the drive made no plan")
    return compare(np.concatenate(model_t), np.concatenate(physics_t), len(model_t))


def describe(f: FeedforwardFigures) -> str:
    return (f"{f.plans} plans, {f.segments} segments the physics drives; the physics "
            f"coasts (<= {COAST_PCT:g} %) on {100 * f.physics_coast_share:.1f} %, the model "
            f"on {100 * f.model_coast_share:.1f} %\n"
            f"where the physics coasts the model is above {COAST_PCT:g} % on "
            f"{100 * f.missed_coast_share:.1f} % (median {f.model_on_coast_median_pct:.1f} "
            f"%, p90 {f.model_on_coast_p90_pct:.1f} %)\n"
            f"elsewhere model - physics {f.bias_elsewhere_pct:+.1f} % on average, MAE "
            f"{f.mae_elsewhere_pct:.1f} %")
