"""GatewayCore in the simulated closed loop against the virtual truck.

The predictor is ``gateway.plan.testing.PhysicsTestDoublePredictor`` (a clearly named test
double): these tests are about the gateway chain, not the model.
"""

from __future__ import annotations

import itertools

import pytest

from gateway.j1939 import pgns
from gateway.j1939.ids import build_id, pgn_of
from gateway.j1939.tsc1 import checksum_status, decode_tsc1, encode_tsc1
from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from gateway.plan.testing import PhysicsTestDoublePredictor
from gateway.service.config import load_config
from gateway.service.core import GatewayCore, quantize, to_ns
from replay.eval.closed_loop import TICK_S, route_from_road, run_closed_loop
from replay.truck.cruise import CruiseController
from replay.truck.ecus.nodes import CAB_SA, Frame
from replay.truck.rig import RigConfig, TruckRig

V = 22.0


def make_rig(params, road) -> TruckRig:
    return TruckRig(params, road, CruiseController(V, mass_kg=40_000.0), RigConfig(dt_s=0.02),
                    v0=V)


def make_core(road, **overrides) -> GatewayCore:
    cfg = load_config(None, {"planner.target_speed_mps": V, **overrides})
    return GatewayCore(cfg, PhysicsTestDoublePredictor(), route_from_road(road))


class Slots:
    """Every send slot: time and frame (None = silence)."""

    def __init__(self) -> None:
        self.slots: list[tuple[float, tuple[int, bytes] | None]] = []

    def __call__(self, t: float, frame: tuple[int, bytes] | None) -> None:
        self.slots.append((t, frame))

    def frames(self) -> list[tuple[float, tuple[int, bytes]]]:
        return [(t, f) for t, f in self.slots if f is not None]

    def first_release_after(self, t0: float) -> float | None:
        for t, f in self.slots:
            if t >= t0 and f is not None and decode_tsc1(*f).mode is OverrideMode.NO_OVERRIDE:
                return t
        return None

    def engaged_frames_after(self, t0: float) -> int:
        return sum(1 for t, f in self.slots if t >= t0 and f is not None
                   and decode_tsc1(*f).mode is not OverrideMode.NO_OVERRIDE)


def test_quantize_matches_recording_resolution():
    for t in (0.0, 0.01, 1234.56789012345, 99.999999999):
        assert quantize(t) == to_ns(t) / 1e9
        assert to_ns(quantize(t)) == to_ns(t)


def test_passive_core_decodes_but_never_sends(params, road):
    core = GatewayCore(load_config(), None, route_from_road(road))
    assert core.passive and "no model" in (core.passive_reason or "")
    slots = Slots()
    res = run_closed_loop(make_rig(params, road), core, distance_m=400, observer=slots)
    assert res.tsc1_frames == 0 and not slots.frames()
    assert core.counts.primitives >= 7 and core.counts.decoded > 1000
    assert core.why_not_engaged().startswith("passive: ")


def test_engages_and_every_frame_is_valid(params, road):
    core = make_core(road)
    slots = Slots()
    res = run_closed_loop(make_rig(params, road), core, distance_m=700, observer=slots)
    frames = slots.frames()
    assert res.plans >= 10 and res.summary()["engaged_share"] > 0.5, res.summary()
    assert len(frames) > 1000
    counters = []
    for _, (arb, data) in frames:
        assert pgn_of(arb) == pgns.TSC1 and (arb & 0xFF) == 0x27 and ((arb >> 8) & 0xFF) == 0
        assert checksum_status(arb, data) is True
        counters.append(data[7] & 0x0F)
    assert all(b == (a + 1) % 8 for a, b in itertools.pairwise(counters))
    # while engaged, one frame in every 10 ms slot
    eng = [t for t, f in frames if decode_tsc1(*f).mode is OverrideMode.TORQUE_CONTROL]
    gaps = [round((b - a) * 1000) for a, b in itertools.pairwise(eng)]
    assert gaps.count(10) / len(gaps) > 0.99
    # the shutdown at the end handed control back
    assert decode_tsc1(*frames[-1][1]).mode is OverrideMode.NO_OVERRIDE


