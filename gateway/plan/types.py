"""What a planning step returns (``Plan``) and how it fails (``PlanningError``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gateway.errors import NpcError


class PlanningError(NpcError):
    """A planning step produced no usable plan (no history, off route, all NaN, ...).

    The supervisor treats it like a stale plan: it disengages.
    """


@dataclass(frozen=True, slots=True)
class PlanCost:
    total: float
    fuel: float  # w1 * sum(f)
    # the part that is not fuel: w2 * |mean(v) - v_target| with the paper's cost,
    # lambda * time with the time price (``planner.cost``); named for the paper's term
    speed: float
    fuel_l: float  # sum(f) [L] over the horizon
    mean_v: float  # [m/s]


@dataclass(frozen=True)
class Plan:
    """The chosen candidate: one value per 50 m end point ahead (length l_f)."""

    t: float  # planning time [s]
    s_start: float  # trip distance the plan starts from [m]
    v_start: float  # speed at s_start [m/s]
    s: np.ndarray  # (l_f,) trip distance of the end points [m]
    v: np.ndarray  # (l_f,) planned speed [m/s]
    T: np.ndarray  # (l_f,) predicted mean torque per segment [%]
    S: np.ndarray  # (l_f,) predicted mean engine speed [rpm]
    f: np.ndarray  # (l_f,) predicted fuel per segment [L]
    v_target: float
    index: int  # chosen candidate
    cost: PlanCost
    ranking: np.ndarray  # candidate indices, best first (NaN candidates left out)
    costs: np.ndarray  # (n,) total cost per candidate, NaN where excluded
    n_candidates: int
    info: dict[str, float | int | str] = field(default_factory=dict)

    @property
    def s_end(self) -> float:
        return float(self.s[-1])

    def speed_at(self, s: float) -> float:
        """The planned speed at trip distance ``s`` (linear between the end points,
        ``v_start`` at ``s_start``, held beyond both ends)."""
        return float(np.interp(s, np.concatenate(([self.s_start], self.s)),
                               np.concatenate(([self.v_start], self.v))))

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.v)) and np.all(np.isfinite(self.T))
                    and np.isfinite(self.s_start) and np.all(np.isfinite(self.s)))

    def as_record(self) -> dict[str, object]:
        """JSON-friendly summary for recording."""
        return {
            "t": self.t, "s_start": self.s_start, "v_start": self.v_start,
            "v_target": self.v_target, "index": self.index,
            "n_candidates": self.n_candidates,
            "cost": {"total": self.cost.total, "fuel": self.cost.fuel,
                     "speed": self.cost.speed, "fuel_l": self.cost.fuel_l,
                     "mean_v": self.cost.mean_v},
            "s": self.s.tolist(), "v": self.v.tolist(), "T": self.T.tolist(),
            "S": self.S.tolist(), "f": self.f.tolist(),
            "ranking_head": self.ranking[:10].tolist(), "info": dict(self.info),
        }
