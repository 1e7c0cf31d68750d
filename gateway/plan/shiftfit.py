"""The truck's gear choice, learned from this trip's own past: the seed model's shift rule
fitted to the gears the truck's gearbox chose.

The physics seeds' DP (``gateway.plan.dp.geared_transitions``) picks the gear of every
move by an economy rule (:class:`~gateway.plan.dp.ShiftRule`: the highest gear whose
engine speed is at least ``n_low(load)`` with a torque reserve). The spec sheet's rule is
a generic AMT's; the truck's own shift strategy is what decides the engine speed, and so
the fuel, of every move it will really make. ``npc diagnose planner`` measured what the
difference costs: the spec's rule with the truck's own constants takes the family gap
from 0.58 to 0.40 % (docs/EVALUATION.md).

The 50 m primitives carry what it takes to read the truck's strategy: the mean engine
speed over the mean road speed is the overall ratio, so the gear (the spec sheet's
ratios; a segment with a shift in it matches none and is left out); the mean torque is
the load. :func:`fit_shift_rule` searches the rule's three constants on a grid for the
rule that picks the truck's gear at the most points (the rule applied to each point's
own wheel torque and speed in every gear), and takes the centre of the grid points that
explain as many as the best (the truck's hysteresis makes the best a region, not a
point). :class:`ShiftRuleTracker` replaces the rule only when a fit explains clearly
more points than the rule in use and differs from it by a grid step, so that the DP's
caches keep serving between moves.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from gateway.features import DS, I_A, I_S, I_T, I_V
from gateway.plan.dp import RPM_PER_RAD_S, ShiftRule, pick_gears
from gateway.plan.pcc import PccVehicleModel
from gateway.plan.store import History


@dataclass(frozen=True, slots=True)
class ShiftFitConfig:
    # the newest points read (400 = 20 km: a few climbs and descents, each gear's
    # boundary seen from both sides)
    window_points: int = 400
    # fewer points in a clear gear than this leave the rule in use alone
    min_points: int = 80
    # a point is in gear g when its overall ratio (mean engine speed over mean road
    # speed) is within this share of g's: gears lie 22-30 % apart, a shift inside the
    # segment mixes two and matches neither
    ratio_tol: float = 0.03
    # below this mean road speed the gear is the driver's and the clutch's [m/s]
    min_speed_mps: float = 8.0
    # the grid searched: the lowest economic speed at zero and at full load [rpm], the
    # torque reserve an economic gear keeps (share of full load)
    base_rpm: tuple[float, ...] = tuple(float(x) for x in range(700, 1101, 25))
    full_rpm: tuple[float, ...] = tuple(float(x) for x in range(950, 1501, 25))
    reserves: tuple[float, ...] = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
    # grid points within this share of the points of the best are the best's region
    # (its centre is the fit)
    region_share: float = 0.005
    # a fit replaces the rule in use when it picks the truck's gear at this share of
    # the points more than that rule does
    min_gain: float = 0.02
    # ... and differs from it by at least one of these steps (rpm, rpm, reserve)
    step: tuple[float, float, float] = (25.0, 25.0, 0.05)

    def __post_init__(self) -> None:
        if not (self.window_points > 0 and 0 < self.min_points <= self.window_points
                and 0.0 < self.ratio_tol < 0.1 and self.min_speed_mps >= 0.0
                and self.base_rpm and self.full_rpm and self.reserves
                and 0.0 <= self.region_share < 1.0 and self.min_gain >= 0.0):
            raise ValueError(f"invalid ShiftFitConfig: {self}")


@dataclass(frozen=True, slots=True)
class GearPoints:
    """The primitives in a clear gear, as the rule sees them: for every point and every
    gear of the spec sheet, the engine speed and torque it would have had there."""

    gear: np.ndarray  # (P,) int: the gear column the truck was in
    rpm: np.ndarray  # (P, G) engine speed in each gear [rpm]
    torque_nm: np.ndarray  # (P, G) engine torque for the same wheel torque [Nm]
    full_nm: np.ndarray  # (P, G) full-load torque there [Nm]

    def __len__(self) -> int:
        return int(self.gear.shape[0])


def gear_points(history: History, model: PccVehicleModel,
                config: ShiftFitConfig | None = None) -> GearPoints:
    """The newest ``window_points`` valid points of ``history`` whose overall ratio is one
    of ``model``'s gears (see :class:`GearPoints`)."""
    c = config or ShiftFitConfig()
    d = np.asarray(history.data, dtype=np.float64)[-c.window_points:]
    ok = np.asarray(history.valid, dtype=bool)[-c.window_points:] & np.all(np.isfinite(d), 1)
    d = d[ok]
    v = d[:, I_V]
    v_prev = np.sqrt(np.maximum(v * v - 2.0 * d[:, I_A] * DS, 0.0))
    vbar = 0.5 * (v + v_prev)
    overall = np.asarray(model.gear_ratios, dtype=np.float64) * model.axle_ratio  # (G,)
    wheel_rpm = vbar / model.wheel_radius_m * RPM_PER_RAD_S  # (P,)
    keep = (vbar >= c.min_speed_mps) & (d[:, I_S] > 0.0)
    ratio = np.where(keep, d[:, I_S] / np.maximum(wheel_rpm, 1e-6), 0.0)
    rel = np.abs(ratio[:, None] / overall[None, :] - 1.0)  # (P, G)
    gear = np.argmin(rel, axis=1)
    keep &= rel[np.arange(rel.shape[0]), gear] <= c.ratio_tol
    gear, ratio, wheel_rpm = gear[keep], ratio[keep], wheel_rpm[keep]
    t_obs = d[keep, I_T] / 100.0 * model.reference_torque_nm
    rpm = wheel_rpm[:, None] * overall[None, :]
    torque = t_obs[:, None] * ratio[:, None] / overall[None, :]  # the same wheel torque
    return GearPoints(gear.astype(np.int64), rpm, torque, model.engine.full_load(rpm))