def _brake_frame(t: float, pressed: int) -> Frame:
    # CCVS1 of the cab controller: parking brake (bits 2-3) 0, brake switch (bits 28-29),
    # clutch switch (bits 30-31) 0, everything else not available
    data = bytearray(b"\xff" * 8)
    data[0] = 0xF3
    data[3] = (pressed << 4) | 0x0F
    data = bytes(data)
    return Frame(t, build_id(6, pgns.CCVS1, CAB_SA), data)


def test_brake_disengages_within_100ms_and_reengages(params, road):
    core = make_core(road)
    slots = Slots()
    t_brake = 20.0

    def brake(t, frames):
        if t_brake <= t < t_brake + 0.5:  # the cab controller reports the brake pedal
            frames = [f for f in frames if f.arbitration_id != build_id(6, pgns.CCVS1, CAB_SA)]
            if abs(t * 100 - round(t * 100)) < 1e-6 and round(t * 100) % 10 == 0:
                frames.append(_brake_frame(t, 1))
        return frames

    run_closed_loop(make_rig(params, road), core, distance_m=800, observer=slots,
                    frame_filter=brake)
    rel = slots.first_release_after(t_brake)
    assert rel is not None and rel - t_brake <= 0.1
    reasons = [e.reason.value for e in core.supervisor.events if e.t >= t_brake - 0.01]
    assert reasons[0] == "brake"
    assert slots.engaged_frames_after(t_brake + 3.0) > 100  # re-engaged after release


def test_a_brake_press_masked_by_a_released_frame_within_the_tick_still_disengages(params, road):
    """A second sender on the cab controller's address (the HIL test's injector, or a
    spoofer) reports the brake pressed just before the cab controller's own frame says
    released, in the same 10 ms: the state ends each slot released, but the press is
    held for ``brake_hold_s`` and the gateway lets go within 100 ms."""
    core = make_core(road)
    slots = Slots()
    t_brake = 20.0
    cab = build_id(6, pgns.CCVS1, CAB_SA)
    masked = []

    def brake(t, frames):
        if t_brake <= t < t_brake + 0.5:
            for k, f in enumerate(frames):
                if f.arbitration_id == cab:  # the press right before the cab's own frame
                    frames = [*frames[:k], _brake_frame(f.t, 1), *frames[k:]]
                    masked.append(t)
                    break
        return frames

    run_closed_loop(make_rig(params, road), core, distance_m=800, observer=slots,
                    frame_filter=brake)
    assert len(masked) >= 4  # the cab controller's frames came every 100 ms
    rel = slots.first_release_after(t_brake)
    assert rel is not None and rel - masked[0] <= 0.1
    reasons = [e.reason.value for e in core.supervisor.events if e.t >= t_brake - 0.01]
    assert reasons[0] == "brake"
    assert core.state.brake_switch.value == 0  # the state itself never showed the press


def test_stale_inputs_disengage_within_100ms(params, road):
    core = make_core(road)
    slots = Slots()
    t_cut = 20.0

    def outage(t, frames):
        return [] if t_cut <= t < t_cut + 3.0 else frames

    run_closed_loop(make_rig(params, road), core, distance_m=900, observer=slots,
                    frame_filter=outage)
    assert slots.engaged_frames_after(t_cut - 1.0) > 0
    rel = slots.first_release_after(t_cut)
    # EEC1 is stale 100 ms after its last frame (at most 20 ms before the cut)
    assert rel is not None and rel - t_cut <= 0.1 + 0.1
    assert not [f for t, f in slots.frames() if t_cut + 0.2 < t < t_cut + 3.0]  # silence
    assert slots.engaged_frames_after(t_cut + 3.0) > 100  # re-engaged when traffic returned


