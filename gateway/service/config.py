"""Gateway configuration: a TOML file plus CLI overrides, validated at start.

Every key has a type, a default and a reason. An invalid value fails at start with a
``ConfigError`` naming the key and what was expected, never later mid-drive.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from gateway.errors import ConfigError


@dataclass(frozen=True, slots=True)
class BusConfig:
    interface: str = "virtual"  # python-can interface; "socketcan" on a vehicle
    channel: str = "npc0"  # "can0" on a vehicle
    bitrate: int | None = None  # 250000 or 500000 on J1939 trucks (socketcan sets it via ip)
    kwargs: dict[str, Any] = field(default_factory=dict)  # extra python-can bus kwargs


@dataclass(frozen=True, slots=True)
class IdentityConfig:
    source_address: int = 0x27  # our preferred J1939 SA (0x27 = "management computer #1")
    name_identity: int = 0x1234  # NAME identity number (21 bits)
    name_manufacturer: int = 0x7FF  # NAME manufacturer code (11 bits); 0x7FF = reserved/dev
    name_function: int = 0x1C  # NAME function (8 bits)
    name_industry_group: int = 1  # 1 = on-highway
    arbitrary_address_capable: bool = True  # may move to another SA when we lose a contest


@dataclass(frozen=True, slots=True)
class TrustSection:
    """The [trust] section; turned into ``gateway.j1939.trust.TrustConfig`` by the core."""

    engine: tuple[int, ...] = (0x00,)  # SAs trusted for EEC1/EEC2/LFE1/EC1
    transmission: tuple[int, ...] = (0x03,)  # SAs trusted for ETC2
    # SAs trusted for CCVS1 (0x31: the cab controller sends the brake/clutch switches)
    vehicle_speed: tuple[int, ...] = (0x00, 0x0B, 0x17, 0x31)
    distance: tuple[int, ...] = (0x00, 0x17, 0xEE)  # SAs trusted for VDHR
    # SAs trusted for EBC1 (brake pedal, ABS, EBS brake switch): brakes, engine, cab
    brakes: tuple[int, ...] = (0x0B, 0x00, 0x31)
    retarder: tuple[int, ...] = (0x0F, 0x10, 0x29)  # SAs trusted for ERC1


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    # "npc" (neural), "pcc" (physics DP baseline) or "pcc_rule" (rule-based, VECTO-style)
    planner: str = "npc"
    # the mass estimate of PCC and of NPC's physics seeds (the operator's); replaced by the
    # ECU's own (CVW on the bus) while that is fresh, when mass_from_bus
    pcc_mass_kg: float = 40000.0
    mass_from_bus: bool = True
    model_dir: str = ""  # directory with the ONNX files; empty = shipped model
    route: str = ""  # route file (CSV s,z or s,altitude [,speed_limit]); empty = none (passive)
    route_offset_m: float = 0.0  # route distance at the gateway's start (trip distance 0)
    route_start_odometer_m: float = -1.0  # odometer (VDHR) at the route's start; < 0 = unused
    target_speed_mps: float = 22.0  # user target speed [m/s]
    w_fuel: float = 1.0  # cost weight of fuel (w1)
    w_speed: float = 0.1  # cost weight of |mean(v) - v_target| (w2)
    # candidates within this share of the best cost count as equally good; of those the
    # one nearest the target speed point by point is driven (0 = the plain arg-min)
    indifference: float = 0.005
    # price of time [L/s] in the cost instead of the mean-speed term: C = w1 sum(f) +
    # time_price x duration over the look-ahead (0 = the paper's cost)
    time_price: float = 0.0
    # derive the price of time each step from the model's own flat-road fuel curve at the
    # target (gateway.plan.planner.PlanStepConfig.time_price_auto); overrides time_price
    time_price_auto: bool = False
    # the planners' cost over the look-ahead: "paper" (w_fuel fuel + w_speed |mean v -
    # v_t|) or "time" (fuel + a price of time from the planner's own flat-road fuel curve
    # at the target: the oracle's cost on the look-ahead instead of the whole route)
    cost: str = "time"
    # add the physics seeds to the sampled candidates (gateway.plan.seeds: the profiles
    # of the spec-sheet DP's cost members, with the mass pcc_mass_kg): the model ranks
    # them with the rest; false = the paper's candidate family alone
    physics_seeds: bool = True
    # how far below the target the physics seeds' DP may let the speed fall [m/s], at
    # most limits.speed_window_mps - 0.3 (gateway.plan.pcc.WINDOW_MARGIN_MPS, the
    # oracle's margin too; PCC's own DP keeps 2.5)
    seed_under_mps: float = 2.5
    # the physics seeds are also drawn at the reported mass x (1 -/+ this): the profiles
    # of a lighter and a heavier truck (the ECU's estimate is off by 8.5 % on average);
    # 0 = the reported mass only. 0.1: at K=1 NPC's cost 0.04 % below PCC's instead of
    # level, at K=0 unchanged (docs/EVALUATION.md, "Seeds at three masses")
    seed_mass_spread: float = 0.1
    # the physics seeds' DP holds the window's edges as grid speeds (PccConfig.grid_edges:
    # target + over_mps, target - seed_under_mps): seeds ride a descent at the top of the
    # window and a crest at its floor instead of up to a grid spacing inside. Off: the
    # instrument's family gap 0.49 -> 0.42 %, but the trip's fuel level (K=1 +0.03 ->
    # 0.00 %, K=0 +0.10 -> +0.08 % against PCC) at an eighth more hand-backs
    # (docs/EVALUATION.md, "The window's edges on the seeds' grid")
    seed_grid_edges: bool = False
    # the same for the PCC baseline's own DP (npc run --planner pcc, Table II's pcc):
    # off, so that the baseline is the one every table measured
    pcc_grid_edges: bool = False
    # the PCC planner's DP (npc run --planner pcc; Table II's pcc and pcc_truth) looks
    # this far beyond the plan's 3 km [m] (the route is known; planning requests carry
    # the longer look-ahead): it solves over the whole of it and drives the first 3 km,
    # so the speed it ends them with is worth what the road after them makes of it, not
    # the kinetic energy below the target alone. NPC plans on the 3 km alone. 0 = the
    # 3 km look-ahead. Off: with the true physics a 3 km tail saved nothing at K=1
    # (docs/EVALUATION.md, "The baseline with the edges, and looking past 3 km")
    tail_m: float = 0.0
    # within the indifference band: "target" (the candidate nearest the target speed) or
    # "physics" (the cheapest by the physics seeds' spec-sheet model: a second opinion)
    band_tiebreak: str = "physics"
    # cost "time": the price of time follows the trip's schedule (seconds behind driving
    # at the target, over this many seconds: gateway.plan.planner.Schedule); 0 = off
    schedule_tau_s: float = 0.0
    # what that schedule is: "target" (driving at the target speed) or "cruise" (when
    # the truck's own cruise control would arrive with the target as its set speed: it
    # rides above the set speed on descents; gateway.plan.arrival, in the seed model's
    # physics). "cruise" needs cost "time", the physics seeds and schedule_tau_s > 0
    arrival: str = "target"
    # the truck's downhill speed control brakes above its set speed + this [m/s] (5 km/h):
    # the "cruise" schedule's physics, and the controller's overspeed guard, which cuts
    # the request from 0.15 m/s below it (gateway.control.controller)
    cruise_overspeed_mps: float = 5.0 / 3.6
    # the schedule at the look-ahead's end on every candidate's own time: each second a
    # candidate would leave the trip behind its schedule there costs this x the price of
    # time more (gateway.plan.optimize.Arrival); 0 = off. Needs cost "time"
    arrival_price: float = 0.0
    # NPC ranks candidates by (1 - w) x the model's fuel + w x the physics seeds' spec-sheet
    # fuel at the mass estimate (gateway.plan.planner.PlanStepConfig.physics_weight): a
    # grey-box blend; 0 = the model alone. Needs physics_seeds
    physics_weight: float = 0.0
    # the plan's torque and engine speed, the controller's feed-forward and its cue to
    # coast: "model" (NPC's prediction) or "physics" (the physics seeds' spec-sheet model
    # at the mass estimate, where it can drive the segment: the model's torque feeds a
    # fifth of the coasting a plan means, docs/EVALUATION.md "The feed-forward"). Needs
    # physics_seeds
    feedforward: str = "physics"
    # the physics seeds' model takes the truck's mass and rolling resistance fitted from
    # this trip's own past (gateway.plan.roadload: the engine's work per 50 m against
    # what the speed and slope took) instead of the spec sheet's at the mass estimate;
    # its seeds, feed-forward, tie-break and price of time follow. Needs physics_seeds.
    # Off: at K=1 it saved no fuel and its seeds were worse in the truth
    # (docs/EVALUATION.md, "The trip's road load")
    road_load: bool = False
    # the physics seeds' model picks its gears by a shift rule fitted to the gears the
    # truck's own gearbox chose on this trip (gateway.plan.shiftfit: engine speed over
    # road speed per 50 m against the load), refitted every km, instead of the spec
    # sheet's generic AMT rule; its seeds, feed-forward, tie-break and price of time
    # follow. Needs physics_seeds. On: at K=1 the same fuel as PCC with fewer hand-backs,
    # at K=0 0.15 % ahead of it, the instrument's family gap 0.58 -> 0.51 %
    # (docs/EVALUATION.md, "The truck's gear choice")
    shift_fit: bool = True
    # candidates per anchor bound: x^2 sampled futures (plus the physics seeds, ~50). 10,
    # not the paper's 20: chosen by the 25 ms planning budget as the planner process runs
    # it (`npc bench plan --gateway`, one onnxruntime thread: p99 18-20 ms against 33-38
    # at 15); with the seeds at three masses the full Table II drives to the same fuel at
    # 10, 12 and 15 (docs/EVALUATION.md, "The planning step as the gateway runs it")
    x: int = 10
    v_d: float = 2.0  # speed bound half-width at anchors 1 and 2 [m/s]
    # the sampled candidates go at most this far above the target [m/s]: the truck's
    # downhill speed control brakes with the retarder above set + 5 km/h (1.39 m/s),
    # which wastes the energy and makes the supervisor hand back; 3.0 = the symmetric
    # window of the paper. The physics seeds' and the PCC baseline's DP have their own,
    # dp_over_mps. 1.1 (the lines alone): 0.08 / 0.13 % below PCC's cost at K=1 / K=0
    # (0.03 / 0.10 at 1.3), not shipped until PCC is measured at the same margin
    # (docs/EVALUATION.md, "A wider margin to the retarder")
    over_mps: float = 1.3
    # the same margin for the DP planners [m/s]: the physics seeds' DP and the PCC
    # baseline's (npc run --planner pcc; Table II's pcc and pcc_truth), both built by
    # gateway.plan.pcc.PccPlanner.from_gateway_config
    dp_over_mps: float = 1.3
    # plan from where the last plan said the truck should be (its speed at the present
    # distance) while the measured speed is within this of it, so a lag becomes a tracking
    # error the controller closes instead of the start of a new, lower plan; 0 = always
    # from the measured speed
    continuity_band_mps: float = 1.0
    plan_timeout_s: float = 1.5  # a planning step taking longer than this is a failure
    max_plan_age_s: float = 5.0  # a plan older than this disengages (~2 steps at 22 m/s)
    # "onnx" (the model in model_dir) or "test-double" (gateway.plan.testing physics stand-in,
    # for tests and demos without a shipped model; always reported as such)
    predictor: str = "onnx"
    predictor_threads: int = 1  # onnxruntime intra-op threads (leave a core to the sender)


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    min_speed_mps: float = 15.0  # never plan or hold below this
    max_speed_mps: float = 25.0  # never plan or hold above this
    speed_window_mps: float = 3.0  # allowed deviation around target before disengaging
    max_torque_pct: float = 100.0  # upper bound of any torque request [%]
    min_torque_pct: float = 0.0  # lower bound (0 = coast on drag, no negative request)
    max_torque_rate_pct_per_10ms: float = 2.0  # rate limit of requested torque
    stale_timeout_s: float = 0.1  # EEC1/CCVS1 older than this disengage
    reengage_after_s: float = 2.0  # conditions clear for this long before re-engaging


@dataclass(frozen=True, slots=True)
class RecordingConfig:
    path: str = ""  # MCAP output path or directory ("" = no recording)
    rotate_mb: int = 512  # start a new file after this many MB
    vehicle_id: str = "truck-0"  # stored in the recording's metadata


@dataclass(frozen=True, slots=True)
class RuntimeConfig:
    sender_rt_priority: int = 50  # SCHED_FIFO priority of the 10 ms TSC1 sender (0 = off)
    helper_rt_priority: int = 10  # the gateway's other threads (0 = off); needs CAP_SYS_NICE
    planner_process: bool = True  # plan in a separate process (False: a thread, GIL shared)


@dataclass(frozen=True, slots=True)
class GatewayConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    identity: IdentityConfig = field(default_factory=IdentityConfig)
    trust: TrustSection = field(default_factory=TrustSection)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def validate(self) -> GatewayConfig:
        _check(0 <= self.identity.source_address <= 253, "identity.source_address",
               "an address 0..253", self.identity.source_address)
        for section in ("engine", "transmission", "vehicle_speed", "distance", "brakes",
                        "retarder"):
            for sa in getattr(self.trust, section):
                _check(0 <= sa <= 255, f"trust.{section}", "addresses 0..255", sa)
        p, lim = self.planner, self.limits
        _check(p.planner in ("npc", "pcc", "pcc_rule"), "planner.planner",
               '"npc", "pcc" or "pcc_rule"', p.planner)
        _check(lim.min_speed_mps < lim.max_speed_mps, "limits.min_speed_mps",
               "less than limits.max_speed_mps", lim.min_speed_mps)
        _check(lim.min_speed_mps <= p.target_speed_mps <= lim.max_speed_mps,
               "planner.target_speed_mps", f"{lim.min_speed_mps}..{lim.max_speed_mps} m/s",
               p.target_speed_mps)
        _check(p.cost in ("paper", "time"), "planner.cost", '"paper" or "time"', p.cost)
        _check(p.band_tiebreak in ("target", "physics"), "planner.band_tiebreak",
               '"target" or "physics"', p.band_tiebreak)
        _check(0 <= p.schedule_tau_s <= 3600, "planner.schedule_tau_s", "0..3600 s",
               p.schedule_tau_s)
        _check(p.arrival in ("target", "cruise"), "planner.arrival", '"target" or "cruise"',
               p.arrival)
        if p.arrival == "cruise":
            _check(p.cost == "time" and p.physics_seeds
                   and (p.schedule_tau_s > 0 or p.arrival_price > 0),
                   "planner.arrival", 'cost "time", physics_seeds and schedule_tau_s > 0 '
                   'or arrival_price > 0 with "cruise"',
                   (p.cost, p.physics_seeds, p.schedule_tau_s, p.arrival_price))
        _check(0 <= p.arrival_price <= 20, "planner.arrival_price", "0..20", p.arrival_price)
        if p.arrival_price > 0:
            _check(p.cost == "time", "planner.arrival_price", 'cost "time" (a price of time '
                   'to scale)', p.cost)
        _check(0 <= p.physics_weight <= 1, "planner.physics_weight", "0..1", p.physics_weight)
        if p.physics_weight > 0:
            _check(p.physics_seeds, "planner.physics_weight", "physics_seeds = true (the "
                   "spec-sheet model to blend)", p.physics_seeds)
        _check(p.feedforward in ("model", "physics"), "planner.feedforward",
               '"model" or "physics"', p.feedforward)
        if p.feedforward == "physics":
            _check(p.physics_seeds, "planner.feedforward", "physics_seeds = true (the "
                   "spec-sheet model)", p.physics_seeds)
        if p.road_load:
            _check(p.physics_seeds, "planner.road_load", "physics_seeds = true (the "
                   "spec-sheet model to fit)", p.physics_seeds)
        if p.shift_fit:
            _check(p.physics_seeds, "planner.shift_fit", "physics_seeds = true (the "
                   "spec-sheet model whose shift rule is fitted)", p.physics_seeds)
        _check(0 <= p.cruise_overspeed_mps <= 5, "planner.cruise_overspeed_mps", "0..5 m/s",
               p.cruise_overspeed_mps)
        _check(1 <= p.x <= 40, "planner.x", "1..40", p.x)
        _check(0 <= p.seed_mass_spread <= 0.3, "planner.seed_mass_spread", "0..0.3",
               p.seed_mass_spread)
        _check(0.5 <= p.seed_under_mps <= 5.0, "planner.seed_under_mps", "0.5..5 m/s",
               p.seed_under_mps)
        _check(10_000 <= p.pcc_mass_kg <= 60_000, "planner.pcc_mass_kg", "10000..60000 kg",
               p.pcc_mass_kg)
        _check(0 < p.v_d <= 10, "planner.v_d", "0 < v_d <= 10 m/s", p.v_d)
        _check(0 <= p.tail_m <= 20_000, "planner.tail_m", "0..20000 m", p.tail_m)
        _check(0 <= p.over_mps <= 10, "planner.over_mps", "0..10 m/s", p.over_mps)
        _check(0 <= p.dp_over_mps <= 10, "planner.dp_over_mps", "0..10 m/s", p.dp_over_mps)
        _check(0 <= p.indifference < 0.2, "planner.indifference", "0 <= x < 0.2",
               p.indifference)
        _check(0 <= p.time_price < 1.0, "planner.time_price", "0 <= x < 1 L/s", p.time_price)
        _check(0 <= p.continuity_band_mps <= 5, "planner.continuity_band_mps", "0..5 m/s",
               p.continuity_band_mps)
        _check(0 < p.plan_timeout_s <= 10, "planner.plan_timeout_s", "0 < t <= 10 s",
               p.plan_timeout_s)
        _check(p.plan_timeout_s < p.max_plan_age_s <= 60, "planner.max_plan_age_s",
               "planner.plan_timeout_s < t <= 60 s", p.max_plan_age_s)
        _check(p.predictor in ("onnx", "test-double"), "planner.predictor",
               '"onnx" or "test-double"', p.predictor)
        _check(1 <= p.predictor_threads <= 16, "planner.predictor_threads", "1..16",
               p.predictor_threads)
        _check(p.route_offset_m == p.route_offset_m, "planner.route_offset_m", "a number",
               p.route_offset_m)
        _check(p.w_fuel >= 0 and p.w_speed >= 0, "planner.w_fuel/w_speed", "weights >= 0",
               (p.w_fuel, p.w_speed))
        _check(-125 <= lim.min_torque_pct < lim.max_torque_pct <= 125, "limits.max_torque_pct",
               "-125 <= min_torque_pct < max_torque_pct <= 125", lim.max_torque_pct)
        _check(lim.max_torque_rate_pct_per_10ms > 0, "limits.max_torque_rate_pct_per_10ms",
               "a positive rate", lim.max_torque_rate_pct_per_10ms)
        _check(0 < lim.stale_timeout_s <= 1.0, "limits.stale_timeout_s", "0 < t <= 1 s",
               lim.stale_timeout_s)
        rt = self.runtime
        for key in ("sender_rt_priority", "helper_rt_priority"):
            _check(0 <= getattr(rt, key) <= 99, f"runtime.{key}", "0..99 (0 = off)",
                   getattr(rt, key))
        _check(rt.helper_rt_priority < rt.sender_rt_priority or rt.sender_rt_priority == 0,
               "runtime.helper_rt_priority", "below runtime.sender_rt_priority",
               rt.helper_rt_priority)
        return self


def _check(ok: bool, key: str, expected: str, got: object) -> None:
    if not ok:
        raise ConfigError(f"invalid configuration {key}: expected {expected}, got {got!r}")


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in known:
            raise ConfigError(f"unknown configuration key {name!r}: expected one of "
                              f"{', '.join(sorted(known))}")
        default = getattr(cls(), key)
        if hasattr(default, "__dataclass_fields__"):
            if not isinstance(value, dict):
                raise ConfigError(f"invalid configuration {name}: expected a table, "
                                  f"got {value!r}")
            kwargs[key] = _build(type(default), value, f"{name}.")
        else:
            kwargs[key] = _coerce(name, default, value)
    return cls(**kwargs)


def _coerce(name: str, default: Any, value: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"invalid configuration {name}: expected true/false, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list) or not all(isinstance(v, int) for v in value):
            raise ConfigError(f"invalid configuration {name}: expected a list of integers, "
                              f"got {value!r}")
        return tuple(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"invalid configuration {name}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, int) or default is None:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"invalid configuration {name}: expected an integer, "
                              f"got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"invalid configuration {name}: expected a string, got {value!r}")
        return value
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise ConfigError(f"invalid configuration {name}: expected a table, got {value!r}")
        return dict(value)
    raise ConfigError(f"invalid configuration {name}: unsupported value {value!r}")


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None
                ) -> GatewayConfig:
    """Load ``path`` (TOML) and apply dotted ``overrides`` such as {"bus.channel": "can0"}."""
    data: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError as exc:
            raise ConfigError(f"configuration file not found: {path}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"configuration file {path} is not valid TOML: {exc}") from exc
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return _build(GatewayConfig, data, "").validate()


def with_target(config: GatewayConfig, target_speed_mps: float) -> GatewayConfig:
    """A copy of ``config`` with another target speed (used by evaluations)."""
    return replace(config, planner=replace(config.planner, target_speed_mps=target_speed_mps)
                   ).validate()
