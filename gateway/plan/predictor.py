"""The predictor interface between the planner and a model.

``predict(samples, latest, futures) -> (n, l_f, 3)`` with T [%], S [rpm], f [L] per
future point, physical units in and out. ``gateway.plan.predict`` implements it with
onnxruntime; tests may use clearly named test doubles.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Predictor(Protocol):
    """Batch predictor of engine torque, engine speed and fuel over candidate futures."""

    def predict(
        self,
        samples: np.ndarray,  # (p, l_h, 6) sample primitives, FEATURES order, physical units
        latest: np.ndarray,  # (l_h, 6) the latest 40 points
        futures: np.ndarray,  # (n, l_f, 3) candidate v, a, theta
    ) -> np.ndarray:  # (n, l_f, 3) T [%], S [rpm], f [L per segment]
        ...
