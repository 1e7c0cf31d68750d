"""The truck's road load, fitted from this trip's own past: what the physics seeds' model
learns about the truck it drives.

The spec-sheet model behind the physics seeds (``gateway.plan.pcc.PccVehicleModel``)
knows the series' tyres, trailer, driveline, auxiliaries and still air, and the mass
the ECU reports (8.5 % mean error). A real trip differs in all of them (docs/
virtual_truck.md: tyre class, temperature, wet road, trailer, wind, auxiliaries). The
50 m primitives already carry what it takes to see by how much: the engine's torque and
speed give the work it did over each segment, the speed change and the road's slope
what that work went into. Per point, in the spec's own driveline (losses on the way to
the wheels when pulling, on the way back when the wheels drive the engine),

    y_i = eta^(+/-1) (T_i w_i - P_aux) / vbar_i - k_air v2_i
        = m x_i + c_road + c_fired [pulling],
    x_i = f_rot a_i + g (sin theta_i + c_rr cos theta_i),

is linear in the mass ``m``, a road-load offset ``c_road`` that acts coasting and
pulling (rolling, air, wind, the driveline's constant losses) and a loss ``c_fired``
that only pulling shows (auxiliaries, torque-proportional driveline losses). Fitted by
least squares over the pulling points and the coasting ones (engine motoring, fuel
cut), with Gaussian priors (the ECU's mass with its error, no offsets): a flat road at
constant speed, which cannot tell mass from resistance, leaves the mass at the ECU's;
climbs separate them, coasting separates the road from the engine. Coasting points the
spec's physics misses by far were braked (retarder, service brake: forces the torque
does not show) and are left out, as are points the first fit misses by a few robust
deviations (a gear shift's torque gap, a gust). The result is a mass, a rolling
resistance ``c_rr + c_road / (m g)`` and a pulling loss; :class:`RoadLoadTracker`
moves the seed model only when the fit moved by more than a step, so that the DP's
stage cache keeps serving 59 of 60 stages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.features import DS, I_A, I_S, I_T, I_THETA, I_V
from gateway.plan.pcc import PccVehicleModel
from gateway.plan.store import History

G = 9.81
RAD_S_PER_RPM = math.pi / 30.0


@dataclass(frozen=True, slots=True)
class RoadLoadConfig:
    # the newest points fitted (200 = 10 km: long enough to see a few grades, short
    # enough to follow a change of wind or road surface)
    window_points: int = 200
    # fewer fired points than this leave the prior alone (no fit)
    min_points: int = 20
    # a point is fired when its mean torque is at least this share of reference torque
    # (below: coasting, motoring, retarder or brake, whose forces the torque misses)
    fired_min_pct: float = 8.0
    # the prior on the mass: the ECU's estimate with this relative error (the paper's
    # 8.5 % mean error is a standard deviation of about 10 %)
    mass_sigma: float = 0.10
    # the prior on the force offset [N] (about a third of a 40 t truck's road load)
    offset_sigma_n: float = 1500.0
    # fit coasting points too (the engine motoring at most -coast_max_pct, fuel cut):
    # they tell the road's load, which acts coasting and pulling, from losses only
    # pulling shows (the driveline's and auxiliaries' errors: fired_loss_n)
    coast: bool = True
    coast_max_pct: float = 1.0
    # a coasting point whose force the spec's physics at the prior mass misses by more
    # than this was braked (retarder, brake) and is not fitted [N]
    coast_brake_n: float = 1500.0
    # the prior on the pulling-only loss [N], and its bounds
    fired_sigma_n: float = 1000.0
    fired_bound_n: float = 2500.0
    # the 50 m means' noise on y [N] (torque x speed products of means, shift gaps)
    noise_n: float = 400.0
    # second pass: points whose residual exceeds this many robust deviations are dropped
    trim_sigmas: float = 3.0
    # the fit stays within these factors of the prior mass and of the spec's c_rr
    mass_bounds: tuple[float, float] = (0.75, 1.3)
    c_rr_bounds: tuple[float, float] = (0.4, 2.5)
    # the seed model moves when the fitted mass moves by more than this share or c_rr
    # by more than this much (the DP's caches are keyed by the model)
    mass_step: float = 0.02
    c_rr_step: float = 0.0003
    fired_step_n: float = 100.0

    def __post_init__(self) -> None:
        if not (self.window_points >= self.min_points >= 3 and self.mass_sigma > 0
                and self.offset_sigma_n > 0 and self.noise_n > 0 and self.trim_sigmas > 0
                and 0 < self.mass_bounds[0] < 1 < self.mass_bounds[1]
                and 0 < self.c_rr_bounds[0] < 1 < self.c_rr_bounds[1]
                and self.mass_step > 0 and self.c_rr_step > 0 and self.fired_step_n > 0
                and self.fired_sigma_n > 0 and self.fired_bound_n > 0
                and self.coast_brake_n > 0 and self.coast_max_pct >= 0):
            raise ValueError(f"invalid RoadLoadConfig: {self}")


@dataclass(frozen=True, slots=True)
class RoadLoadSpec:
    """What the fit needs of the seed model (``PccVehicleModel``'s fields)."""

    mass_kg: float
    c_rr: float
    k_air: float  # 0.5 rho CdA [kg/m]
    driveline_efficiency: float
    rotating_mass_factor: float
    aux_power_w: float
    reference_torque_nm: float

    @staticmethod
    def of(m: PccVehicleModel) -> RoadLoadSpec:
        return RoadLoadSpec(
            mass_kg=float(m.mass_kg), c_rr=float(m.c_rr),
            k_air=0.5 * float(m.air_density) * float(m.cda_m2),
            driveline_efficiency=float(m.driveline_efficiency),
            rotating_mass_factor=float(m.rotating_mass_factor),
            aux_power_w=1000.0 * float(m.aux_power_kw),
            reference_torque_nm=float(m.reference_torque_nm))


@dataclass(frozen=True, slots=True)
class RoadLoad:
    """What the seed model takes from a fit (``PccVehicleModel.with_road_load``)."""

    mass_kg: float
    c_rr: float
    fired_loss_n: float = 0.0  # the force the engine loses only while pulling [N]


@dataclass(frozen=True, slots=True)
class RoadLoadFit:
    mass_kg: float
    c_rr: float
    fired_loss_n: float  # the force the engine loses only while pulling [N]
    offset_n: float  # the road's fitted force offset at the spec's c_rr and mass [N]
    points: int  # points fitted (after trimming)
    coast_points: int  # of which coasting
    rms_n: float  # residual RMS [N]

    @property
    def load(self) -> RoadLoad:
        return RoadLoad(self.mass_kg, self.c_rr, self.fired_loss_n)


def _points(history: History, spec: RoadLoadSpec, c: RoadLoadConfig
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(x, y, fired) of the newest usable points: ``y`` the wheel force the engine's work
    shows net of the spec's air drag [N], ``x`` what a kilogram of mass takes [N/kg],
    ``fired`` True for pulling points, False for coasting ones (the engine motoring,
    fuel cut). None without two points."""
    n = c.window_points + 1
    d = np.asarray(history.data, dtype=np.float64)[-n:]
    valid = np.asarray(history.valid, dtype=bool)[-n:]
    s_end = np.asarray(history.s_end, dtype=np.float64)[-n:]
    if d.shape[0] < 2:
        return None
    v1, a, th = d[1:, I_V], d[1:, I_A], d[1:, I_THETA]
    t_pct, rpm = d[1:, I_T], d[1:, I_S]
    v0 = np.sqrt(np.maximum(v1 * v1 - 2.0 * DS * a, 0.0))
    # consecutive valid points (the speed before the segment is the previous end's)
    contiguous = valid[1:] & valid[:-1] & (np.abs(np.diff(s_end) - DS) < 0.5 * DS)
    fired = t_pct >= c.fired_min_pct
    coast = t_pct <= -c.coast_max_pct if c.coast else np.zeros_like(fired)
    use = (contiguous & (fired | coast) & (rpm > 400.0) & (v1 > 5.0)
           & np.isfinite(d[1:]).all(axis=1))
    vbar = 0.5 * (v0 + v1)[use]
    w = rpm[use] * RAD_S_PER_RPM
    p_in = t_pct[use] / 100.0 * spec.reference_torque_nm * w - spec.aux_power_w
    eta = spec.driveline_efficiency
    v2 = ((v0 * v0 + v0 * v1 + v1 * v1) / 3.0)[use]
    # the spec's driveline: losses on the way to the wheels when pulling, on the way to
    # the engine when the wheels drive it
    y = np.where(p_in > 0.0, eta * p_in, p_in / eta) / vbar - spec.k_air * v2
    x = spec.rotating_mass_factor * a[use] + G * (np.sin(th[use])
                                                  + spec.c_rr * np.cos(th[use]))
    return x, y, fired[use]


def fit_road_load(history: History, spec: RoadLoadSpec, mass_prior_kg: float,
                  config: RoadLoadConfig | None = None) -> RoadLoadFit | None:
    """The mass, rolling resistance and pulling loss that explain the newest points of
    ``history`` in ``spec``'s physics; None with fewer than ``config.min_points`` fired
    points."""
    c = config or RoadLoadConfig()
    pts = _points(history, spec, c)
    if pts is None:
        return None
    x, y, fired = pts
    m0 = float(mass_prior_kg)
    # coasting points the engine's drag and the road cannot explain by far were braked
    # (retarder, service brake: forces the torque does not show)
    keep = fired | (y - m0 * x < c.coast_brake_n)
    if int((fired & keep).sum()) < c.min_points:
        return None
    design = np.stack([x, np.ones_like(x), fired.astype(np.float64)], axis=1)
    prior_mean = np.array([m0, 0.0, 0.0])
    prior_sd = np.array([c.mass_sigma * m0, c.offset_sigma_n, c.fired_sigma_n])
    beta = prior_mean
    for _ in range(2):
        beta = _posterior(design[keep], y[keep], prior_mean, prior_sd, c.noise_n)
        r = y - design @ beta
        mad = float(np.median(np.abs(r[keep] - np.median(r[keep]))))
        scale = max(1.4826 * mad, 0.25 * c.noise_n)
        keep &= np.abs(r) <= c.trim_sigmas * scale
        if int((fired & keep).sum()) < c.min_points:
            return None
    beta = _posterior(design[keep], y[keep], prior_mean, prior_sd, c.noise_n)
    lo, hi = c.mass_bounds
    mass = float(np.clip(beta[0], lo * m0, hi * m0))
    # the road's offset at the spec's c_rr becomes rolling resistance at the fitted mass;
    # what the fitted mass itself changes in rolling force was already part of m x
    c_rr = spec.c_rr + float(beta[1]) / (mass * G)
    c_rr = float(np.clip(c_rr, c.c_rr_bounds[0] * spec.c_rr, c.c_rr_bounds[1] * spec.c_rr))
    fired_loss = float(np.clip(beta[2], -c.fired_bound_n, c.fired_bound_n))
    res = (y - design @ beta)[keep]
    return RoadLoadFit(mass_kg=mass, c_rr=c_rr, fired_loss_n=fired_loss,
                       offset_n=float(beta[1]), points=int(keep.sum()),
                       coast_points=int((keep & ~fired).sum()),
                       rms_n=float(np.sqrt(np.mean(res * res))))


def _posterior(design: np.ndarray, y: np.ndarray, prior_mean: np.ndarray,
               prior_sd: np.ndarray, noise: float) -> np.ndarray:
    """The posterior mean of ``beta`` under y = design beta + N(0, noise^2) and
    independent Gaussian priors N(prior_mean, prior_sd^2)."""
    prec = (noise / prior_sd) ** 2
    a = design.T @ design + np.diag(prec)
    b = design.T @ y + prec * prior_mean
    return np.asarray(np.linalg.solve(a, b), dtype=np.float64)


class RoadLoadTracker:
    """The road load the seed model uses: the latest fit, moved only in steps
    (``config.mass_step``, ``c_rr_step``, ``fired_step_n``), restarted when the prior mass
    (the bus's estimate) changes by more than a step."""

    def __init__(self, spec: RoadLoadSpec, config: RoadLoadConfig | None = None) -> None:
        self.spec = spec
        self.config = config or RoadLoadConfig()
        self.current: RoadLoad | None = None
        self._prior: float | None = None
        self.fits = 0
        self.moves = 0

    def update(self, history: History, mass_prior_kg: float | None) -> RoadLoad | None:
        """Fit ``history`` (``mass_prior_kg``: the bus's mass, else the spec's); the road
        load in force (None: not enough fired points yet, the spec sheet's)."""
        c = self.config
        prior = self.spec.mass_kg if mass_prior_kg is None else float(mass_prior_kg)
        if self._prior is None or abs(prior - self._prior) > c.mass_step * self._prior:
            self._prior, self.current = prior, None
        fit = fit_road_load(history, self.spec, prior, c)
        self.fits += 1
        if fit is None:
            return self.current
        cur = self.current
        if (cur is None or abs(fit.mass_kg - cur.mass_kg) > c.mass_step * cur.mass_kg
                or abs(fit.c_rr - cur.c_rr) > c.c_rr_step
                or abs(fit.fired_loss_n - cur.fired_loss_n) > c.fired_step_n):
            self.current = RoadLoad(round(fit.mass_kg / 10.0) * 10.0, round(fit.c_rr, 5),
                                    float(round(fit.fired_loss_n)))
            self.moves += 1
        return self.current
