"""Rule-based predictive cruise control (``pcc_rule``): the look-ahead cruise trucks ship.

What VECTO models as "Predictive Cruise Control" (the ADAS options of its user manual;
figures in ``../shared/docs/WORLD-FACTS.md``), as rules over the 3 km look-ahead:

* use case 1, crest: a downhill (a stretch where the truck, coasting at the set speed,
  would gain speed) begins within ``preview_crest_m`` (1,500 m). The truck coasts from the
  earliest point at which its own physics predicts that coasting keeps the speed at or
  above ``v_set - under`` (8 km/h) before the downhill and brings it back to the set
  speed by the downhill's end: the speed drops before the crest, the descent returns it.
* use case 2, dip: a downhill followed by a climb (within ``dip_window_m`` of its end)
  begins within ``preview_dip_m`` (1,000 m). The truck coasts from the earliest point at
  which coasting still lets the descent carry it to ``v_set + over`` (5 km/h) at the
  bottom: momentum for the climb instead of brake energy.
* in a downhill: coast, speed allowed up to ``v_set + over`` (above it: held there, i.e.
  the truck's brakes); after it the speed coasts back to the set speed, below the set
  speed the truck accelerates back to it (at most ``accel_mps2``), on the flat it holds
  the set speed.
* eco-roll: coasting only at or above ``eco_roll_min_mps`` (60 km/h). VECTO's eco-roll
  coasts in neutral; the gateway commands the engine (TSC1) and not the gearbox, so by
  default the rule predicts what a 0 % torque request does, coasting in gear with fuel
  cut on the engine's drag; ``eco_roll_neutral=True`` predicts neutral coasting (no
  engine drag, idle fuel) for a truck whose gearbox opens the clutch itself.

Its physics is the spec sheet's, the same knowledge as ``gateway.plan.pcc``: a
:class:`gateway.plan.pcc.PccVehicleModel` filled with the ECU's mass estimate, nominal
CdA and c_rr, standard air, the generic engine. Nothing of the plant's truth.

The plan is one profile (no candidates): speed and predicted torque / engine speed / fuel
per 50 m end point; ``T`` is exactly 0 % where the rule coasts, so the controller coasts
there. Every planned speed lies in ``[v_set - under, v_set + over]`` clipped to the
supervisor's absolute window ``[v_min, v_max]``. :class:`RulePccPlanner` has the planning
interface of ``gateway.plan.planner.Planner``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.features import DS, L_F
from gateway.plan.dp import RPM_PER_RAD_S
from gateway.plan.pcc import PccVehicleModel, PhysicsPlanner, planning_position
from gateway.plan.road import LookAhead, RouteState, RouteTracker
from gateway.plan.types import Plan, PlanCost, PlanningError

G = 9.80665
KMH = 1.0 / 3.6


@dataclass(frozen=True, slots=True)
class RulePccConfig:
    preview_crest_m: float = 1_500.0  # VECTO use case 1
    preview_dip_m: float = 1_000.0  # VECTO use case 2
    under_mps: float = 8.0 * KMH  # allowed speed decrease below the set speed
    over_mps: float = 5.0 * KMH  # allowed speed increase above it
    dip_window_m: float = 1_000.0  # a climb this close after a downhill makes it a dip
    climb_grade: float = 0.01  # a climb: grade at or above 1 %
    eco_roll_min_mps: float = 60.0 * KMH  # coasting only at or above this speed
    eco_roll_neutral: bool = False  # predict neutral coasting (gearbox) instead of in gear
    accel_mps2: float = 0.15  # acceleration back to the set speed
    gear_min_rpm: float = 950.0  # the highest gear at or above this engine speed
    v_min: float = 15.2  # inside the supervisor's absolute window (15..25 m/s)
    v_max: float = 24.8
    w1: float = 1.0  # plan cost (reported only: the rule does not optimise it)
    w2: float = 0.1
    l_f: int = L_F
    ds: float = DS

    def __post_init__(self) -> None:
        if not (self.preview_crest_m > 0 and self.preview_dip_m > 0 and self.ds > 0
                and self.under_mps >= 0 and self.over_mps >= 0 and self.accel_mps2 > 0
                and self.v_min < self.v_max and self.l_f >= 1):
            raise ValueError(f"invalid RulePccConfig: {self}")

    def window(self, v_set: float) -> tuple[float, float]:
        lo = max(self.v_min, v_set - self.under_mps)
        hi = min(self.v_max, v_set + self.over_mps)
        if hi < lo:
            raise PlanningError(f"pcc_rule: empty speed window around {v_set:.2f} m/s")
        return lo, hi


class RulePhysics:
    """The spec-sheet longitudinal physics the rule predicts with (plain floats: called
    a few thousand times per plan)."""

    def __init__(self, model: PccVehicleModel, cfg: RulePccConfig) -> None:
        self.m = float(model.mass_kg)
        self.m_eq = self.m * float(model.rotating_mass_factor)
        self.c_rr = float(model.c_rr)
        self.k_air = 0.5 * float(model.air_density) * float(model.cda_m2)
        self.r = float(model.wheel_radius_m)
        self.eta = float(model.driveline_efficiency)
        self.p_aux = 1000.0 * float(model.aux_power_kw)
        self.ratios = [g * float(model.axle_ratio) for g in model.gear_ratios]
        self.engine = model.engine
        self.density = float(model.fuel_density_kg_m3)
        self.cfg = cfg

    def resist(self, v: float, theta: float) -> float:
        """Road load [N]: rolling, grade and air."""
        return self.m * G * (self.c_rr * math.cos(theta) + math.sin(theta)) \
            + self.k_air * v * v

    def gear(self, v: float) -> float:
        """Overall ratio: the highest gear at or above ``gear_min_rpm``."""
        for ratio in reversed(self.ratios):
            if self.rpm(v, ratio) >= self.cfg.gear_min_rpm:
                return ratio
        return self.ratios[0]

    def rpm(self, v: float, ratio: float) -> float:
        return max(v, 0.1) / self.r * ratio * RPM_PER_RAD_S

    def coast_force(self, v: float, theta: float) -> float:
        """Net force [N] when coasting: road load, plus the engine's drag and the
        auxiliaries' load through the driveline in gear (fuel cut), or neither in neutral."""
        f = -self.resist(v, theta)
        if not self.cfg.eco_roll_neutral:
            ratio = self.gear(v)
            n = self.rpm(v, ratio)
            drag_nm = float(self.engine.drag(n)) - self.p_aux / (n / RPM_PER_RAD_S)
            f += drag_nm * ratio * self.eta / self.r
        return f

    def max_traction(self, v: float) -> tuple[float, float]:
        """(force [N], ratio) at full load in the best gear for pulling at ``v``."""
        best = (0.0, self.ratios[-1])
        for ratio in self.ratios:
            n = self.rpm(v, ratio)
            if not (self.engine.idle_rpm <= n <= self.engine.max_rpm):
                continue
            tq = float(self.engine.full_load(n)) - self.p_aux / (n / RPM_PER_RAD_S)
            f = tq * ratio * self.eta / self.r
            if f > best[0]:
                best = (f, ratio)
        return best

    def next_speed(self, v0: float, force: float, ds: float) -> float:
        return math.sqrt(max(v0 * v0 + 2.0 * ds * force / self.m_eq, 0.01))

    def traction(self, v0: float, v1: float, theta: float, ds: float
                 ) -> tuple[float, float, float, float]:
        """Driving from ``v0`` to ``v1`` over ``ds`` (capped by full load): -> (v1 reached,
        engine torque [Nm], engine speed [rpm], fuel [L])."""
        vm = 0.5 * (v0 + v1)
        need = self.m_eq * (v1 * v1 - v0 * v0) / (2.0 * ds) + self.resist(vm, theta)
        f_max, r_max = self.max_traction(vm)
        if need > f_max:
            v1 = self.next_speed(v0, f_max - self.resist(v0, theta), ds)
            vm = 0.5 * (v0 + v1)
            need, ratio = f_max, r_max
        else:
            ratio = self.gear(vm)
        n = self.rpm(vm, ratio)
        if need <= 0.0:  # holding speed downhill: no fuel (the rest braked)
            return v1, 0.0, n, 0.0
        tq = need * self.r / (ratio * self.eta) + self.p_aux / (n / RPM_PER_RAD_S)
        if tq > float(self.engine.full_load(n)):  # too much for this gear: shift down
            for ratio in sorted(r for r in self.ratios if r <= r_max):  # highest first
                n = self.rpm(vm, ratio)
                tq = need * self.r / (ratio * self.eta) + self.p_aux / (n / RPM_PER_RAD_S)
                if n <= self.engine.max_rpm and tq <= float(self.engine.full_load(n)):
                    break
        dt = ds / max(vm, 0.1)
        fuel = float(self.engine.fuel_gph(n, tq)) * dt / 3600.0 / self.density
        return v1, tq, n, fuel

    def coast_fuel(self, v0: float, v1: float, ds: float) -> float:
        """Fuel [L] of a coasting stage: none in gear (cut), idle in neutral."""
        if not self.cfg.eco_roll_neutral:
            return 0.0
        dt = ds / max(0.5 * (v0 + v1), 0.1)
        idle = self.engine.idle_rpm
        return float(self.engine.fuel_gph(idle, self.p_aux / (idle / RPM_PER_RAD_S))) \
            * dt / 3600.0 / self.density