def rule_gears(points: GearPoints, rule: ShiftRule) -> np.ndarray:
    """(P,) the gear column ``rule`` picks at each point (the DP's own choice,
    ``gateway.plan.dp.pick_gears``)."""
    return pick_gears(points.rpm, points.torque_nm, points.full_nm, rule.n_low_base_rpm,
                      rule.n_low_full_rpm, rule.econ_reserve, rule.n_min_rpm,
                      rule.n_max_rpm)[0]


def _grid_hits(points: GearPoints, base: np.ndarray, full: np.ndarray, reserve: float,
               n_min: float, n_max: float) -> np.ndarray:
    """(B, F) the points at which each rule of the grid ``base`` x ``full`` (one reserve)
    picks the truck's gear."""
    k, _ = pick_gears(points.rpm, points.torque_nm, points.full_nm,
                      base[:, None, None, None], full[None, :, None, None], reserve,
                      n_min, n_max)  # (B, F, P)
    return np.sum(k == points.gear, axis=-1)


@dataclass(frozen=True, slots=True)
class ShiftFit:
    """A fitted rule and how well it and the rule it was compared with read the trip."""

    rule: ShiftRule
    points: int  # points in a clear gear
    explained: float  # share of them at which the fitted rule picks the truck's gear
    explained_by: float  # ... and the rule compared with (the one in use)


def fit_shift_rule(history: History, model: PccVehicleModel, rule: ShiftRule | None = None,
                   config: ShiftFitConfig | None = None) -> ShiftFit | None:
    """The shift rule that picks the truck's own gear at most of the trip's newest points
    (the centre of the grid region that does as well as the best), compared with
    ``rule`` (``model``'s when None); None with fewer than ``min_points`` clear points."""
    c = config or ShiftFitConfig()
    now = model.shift if rule is None else rule
    pts = gear_points(history, model, c)
    n = len(pts)
    if n < c.min_points:
        return None
    base = np.asarray(c.base_rpm, dtype=np.float64)
    full = np.asarray(c.full_rpm, dtype=np.float64)
    res = np.asarray(c.reserves, dtype=np.float64)
    hits = np.stack([_grid_hits(pts, base, full, float(r), now.n_min_rpm, now.n_max_rpm)
                     for r in res], axis=-1)  # (B, F, R)
    ordered = base[:, None, None] <= full[None, :, None]  # n_low does not fall with load
    hits = np.where(np.broadcast_to(ordered, hits.shape), hits, -1)
    best = int(hits.max())
    ib, jf, kr = np.nonzero(hits >= best - c.region_share * n)
    fitted = replace(now, n_low_base_rpm=float(np.mean(base[ib])),
                     n_low_full_rpm=float(np.mean(full[jf])),
                     econ_reserve=float(np.mean(res[kr])))
    hit_fit = float(np.mean(rule_gears(pts, fitted) == pts.gear))
    hit_now = float(np.mean(rule_gears(pts, now) == pts.gear))
    return ShiftFit(fitted, n, hit_fit, hit_now)


class ShiftRuleTracker:
    """The seed model's shift rule over a trip: the spec sheet's until a fit of the trip's
    points explains ``min_gain`` more of them and differs by a grid step."""

    def __init__(self, model: PccVehicleModel, config: ShiftFitConfig | None = None) -> None:
        self.model = model
        self.config = config or ShiftFitConfig()
        self.rule = model.shift
        self.fits = 0  # fits made (a window with too few clear points is none)
        self.moves = 0  # times the rule in use was replaced
        self.last: ShiftFit | None = None

    def update(self, history: History) -> ShiftRule:
        """Fit ``history``'s newest points; the rule in use afterwards."""
        c = self.config
        fit = fit_shift_rule(history, self.model, self.rule, c)
        if fit is None:
            return self.rule
        self.fits += 1
        self.last = fit
        r, f = self.rule, fit.rule
        moved = (abs(f.n_low_base_rpm - r.n_low_base_rpm) >= c.step[0]
                 or abs(f.n_low_full_rpm - r.n_low_full_rpm) >= c.step[1]
                 or abs(f.econ_reserve - r.econ_reserve) >= c.step[2] - 1e-9)
        if moved and fit.explained >= fit.explained_by + c.min_gain:
            self.rule = f
            self.moves += 1
        return self.rule
