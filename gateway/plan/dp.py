"""The dynamic-programming engine shared by the PCC planner and the oracle.

Dynamic programming over distance: stages of ``ds`` metres, the state is the speed at a
stage's end on a grid, the control is the traction force of a stage parametrised by the
grid speed it reaches (grid to grid: exact, no interpolation of the cost-to-go), the
gear of every move from an economy shift rule. A truck is a :class:`DrivelineModel`
(``transitions(v0, v1, theta, ds)``, vectorised): ``gateway.plan.pcc.PccVehicleModel`` (what a
real PCC knows) or ``replay.eval.oracle.TrueDriveline`` (the plant's truth).
:func:`solve_dp` runs one vectorised backward pass for a batch of cost weightings
(``DpProblem``); :func:`rollout` follows each member's policy from the exact present speed.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from gateway.features import DS
from gateway.plan.types import PlanningError

ArrayFn = Callable[[np.ndarray], np.ndarray]
ArrayFn2 = Callable[[np.ndarray, np.ndarray], np.ndarray]

G = 9.81
RPM_PER_RAD_S = 30.0 / math.pi
# the smallest fired torque a plan asks for (share of reference torque): well above the
# controller's coasting threshold, so that "fire a little" and "coast" are never confused
FIRED_MIN_SHARE = 0.02


# --- what a DP needs from a truck model ------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Transitions:
    """Stage transitions (broadcast shape of the inputs)."""

    fuel_l: np.ndarray
    dt_s: np.ndarray
    torque_nm: np.ndarray  # actual engine torque (drag when coasting)
    rpm: np.ndarray
    gear: np.ndarray  # gear column + 1 (of the gears the model considers)
    feasible: np.ndarray  # bool


class DrivelineModel(Protocol):
    """A truck as the DP sees it (``PccVehicleModel`` here, the true plant in replay)."""

    @property
    def reference_torque_nm(self) -> float: ...

    @property
    def mass_kg(self) -> float: ...

    def transitions(self, v0: np.ndarray, v1: np.ndarray, theta: np.ndarray, ds: float
                    ) -> Transitions: ...

    def fuel_per_joule_l(self, g_per_kwh: float) -> float: ...


def model_key(model: DrivelineModel) -> tuple[float, ...]:
    """What a cache of a model's results keys on besides its identity: its ``cache_key``
    where it has one (a fitted road load changes more than the mass), else its mass."""
    key = getattr(model, "cache_key", None)
    return tuple(key) if key is not None else (float(model.mass_kg),)


@dataclass(frozen=True, slots=True)
class ShiftRule:
    """Economy shift rule: the highest gear with ``n >= n_low(load)`` that delivers the
    torque; ``n_low`` rises linearly from ``n_low_base_rpm`` at zero load to
    ``n_low_full_rpm`` at full load. Gears outside ``[n_min_rpm, n_max_rpm]`` are never
    used; an economic gear also keeps ``econ_reserve`` of its full load in reserve. When
    no gear is economic, the lowest gear that delivers the torque."""

    n_low_base_rpm: float = 900.0
    n_low_full_rpm: float = 1250.0
    n_min_rpm: float = 700.0
    n_max_rpm: float = 1800.0
    econ_reserve: float = 0.1  # an economic gear keeps this share of full load in reserve


def pick_gears(rpm: np.ndarray, t_e: np.ndarray, full: np.ndarray, n_low_base: Any,
               n_low_full: Any, reserve: float, n_min: float, n_max: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """The economy rule's gear column and whether any gear delivers: ``rpm``, ``t_e``
    (engine torque) and ``full`` (full load) have the gears on the last axis; the rule is
    the highest gear in ``[n_min, n_max]`` with ``rpm >= n_low(load)`` that keeps
    ``reserve`` of full load, else the lowest that delivers, else (infeasible) the
    in-range gear with the least torque deficit. ``n_low_base`` / ``n_low_full`` may be
    arrays that broadcast against ``rpm`` (a grid of rules: gateway.plan.shiftfit)."""
    in_range = (rpm >= n_min) & (rpm <= n_max)
    can = in_range & (t_e <= full)
    load = np.clip(t_e / np.maximum(full, 1.0), 0.0, 1.0)
    n_low = (n_low_full - n_low_base) * load
    n_low += n_low_base  # in place: a grid of rules makes this the largest array
    econ = (rpm >= n_low) & (can & (t_e <= full * (1.0 - reserve)))
    n_g = rpm.shape[-1]
    hi = n_g - 1 - np.argmax(econ[..., ::-1], axis=-1)  # highest economic gear column
    lo = np.argmax(can, axis=-1)  # lowest gear column that delivers
    feasible = can.any(axis=-1)
    least = np.argmax(np.where(in_range, full - t_e, -np.inf), axis=-1)
    return np.where(feasible, np.where(econ.any(axis=-1), hi, lo), least), feasible


def geared_transitions(
    v0: np.ndarray, v1: np.ndarray, theta: np.ndarray, ds: float, *,
    ratios: np.ndarray, wheel_radius_m: float, mass_eq_kg: np.ndarray, mass_kg: float,
    c_rr: float, k_air: float, rule: ShiftRule, engine_torque: ArrayFn2, full_load: ArrayFn,
    drag: ArrayFn, fuel_gph: ArrayFn2, fuel_density_g_per_l: float,
    fired_min_nm: float = 0.0,
) -> Transitions:
    """Vectorised transitions of a truck with a stepped gearbox.

    ``ratios`` (G,) overall ratios (gear x axle) of the gears considered, ``mass_eq_kg``
    (G,) mass plus rotating inertias in each; ``engine_torque(wheel_torque, rpm, k)``
    -> engine torque incl. driveline losses and auxiliaries for gear column ``k``
    (vectorised over a trailing gear axis).
    ``fired_min_nm``: the smallest torque a fired engine is asked for; a move needing a
    torque between the drag curve and this is infeasible (a TSC1 request of 0 % cuts
    the fuel and the engine motors on its drag curve: nothing in between exists).
    """
    v0 = np.asarray(v0, dtype=np.float64)[..., None]
    v1 = np.asarray(v1, dtype=np.float64)[..., None]
    th = np.asarray(theta, dtype=np.float64)[..., None]
    vbar = np.maximum(0.5 * (v0 + v1), 0.1)
    dt = ds / vbar
    rpm = vbar / wheel_radius_m * ratios * RPM_PER_RAD_S
    v2 = (v0 * v0 + v0 * v1 + v1 * v1) / 3.0
    f_res = mass_kg * G * (c_rr * np.cos(th) + np.sin(th)) + k_air * v2
    f_w = mass_eq_kg * (v1 * v1 - v0 * v0) / (2.0 * ds) + f_res
    t_e = engine_torque(f_w * wheel_radius_m, rpm)
    full = full_load(rpm)
    dr = drag(rpm)
    k, feasible = pick_gears(rpm, t_e, full, rule.n_low_base_rpm, rule.n_low_full_rpm,
                             rule.econ_reserve, rule.n_min_rpm, rule.n_max_rpm)
    k = k[..., None]
    n_k = np.take_along_axis(rpm, k, -1)[..., 0]
    d_k = np.take_along_axis(dr, k, -1)[..., 0]
    t_k = np.take_along_axis(t_e, k, -1)[..., 0]
    t_k = np.where(feasible, t_k, np.minimum(t_k, np.take_along_axis(full, k, -1)[..., 0]))
    coast = t_k <= d_k
    if fired_min_nm > 0.0:
        feasible = feasible & (coast | (t_k >= fired_min_nm))
    gph = np.where(coast, 0.0, fuel_gph(n_k, t_k))
    dt0 = np.broadcast_to(dt[..., 0], t_k.shape)
    return Transitions(
        fuel_l=gph * dt0 / 3600.0 / fuel_density_g_per_l,
        dt_s=dt0,
        torque_nm=np.maximum(t_k, d_k),
        rpm=n_k,
        gear=k[..., 0] + 1,
        feasible=feasible,
    )


def relevant_gears(overall: np.ndarray, v0: np.ndarray, v1: np.ndarray,
                   wheel_radius_m: float, rule: ShiftRule) -> np.ndarray:
    """Indices of the overall ratios whose engine speed can lie in the rule's range
    somewhere between the lowest and the highest speed asked about (a faster DP)."""
    lo = 0.5 * (float(np.min(v0)) + float(np.min(v1)))
    hi = 0.5 * (float(np.max(v0)) + float(np.max(v1)))
    k = RPM_PER_RAD_S / wheel_radius_m
    keep = np.flatnonzero((hi * overall * k >= rule.n_min_rpm)
                          & (lo * overall * k <= rule.n_max_rpm))
    return keep if keep.size else np.array([overall.shape[0] - 1])


# --- the DP ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DpProblem:
    """One DP: ``theta`` (N,) slope per stage; state grid; batch of cost weights.

    Stage cost of batch member b: ``w_fuel * fuel + a[b] * v_end + q[b] * (v_end -
    v_ref)^2 + lam[b] * dt + penalty(v_end) + accel_penalty * (v_end - v_start)^2``;
    terminal cost ``terminal[b, j]`` at the last point.
    """

    theta: np.ndarray  # (N,)
    v_grid: np.ndarray  # (nV,)
    a: np.ndarray  # (B,) weight of the end speed per stage (linear)
    lam: np.ndarray  # (B,) weight of time [per s]
    terminal: np.ndarray  # (B, nV)
    penalty: np.ndarray  # (nV,) per stage, for grid speeds outside the window
    w_fuel: float = 1.0
    ds: float = DS
    max_dv: float = 1.0  # largest speed change per stage the grid moves consider [m/s]
    accel_penalty: float = 0.0  # cost per (m/s)^2 of speed change per stage (smoothness)
    q: np.ndarray | None = None  # (B,) weight of (v_end - v_ref)^2 per stage (quadratic)
    v_ref: float = 0.0

    def node_cost(self) -> np.ndarray:
        """(B, nV) per-stage cost of ending a stage at each grid speed."""
        c = self.a[:, None] * self.v_grid[None, :]
        if self.q is not None:
            c = c + self.q[:, None] * (self.v_grid[None, :] - self.v_ref) ** 2
        return c


@dataclass(frozen=True, slots=True)
class DpSolution:
    policy: np.ndarray  # (N - 1, B, nV): stage k (point k -> k+1) at policy[k - 1]
    cost_to_go: np.ndarray  # (N, B, nV): cost_to_go[k - 1] = cost-to-go at point k
    problem: DpProblem


def _row_cost(model: DrivelineModel, v_from: float, vg: np.ndarray, theta: float,
              pb: DpProblem) -> tuple[np.ndarray, np.ndarray]:
    """Cost and duration (nV,) of the moves from the exact speed ``v_from`` to the grid."""
    tr = model.transitions(np.array([v_from]), vg, np.array([theta]), pb.ds)
    c = pb.w_fuel * tr.fuel_l + pb.penalty + pb.accel_penalty * (vg - v_from) ** 2
    c = np.where(tr.feasible, c, np.inf)
    if not np.isfinite(c).any():  # cannot reach the grid: the lowest speed, penalised
        c[0] = pb.w_fuel * (tr.fuel_l[0] + 10.0)
    return c, tr.dt_s


class StageCache:
    """Grid-to-grid stage transitions kept per slope, for DPs that solve overlapping
    look-aheads on one fixed grid (the physics seeds: each 50 m step shares 59 of its 60
    stages with the previous one). Keyed by the model (identity and :func:`model_key`),
    the grid, the moves and the slope's exact value; the oldest entries go first past
    ``max_entries``. ``hits`` / ``misses`` count stages."""

    def __init__(self, max_entries: int = 4096) -> None:
        self.max_entries = int(max_entries)
        self._d: OrderedDict[tuple[Any, ...], tuple[np.ndarray, np.ndarray, np.ndarray]] = \
            OrderedDict()
        self.hits = 0
        self.misses = 0

    def transitions(self, model: DrivelineModel, vg: np.ndarray, nxt: np.ndarray,
                    theta: np.ndarray, ds: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """fuel, duration, feasible (K, nV, nD) of the moves ``i -> nxt[i, d]``."""
        base = (id(model), *model_key(model), float(ds), vg.tobytes(), nxt.shape[1])
        keys = [(*base, float(t)) for t in theta]
        missing = sorted({i for i, k in enumerate(keys) if k not in self._d},
                         key=lambda i: i)
        if missing:
            th = np.asarray([theta[i] for i in missing], dtype=np.float64)
            tr = model.transitions(vg[None, :, None], vg[nxt][None], th[:, None, None], ds)
            for j, i in enumerate(missing):
                self._d[keys[i]] = (tr.fuel_l[j], np.broadcast_to(tr.dt_s, tr.fuel_l.shape)[j],
                                    tr.feasible[j])
        self.misses += len(missing)
        self.hits += len(keys) - len(missing)
        out = [self._d[k] for k in keys]
        for k in keys:
            self._d.move_to_end(k)
        while len(self._d) > self.max_entries:
            self._d.popitem(last=False)
        return (np.stack([o[0] for o in out]), np.stack([o[1] for o in out]),
                np.stack([o[2] for o in out]))


def _band_cost(model: DrivelineModel, vg: np.ndarray, offsets: np.ndarray,
               theta: np.ndarray, pb: DpProblem, cache: StageCache | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid moves ``i -> i + d`` for ``d`` in ``offsets``: cost (K, nV, nD) (inf where
    infeasible or off the grid), duration (K, nV, nD), next index (nV, nD)."""
    nv = vg.shape[0]
    nxt = np.arange(nv)[:, None] + offsets[None, :]
    on = (nxt >= 0) & (nxt < nv)
    nxt = np.clip(nxt, 0, nv - 1)
    if cache is not None:
        fuel, dt_s, ok = cache.transitions(model, vg, nxt, theta, pb.ds)
        tr = Transitions(fuel, dt_s, fuel, fuel, fuel, ok)  # torque, rpm, gear unused here
    else:
        tr = model.transitions(vg[None, :, None], vg[nxt][None], theta[:, None, None], pb.ds)
    c = pb.w_fuel * tr.fuel_l + pb.penalty[nxt][None] \
        + (pb.accel_penalty * (vg[nxt] - vg[:, None]) ** 2)[None]
    c = np.where(tr.feasible & on[None], c, np.inf)
    # a state with no feasible move (cannot hold even the lowest speed at full power):
    # the lowest reachable grid speed at a large penalty, so the DP stays finite
    dead = ~np.isfinite(c).any(axis=-1)
    if dead.any():
        first = np.argmax(on, axis=-1)  # (nV,) the most negative offset on the grid
        kk, ii = np.nonzero(dead)
        c[kk, ii, first[ii]] = pb.w_fuel * (tr.fuel_l[kk, ii, first[ii]] + 10.0)
    return c, np.broadcast_to(tr.dt_s, c.shape), nxt


