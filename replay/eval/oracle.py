"""The oracle: PCC's dynamic programming with the plant's true physics and the whole route.

The same DP engine as :mod:`gateway.plan.pcc` (speed grid over distance, 50 m stages,
traction force as the grid move, gear from an economy shift rule), but with what no
real controller has: the virtual truck's true mass, drag and rolling coefficients,
gear and axle losses, rotating inertias, auxiliaries and its fuel map
(:class:`TrueDriveline`), and the whole route from start to end instead of a 3 km
look-ahead. Instead of NPC's mean-speed term it prices time: stage cost ``fuel + lambda
* dt`` with ``lambda`` found by bisection (in batches, vectorised) so that the trip takes
``length / v_target`` -- the minimum fuel for the time it takes, a lower bound for any
method at that mean speed (within the grid's and the shift rule's approximation).

:class:`OraclePlanner` has the planning interface of ``gateway.plan.planner.Planner``: the
closed loop follows the oracle's policy through the same controller, supervisor and
TSC1 path as every other method (each 50 m step re-plans from the actual speed with
the stored policy, so disturbances are corrected without re-solving).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.features import DS, L_F
from gateway.plan.dp import (
    FIRED_MIN_SHARE,
    RPM_PER_RAD_S,
    DpProblem,
    DpSolution,
    Rollout,
    ShiftRule,
    Transitions,
    geared_transitions,
    relevant_gears,
    rollout,
    solve_dp,
    speed_grid,
)
from gateway.plan.road import RouteTracker
from gateway.plan.types import Plan, PlanCost, PlanningError
from replay.truck.params import FuelMap, G, TruckParams

RETARDER_MARGIN_MPS = 5.0 / 3.6  # the virtual truck's cruise brakes above set + 5 km/h


def _bilinear(fm: FuelMap) -> Any:
    xs = np.asarray(fm.speeds, dtype=np.float64)
    ys = np.asarray(fm.torques, dtype=np.float64)
    z = np.asarray(fm.gph, dtype=np.float64)

    def f(rpm: np.ndarray, torque: np.ndarray) -> np.ndarray:
        x = np.clip(rpm, xs[0], xs[-1])
        y = np.clip(torque, ys[0], ys[-1])
        i = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, xs.size - 2)
        j = np.clip(np.searchsorted(ys, y, side="right") - 1, 0, ys.size - 2)
        fx = (x - xs[i]) / (xs[i + 1] - xs[i])
        fy = (y - ys[j]) / (ys[j + 1] - ys[j])
        a = z[i, j] + (z[i, j + 1] - z[i, j]) * fy
        b = z[i + 1, j] + (z[i + 1, j + 1] - z[i + 1, j]) * fy
        return np.maximum(a + (b - a) * fx, 0.0)

    return f


def _through_loss(t_out: np.ndarray, n_in: np.ndarray, c0: np.ndarray, c1: np.ndarray,
                  k_pos: np.ndarray, k_neg: np.ndarray) -> np.ndarray:
    """Input torque of a stage whose output needs ``t_out`` (referred to its input):
    ``t_in - loss(n_in, t_in) = t_out`` with the plant's loss model."""
    num = t_out + c0 + c1 * n_in
    return np.where(num >= 0.0, num / (1.0 - k_pos), num / (1.0 + k_neg))