@pytest.mark.parametrize("during_shift", [False, True], ids=["cruising", "shifting"])
def test_foreign_controller_takes_the_engine(params, road, during_shift):
    """A foreign TSC1 (SA 0x2A asks for speed control at priority 0) hands control back
    from its first frame: it is seen on the bus, so also while a gear shift makes EEC1
    SPN 1483 name the transmission (for about a second)."""
    core = make_core(road)
    slots = Slots()
    rig = make_rig(params, road)
    start: list[float] = []
    counter = iter(range(10**6))
    sent = 0

    def foreign(t, frames):
        nonlocal sent
        if not start and t >= 20.0 and (bool(rig.state.shifting) or not during_shift):
            start.append(t)
        if start and start[0] <= t < start[0] + 3.0:
            arb, data = encode_tsc1(Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=1100.0,
                                                priority=0), next(counter) % 8, 0x2A)
            rig.receive(t, arb, data)
            frames = [*frames, Frame(t, arb, data)]
            sent += 1
        return frames

    run_closed_loop(rig, core, distance_m=900, observer=slots, frame_filter=foreign)
    assert start, "no gear shift after 20 s"
    t_on = start[0]
    assert slots.engaged_frames_after(t_on - 1.0) - slots.engaged_frames_after(t_on) > 50
    rel = slots.first_release_after(t_on)
    assert rel is not None and rel - t_on <= 2 * TICK_S + 1e-9
    ev = [e for e in core.supervisor.events if e.t >= t_on]
    assert ev[0].reason.value == "foreign_controller"
    assert ev[0].detail == "TSC1 from SA 0x2A"
    assert core.counts.tsc1_foreign == sent and core.status(t_on)["tsc1_foreign"] == sent


def test_shutdown_hands_control_back(params, road):
    core = make_core(road)
    run_closed_loop(make_rig(params, road), core, distance_m=300)
    frames = core.shutdown(100.0)
    assert frames and all(decode_tsc1(*f).mode is OverrideMode.NO_OVERRIDE for f in frames)


def test_plan_swap_is_newest_only(road):
    core = make_core(road)
    from gateway.service.core import PlanOutcome, PlanRequest

    h = core.store.arrays()
    old = PlanOutcome(PlanRequest(1.0, 50.0, 22.0, 22.0, h, 1), None, "old")
    new = PlanOutcome(PlanRequest(2.0, 100.0, 22.0, 22.0, h, 2), None, "new")
    assert core.install_plan(2.5, new)
    assert not core.install_plan(3.0, old)  # late result of an older request: dropped
    assert core.last_error == "new" and core.counts.plans_superseded == 1


def _spy_requests(core: GatewayCore) -> list:
    """Every planning request with what the core knew when it was made."""
    seen: list = []
    take = core.take_plan_request

    def spy():
        prev, engaged = core.plan_current, core.engaged
        v = core.state.wheel_speed_mps.value
        req = take()
        if req is not None:
            seen.append((req, prev, engaged, v))
        return req

    core.take_plan_request = spy  # type: ignore[method-assign]
    return seen


def test_next_plan_starts_where_the_current_plan_says_while_following_it(params, road):
    core = make_core(road)
    seen = _spy_requests(core)
    run_closed_loop(make_rig(params, road), core, distance_m=1500)
    band = core.config.planner.continuity_band_mps
    followed = 0
    for req, prev, engaged, v in seen:
        if prev is None or not engaged or not prev.s_start <= req.s_now <= prev.s_end:
            assert req.v_now == v  # nothing to follow: the measured speed
            continue
        v_plan = prev.speed_at(req.s_now)
        if abs(v_plan - v) <= band:
            assert req.v_now == pytest.approx(v_plan)
            followed += 1
        else:
            assert req.v_now == v
    assert followed >= 10
    assert core.counts.plan_restarts == sum(
        1 for req, prev, engaged, v in seen
        if prev is not None and engaged and prev.s_start <= req.s_now <= prev.s_end
        and abs(prev.speed_at(req.s_now) - v) > band)


