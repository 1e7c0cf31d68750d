"""The gateway's PCC as the set speed of a fleet truck's cruise control.

A real fleet has trucks whose look-ahead cruise plans the speed; their trips show what
the speed profiles a planner asks for do to torque, engine speed and fuel, which cruise
control and human drivers never show. :class:`PccSetSpeed` runs the PCC baseline's own
DP (``gateway.plan.pcc.plan_time_priced``: the spec sheet's physics, the mass the ECU
reports, fuel + a price of time over the 3 km look-ahead) every 50 m on the road ahead,
and hands the driver's cruise the plan's speed at the next planning point, the way the
gateway's controller follows a plan. It knows only what the gateway's PCC knows: the
road's altitude, the ECU's mass estimate and the spec sheet, never the trip's truth.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from gateway.plan.pcc import PccConfig, PccVehicleModel, TimePrices, plan_time_priced
from gateway.plan.types import PlanningError

log = logging.getLogger(__name__)


class PccSetSpeed:
    """``(s, v, v_set) -> the cruise set speed [m/s]`` from a PCC plan of the road ahead.

    ``road`` is the trip's road (``altitude_at``, ``length``); ``mass_kg`` the ECU's
    estimate (CVW), ``None`` for the spec sheet's nominal mass. A look-ahead the DP cannot
    solve leaves the set speed as the driver chose it and is counted in ``failures``."""

    def __init__(self, road: object, mass_kg: float | None,
                 config: PccConfig | None = None) -> None:
        self.road = road
        self.model = PccVehicleModel() if mass_kg is None else PccVehicleModel(mass_kg=mass_kg)
        self.config = config or PccConfig(cost="time")
        self._offsets = self.config.ds * np.arange(self.config.l_f + 1, dtype=np.float64)
        self.prices = TimePrices(self.config.ds)
        self.plans = 0
        self.failures = 0

    def _config_for(self, v_target: float) -> PccConfig:
        # the drifting set speed's price at 0.1 m/s steps: a handful of prices per trip
        lam = self.prices.get(self.model, round(v_target, 1))
        return replace(self.config, time_price_l_per_s=lam)

    def __call__(self, s: float, v: float, v_set: float) -> float:
        pts = np.minimum(s + self._offsets, float(self.road.length))  # type: ignore[attr-defined]
        z = np.asarray(self.road.altitude_at(pts), dtype=np.float64)  # type: ignore[attr-defined]
        theta = np.arctan(np.diff(z) / self.config.ds)
        try:  # a set speed outside PCC's window (a traffic slow-down) is a PlanningError
            plan = plan_time_priced(self.model, self._config_for(v_set), theta, float(v),
                                    v_set, s_start=s)
        except PlanningError as exc:
            self.failures += 1
            log.debug("PCC driver: no plan at s=%.0f m (%s); cruise at the set speed", s, exc)
            return v_set
        self.plans += 1
        return float(plan.v[0])