@dataclass(frozen=True, slots=True)
class _Event:
    """The next downhill ahead and what the rule asks of a coast into it."""

    start: int  # first downhill stage
    end: int  # one past its last stage
    dip: bool  # a climb follows (use case 2)
    v_end_min: float  # speed a coast must reach by ``end``


def downhill_stages(phys: RulePhysics, theta: np.ndarray, v_set: float) -> np.ndarray:
    """Stages where the truck coasting at the set speed would gain speed."""
    return np.array([phys.coast_force(v_set, float(th)) > 0.0 for th in theta], dtype=bool)


def next_event(i: int, down: np.ndarray, theta: np.ndarray, cfg: RulePccConfig,
               v_set: float, hi: float) -> _Event | None:
    """The downhill the rule prepares for at stage ``i`` (None: none within its preview)."""
    n = down.shape[0]
    ahead = np.flatnonzero(down[i:])
    if ahead.size == 0:
        return None
    a = i + int(ahead[0])
    b = a
    while b < n and down[b]:
        b += 1
    w = round(cfg.dip_window_m / cfg.ds)
    dip = bool(np.any(np.tan(theta[b:b + w]) >= cfg.climb_grade))
    dist = (a - i) * cfg.ds
    if dist > (cfg.preview_dip_m if dip else cfg.preview_crest_m):
        return None
    return _Event(a, b, dip, hi if dip else v_set)


