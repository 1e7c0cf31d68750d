"""Fuel-saving optimizer: the cheapest candidate under C = w1 sum(f) + w2 |mean(v) - v_t|.

With ``time_price`` > 0 the mean-speed term is replaced by a price of time:
C = w1 sum(f) + time_price x duration, the duration from the candidate's speeds over each
50 m segment (the start speed from the first point's acceleration). That is the oracle's
cost (fuel at a given trip time) on the look-ahead instead of the whole route. With an
``arrival`` (:class:`Arrival`: a time budget for the look-ahead and a price per second
over it) each second a candidate takes beyond the budget costs that much more: the
trip's schedule at the look-ahead's end, priced on every candidate's own time.

Candidates whose future or prediction holds a NaN/inf anywhere are excluded; if none
is left, ``PlanningError``. Ranking: cost ascending, ties broken by the smaller
``|mean(v) - v_target|``, then by the lower candidate index (deterministic).

Indifference band: cost differences smaller than ``indifference`` x the best cost are
below what the predictor resolves (on a flat road every candidate with the right mean
speed costs the same to within a fraction of a percent, and which one "wins" is model
noise). Among the candidates that close to the best, the one nearest the target speed
point by point (smallest mean ``|v_u - v_target|``) is chosen and ranked first: the
plan leaves the target only for a saving the model can tell apart. ``indifference = 0``
is the plain arg-min.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gateway.features import DS
from gateway.plan.types import Plan, PlanCost, PlanningError


@dataclass(frozen=True, slots=True)
class OptimizerConfig:
    w1: float = 1.0  # weight of fuel [1/L]
    w2: float = 0.1  # weight of the mean-speed deviation [1/(m/s)]
    # relative cost band within which the candidate nearest the target speed is preferred
    indifference: float = 0.02
    # price of time [L/s] instead of the mean-speed term (0 = the paper's cost)
    time_price: float = 0.0
    # fuel value of the kinetic energy a candidate leaves below the target at the end:
    # terminal_l_per_j x 1/2 m (v_t^2 - v_end^2)+, with m = terminal_mass_kg (0 = none;
    # the paper's candidates all end at the target, the physics seeds need not)
    terminal_mass_kg: float = 0.0
    terminal_l_per_j: float = 0.0
    ds: float = DS

    def __post_init__(self) -> None:
        if not (self.w1 >= 0 and self.w2 >= 0 and self.time_price >= 0
                and self.terminal_mass_kg >= 0 and self.terminal_l_per_j >= 0):
            raise ValueError(f"optimizer weights must be >= 0, got w1 {self.w1}, w2 "
                             f"{self.w2}, time_price {self.time_price}, terminal_mass_kg "
                             f"{self.terminal_mass_kg}, terminal_l_per_j "
                             f"{self.terminal_l_per_j}")
        if not 0.0 <= self.indifference < 1.0:
            raise ValueError(f"optimizer indifference must be in [0, 1), got "
                             f"{self.indifference}")


@dataclass(frozen=True, slots=True)
class Arrival:
    """A time budget for the look-ahead: ``price`` [L/s] on every second a candidate
    takes beyond ``budget_s`` (on top of the price of time)."""

    budget_s: float
    price: float

    def cost(self, duration_s: np.ndarray) -> np.ndarray:
        return self.price * np.maximum(np.asarray(duration_s) - self.budget_s, 0.0)


def durations(futures: np.ndarray, ds: float = DS) -> np.ndarray:
    """(n,) time [s] each candidate takes over its segments (mean of the end speeds per
    segment; the start speed from the first point: a_0 = (v_0^2 - v_start^2) / (2 ds))."""
    v = futures[:, :, 0]
    v_start = np.sqrt(np.maximum(v[:, 0] ** 2 - 2.0 * ds * futures[:, 0, 1], 0.0))
    prev = np.concatenate([v_start[:, None], v[:, :-1]], axis=1)
    return (ds / np.maximum(0.5 * (prev + v), 0.1)).sum(axis=1)


class Optimizer:
    def __init__(self, config: OptimizerConfig | None = None) -> None:
        self.config = config or OptimizerConfig()

    def costs(self, futures: np.ndarray, predictions: np.ndarray, v_target: float,
              time_price: float | None = None, terminal_mass_kg: float | None = None,
              arrival: Arrival | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per candidate: total cost (NaN = excluded), fuel [L], mean v, |mean v - v_t|.
        ``time_price`` and ``terminal_mass_kg`` override the configured ones for this
        call (a planner that derives them per step); ``arrival`` adds its price on the
        seconds over its budget (with a price of time only)."""
        price = self.config.time_price if time_price is None else float(time_price)
        fut = np.asarray(futures, dtype=np.float64)
        pred = np.asarray(predictions, dtype=np.float64)
        if fut.ndim != 3 or pred.ndim != 3 or fut.shape[:2] != pred.shape[:2] \
                or pred.shape[2] < 3 or fut.shape[2] < 1:
            raise PlanningError(f"optimizer: futures {fut.shape} and predictions "
                                f"{pred.shape} do not match (n, l_f, 3)")
        ok = np.all(np.isfinite(fut), axis=(1, 2)) & np.all(np.isfinite(pred), axis=(1, 2))
        with np.errstate(invalid="ignore", over="ignore"):
            fuel = pred[:, :, 2].sum(axis=1)
            mean_v = fut[:, :, 0].mean(axis=1)
            dev = np.abs(mean_v - v_target)
            if price > 0.0:
                dur = durations(fut, self.config.ds)
                total = self.config.w1 * fuel + price * dur
                if arrival is not None:
                    total = total + arrival.cost(dur)
            else:
                total = self.config.w1 * fuel + self.config.w2 * dev
            total = total + self.terminal(fut[:, -1, 0], v_target, terminal_mass_kg)
        ok &= np.isfinite(total)
        total = np.where(ok, total, np.nan)
        return total, fuel, mean_v, dev

    def terminal(self, v_end: np.ndarray, v_target: float, mass_kg: float | None = None
                 ) -> np.ndarray:
        """(n,) fuel value [L] of the kinetic energy missing below the target at the end
        (x w1; zero when no terminal mass is configured; ``mass_kg`` overrides it)."""
        c = self.config
        m = c.terminal_mass_kg if mass_kg is None or c.terminal_mass_kg <= 0.0 \
            else float(mass_kg)
        if m <= 0.0 or c.terminal_l_per_j <= 0.0:
            return np.zeros(v_end.shape[0])
        short = np.maximum(v_target * v_target - v_end * v_end, 0.0)
        return c.w1 * c.terminal_l_per_j * 0.5 * m * short

    def optimize(self, t: float, futures: np.ndarray, predictions: np.ndarray,
                 v_target: float, s_start: float, v_start: float | None = None,
                 time_price: float | None = None, terminal_mass_kg: float | None = None,
                 tiebreak: np.ndarray | Callable[[np.ndarray], np.ndarray] | None = None,
                 arrival: Arrival | None = None) -> Plan:
        """The plan of the cheapest candidate; within the indifference band the one nearest
        the target speed, or, given ``tiebreak``, the one cheapest by it (a second
        opinion on costs the model cannot tell apart; NaN never wins). ``tiebreak`` is
        (n,) values, or a function of the band's candidate indices giving theirs (so that
        a costly second opinion is computed for the few candidates in the band only)."""
        if not np.isfinite(v_target):
            raise PlanningError(f"target speed is not finite: {v_target}")
        total, fuel, mean_v, dev = self.costs(futures, predictions, v_target, time_price,
                                              terminal_mass_kg, arrival)
        ok = np.flatnonzero(np.isfinite(total))
        if ok.size == 0:
            raise PlanningError(f"all {total.shape[0]} candidates are NaN/inf or none given")
        order = np.lexsort((ok, dev[ok], total[ok]))
        ranking = ok[order]
        fut_all = np.asarray(futures, dtype=np.float64)
        band = self.config.indifference * abs(float(total[ranking[0]]))
        if band > 0.0:
            near = ranking[total[ranking] <= total[ranking[0]] + band]
            if near.size > 1:
                if tiebreak is not None:
                    second = (np.asarray(tiebreak(near), dtype=np.float64) if callable(tiebreak)
                              else np.asarray(tiebreak, dtype=np.float64)[near])
                    track = np.where(np.isfinite(second), second, np.inf)
                else:
                    track = np.abs(fut_all[near, :, 0] - v_target).mean(axis=1)
                pick = int(near[int(np.argmin(track))])
                ranking = np.concatenate(([pick], ranking[ranking != pick]))
        best = int(ranking[0])
        fut = fut_all[best]
        pred = np.asarray(predictions, dtype=np.float64)[best]
        l_f = fut.shape[0]
        ds = self.config.ds
        fuel_part = float(self.config.w1 * fuel[best])
        price = self.config.time_price if time_price is None else float(time_price)
        # the rest of the cost: the mean-speed term, or the price of time (and of the
        # seconds over the arrival's budget) when one is set
        rest = float(total[best]) - fuel_part if price > 0.0 else float(
            self.config.w2 * dev[best])
        cost = PlanCost(float(total[best]), fuel_part, rest, float(fuel[best]),
                        float(mean_v[best]))
        v0 = float(fut[0, 0]) if v_start is None else float(v_start)
        return Plan(
            t=float(t), s_start=float(s_start), v_start=v0,
            s=float(s_start) + ds * np.arange(1, l_f + 1, dtype=np.float64),
            v=fut[:, 0].copy(), T=pred[:, 0].copy(), S=pred[:, 1].copy(),
            f=pred[:, 2].copy(), v_target=float(v_target), index=best, cost=cost,
            ranking=ranking, costs=total, n_candidates=int(total.shape[0]),
            info={"n_valid": int(ok.size)},
        )
