"""What ``npc run`` builds at start from its configuration: bus, model, route, recorder
and the gateway core.

Each piece fails with an error that names what is wrong; ``build_core`` turns an unusable
model or route into a *passive* core (decode and record, never send) with its reasons.
The recorder comes from the installed recorder plugins (entry point group
``npc.recorders``; ``replay.mcap.rotation:open_recording`` is the one this project ships),
so the gateway never imports the recording package.
"""

from __future__ import annotations

import logging
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from gateway.errors import ConfigError, ModelError, NpcError
from gateway.service.config import GatewayConfig

log = logging.getLogger("npc.run")

RECORDER_PLUGINS = "npc.recorders"
RECORDING_FORMAT = "mcap"


def open_configured_bus(config: GatewayConfig) -> Any:
    import can

    from gateway.service.bus import open_bus

    b = config.bus
    if b.interface not in can.VALID_INTERFACES:
        raise ConfigError(f"invalid configuration bus.interface: expected one of "
                          f"{', '.join(sorted(can.VALID_INTERFACES))}, got {b.interface!r}")
    kwargs = dict(b.kwargs)
    if b.bitrate is not None and b.interface != "socketcan":
        kwargs.setdefault("bitrate", b.bitrate)
    return open_bus(b.interface, b.channel, **kwargs)


def _validation_inputs() -> tuple[Any, Any, Any]:
    """One plausible input set (steady 22 m/s on a flat road) to validate a model."""
    import numpy as np

    from gateway.features import L_F, L_H, P

    point = np.array([22.0, 0.0, 0.0, 30.0, 1150.0, 0.025])
    latest = np.tile(point, (L_H, 1))
    samples = np.tile(latest, (P, 1, 1))
    futures = np.tile(np.array([22.0, 0.0, 0.0]), (4, L_F, 1))
    return samples, latest, futures


def load_model(config: GatewayConfig) -> Any:
    """Load and validate the model; raises ModelError saying what is wrong."""
    import numpy as np

    from gateway.features import L_F
    from gateway.plan.predict import default_model_dir, load_predictor

    model_dir = Path(config.planner.model_dir) if config.planner.model_dir else \
        default_model_dir()
    if not model_dir.is_dir():
        raise ModelError(f"no model at {model_dir} (the shipped model is missing: export one "
                         "with `npc export` or set planner.model_dir)")
    predictor = load_predictor(model_dir, threads=config.planner.predictor_threads,
                               spinning=False)
    samples, latest, futures = _validation_inputs()
    try:
        out = np.asarray(predictor.predict(samples, latest, futures))
    except NpcError:
        raise
    except Exception as exc:
        raise ModelError(f"model {model_dir} fails on a validation input: {exc}") from exc
    if out.shape != (futures.shape[0], L_F, 3) or not np.all(np.isfinite(out)):
        raise ModelError(f"model {model_dir} gives unusable output on a validation input "
                         f"(shape {out.shape}, finite {bool(np.all(np.isfinite(out)))})")
    return predictor


PHYSICS_PLANNERS = ("pcc", "pcc_rule")  # planner.planner values with no learned model


def pcc_planner_factory(kind: str = "pcc") -> Any:
    """The builder of a physics planner: the DP PCC or the rule-based (VECTO-style) one."""
    if kind == "pcc_rule":
        from gateway.plan import pcc_rule

        return pcc_rule.build_planner
    from gateway.plan import pcc

    return pcc.build_planner


def load_route(config: GatewayConfig) -> Any:
    from gateway.plan.road import Route

    if not config.planner.route:
        raise NpcError("no route configured (planner.route / --route)")
    return Route.from_csv(config.planner.route)


def open_recorder(config: GatewayConfig, metadata: dict[str, object]) -> Any:
    """The recorder for ``recording.path`` from the installed ``npc.recorders`` plugin."""
    from gateway.j1939.pgn_table import DEFAULT_DBC

    plugins = {ep.name: ep for ep in entry_points(group=RECORDER_PLUGINS)}
    if RECORDING_FORMAT not in plugins:
        raise ConfigError(f"recording.path is set but no {RECORDING_FORMAT!r} recorder is "
                          f"installed (entry point group {RECORDER_PLUGINS!r}; found "
                          f"{sorted(plugins) or 'none'}): install the npc-gateway package")
    opener = plugins[RECORDING_FORMAT].load()
    return opener(config.recording.path, metadata=metadata,
                  rotate_mb=config.recording.rotate_mb, dbc_path=DEFAULT_DBC)


def build_core(config: GatewayConfig) -> tuple[Any, list[str]]:
    """The core and the reasons it is passive (empty: active)."""
    from gateway.service.core import GatewayCore

    reasons: list[str] = []
    predictor = None
    factory = None
    if config.planner.planner in PHYSICS_PLANNERS:
        factory = pcc_planner_factory(config.planner.planner)
    elif config.planner.predictor == "test-double":
        from gateway.plan.testing import PhysicsTestDoublePredictor

        log.warning("planner.predictor = test-double: a physics TEST DOUBLE stands in for "
                    "the trained model")
        predictor = PhysicsTestDoublePredictor()
    else:
        try:
            predictor = load_model(config)
        except ModelError as exc:
            reasons.append(f"model unusable: {exc}")
    route = None
    try:
        route = load_route(config)
    except NpcError as exc:
        reasons.append(f"route unusable: {exc}")
    core = GatewayCore(config, predictor, route, planner_factory=factory,
                       passive_reason="; ".join(reasons) or None)
    return core, reasons
