"""Physics-model predictive cruise control (PCC): the literature's baseline for NPC.

Dynamic programming over distance on the 3 km look-ahead (``L_F`` stages of ``DS`` m):

* state: the speed at a stage's end point, on a grid of ``n_speeds`` values over the
  speed window ``[v_t - under, v_t + over]`` (clipped to ``[v_min, v_max]``; widened to
  take in the present speed, with a penalty per m/s below the window);
* control: the traction force over a stage, parametrised by the grid speed it reaches at
  the stage's end (grid to grid: exact, no interpolation of the cost-to-go). The gear of
  every transition comes from an economy shift rule (the highest gear whose engine speed
  is above a load-dependent lowest economic speed and that delivers the torque), the
  engine torque from the driveline, the fuel from the engine map; torque above the
  full-load curve is infeasible; anything below the drag curve coasts (fuel cut, the
  rest braked: never cheaper than coasting, so used only to stay in the window);
* cost: ``w1 * sum(fuel) + w2 * |mean(v) - v_target|`` -- NPC's cost -- plus the fuel
  equivalent of the kinetic energy missing at the horizon's end (a standard PCC terminal
  cost; without it a receding 3 km horizon would always end slow). The mean-speed term
  is not additive over stages; it is handled by Lagrangian relaxation: one DP per
  multiplier ``mu`` in ``[-w2, w2]`` (stage cost ``fuel + mu * v / L_F``, all multipliers
  at once in one vectorised backward pass), each policy rolled out from the present
  speed and scored with the true cost; the cheapest wins.

What it knows is what a real PCC knows: a mass estimate (ECU-style, with error; see
:func:`estimate_mass`), nominal drag and rolling coefficients, the gearbox and axle
ratios from the spec sheet and a *generic* engine (a BSFC-shaped fuel model of a 12-13 L
diesel: :class:`GenericEngine`), never the truck's own map. Its physics lives in
:class:`PccVehicleModel`, which the caller fills from its estimate.

The DP engine (``gateway.plan.dp``: ``solve_dp``, ``rollout``) works with any
``DrivelineModel``; ``replay.eval.oracle`` runs the same DP with the plant's true parameters
over the whole route. :class:`PccPlanner` has the planning interface of
``gateway.plan.planner.Planner`` and returns the same :class:`gateway.plan.types.Plan`, so
the same controller, supervisor and TSC1 path follow it (``npc run --planner pcc``).
"""

from __future__ import annotations

import math
import random
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gateway.features import DS, L_F
from gateway.plan.dp import (
    FIRED_MIN_SHARE,
    RPM_PER_RAD_S,
    DpProblem,
    DrivelineModel,
    Rollout,
    ShiftRule,
    StageCache,
    Transitions,
    geared_transitions,
    model_key,
    relevant_gears,
    rollout,
    solve_dp,
    speed_grid,
)
from gateway.plan.road import LookAhead, RouteState, RouteTracker
from gateway.plan.types import Plan, PlanCost, PlanningError

# the 12-speed AMT and axle most European long-haul tractors carry (spec sheet values)
SPEC_GEAR_RATIOS: tuple[float, ...] = (14.93, 11.64, 9.02, 7.04, 5.64, 4.40, 3.39, 2.65, 2.05,
                                       1.60, 1.28, 1.00)
SPEC_AXLE_RATIO = 2.59
SPEC_WHEEL_RADIUS_M = 0.488
# a plan stays this far inside the supervisor's speed window [m/s]: at its edge the first
# tracking error disengages
WINDOW_MARGIN_MPS = 0.3