def solve_dp(model: DrivelineModel, pb: DpProblem, chunk: int = 64,
             cache: StageCache | None = None) -> DpSolution:
    """Backward pass over stages 1..N-1 on the grid (stage 0 starts from the exact
    present speed, see :func:`rollout`). Moves are limited to ``pb.max_dv`` per stage;
    ``cache`` keeps the stage transitions for the next look-ahead on the same grid."""
    n = pb.theta.shape[0]
    vg = pb.v_grid
    b = pb.a.shape[0]
    nv = vg.shape[0]
    reach = max(1, math.ceil(pb.max_dv / grid_step(vg)))
    offsets = np.arange(-reach, reach + 1)
    j = pb.terminal.astype(np.float64).copy()  # (B, nV) at point N
    policy = np.zeros((max(n - 1, 0), b, nv), dtype=np.int32)
    ctg = np.zeros((n, b, nv))
    ctg[n - 1] = j
    lam = pb.lam[:, None, None]
    has_lam = bool(np.any(pb.lam != 0.0))
    lin_grid = pb.node_cost()  # (B, nV)
    rb = np.arange(b)[:, None]
    ri = np.arange(nv)[None, :]
    for block_end in range(n, 1, -chunk):
        block_start = max(1, block_end - chunk)
        cost, dt, nxt = _band_cost(model, vg, offsets, pb.theta[block_start:block_end], pb,
                                   cache)
        lin = lin_grid[:, nxt]  # (B, nV, nD)
        for k in range(block_end - 1, block_start - 1, -1):
            kk = k - block_start
            q = j[:, nxt]  # cost-to-go of every move's end, (B, nV, nD)
            q += lin
            q += cost[kk]
            if has_lam:
                q += lam * dt[kk]
            d = q.argmin(axis=-1)  # (B, nV)
            policy[k - 1] = nxt[ri, d]
            j = q[rb, ri, d]
            ctg[k - 1] = j
    return DpSolution(policy, ctg, pb)


