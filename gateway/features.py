"""Data semantics shared by training and the vehicle (see docs/DESIGN.md).

One primitive point per DS metres with the m = 6 features in FEATURES order.
"""

from __future__ import annotations

from typing import Final

FEATURES: Final = ("v", "a", "theta", "T", "S", "f")
"""v [m/s] and a [m/s^2] at the segment end point, theta = road slope [rad] at the end
point from the road profile, T = time-weighted mean actual engine torque [% of reference
torque], S = time-weighted mean engine speed [rpm], f = fuel used in the segment [L]."""

KNOWN_FEATURES: Final = ("v", "a", "theta")  # known for the future (from the sampler/map)
PREDICTED_FEATURES: Final = ("T", "S", "f")  # what the model predicts

I_V, I_A, I_THETA, I_T, I_S, I_F = range(6)
M: Final = len(FEATURES)
M_F: Final = len(KNOWN_FEATURES)
M_R: Final = len(PREDICTED_FEATURES)

DS: Final = 50.0  # sampling interval [m]
L_H: Final = 40  # history length [points] (2 km)
L_F: Final = 60  # future length [points] (3 km)
P: Final = 10  # number of sample primitives
SAMPLE_MAX_BACK_M: Final = 100_000.0  # sample primitives come from at most 100 km back
SAMPLE_STEP_M: Final = 1_000.0  # windows stepped by at least 1 km
SAMPLE_REFRESH_M: Final = 100_000.0  # refresh about every 100 km