class TrueDriveline:
    """The virtual truck's physics as the DP needs it (a ``gateway.plan.pcc.DrivelineModel``)."""

    def __init__(self, params: TruckParams, fired_min_share: float = FIRED_MIN_SHARE) -> None:
        """``fired_min_share``: the smallest fired torque a move may ask for (share of the
        reference torque; the planners' rule, ``gateway.plan.dp.FIRED_MIN_SHARE``); 0 lets
        every torque between the drag curve and full load through (a bound, not a plan)."""
        self.params = p = params
        self.fired_min_share = float(fired_min_share)
        gb = p.gearbox
        self._overall = np.asarray(gb.ratios, dtype=np.float64) * gb.axle_ratio
        self._ig = np.asarray(gb.ratios, dtype=np.float64)
        self._loss = np.array([[g.c0_nm, g.c1_nm_per_rpm, g.k_pos, g.k_neg]
                               for g in gb.losses], dtype=np.float64)
        al = gb.axle_loss
        self._axle = (al.c0_nm, al.c1_nm_per_rpm, al.k_pos, al.k_neg)
        r2 = p.wheel_radius_m ** 2
        self._m_eq = (p.gross_mass_kg + p.wheel_inertia_kgm2 / r2
                      + p.engine.inertia_kgm2 * self._overall ** 2 / r2)
        fl, dr = p.engine.full_load, p.engine.drag
        self._full = (np.asarray(fl.x), np.asarray(fl.y))
        self._drag = (np.asarray(dr.x), np.asarray(dr.y))
        self._fuel = _bilinear(p.engine.fuel_map)
        self.rule = ShiftRule(
            n_low_base_rpm=gb.n_low_base_rpm, n_low_full_rpm=gb.n_low_full_rpm,
            n_min_rpm=p.engine.idle_rpm + 150.0, n_max_rpm=gb.n_up_max_rpm - 150.0,
            econ_reserve=0.0,
        )

    @property
    def reference_torque_nm(self) -> float:
        return self.params.engine.reference_torque_nm

    @property
    def mass_kg(self) -> float:
        return self.params.gross_mass_kg

    def fuel_per_joule_l(self, g_per_kwh: float = 190.0) -> float:
        """Fuel [L] per joule at the wheels when the engine makes it at ``g_per_kwh``."""
        return g_per_kwh / 3.6e6 / 0.93 / self.params.fuel_density_kg_m3

    def full_load(self, rpm: np.ndarray) -> np.ndarray:
        return np.interp(rpm, *self._full)

    def drag(self, rpm: np.ndarray) -> np.ndarray:
        return np.interp(rpm, *self._drag)

    def transitions(self, v0: np.ndarray, v1: np.ndarray, theta: np.ndarray, ds: float
                    ) -> Transitions:
        p = self.params
        sel = relevant_gears(self._overall, v0, v1, p.wheel_radius_m, self.rule)
        ratios = self._overall[sel]
        ig = self._ig[sel]
        lg = self._loss[sel]
        ca0, ca1, cak, can = self._axle
        i_a = p.gearbox.axle_ratio
        p_aux = p.aux_power_kw * 1000.0

        def engine_torque(t_wheel: np.ndarray, rpm: np.ndarray) -> np.ndarray:
            n_ax = rpm / ig
            t_gb = _through_loss(t_wheel / i_a, n_ax, ca0, ca1, cak, can)
            t_in = _through_loss(t_gb / ig, rpm, lg[:, 0], lg[:, 1], lg[:, 2], lg[:, 3])
            return t_in + p_aux / (np.maximum(rpm, 1.0) / RPM_PER_RAD_S)

        return geared_transitions(
            v0, v1, theta, ds, ratios=ratios, wheel_radius_m=p.wheel_radius_m,
            mass_eq_kg=self._m_eq[sel], mass_kg=p.gross_mass_kg, c_rr=p.c_rr,
            k_air=0.5 * p.air_density * p.cda_m2, rule=self.rule, engine_torque=engine_torque,
            full_load=self.full_load, drag=self.drag, fuel_gph=self._fuel,
            fuel_density_g_per_l=p.fuel_density_kg_m3,
            fired_min_nm=self.fired_min_share * p.engine.reference_torque_nm,
        )


@dataclass(frozen=True, slots=True)
class OracleConfig:
    n_speeds: int = 61
    under_mps: float = 2.7  # inside the supervisor's 3 m/s window
    over_mps: float = RETARDER_MARGIN_MPS - 0.05
    v_min: float = 15.2
    v_max: float = 24.8
    max_dv: float = 1.0
    n_lambdas: int = 24
    rounds: int = 3
    ds: float = DS

    def window(self, v_target: float) -> tuple[float, float]:
        lo = max(self.v_min, v_target - self.under_mps)
        hi = min(self.v_max, v_target + self.over_mps)
        if hi <= lo:
            raise PlanningError(f"empty oracle speed window around {v_target:.2f} m/s")
        return lo, hi


@dataclass(frozen=True, slots=True)
class OracleSolution:
    """The whole-route optimum for one time budget."""

    solution: DpSolution  # the chosen lambda's DP (batch of one)
    lam: float  # price of time [L/s]
    v_target: float
    v0: float
    duration_s: float  # of the DP trajectory from v0
    fuel_l: float  # of the DP trajectory (the model's lower bound)
    distance_m: float
    trajectory: Rollout
    terminal_l: float = 0.0  # fuel value of the kinetic energy left below v0 at the end

    @property
    def fuel_l_per_100km(self) -> float:
        return self.fuel_l / self.distance_m * 1e5

    @property
    def mean_speed_mps(self) -> float:
        return self.distance_m / self.duration_s