# --- engine ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GenericEngine:
    """A generic 12-13 L heavy-duty diesel: torque curves and a BSFC-shaped fuel model.

    Fuel flow [g/h] = friction fuel ``fric_g_per_h_per_rpm * n`` (what firing at zero
    output costs) + brake power [kW] x a marginal consumption
    ``b0 (1 + c_n ((n - n_best) / 1000)^2 + c_l (load - load_best)^2)`` [g/kWh], load =
    torque / full-load torque. With the defaults the best BSFC is about 185 g/kWh near
    1000-1200 rpm and 60-85 % load, about 220 g/kWh at 20 % load: the shape of published
    maps of such engines, not any particular engine's map. Zero or negative torque
    requests cut the fuel (the engine motors on its drag curve).
    """

    full_load_rpm: tuple[float, ...] = (600.0, 1000.0, 1400.0, 1800.0, 2000.0, 2100.0)
    full_load_nm: tuple[float, ...] = (1200.0, 2300.0, 2300.0, 1850.0, 1400.0, 1100.0)
    drag_a_nm: float = 90.0  # drag torque = -(a + b * n)
    drag_b_nm_per_rpm: float = 0.11
    b0_g_per_kwh: float = 168.0
    c_n: float = 0.15
    n_best_rpm: float = 1150.0
    c_l: float = 0.12
    load_best: float = 0.55
    fric_g_per_h_per_rpm: float = 2.6
    idle_rpm: float = 600.0
    max_rpm: float = 1900.0
    reference_torque_nm: float = 2300.0

    def full_load(self, rpm: np.ndarray) -> np.ndarray:
        return np.interp(rpm, self.full_load_rpm, self.full_load_nm)

    def drag(self, rpm: np.ndarray) -> np.ndarray:
        return -(self.drag_a_nm + self.drag_b_nm_per_rpm * np.asarray(rpm))

    def fuel_gph(self, rpm: np.ndarray, torque_nm: np.ndarray) -> np.ndarray:
        """Fuel flow [g/h] at a fired operating point (torque >= 0)."""
        rpm = np.asarray(rpm, dtype=np.float64)
        tq = np.maximum(np.asarray(torque_nm, dtype=np.float64), 0.0)
        load = tq / np.maximum(self.full_load(rpm), 1.0)
        dn = (rpm - self.n_best_rpm) / 1000.0
        b = self.b0_g_per_kwh * (1.0 + self.c_n * dn * dn
                                 + self.c_l * (load - self.load_best) ** 2)
        p_kw = tq * rpm / RPM_PER_RAD_S / 1000.0
        return self.fric_g_per_h_per_rpm * rpm + p_kw * b


@dataclass(frozen=True, slots=True)
class PccVehicleModel:
    """What the PCC assumes about the truck (filled by the caller from its estimate)."""

    mass_kg: float = 40_000.0  # the estimate (ECU-style), not the truth
    cda_m2: float = 5.8  # nominal
    c_rr: float = 0.006  # nominal
    air_density: float = 1.188
    wheel_radius_m: float = SPEC_WHEEL_RADIUS_M
    gear_ratios: tuple[float, ...] = SPEC_GEAR_RATIOS
    axle_ratio: float = SPEC_AXLE_RATIO
    driveline_efficiency: float = 0.95
    rotating_mass_factor: float = 1.02  # equivalent mass / mass
    aux_power_kw: float = 4.0
    fuel_density_kg_m3: float = 836.0
    engine: GenericEngine = field(default_factory=GenericEngine)
    shift: ShiftRule = field(default_factory=ShiftRule)
    # a force the engine loses only while it pulls [N at the wheels] (0 on the spec
    # sheet): driveline and auxiliary losses a trip's road-load fit finds beyond the
    # spec's (gateway.plan.roadload)
    fired_loss_n: float = 0.0

    def __post_init__(self) -> None:
        if not (5_000.0 <= self.mass_kg <= 80_000.0):
            raise ValueError(f"PCC mass estimate out of range: {self.mass_kg} kg")
        if not (0 < self.driveline_efficiency <= 1 and self.cda_m2 > 0 and self.c_rr >= 0
                and math.isfinite(self.fired_loss_n)):
            raise ValueError(f"invalid PccVehicleModel: {self}")

    @property
    def reference_torque_nm(self) -> float:
        return self.engine.reference_torque_nm

    def with_mass(self, mass_kg: float) -> PccVehicleModel:
        return replace(self, mass_kg=float(mass_kg))

    def with_road_load(self, mass_kg: float, c_rr: float, fired_loss_n: float = 0.0
                       ) -> PccVehicleModel:
        """This model with a fitted mass, rolling resistance and pulling loss
        (gateway.plan.roadload)."""
        return replace(self, mass_kg=float(mass_kg), c_rr=float(c_rr),
                       fired_loss_n=float(fired_loss_n))

    def with_shift(self, rule: ShiftRule) -> PccVehicleModel:
        """This model with another shift rule (one fitted to the truck's own gear choice:
        gateway.plan.shiftfit)."""
        return replace(self, shift=rule)

    @property
    def cache_key(self) -> tuple[float, ...]:
        """What caches of this model's results key on besides its identity."""
        r = self.shift
        return (float(self.mass_kg), float(self.c_rr), float(self.fired_loss_n),
                float(r.n_low_base_rpm), float(r.n_low_full_rpm), float(r.n_min_rpm),
                float(r.n_max_rpm), float(r.econ_reserve))

    def fuel_per_joule_l(self, g_per_kwh: float) -> float:
        """Fuel [L] per joule at the wheels when the engine makes it at ``g_per_kwh``."""
        g_per_j = g_per_kwh / 3.6e6 / self.driveline_efficiency
        return g_per_j / self.fuel_density_kg_m3  # g/J / (g/L) with kg/m^3 == g/L

    def transitions(self, v0: np.ndarray, v1: np.ndarray, theta: np.ndarray, ds: float
                    ) -> Transitions:
        overall = np.asarray(self.gear_ratios, dtype=np.float64) * self.axle_ratio
        ratios = overall[relevant_gears(overall, v0, v1, self.wheel_radius_m, self.shift)]
        eta = self.driveline_efficiency
        p_aux = self.aux_power_kw * 1000.0
        r = self.wheel_radius_m

        loss_in = self.fired_loss_n * r / ratios

        def engine_torque(t_wheel: np.ndarray, rpm: np.ndarray) -> np.ndarray:
            t_in = t_wheel / ratios
            t_in = np.where(t_in > 0.0, (t_in + loss_in) / eta, t_in * eta)
            return t_in + p_aux / (np.maximum(rpm, 1.0) / RPM_PER_RAD_S)

        return geared_transitions(
            v0, v1, theta, ds, ratios=ratios, wheel_radius_m=r,
            mass_eq_kg=np.full(ratios.shape, self.mass_kg * self.rotating_mass_factor),
            mass_kg=self.mass_kg, c_rr=self.c_rr,
            k_air=0.5 * self.air_density * self.cda_m2, rule=self.shift,
            engine_torque=engine_torque, full_load=self.engine.full_load,
            drag=self.engine.drag, fuel_gph=self.engine.fuel_gph,
            fuel_density_g_per_l=self.fuel_density_kg_m3,
            fired_min_nm=FIRED_MIN_SHARE * self.engine.reference_torque_nm,
        )


