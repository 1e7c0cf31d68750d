"""The perfect model: the virtual truck's own physics as an NPC predictor (evaluation only).

``TruthPredictor`` has the predictor interface of ``gateway.plan.predictor.Predictor`` and
answers every candidate with the plant's true driveline (``replay.eval.oracle.TrueDriveline``:
true mass, drag, rolling resistance, gear and axle losses, inertias, auxiliaries and fuel
map) at 50 m stages: engine torque [%], engine speed [rpm] and fuel [L] per segment.
Driving NPC with it (``npc eval --methods npc_truth``) measures what the planner itself
loses with a model that is exactly right: planner gap = NPC(truth) - oracle, model gap =
NPC(model) - NPC(truth). Never shipped: nothing on a truck knows its own physics.

A candidate's start speed is not an input of the interface; it follows from the first
point, whose acceleration is ``(v_0^2 - v_start^2) / (2 ds)`` (the future sampler's rule).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.features import DS
from replay.eval.oracle import TrueDriveline
from replay.truck.params import TruckParams


@dataclass(frozen=True, slots=True)
class TruthAnswer:
    """What the true physics says of each candidate (n candidates, l_f segments)."""

    predictions: np.ndarray  # (n, l_f, 3): T [%], S [rpm], f [L per segment]
    over_full_load: np.ndarray  # (n,) segments that need more than the engine's full load
    dt_s: np.ndarray  # (n, l_f) segment durations [s]


def start_speeds(futures: np.ndarray, ds: float = DS) -> np.ndarray:
    """(n,) the speed each candidate starts from, from its first point's v and a."""
    v1 = futures[:, 0, 0].astype(np.float64)
    a1 = futures[:, 0, 1].astype(np.float64)
    return np.sqrt(np.maximum(v1 * v1 - 2.0 * ds * a1, 0.0))


class TruthPredictor:
    """NPC's predictor replaced by the plant's true physics (a diagnostic, never shipped)."""

    name = "truth"

    def __init__(self, params: TruckParams, ds: float = DS) -> None:
        self.params = params
        self.model = TrueDriveline(params)
        self.ds = ds

    def answer(self, futures: np.ndarray) -> TruthAnswer:
        fut = np.asarray(futures, dtype=np.float64)
        v = fut[:, :, 0]
        v_prev = np.concatenate([start_speeds(fut, self.ds)[:, None], v[:, :-1]], axis=1)
        tr = self.model.transitions(v_prev, v, fut[:, :, 2], self.ds)
        ref = self.model.reference_torque_nm
        pred = np.stack([100.0 * tr.torque_nm / ref, tr.rpm, tr.fuel_l], axis=-1)
        over = (~tr.feasible) & (tr.torque_nm >= self.model.full_load(tr.rpm) - 1e-6)
        return TruthAnswer(pred, over.sum(axis=1), tr.dt_s)

    def predict(self, samples: np.ndarray, latest: np.ndarray, futures: np.ndarray
                ) -> np.ndarray:
        """(n, l_f, 3) T [%], S [rpm], f [L]; the past (samples, latest) is not needed."""
        return self.answer(futures).predictions