def world_grade(world: Any, params: TruckParams, v_ref: float, s0: float, n: int,
                ds: float = DS) -> np.ndarray:
    """The trip's wind and wet road per stage as an equivalent grade [rad] (added to the
    slopes the DP sees): the extra rolling resistance exactly, the wind's extra drag at
    ``v_ref`` (air speed along the truck, yaw) -- the oracle's view of the trip's actual
    wind and road state (``replay.truck.world.TripWorld``)."""
    from replay.truck.dynamics import wind_drag

    mg = params.gross_mass_kg * G
    k0 = 0.5 * params.air_density * params.cda_m2
    out = np.zeros(n)
    for i in range(n):
        extra = []
        for s in np.arange(s0 + i * ds, s0 + (i + 1) * ds, 10.0):
            j = world.index(float(s))
            k_lin, f_w = wind_drag(k0 * world.k_air[j], v_ref, world.head[j], world.cross[j])
            f = mg * params.c_rr * (world.crr[j] - 1.0) + k_lin * v_ref * v_ref + f_w \
                - k0 * v_ref * v_ref
            extra.append(f)
        out[i] = float(np.mean(extra)) / mg
    return out


def route_slopes(altitude_at: Any, length_m: float, ds: float = DS) -> np.ndarray:
    """Segment slopes [rad] of the whole route at ``ds`` (last segment may be shorter:
    the route is extended flat to a whole number of stages)."""
    n = max(1, math.ceil(length_m / ds - 1e-9))
    s = np.arange(n + 1, dtype=np.float64) * ds
    z = np.asarray(altitude_at(np.minimum(s, length_m)), dtype=np.float64)
    return np.arctan(np.diff(z) / ds)


def _problem(model: TrueDriveline, theta: np.ndarray, vg: np.ndarray, lams: np.ndarray,
             v0: float, cfg: OracleConfig, lo: float, hi: float) -> DpProblem:
    c_ke = model.fuel_per_joule_l()
    # the kinetic energy missing below the start speed at the end, at a typical cost of
    # making it (no credit for ending faster: the fuel is what is measured)
    term = c_ke * 0.5 * model.mass_kg * np.maximum(v0 ** 2 - vg ** 2, 0.0)
    pen = 0.5 * (np.maximum(lo - vg, 0.0) + np.maximum(vg - hi, 0.0))
    b = lams.shape[0]
    return DpProblem(theta=theta, v_grid=vg, a=np.zeros(b), lam=lams,
                     terminal=np.broadcast_to(term, (b, vg.shape[0])).copy(), penalty=pen,
                     w_fuel=1.0, ds=cfg.ds, max_dv=cfg.max_dv)


def solve_oracle(params: TruckParams, theta: np.ndarray, v_target: float, v0: float,
                 config: OracleConfig | None = None, *, duration_s: float | None = None
                 ) -> OracleSolution:
    """Minimum fuel over the whole route (``theta`` per 50 m stage) for the time
    ``duration_s`` (default: length / v_target), starting at ``v0``."""
    cfg = config or OracleConfig()
    model = TrueDriveline(params)
    theta = np.asarray(theta, dtype=np.float64)
    n = theta.shape[0]
    length = n * cfg.ds
    budget = length / v_target if duration_s is None else float(duration_s)
    lo, hi = cfg.window(v_target)
    vg = speed_grid(lo, hi, v0, cfg.n_speeds)  # aligned: v0 is a grid point
    lams = np.concatenate(([0.0], np.geomspace(2e-5, 0.2, cfg.n_lambdas - 1)))
    best: tuple[float, float, int, DpSolution, Rollout] | None = None
    for _ in range(max(1, cfg.rounds)):
        pb = _problem(model, theta, vg, lams, v0, cfg, lo, hi)
        sol = solve_dp(model, pb)
        ro = rollout(model, sol, v0)
        dur = ro.dt_s.sum(axis=1)
        fuel = ro.fuel_l.sum(axis=1) + ro.penalty
        ok = dur <= budget * (1.0 + 1e-6)
        for b in np.flatnonzero(ok):
            cand = (float(fuel[b]), float(dur[b]), int(b), sol, ro)
            if best is None or cand[0] < best[0]:
                best = (float(fuel[b]), float(dur[b]), int(b), sol, ro)
        # bracket the time budget and refine lambda inside it
        fast = np.flatnonzero(ok)
        slow = np.flatnonzero(~ok)
        if fast.size == 0:  # even the fastest is too slow: more time pressure
            lams = np.geomspace(max(lams[-1], 1e-6), lams[-1] * 100.0, cfg.n_lambdas)
            continue
        if slow.size == 0:
            break
        l_hi = float(lams[fast].min())
        l_lo = float(lams[slow[slow < fast.min()]].max()) if (slow < fast.min()).any() else 0.0
        lams = np.linspace(l_lo, l_hi, cfg.n_lambdas)
    if best is None:  # the budget cannot be met within the window: the fastest there is
        pb = _problem(model, theta, vg, lams[-1:], v0, cfg, lo, hi)
        sol = solve_dp(model, pb)
        ro = rollout(model, sol, v0)
        best = (float(ro.fuel_l.sum()), float(ro.dt_s.sum()), 0, sol, ro)
    _, _, b, sol, _ = best
    one = _single(sol, b)
    traj = rollout(model, one, v0)
    return OracleSolution(one, float(sol.problem.lam[b]), float(v_target), float(v0),
                          float(traj.dt_s.sum()), float(traj.fuel_l.sum()), length, traj,
                          float(traj.terminal[0]))


