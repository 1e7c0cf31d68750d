"""Physics-seeded candidates: speed profiles a spec-sheet DP draws, for the model to rank.

The paper's future sampler draws straight lines between two anchor speeds. On a 3 km
look-ahead that cannot draw what a truck should do before a crest (hold, then let the
speed fall over the top), into a descent (coast early, ride the grade) or after a sag;
``npc diagnose planner`` put that family gap at 4 % of the best candidate's 3 km cost.
Here the physics planner's DP (``gateway.plan.pcc``: spec-sheet gearbox and axle, a
generic engine, the ECU's mass estimate) solves the look-ahead once for all its cost
members -- the Lagrange multipliers of the mean-speed term, the quadratic tracking
weights and a few prices of time, one vectorised backward pass -- and each member's
rollout becomes a candidate:
a profile that follows the road's physics for one trade of fuel against speed.

Which of them the truck should drive is still the learned model's call: it predicts
torque, engine speed and fuel for every candidate, seeds and sampled lines alike, with
this trip's own context, and the optimizer ranks them all on the same cost. The DP's
model only proposes shapes; where the spec sheet is wrong about the truck (mass, drag,
engine map, wind), the model's ranking decides. Without a seed model the planner is the
paper's (``PlanStepConfig.physics_seeds = False``).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gateway.plan.dp import (
    DpSolution,
    DrivelineModel,
    ShiftRule,
    StageCache,
    model_key,
    rollout_path,
    solve_dp,
)
from gateway.plan.pcc import MassModels, PccConfig, TimePrices, member_problem
from gateway.plan.roadload import RoadLoad


@dataclass(frozen=True, slots=True)
class SeedConfig:
    # the DP that draws the seeds (its window, grid, members and terminal value)
    dp: PccConfig = field(default_factory=PccConfig)
    # seeds whose speeds differ from an earlier seed's by less than this everywhere are
    # one candidate [m/s]
    dedupe_mps: float = 0.02
    # members that price time instead, at these multiples of the model's flat-road price
    # at the target (gateway.plan.pcc.flat_time_price): the oracle's kind of profile
    time_price_factors: tuple[float, ...] = (0.7, 1.0, 1.4)
    # solve on one grid through the target, step after step, and keep the stage
    # transitions (dp.StageCache): a 50 m step then computes one new stage, not 60
    cache_stages: bool = True
    # Lagrange multipliers of the seed DP (None: the DP configuration's own): 12 draw
    # nearly every distinct profile 24 do (18 against 22 after removing near
    # duplicates) in half the backward pass
    n_multipliers: int | None = 12
    # solved look-aheads kept for reuse (:meth:`PhysicsSeeds.prepare` solves the next
    # step's DP after a plan is out, so the step itself only rolls it out): the backward
    # pass is 85-90 % of the seeds' time, and a solution is independent of the present
    # speed on the anchored grid
    solved_slots: int = 2
    # also draw the seeds at these multiples of the mass the truck reports (the ECU's
    # estimate is off by 8.5 % on average): the profiles a heavier or lighter truck
    # should drive, for the model to rank; () = the reported mass only
    mass_factors: tuple[float, ...] = ()


def futures_from_speeds(v: np.ndarray, v0: float, theta: np.ndarray, ds: float
                        ) -> np.ndarray:
    """(n, l_f, 3) float32 candidates (v, a, theta) from speed profiles (n, l_f) that start
    at ``v0``: ``a_u = (v_u^2 - v_{u-1}^2) / (2 ds)``, the future sampler's rule."""
    n, l_f = v.shape
    sq = np.empty((n, l_f + 1))
    sq[:, 0] = v0 * v0
    sq[:, 1:] = v * v
    out = np.empty((n, l_f, 3), dtype=np.float32)
    out[..., 0] = v
    out[..., 1] = np.diff(sq, axis=1) / (2.0 * ds)
    out[..., 2] = np.asarray(theta, dtype=np.float64)[None, :]
    return out