def coast_ok(phys: RulePhysics, theta: np.ndarray, i: int, v: float, ev: _Event,
             lo: float, hi: float, cfg: RulePccConfig) -> bool:
    """Does coasting from stage ``i`` at speed ``v`` keep to ``lo`` before the downhill
    and reach ``ev.v_end_min`` by its end (speed held at ``hi`` in the descent)?"""
    for j in range(i, ev.end):
        if v < cfg.eco_roll_min_mps:
            return False
        v = min(phys.next_speed(v, phys.coast_force(v, float(theta[j])), cfg.ds), hi)
        if j < ev.start and v < lo:
            return False
    return v >= ev.v_end_min - 1e-6


def rule_profile(phys: RulePhysics, cfg: RulePccConfig, theta: np.ndarray, v0: float,
                 v_set: float) -> dict[str, np.ndarray]:
    """The rule run forward over the look-ahead from ``v0``: per stage the end speed,
    engine torque [Nm], engine speed [rpm], fuel [L] and whether it coasts."""
    lo, hi = cfg.window(v_set)
    n = theta.shape[0]
    down = downhill_stages(phys, theta, v_set)
    out = {k: np.zeros(n) for k in ("v", "tq", "rpm", "fuel")}
    coast = np.zeros(n, dtype=bool)
    v = float(v0)
    for i in range(n):
        th = float(theta[i])
        ev = None if down[i] else next_event(i, down, theta, cfg, v_set, hi)
        # coast: in a descent; towards one the rule prepares for; or back down to the set
        # speed from above it (never below it then)
        free = bool(down[i]) or (ev is not None and coast_ok(phys, theta, i, v, ev, lo, hi,
                                                              cfg))
        glide = v >= cfg.eco_roll_min_mps and (free or v > v_set + 1e-6)
        if glide:
            v1 = phys.next_speed(v, phys.coast_force(v, th), cfg.ds)
            if not free:
                v1 = max(v1, min(v, v_set))
            v1 = min(v1, hi)
            out["fuel"][i] = phys.coast_fuel(v, v1, cfg.ds)
            out["rpm"][i] = phys.rpm(0.5 * (v + v1), phys.gear(0.5 * (v + v1)))
            coast[i] = True
        else:
            want = min(v_set, math.sqrt(v * v + 2.0 * cfg.ds * cfg.accel_mps2)) \
                if v <= v_set else v_set
            v1, tq, rpm, fuel = phys.traction(v, want, th, cfg.ds)
            out["tq"][i], out["rpm"][i], out["fuel"][i] = tq, rpm, fuel
        out["v"][i] = v1
        v = v1
    out["coast"] = coast
    return out