def estimate_mass(true_mass_kg: float, error_pct: float = 8.5, seed: int = 0) -> float:
    """An ECU-style mass estimate: off by ``error_pct`` % x U(0.5, 1.5) with a random sign
    (seeded), i.e. a mean absolute error of ``error_pct`` % (the paper measured 8.5 %)."""
    rng = random.Random(seed)
    sign = 1.0 if rng.random() < 0.5 else -1.0
    size = error_pct / 100.0 * rng.uniform(0.5, 1.5)
    return float(true_mass_kg) * (1.0 + sign * size)


# --- the planner -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PccConfig:
    w1: float = 1.0  # fuel [1/L]
    w2: float = 0.1  # |mean(v) - v_target| [1/(m/s)]
    n_speeds: int = 41
    n_multipliers: int = 24  # Lagrange multipliers of the mean-speed term
    under_mps: float = 2.5  # window below the target
    over_mps: float = 1.3  # above: up to the truck's downhill speed control margin
    v_min: float = 15.2  # a little inside the supervisor's absolute window (15..25 m/s)
    v_max: float = 24.8
    under_penalty_per_mps: float = 0.5  # [L per (m/s) per stage] below the window
    # [L per (m/s)^2 per stage]: smooth driving, no pulse-and-glide on a generic map's
    # say-so (what PCC products do; it costs the DP almost nothing on hills)
    accel_penalty: float = 0.003
    tracking_weights: tuple[float, ...] = (0.0003, 0.001, 0.003, 0.01)  # [L/(m/s)^2/stage]
    terminal_kinetic: bool = True  # value of the kinetic energy left at the horizon's end
    terminal_g_per_kwh: float = 200.0  # what that energy would cost to make again
    # "paper": w1 fuel + w2 |mean v - v_t| (NPC's cost); "time": w1 fuel + lambda x time,
    # the oracle's cost on the look-ahead, lambda the price at which holding v_t on a flat
    # road is optimal in the planner's own model (time_price_l_per_s overrides it)
    cost: str = "paper"
    time_price_l_per_s: float | None = None
    max_dv: float = 0.8  # largest speed change per 50 m stage considered [m/s]
    # the window's edges are grid speeds too (dp.speed_grid ``edges``): plans may ride the
    # top of the window down a descent and its floor over a crest exactly, not up to a
    # grid spacing inside (the physics seeds; PCC's own DP keeps the plain grid)
    grid_edges: bool = False
    # the DP's look-ahead beyond the plan's l_f points [m] (the route is known): it solves
    # over l_f + tail_m / ds stages and the plan is the first l_f of them, so the speed
    # the plan ends with is priced by what the road after it makes of it (the terminal
    # value moves to the tail's end); 0 = the plan's own horizon
    tail_m: float = 0.0
    l_f: int = L_F
    ds: float = DS

    def __post_init__(self) -> None:
        if self.n_speeds < 3 or self.n_multipliers < 1 or self.v_min >= self.v_max:
            raise ValueError(f"invalid PccConfig: {self}")
        if self.under_mps < 0 or self.over_mps < 0 or self.w1 < 0 or self.w2 < 0:
            raise ValueError(f"invalid PccConfig: {self}")
        if self.cost not in ("paper", "time"):
            raise ValueError(f"PccConfig.cost must be 'paper' or 'time', got {self.cost!r}")
        if not self.tail_m >= 0.0:
            raise ValueError(f"PccConfig.tail_m must be >= 0, got {self.tail_m}")

    @property
    def n_points(self) -> int:
        """Stages the DP solves: the plan's l_f and the tail beyond it."""
        return self.l_f + round(self.tail_m / self.ds)

    def window(self, v_target: float) -> tuple[float, float]:
        lo = max(self.v_min, v_target - self.under_mps)
        hi = min(self.v_max, v_target + self.over_mps)
        if hi <= lo:
            raise PlanningError(f"empty PCC speed window around {v_target:.2f} m/s")
        return lo, hi