def dedupe(v: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the rows of ``v`` (n, l_f) kept: each differs from every earlier kept
    row by more than ``tol`` somewhere (first occurrence kept, order preserved).

    Exact repeats go first (one dictionary pass): a row equal to an earlier one is
    within ``tol`` of whatever that one was kept or dropped for, so it is never kept.
    The seeds are grid paths and most repeats are exact (the three masses' DPs share
    their grid), so the pairwise comparison runs on the distinct rows only."""
    n = v.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    first: dict[bytes, int] = {}
    for i, row in enumerate(np.ascontiguousarray(v, dtype=np.float64)):
        first.setdefault(row.tobytes(), i)
    idx = np.fromiter(first.values(), dtype=np.int64, count=len(first))
    u = v[idx]
    far = np.any(np.abs(u[:, None, :] - u[None, :, :]) > tol, axis=-1).tolist()  # (k, k)
    kept: list[int] = []
    for i, row in enumerate(far):
        if all(row[j] for j in kept):
            kept.append(i)
    return idx[kept]


class PhysicsSeeds:
    """The DP's member profiles on one look-ahead, as candidates."""

    def __init__(self, model: DrivelineModel, config: SeedConfig | None = None) -> None:
        self.model = model
        self.config = config or SeedConfig()
        c = self.config
        self.models = self._mass_models(model)
        self.dp = c.dp if c.n_multipliers is None else replace(c.dp,
                                                               n_multipliers=c.n_multipliers)
        self.prices = TimePrices(self.dp.ds)
        self.cache = StageCache() if self.config.cache_stages else None
        self._solved: OrderedDict[tuple[Any, ...], DpSolution] = OrderedDict()
        # the trip's fitted road load (gateway.plan.roadload, set by the planner each
        # step); None: the spec sheet at the reported mass
        self.road_load: RoadLoad | None = None
        self._fitted: tuple[RoadLoad, DrivelineModel] | None = None  # its model, kept
        self.solved = 0  # backward passes run
        self.reused = 0  # look-aheads whose solution was already there (prepared)

    def _mass_models(self, model: DrivelineModel) -> MassModels:
        """``model`` at the reported mass and at each spread mass, one slot each."""
        return MassModels(model, slots=1 + len(self.config.mass_factors))

    def set_shift(self, rule: ShiftRule) -> bool:
        """Draw the seeds with ``rule`` as the model's shift rule from now on (one fitted
        to the truck's gear choice: gateway.plan.shiftfit); True when that changed the
        model."""
        if rule == getattr(self.model, "shift", rule):
            return False
        self.model = self.model.with_shift(rule)  # type: ignore[attr-defined]
        self.models = self._mass_models(self.model)
        self._fitted = None
        return True

    def model_at(self, mass_kg: float | None = None) -> DrivelineModel:
        """The seed model with the truck's reported mass (the configured one if None), or
        with the road load fitted from the trip (:attr:`road_load`, when set: its mass,
        rolling resistance and pulling loss instead)."""
        rl = self.road_load
        if rl is None:
            return self.models.get(mass_kg)  # type: ignore[no-any-return]
        if self._fitted is None or self._fitted[0] != rl:
            self._fitted = (rl, self.model.with_road_load(  # type: ignore[attr-defined]
                rl.mass_kg, rl.c_rr, rl.fired_loss_n))
        return self._fitted[1]

    def price(self, v_target: float, mass_kg: float | None = None) -> float:
        """The flat-road price of time [L/s] at ``v_target`` in the seed model."""
        return self.prices.get(self.model_at(mass_kg), v_target)

    def spread_models(self, mass_kg: float | None = None) -> list[DrivelineModel]:
        """The models the seeds are drawn with: the one at ``mass_kg``
        (:meth:`model_at`), then one per :attr:`SeedConfig.mass_factors` at that multiple
        of its mass (none with a fitted road load: its mass is the trip's own)."""
        base = self.model_at(mass_kg)
        out = [base]
        if self.road_load is None:
            out += [self.models.get(f * float(base.mass_kg)) for f in self.config.mass_factors]
        return out

    def _solution(self, v0: float, v_target: float, theta: np.ndarray,
                  mass_kg: float | None, model: DrivelineModel | None = None
                  ) -> tuple[DrivelineModel, DpSolution]:
        """(the model at ``mass_kg`` or ``model``, the members' DP on this look-ahead):
        reused when already solved (the problem depends on the present speed only through
        its grid, which is in the key). The prices of time are the reported mass's."""
        c = self.config
        if model is None:
            model = self.model_at(mass_kg)
        prices: tuple[float, ...] = ()
        if c.time_price_factors:
            lam = self.price(float(v_target), mass_kg)
            prices = tuple(f * lam for f in c.time_price_factors)
        _, _, pb = member_problem(model, self.dp, theta, float(v0), float(v_target), prices,
                                  anchored=self.cache is not None)
        key: tuple[Any, ...] = (id(model), *model_key(model), float(v_target),
                                pb.v_grid.tobytes(), pb.theta.tobytes(), pb.lam.tobytes())
        sol = self._solved.get(key)
        if sol is not None:
            self.reused += 1
            self._solved.move_to_end(key)
            return model, sol
        sol = solve_dp(model, pb, cache=self.cache)
        self.solved += 1
        if c.solved_slots > 0:
            self._solved[key] = sol
            while len(self._solved) > c.solved_slots * (1 + len(c.mass_factors)):
                self._solved.popitem(last=False)
        return model, sol

    def prepare(self, v0: float, v_target: float, theta: np.ndarray,
                mass_kg: float | None = None) -> None:
        """Solve the DP of a coming look-ahead now (``v0``: the speed expected there),
        so that :meth:`futures` on it only rolls the solution out."""
        th = np.asarray(theta, dtype=np.float64).reshape(-1)
        for model in self.spread_models(mass_kg):
            self._solution(v0, v_target, th, mass_kg, model)

    def _speeds(self, model: DrivelineModel, v0: float, v_target: float, theta: np.ndarray,
                mass_kg: float | None) -> np.ndarray:
        """(members, l_f) the speeds of ``model``'s DP members from ``v0``."""
        model, sol = self._solution(v0, v_target, theta, mass_kg, model)
        return np.asarray(sol.problem.v_grid[rollout_path(model, sol, float(v0))],
                          dtype=np.float64)

    def futures(self, v0: float, v_target: float, theta: np.ndarray,
                v_limit: np.ndarray | None = None, mass_kg: float | None = None
                ) -> np.ndarray:
        """(n_seeds, l_f, 3) float32: one candidate per distinct DP member, capped at the
        road's speed limit (``v_limit`` (l_f,), as the sampled candidates are); the DP
        at ``mass_kg`` (the ECU's estimate) when given."""
        c = self.config
        theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        v = np.concatenate([self._speeds(m, v0, v_target, theta, mass_kg)
                            for m in self.spread_models(mass_kg)])
        if v_limit is not None:
            v = np.minimum(v, np.asarray(v_limit, dtype=np.float64).reshape(1, -1))
        ok = np.all(np.isfinite(v), axis=1)
        v = v[ok][dedupe(v[ok], c.dedupe_mps)]
        return futures_from_speeds(v, float(v0), theta, self.dp.ds)