@dataclass(frozen=True, slots=True)
class Rollout:
    """Trajectories of every batch member from the present speed."""

    v: np.ndarray  # (B, n) speed at the end points
    fuel_l: np.ndarray  # (B, n)
    dt_s: np.ndarray  # (B, n)
    torque_nm: np.ndarray  # (B, n)
    rpm: np.ndarray  # (B, n)
    gear: np.ndarray  # (B, n)
    feasible: np.ndarray  # (B, n)
    penalty: np.ndarray  # (B,) summed window and smoothness penalties
    terminal: np.ndarray  # (B,) terminal cost (0 unless the rollout reaches point N)


def rollout_path(model: DrivelineModel, sol: DpSolution, v0: float, k0: int = 0,
                 n_steps: int | None = None) -> np.ndarray:
    """(B, steps) the grid index each batch member's policy reaches at every point from
    speed ``v0`` at point ``k0`` (the first stage from the exact speed, then grid to grid):
    :func:`rollout` without the transitions along the path (what speeds alone need)."""
    pb = sol.problem
    n = pb.theta.shape[0]
    vg = pb.v_grid
    b = pb.a.shape[0]
    steps = n - k0 if n_steps is None else min(n_steps, n - k0)
    if steps <= 0 or k0 < 0:
        raise PlanningError("rollout outside the DP horizon")
    c0, t0 = _row_cost(model, float(v0), vg, float(pb.theta[k0]), pb)
    q0 = c0[None, :] + pb.node_cost() + pb.lam[:, None] * t0[None, :] \
        + sol.cost_to_go[k0]
    idx = np.argmin(q0, axis=-1)  # (B,)
    path = np.zeros((b, steps), dtype=np.int64)
    path[:, 0] = idx
    rows = np.arange(b)
    for s in range(1, steps):
        idx = sol.policy[k0 + s - 1][rows, idx]
        path[:, s] = idx
    return path