def plan_rule(model: PccVehicleModel, cfg: RulePccConfig, theta: np.ndarray, v0: float,
              v_set: float, *, t: float = 0.0, s_start: float = 0.0,
              extra_info: dict[str, float | int | str] | None = None) -> Plan:
    """The rule's plan on one look-ahead: ``theta`` (l_f,) segment slopes [rad]."""
    theta = np.asarray(theta, dtype=np.float64)
    if theta.ndim != 1 or theta.shape[0] < 1 or not np.all(np.isfinite(theta)):
        raise PlanningError("pcc_rule: look-ahead slopes missing or not finite")
    if not (math.isfinite(v0) and math.isfinite(v_set)):
        raise PlanningError(f"pcc_rule: speed not finite (v0 {v0}, set {v_set})")
    lo, hi = cfg.window(v_set)
    phys = RulePhysics(model, cfg)
    prof = rule_profile(phys, cfg, theta, float(v0), float(v_set))
    v = np.clip(prof["v"], lo, hi)
    n = theta.shape[0]
    fuel = float(prof["fuel"].sum())
    dev = abs(float(v.mean()) - v_set)
    total = cfg.w1 * fuel + cfg.w2 * dev
    info: dict[str, float | int | str] = {
        "planner": "pcc_rule", "mass_kg": float(model.mass_kg), "window_lo": lo,
        "window_hi": hi, "coast_stages": int(prof["coast"].sum()),
        "clipped_stages": int(np.count_nonzero(v != prof["v"])),
    }
    if extra_info:
        info.update(extra_info)
    return Plan(
        t=float(t), s_start=float(s_start), v_start=float(v0),
        s=s_start + cfg.ds * np.arange(1, n + 1, dtype=np.float64), v=v,
        T=100.0 * prof["tq"] / model.reference_torque_nm, S=prof["rpm"], f=prof["fuel"],
        v_target=float(v_set), index=0,
        cost=PlanCost(total, cfg.w1 * fuel, cfg.w2 * dev, fuel, float(v.mean())),
        ranking=np.zeros(1, dtype=np.int64), costs=np.array([total]), n_candidates=1,
        info=info,
    )


class RulePccPlanner(PhysicsPlanner):
    """Rule-based PCC with the interface of ``gateway.plan.planner.Planner``."""

    name = "pcc_rule"

    def __init__(self, model: PccVehicleModel, route: RouteTracker | None = None, *,
                 config: RulePccConfig | None = None, v_target: float = 22.0) -> None:
        super().__init__(model, route, config or RulePccConfig(), v_target)

    @staticmethod
    def from_gateway_config(config: Any, route: RouteTracker | None,
                            model: PccVehicleModel | None = None) -> RulePccPlanner:
        """From ``gateway.service.config.GatewayConfig`` (target speed and limits; the
        allowed decrease kept inside the supervisor's speed window)."""
        p, lim = config.planner, config.limits
        base = RulePccConfig()
        window = float(lim.speed_window_mps) - 0.3
        cfg = RulePccConfig(under_mps=min(base.under_mps, window),
                            over_mps=min(base.over_mps, window),
                            v_min=float(lim.min_speed_mps) + 0.2,
                            v_max=float(lim.max_speed_mps) - 0.2,
                            w1=float(p.w_fuel), w2=float(p.w_speed))
        return RulePccPlanner(model or PccVehicleModel(), route, config=cfg,
                              v_target=float(p.target_speed_mps))

    def _plan(self, t: float, store: object, v_now: float | None, s_now: float | None,
              v_target: float | None, la: LookAhead | None) -> Plan:
        s, v = planning_position(store, s_now, v_now, "pcc_rule")
        vt = self.v_target if v_target is None else float(v_target)
        if not math.isfinite(vt):
            raise PlanningError(f"pcc_rule: target speed is not finite: {vt}")
        if la is None:
            if self.route is None:
                raise PlanningError("pcc_rule: no route and no look-ahead given")
            la = self.route.lookahead(s)
        la = la.head(self.config.l_f)
        if la.state not in (RouteState.ON_ROUTE, RouteState.NEAR_END):
            raise PlanningError(f"pcc_rule: vehicle is off the route ({la.state.value})")
        dz = np.diff(np.asarray(la.z, dtype=np.float64))
        theta = np.arctan(dz / np.diff(np.asarray(la.s, dtype=np.float64)))
        if theta.shape[0] != self.config.l_f:
            raise PlanningError("pcc_rule: look-ahead has the wrong length")
        return plan_rule(self.model, self.config, theta, v, vt, t=float(t), s_start=s,
                         extra_info={"route_state": la.state.value})


def build_planner(config: Any, route: RouteTracker | None,
                  model: PccVehicleModel | None = None) -> RulePccPlanner:
    """The rule-based PCC as ``GatewayCore``'s ``planner_factory``; the mass estimate as
    in ``gateway.plan.pcc.build_planner`` (``planner.pcc_mass_kg``, else 40 t)."""
    if model is None:
        mass = getattr(config.planner, "pcc_mass_kg", None)
        model = PccVehicleModel() if mass is None else PccVehicleModel(mass_kg=float(mass))
    return RulePccPlanner.from_gateway_config(config, route, model)