class MassModels:
    """A physics model at the mass the truck reports: ``get(mass_kg)`` is the base model
    with that mass (rounded to 100 kg, so that an estimate wandering by a few kilograms
    does not rebuild it; the ``slots`` last ones kept, so that a caller asking for a few
    masses in turn keeps their identities and caches), the base model when no mass is
    given."""

    def __init__(self, base: Any, slots: int = 1) -> None:
        self.base = base
        self.slots = max(int(slots), 1)
        self._kept: OrderedDict[float, Any] = OrderedDict()

    def get(self, mass_kg: float | None) -> Any:
        if mass_kg is None or not math.isfinite(mass_kg) or not hasattr(self.base,
                                                                        "with_mass"):
            return self.base
        m = round(float(mass_kg) / 100.0) * 100.0
        if abs(m - float(self.base.mass_kg)) < 1.0:
            return self.base
        model = self._kept.get(m)
        if model is None:
            model = self._kept[m] = self.base.with_mass(m)
            while len(self._kept) > self.slots:
                self._kept.popitem(last=False)
        else:
            self._kept.move_to_end(m)
        return model


def _segment_slopes(la: LookAhead) -> np.ndarray:
    dz = np.diff(np.asarray(la.z, dtype=np.float64))
    ds = np.diff(np.asarray(la.s, dtype=np.float64))
    return np.arctan(dz / ds)


def planning_position(store: object, s_now: float | None, v_now: float | None,
                      who: str) -> tuple[float, float]:
    """``s_now`` / ``v_now`` of a physics planner's step, from the store (primitive store or
    history) when not given; ``PlanningError`` (naming ``who``) when neither has them."""
    if s_now is None:
        s_now = getattr(store, "s_last", None)
        if s_now is None:
            ends = getattr(store, "s_end", None)
            if ends is not None and len(ends):
                s_now = float(ends[-1])
    if s_now is None:
        raise PlanningError(f"{who}: no position to plan from")
    if v_now is None:
        data = getattr(store, "data", None)
        if data is not None and len(data):
            v_now = float(np.asarray(data)[-1, 0])
    if v_now is None or not math.isfinite(v_now):
        raise PlanningError(f"{who}: current speed unknown or not finite: {v_now}")
    return float(s_now), float(v_now)