def _single(sol: DpSolution, b: int) -> DpSolution:
    pb = sol.problem
    sl = slice(b, b + 1)
    pb1 = DpProblem(theta=pb.theta, v_grid=pb.v_grid, a=pb.a[sl], lam=pb.lam[sl],
                    terminal=pb.terminal[sl], penalty=pb.penalty, w_fuel=pb.w_fuel, ds=pb.ds,
                    max_dv=pb.max_dv, accel_penalty=pb.accel_penalty)
    return DpSolution(sol.policy[:, sl].copy(), sol.cost_to_go[:, sl].copy(), pb1)


class OraclePlanner:
    """Follows a whole-route :class:`OracleSolution` (planning interface of ``Planner``).

    ``route`` is the gateway's ``RouteTracker`` (set by ``GatewayCore``); the trip
    distance is mapped to the route and to the DP's stage there.
    """

    name = "oracle"

    def __init__(self, params: TruckParams, oracle: OracleSolution,
                 route: RouteTracker | None = None, l_f: int = L_F, *,
                 s_offset_m: float = 0.0) -> None:
        self.model = TrueDriveline(params)
        self.oracle = oracle
        self.route = route
        self.s_offset_m = float(s_offset_m)  # route distance where the solution starts
        self.l_f = l_f
        self.steps = 0
        self.failures = 0

    def plan(self, t: float, store: object = None, v_now: float | None = None, *,
             s_now: float | None = None, v_target: float | None = None,
             lookahead: object = None, mass_kg: float | None = None) -> Plan:
        """The whole-route policy from ``v_now`` (it knows the true mass: ``mass_kg``, the
        ECU's estimate, is not used)."""
        self.steps += 1
        if s_now is None or v_now is None or not math.isfinite(v_now):
            self.failures += 1
            raise PlanningError("oracle: position and speed are needed")
        s_route = self.route.route_s(s_now) if self.route is not None else float(s_now)
        s_route -= self.s_offset_m
        sol = self.oracle.solution
        n = sol.problem.theta.shape[0]
        ds = sol.problem.ds
        k0 = round(s_route / ds)
        if not 0 <= k0 < n:
            self.failures += 1
            raise PlanningError(f"oracle: {s_route:.0f} m is outside the route")
        ro = rollout(self.model, sol, float(v_now), k0, self.l_f)
        m = ro.v.shape[1]

        def pad(x: np.ndarray) -> np.ndarray:
            x = np.asarray(x[0], dtype=np.float64)
            return np.concatenate([x, np.full(self.l_f - m, x[-1])]) if m < self.l_f else x

        v, tq, rpm, f = pad(ro.v), pad(ro.torque_nm), pad(ro.rpm), pad(ro.fuel_l)
        vt = self.oracle.v_target if v_target is None else float(v_target)
        fuel = float(f.sum())
        dev = abs(float(v.mean()) - vt)
        cost = PlanCost(fuel + 0.1 * dev, fuel, 0.1 * dev, fuel, float(v.mean()))
        return Plan(
            t=float(t), s_start=float(s_now), v_start=float(v_now),
            s=float(s_now) + ds * np.arange(1, self.l_f + 1, dtype=np.float64), v=v,
            T=100.0 * tq / self.model.reference_torque_nm, S=rpm, f=f, v_target=vt, index=0,
            cost=cost, ranking=np.zeros(1, dtype=np.int64), costs=np.array([cost.total]),
            n_candidates=1,
            info={"planner": "oracle", "lambda": self.oracle.lam, "stage": int(k0)},
        )