def test_continuity_band_zero_plans_from_the_measured_speed(params, road):
    core = make_core(road, **{"planner.continuity_band_mps": 0.0})
    seen = _spy_requests(core)
    run_closed_loop(make_rig(params, road), core, distance_m=800)
    assert len(seen) >= 10 and all(req.v_now == v for req, _, _, v in seen)
    # a band too narrow to follow: every plan restarts from the measurement
    tight = make_core(road, **{"planner.continuity_band_mps": 1e-6})
    seen2 = _spy_requests(tight)
    run_closed_loop(make_rig(params, road), tight, distance_m=800)
    assert tight.counts.plan_restarts >= 5
    assert all(req.v_now == v for req, _, _, v in seen2)


def test_continuity_band_validated():
    from gateway.errors import ConfigError

    with pytest.raises(ConfigError, match="continuity_band_mps"):
        load_config(None, {"planner.continuity_band_mps": -1.0})
    with pytest.raises(ConfigError, match="indifference"):
        load_config(None, {"planner.indifference": 0.5})


def test_plans_use_the_mass_the_truck_reports_on_the_bus(params, road):
    """CVW (the engine ECU's gross combination weight) reaches every planning request and
    the physics seeds' mass; the configured mass is the fallback."""
    from replay.truck.ecus.nodes import EcuConfig

    rig = TruckRig(params, road, CruiseController(V, mass_kg=40_000.0),
                   RigConfig(dt_s=0.02, ecus=EcuConfig(gross_mass_estimate_kg=31_000.0)), v0=V)
    core = make_core(road)
    seen = _spy_requests(core)
    run_closed_loop(rig, core, distance_m=800)
    masses = [req.mass_kg for req, *_ in seen]
    assert len(masses) >= 10 and masses[-1] == pytest.approx(31_000.0)
    assert core.plan_current is not None
    assert core.plan_current.info["mass_kg"] == pytest.approx(31_000.0)
    # not used: the configured estimate
    off = make_core(road, **{"planner.mass_from_bus": False, "planner.pcc_mass_kg": 36_000.0})
    seen_off = _spy_requests(off)
    rig2 = TruckRig(params, road, CruiseController(V, mass_kg=40_000.0),
                    RigConfig(dt_s=0.02, ecus=EcuConfig(gross_mass_estimate_kg=31_000.0)),
                    v0=V)
    run_closed_loop(rig2, off, distance_m=800)
    assert seen_off and all(req.mass_kg is None for req, *_ in seen_off)
    assert off.plan_current is not None and off.plan_current.info["mass_kg"] == 36_000.0


def test_a_stale_or_implausible_bus_mass_is_not_used(road):
    from gateway.state import Value

    core = make_core(road)
    core.state.gross_combination_weight_kg = Value(30_000.0, 100.0, 0x00)
    assert core.bus_mass_kg(100.0 + 29.0) == 30_000.0
    assert core.bus_mass_kg(100.0 + 31.0) is None  # older than 30 s
    for bad in (5_000.0, 75_000.0, float("nan")):
        core.state.gross_combination_weight_kg = Value(bad, 100.0, 0x00)
        assert core.bus_mass_kg(101.0) is None