class PhysicsPlanner:
    """What the physics planners (``PccPlanner``, ``pcc_rule.RulePccPlanner``) share: the
    planning interface of ``gateway.plan.planner.Planner`` around ``_plan``, counting
    steps and failures. ``store`` (primitive store or history) is accepted for interface
    parity and used only to find ``s_now`` / ``v_now`` when they are not given."""

    name = "physics"

    def __init__(self, model: PccVehicleModel, route: RouteTracker | None, config: Any,
                 v_target: float) -> None:
        self.model = model
        self.models = MassModels(model)
        self.route = route
        self.config = config
        self.v_target = float(v_target)
        self.steps = 0
        self.failures = 0

    def plan(self, t: float, store: object = None, v_now: float | None = None, *,
             s_now: float | None = None, v_target: float | None = None,
             lookahead: LookAhead | None = None, mass_kg: float | None = None) -> Plan:
        """One planning step at trip distance ``s_now`` and speed ``v_now``; ``mass_kg``
        (the ECU's estimate from the bus, CVW) replaces the model's mass when given."""
        self.steps += 1
        self.model = self.models.get(mass_kg)
        try:
            return self._plan(t, store, v_now, s_now, v_target, lookahead)
        except PlanningError:
            self.failures += 1
            raise

    def _plan(self, t: float, store: object, v_now: float | None, s_now: float | None,
              v_target: float | None, la: LookAhead | None) -> Plan:
        raise NotImplementedError


class PccPlanner(PhysicsPlanner):
    """PCC planning step with the interface of ``gateway.plan.planner.Planner``."""

    name = "pcc"

    def __init__(self, model: PccVehicleModel, route: RouteTracker | None = None, *,
                 config: PccConfig | None = None, v_target: float = 22.0) -> None:
        super().__init__(model, route, config or PccConfig(), v_target)
        self.prices = TimePrices(self.config.ds)

    @staticmethod
    def from_gateway_config(config: Any, route: RouteTracker | None,
                            model: PccVehicleModel | None = None,
                            under_mps: float = 2.5) -> PccPlanner:
        """From ``gateway.service.config.GatewayConfig`` (planner weights, target, limits);
        the DP's window reaches ``under_mps`` below the target, at most
        ``WINDOW_MARGIN_MPS`` inside the supervisor's window."""
        p, lim = config.planner, config.limits
        under = min(float(under_mps), float(lim.speed_window_mps) - WINDOW_MARGIN_MPS)
        cfg = PccConfig(w1=float(p.w_fuel), w2=float(p.w_speed), cost=str(p.cost),
                        under_mps=max(under, 0.1), over_mps=float(p.dp_over_mps),
                        v_min=float(lim.min_speed_mps) + 0.2,
                        v_max=float(lim.max_speed_mps) - 0.2,
                        grid_edges=bool(p.pcc_grid_edges), tail_m=float(p.tail_m))
        return PccPlanner(model or PccVehicleModel(), route, config=cfg,
                          v_target=float(p.target_speed_mps))

    def _plan(self, t: float, store: object, v_now: float | None, s_now: float | None,
              v_target: float | None, la: LookAhead | None) -> Plan:
        s_now, v_now = planning_position(store, s_now, v_now, "PCC")
        vt = self.v_target if v_target is None else float(v_target)
        if not math.isfinite(vt):
            raise PlanningError(f"PCC: target speed is not finite: {vt}")
        if la is None:
            if self.route is None:
                raise PlanningError("PCC: no route and no look-ahead given")
            la = self.route.lookahead(float(s_now), self.config.n_points)
        la = la.head(self.config.n_points)
        if la.state not in (RouteState.ON_ROUTE, RouteState.NEAR_END):
            raise PlanningError(f"PCC: vehicle is off the route ({la.state.value})")
        theta = _segment_slopes(la)
        cfg = self.config
        # a look-ahead without the tail (a request drawn for the plan alone): the plan's
        # own horizon
        if theta.shape[0] not in (cfg.l_f, cfg.n_points) or not np.all(np.isfinite(theta)):
            raise PlanningError(f"PCC: look-ahead has {theta.shape[0]} points (expected "
                                f"{cfg.l_f} or {cfg.n_points}) or NaN")
        if cfg.cost == "time" and cfg.time_price_l_per_s is None:
            cfg = replace(cfg, time_price_l_per_s=self.prices.get(self.model, vt))
        plan = plan_pcc(self.model, cfg, theta, float(v_now), vt, t=float(t),
                        s_start=float(s_now), extra_info={"route_state": la.state.value})
        return head_plan(plan, cfg.l_f)