def rollout(model: DrivelineModel, sol: DpSolution, v0: float, k0: int = 0,
            n_steps: int | None = None) -> Rollout:
    """Follow each batch member's policy from speed ``v0`` at point ``k0`` (the first
    stage from the exact speed, then grid to grid) for ``n_steps`` stages."""
    pb = sol.problem
    path = rollout_path(model, sol, v0, k0, n_steps)
    b, steps = path.shape
    rows = np.arange(b)
    v_end = pb.v_grid[path]
    v_start = np.concatenate([np.full((b, 1), float(v0)), v_end[:, :-1]], axis=1)
    th = np.broadcast_to(pb.theta[k0:k0 + steps][None, :], (b, steps))
    tr = model.transitions(v_start, v_end, th, pb.ds)
    pen = pb.penalty[path].sum(axis=1) + pb.accel_penalty * ((v_end - v_start) ** 2).sum(axis=1)
    term = pb.terminal[rows, path[:, -1]] if k0 + steps == pb.theta.shape[0] else np.zeros(b)
    return Rollout(v_end, tr.fuel_l, tr.dt_s, tr.torque_nm, tr.rpm, tr.gear, tr.feasible,
                   pen, term)


def speed_grid(lo: float, hi: float, v0: float, n: int, floor: float = 5.0,
               anchor: float | None = None, edges: bool = False) -> np.ndarray:
    """About ``n`` speeds at the window's spacing, aligned so that ``v0`` is a grid point
    (holding the present speed is a move like any other: no drift from rounding the
    start onto the grid), covering the window and, if outside it, ``v0``. With
    ``anchor`` the grid goes through ``anchor`` instead (the same grid step after step,
    whatever the present speed: what a :class:`StageCache` needs). ``edges``: ``lo`` and
    ``hi`` are grid speeds too (inserted where the spacing misses them), so that a plan
    can ride the window's edge itself (a descent at the top of the window, a crest at
    its floor) instead of the grid speed inside it, up to one spacing short."""
    a = v0 if anchor is None else float(anchor)
    step = (hi - lo) / max(n - 1, 1)
    lo2 = max(floor, min(lo, v0))
    hi2 = max(hi, v0)
    k_lo = math.floor((lo2 - a) / step + 1e-9)
    k_hi = math.ceil((hi2 - a) / step - 1e-9)
    if k_hi - k_lo + 1 > 2 * n:  # far outside the window: coarser, still through a
        step = (hi2 - lo2) / (2 * n - 1)
        k_lo = math.floor((lo2 - a) / step + 1e-9)
        k_hi = math.ceil((hi2 - a) / step - 1e-9)
    g = a + step * np.arange(k_lo, k_hi + 1, dtype=np.float64)
    g = g[g >= floor - 1e-9] if (g >= floor - 1e-9).sum() >= 2 else g
    if edges:
        add = [x for x in (float(lo), float(hi))
               if g[0] < x < g[-1] and float(np.min(np.abs(g - x))) > 1e-6]
        if add:
            g = np.sort(np.concatenate([g, add]))
    return g


def grid_step(vg: np.ndarray) -> float:
    """The regular spacing of a :func:`speed_grid` (the largest gap: inserted edges only
    split a gap in two), which sets how many grid moves a stage's ``max_dv`` spans."""
    if vg.shape[0] < 2:
        return 1.0
    d = np.diff(vg)
    widest = float(d.max())
    # a uniform grid keeps its first gap (bit for bit what it always used)
    return float(d[0]) if float(d.min()) > 0.75 * widest else widest