def test_physics_planners_plan_with_the_reported_mass():
    import numpy as np

    from gateway.plan.pcc import PccPlanner, PccVehicleModel
    from gateway.plan.pcc_rule import RulePccPlanner
    from gateway.plan.road import Route, RouteTracker

    s = np.arange(0.0, 20_000.0, 50.0)
    tr = RouteTracker(Route.from_arrays(s, 100.0 + 20.0 * np.sin(s / 1500.0)))
    for cls in (PccPlanner, RulePccPlanner):
        p = cls(PccVehicleModel(mass_kg=40_000.0), tr, v_target=22.0)
        heavy = p.plan(0.0, None, 22.0, s_now=1000.0)
        light = p.plan(0.0, None, 22.0, s_now=1000.0, mass_kg=20_000.0)
        assert p.model.mass_kg == 20_000.0 and heavy.info["mass_kg"] == 40_000.0
        assert light.info["mass_kg"] == 20_000.0
        assert p.plan(0.0, None, 22.0, s_now=1000.0).info["mass_kg"] == 40_000.0


def _installed(core: GatewayCore) -> list:
    """Every plan the core installs, in order."""
    plans: list = []
    install = core.install_plan

    def spy(t, outcome):  # type: ignore[no-untyped-def]
        if outcome.plan is not None:
            plans.append(outcome.plan)
        return install(t, outcome)

    core.install_plan = spy  # type: ignore[method-assign]
    return plans


def test_each_step_prepares_the_next_and_the_drive_is_unchanged(params, road):
    """After a plan is installed the core lets the planner solve the next point's seed DP
    (``prepare_next``); the next step then reuses it. The drive is the same to the bit
    as one whose planner prepares nothing."""
    from gateway.features import DS

    core = make_core(road)
    seen = _spy_requests(core)
    plans = _installed(core)
    run_closed_loop(make_rig(params, road), core, distance_m=1200)
    assert core.planner is not None
    seeds = core.planner.seeds
    assert seeds is not None and len(plans) >= 10
    for req, *_ in seen:
        assert req.lookahead_next is not None
        assert req.lookahead_next.s_route == pytest.approx(req.lookahead.s_route + DS)
    assert seeds.reused >= len(plans) - 2  # every step but the first (and a restart)

    plain = make_core(road)
    assert plain.planner is not None
    plain.planner.prepare = lambda *a, **k: False  # type: ignore[method-assign]
    plain_plans = _installed(plain)
    run_closed_loop(make_rig(params, road), plain, distance_m=1200)
    assert plain.planner.seeds.reused == 0
    assert [(p.index, p.v.tobytes(), p.f.tobytes()) for p in plans] == \
        [(p.index, p.v.tobytes(), p.f.tobytes()) for p in plain_plans]


def test_a_failing_prepare_never_reaches_the_gateway(road):
    from types import SimpleNamespace

    from gateway.service.core import PlanOutcome, PlanRequest, prepare_next

    core = make_core(road)
    assert core.tracker is not None
    req = PlanRequest(1.0, 0.0, 22.0, 22.0, core.store.arrays(), 1,
                      core.tracker.lookahead(0.0), None, core.tracker.lookahead(50.0))

    class Broken:
        def prepare(self, *a, **k):  # type: ignore[no-untyped-def]
            raise RuntimeError("boom")

    plan = SimpleNamespace(speed_at=lambda s: 22.0)
    assert not prepare_next(Broken(), PlanOutcome(req, plan, None))  # type: ignore[arg-type]
    assert not prepare_next(object(), PlanOutcome(req, plan, None))  # type: ignore[arg-type]
    assert not prepare_next(Broken(), PlanOutcome(req, None, "failed"))


def test_requests_carry_the_tail_the_configuration_asks_for(params, road):
    """planner.tail_m: every request's look-ahead runs that far beyond the plan's 3 km
    (the PCC planner's tail); the neural planner plans on its first L_F points."""
    from gateway.features import L_F

    core = make_core(road, **{"planner.tail_m": 1000.0})
    seen = _spy_requests(core)
    res = run_closed_loop(make_rig(params, road), core, distance_m=1200)
    assert seen and res.plans > 0
    for req, *_ in seen:
        assert req.lookahead.theta.shape == (L_F + 20,)
        assert req.lookahead_next.theta.shape == (L_F + 20,)
    assert core.plan_current is not None and core.plan_current.v.shape == (L_F,)