def head_plan(plan: Plan, n: int) -> Plan:
    """The plan's first ``n`` end points (a DP solved over a tail beyond them; its cost
    stays the whole horizon's, ``info["horizon_points"]`` says how long that was)."""
    if plan.s.shape[0] <= n:
        return plan
    return replace(plan, s=plan.s[:n].copy(), v=plan.v[:n].copy(), T=plan.T[:n].copy(),
                   S=plan.S[:n].copy(), f=plan.f[:n].copy(),
                   info={**plan.info, "horizon_points": int(plan.s.shape[0])})


def multipliers(n: int) -> np.ndarray:
    """``n`` multipliers of the mean-speed term in [-1, 1], dense in [0, 0.8] where the
    fuel/speed trade-off of a heavy truck lies (a few sparse ones elsewhere)."""
    if n <= 1:
        return np.zeros(1)
    if n < 8:
        return np.linspace(-1.0, 1.0, n)
    sparse = np.array([-1.0, -0.4, 0.9, 1.0])
    return np.sort(np.concatenate([sparse, np.linspace(0.0, 0.8, n - sparse.size)]))


def flat_time_price(model: DrivelineModel, v_target: float, ds: float = DS,
                    span: float = 1.5, dv: float = 0.25) -> float:
    """The price of time [L/s] at which holding ``v_target`` on a flat road is optimal
    in ``model``: with fuel per metre g(v), d/dv (g(v) + lambda / v) = 0 at v_t gives
    lambda = v_t^2 g'(v_t). g' is the median of the rising steps of g over v_t +/-
    ``span`` every ``dv``: a gear change makes g step down (the economy rule shifts up),
    and a local difference across it would price time at zero or below."""
    v = v_target + np.arange(-span, span + 0.5 * dv, dv)
    v = v[v > 1.0]
    tr = model.transitions(v, v, np.zeros(v.shape[0]), ds)
    g = np.asarray(tr.fuel_l, dtype=np.float64) / ds
    d = np.diff(g) / dv
    d = d[np.isfinite(d) & (d > 0.0)]
    lam = v_target * v_target * float(np.median(d)) if d.size else math.nan
    if not math.isfinite(lam) or lam <= 0.0:
        raise PlanningError(f"no positive price of time at {v_target:.2f} m/s in the model")
    return lam


class TimePrices:
    """:func:`flat_time_price` once per (target speed, mass): it costs a DP's worth of
    transitions (about 13 ms) and the target rarely changes between 50 m steps. Keyed on
    the target rounded to 1 mm/s and the model's mass; computed at the first target."""

    def __init__(self, ds: float = DS) -> None:
        self.ds = ds
        self._prices: dict[tuple[float, ...], float] = {}

    def get(self, model: DrivelineModel, v_target: float) -> float:
        key = (round(float(v_target), 3), *model_key(model))
        if key not in self._prices:
            self._prices[key] = flat_time_price(model, v_target, self.ds)
        return self._prices[key]


def _grid(model: DrivelineModel, cfg: PccConfig, v0: float, v_target: float,
          anchor: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The DPs' speed grid (through ``v0``, or ``anchor``), its per-stage penalty outside
    the window and the terminal cost per grid speed: the kinetic energy missing below the
    target, valued at ``terminal_g_per_kwh`` (no credit for ending faster: that would
    buy speed at the end of every receding horizon)."""
    lo, hi = cfg.window(v_target)
    vg = speed_grid(lo, hi, v0, cfg.n_speeds, anchor=anchor, edges=cfg.grid_edges)
    pen = cfg.under_penalty_per_mps * np.maximum(lo - vg, 0.0) \
        + cfg.under_penalty_per_mps * np.maximum(vg - hi, 0.0)
    term = np.zeros(vg.shape[0])
    if cfg.terminal_kinetic:
        c_ke = model.fuel_per_joule_l(cfg.terminal_g_per_kwh)
        term = cfg.w1 * c_ke * 0.5 * model.mass_kg * np.maximum(v_target ** 2 - vg ** 2, 0.0)
    return vg, pen, term


def member_problem(model: DrivelineModel, cfg: PccConfig, theta: np.ndarray, v0: float,
                   v_target: float, time_prices: tuple[float, ...] = (),
                   anchored: bool = False) -> tuple[np.ndarray, np.ndarray, DpProblem]:
    """The paper-cost DP's members on one look-ahead: the Lagrange multipliers
    (n_multipliers,), the quadratic tracking weight of every member (B,) and the problem
    (see :func:`paper_cost_members`). ``v0`` only places the grid (``anchored``: through
    the target instead, the same grid every step while ``v0`` is inside the window)."""
    vg, pen, term = _grid(model, cfg, v0, v_target,
                          anchor=float(v_target) if anchored else None)
    n = theta.shape[0]
    mus = multipliers(cfg.n_multipliers)
    kap = np.asarray(cfg.tracking_weights, dtype=np.float64)
    # members: the Lagrangian ones (linear in v, mu > 0 rewards speed), then ones that
    # track the target quadratically (they find the profiles near the target speed that
    # the linear relaxation jumps over)
    lams = np.asarray(time_prices, dtype=np.float64)
    a = np.concatenate([-cfg.w2 * mus / n, np.zeros(kap.size + lams.size)])
    q = np.concatenate([np.zeros(mus.size), kap, np.zeros(lams.size)])
    lam = np.concatenate([np.zeros(mus.size + kap.size), lams])
    terminal = np.broadcast_to(term, (a.shape[0], vg.shape[0]))
    pb = DpProblem(theta=np.asarray(theta, np.float64), v_grid=vg, a=a,
                   lam=lam, terminal=terminal, penalty=pen, w_fuel=cfg.w1,
                   ds=cfg.ds, max_dv=cfg.max_dv, accel_penalty=cfg.accel_penalty, q=q,
                   v_ref=float(v_target))
    return mus, q, pb


def paper_cost_members(model: DrivelineModel, cfg: PccConfig, theta: np.ndarray, v0: float,
                       v_target: float, time_prices: tuple[float, ...] = (),
                       cache: StageCache | None = None
                       ) -> tuple[np.ndarray, np.ndarray, Rollout]:
    """The paper-cost DP's members, solved in one pass and rolled out from ``v0``: the
    Lagrange multipliers (n_multipliers,), the quadratic tracking weight of every member
    (B,) and the rollouts (B members, l_f stages). Each member is a physically sensible
    3 km speed profile for a different trade of fuel against speed. ``time_prices``
    [L/s] add members after those that price time instead (``fuel + lambda dt``).
    With ``cache`` the grid goes through the target instead of the present speed (the
    same grid every step) and the stage transitions are kept for the next look-ahead."""
    mus, q, pb = member_problem(model, cfg, theta, v0, v_target, time_prices,
                                anchored=cache is not None)
    return mus, q, rollout(model, solve_dp(model, pb, cache=cache), v0)


def plan_pcc(model: DrivelineModel, cfg: PccConfig, theta: np.ndarray, v0: float,
             v_target: float, *, t: float = 0.0, s_start: float = 0.0,
             extra_info: dict[str, float | int | str] | None = None) -> Plan:
    """The PCC DP on one look-ahead: ``theta`` (l_f,) segment slopes [rad]."""
    if cfg.cost == "time":
        return plan_time_priced(model, cfg, theta, v0, v_target, t=t, s_start=s_start,
                                extra_info=extra_info)
    lo, hi = cfg.window(v_target)
    n = theta.shape[0]
    mus, q, ro = paper_cost_members(model, cfg, theta, v0, v_target)
    fuel = ro.fuel_l.sum(axis=1)
    mean_v = ro.v.mean(axis=1)
    dev = np.abs(mean_v - v_target)
    forced = (~ro.feasible).sum(axis=1)  # moves beyond full load (climb too steep)
    total = cfg.w1 * fuel + cfg.w2 * dev + ro.terminal + ro.penalty + 10.0 * cfg.w1 * forced
    total = np.where(np.isfinite(total), total, np.nan)
    ok = np.flatnonzero(np.isfinite(total))
    if ok.size == 0:
        raise PlanningError("PCC: no feasible speed profile on this look-ahead")
    ranking = ok[np.lexsort((ok, dev[ok], total[ok]))]
    best = int(ranking[0])
    ref = model.reference_torque_nm
    s = s_start + cfg.ds * np.arange(1, n + 1, dtype=np.float64)
    info: dict[str, float | int | str] = {
        "planner": "pcc", "mass_kg": float(model.mass_kg),
        "mu": float(mus[best]) if best < mus.size else math.nan,
        "kappa": float(q[best]),
        "terminal_l": float(ro.terminal[best]), "window_lo": lo, "window_hi": hi,
        "duration_s": float(ro.dt_s[best].sum()), "forced_moves": int(forced[best]),
    }
    if extra_info:
        info.update(extra_info)
    return Plan(
        t=float(t), s_start=float(s_start), v_start=float(v0), s=s, v=ro.v[best].copy(),
        T=100.0 * ro.torque_nm[best] / ref, S=ro.rpm[best].copy(), f=ro.fuel_l[best].copy(),
        v_target=float(v_target), index=best,
        cost=PlanCost(float(cfg.w1 * fuel[best] + cfg.w2 * dev[best]), float(cfg.w1 * fuel[best]),
                      float(cfg.w2 * dev[best]), float(fuel[best]), float(mean_v[best])),
        ranking=ranking, costs=total, n_candidates=int(total.shape[0]), info=info,
    )


def plan_time_priced(model: DrivelineModel, cfg: PccConfig, theta: np.ndarray, v0: float,
                     v_target: float, *, t: float = 0.0, s_start: float = 0.0,
                     extra_info: dict[str, float | int | str] | None = None) -> Plan:
    """The DP on one look-ahead with the oracle's cost: ``w1 fuel + lambda dt`` per stage,
    the kinetic energy missing below the target at the end valued at
    ``terminal_g_per_kwh``, the window and smoothness penalties of the paper-cost DP."""
    lo, hi = cfg.window(v_target)
    lam = (flat_time_price(model, v_target, cfg.ds) if cfg.time_price_l_per_s is None
           else float(cfg.time_price_l_per_s))
    vg, pen, term = _grid(model, cfg, v0, v_target)
    n = theta.shape[0]
    pb = DpProblem(theta=np.asarray(theta, np.float64), v_grid=vg, a=np.zeros(1),
                   lam=np.array([lam]), terminal=term[None, :], penalty=pen, w_fuel=cfg.w1,
                   ds=cfg.ds, max_dv=cfg.max_dv, accel_penalty=cfg.accel_penalty)
    ro = rollout(model, solve_dp(model, pb), v0)
    fuel = float(ro.fuel_l[0].sum())
    duration = float(ro.dt_s[0].sum())
    forced = int((~ro.feasible[0]).sum())
    total = cfg.w1 * fuel + lam * duration + float(ro.terminal[0]) + float(ro.penalty[0]) \
        + 10.0 * cfg.w1 * forced
    if not math.isfinite(total):
        raise PlanningError("PCC: no feasible speed profile on this look-ahead")
    ref = model.reference_torque_nm
    s = s_start + cfg.ds * np.arange(1, n + 1, dtype=np.float64)
    mean_v = float(ro.v[0].mean())
    info: dict[str, float | int | str] = {
        "planner": "pcc", "cost": "time", "mass_kg": float(model.mass_kg),
        "time_price": lam, "terminal_l": float(ro.terminal[0]), "window_lo": lo,
        "window_hi": hi, "duration_s": duration, "forced_moves": forced,
    }
    if extra_info:
        info.update(extra_info)
    return Plan(
        t=float(t), s_start=float(s_start), v_start=float(v0), s=s, v=ro.v[0].copy(),
        T=100.0 * ro.torque_nm[0] / ref, S=ro.rpm[0].copy(), f=ro.fuel_l[0].copy(),
        v_target=float(v_target), index=0,
        cost=PlanCost(total, cfg.w1 * fuel, lam * duration, fuel, mean_v),
        ranking=np.zeros(1, dtype=np.int64), costs=np.array([total]), n_candidates=1,
        info=info,
    )


def build_planner(config: Any, route: RouteTracker | None,
                  model: PccVehicleModel | None = None) -> PccPlanner:
    """The PCC planner for ``npc run --planner pcc`` (``GatewayCore``'s
    ``planner_factory``). The mass estimate is ``planner.pcc_mass_kg`` when the
    configuration has that key (the ECU's or the operator's estimate), else the nominal
    40 t; ``model`` overrides everything (evaluations fill it from their estimate)."""
    if model is None:
        mass = getattr(config.planner, "pcc_mass_kg", None)
        model = PccVehicleModel() if mass is None else PccVehicleModel(mass_kg=float(mass))
    return PccPlanner.from_gateway_config(config, route, model)
