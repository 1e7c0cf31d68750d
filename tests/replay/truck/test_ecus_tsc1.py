"""TSC1 handling of the virtual engine ECU: modes, priority, limits, timeout, checks."""

from __future__ import annotations

import pytest

from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command
from replay.truck.ecus.tsc1 import Tsc1Arbiter
from replay.truck.engine import DemandSource, Engine, EngineDemand, TorqueMode
from replay.truck.params import TruckParams

DRIVER = 40.0  # driver's / cruise demand [%]


def torque(cmd_pct: float, priority: int = 3, purpose: int = 31) -> Tsc1Command:
    return Tsc1Command(
        OverrideMode.TORQUE_CONTROL, torque_pct=cmd_pct, priority=priority, control_purpose=purpose
    )


def limit(torque_pct: float | None = None, speed_rpm: float | None = None) -> Tsc1Command:
    return Tsc1Command(
        OverrideMode.SPEED_TORQUE_LIMIT, torque_pct=torque_pct, speed_rpm=speed_rpm, priority=2
    )


def resolve(arb: Tsc1Arbiter, t: float, pedal: bool = False) -> EngineDemand:
    src = DemandSource.PEDAL if pedal else DemandSource.CRUISE
    return arb.resolve(t, DRIVER, src, pedal_active=pedal)


@pytest.fixture(scope="module")
def engine() -> Engine:
    return Engine(TruckParams.default().engine)


def engine_out(engine: Engine, d: EngineDemand, rpm: float = 1200.0) -> tuple[float, int]:
    """(target torque [% ref], SPN 899) the engine model makes of a demand."""
    target, mode, _ = engine.resolve(d, rpm, 0.01)
    return 100.0 * target / engine.ref, mode


def test_no_request_is_driver_or_cruise(engine: Engine) -> None:
    d = resolve(Tsc1Arbiter(), 0.0)
    assert d.override == OverrideMode.NO_OVERRIDE and d.controlling_sa == 0
    assert engine_out(engine, d) == pytest.approx((DRIVER, TorqueMode.CRUISE))


def test_torque_control_takes_over_and_reports_sa(engine: Engine) -> None:
    arb = Tsc1Arbiter()
    assert arb.receive(0.0, 0x27, torque(10.0, priority=2), counter=0)
    d = resolve(arb, 0.005)
    assert d.override == OverrideMode.TORQUE_CONTROL and d.controlling_sa == 0x27
    assert engine_out(engine, d) == pytest.approx((10.0, TorqueMode.OTHER))  # purpose 31
    arb.receive(0.01, 0x27, torque(10.0, priority=2, purpose=1), counter=1)
    assert resolve(arb, 0.012).override_mode_code == TorqueMode.CRUISE
    arb.receive(0.02, 0x03, torque(0.0, priority=0), counter=0)
    d = resolve(arb, 0.021)
    assert (d.controlling_sa, d.override_mode_code) == (0x03, TorqueMode.TRANSMISSION)


def test_release_hands_back_control() -> None:
    arb = Tsc1Arbiter()
    arb.receive(0.0, 0x27, torque(10.0), counter=0)
    arb.receive(0.01, 0x27, Tsc1Command.release(), counter=1)
    d = resolve(arb, 0.02)
    assert d.override == OverrideMode.NO_OVERRIDE and d.controlling_sa == 0
    assert arb.counts.released == 1 and not arb.faults


def test_priority_higher_wins_and_holder_keeps_ties() -> None:
    arb = Tsc1Arbiter()
    arb.receive(0.000, 0x27, torque(10.0, priority=2), counter=0)
    arb.receive(0.001, 0x2A, torque(60.0, priority=1), counter=0)
    assert resolve(arb, 0.002).controlling_sa == 0x2A
    arb.receive(0.010, 0x27, torque(10.0, priority=1), counter=1)  # now a tie at priority 1
    arb.receive(0.011, 0x2A, torque(60.0, priority=1), counter=1)
    d = resolve(arb, 0.012)
    assert (d.controlling_sa, d.torque_pct) == (0x2A, 60.0)  # the holder keeps control
    arb.receive(0.015, 0x27, torque(10.0, priority=0), counter=2)
    assert resolve(arb, 0.016).controlling_sa == 0x27


def test_driver_pedal_out_asks_only_lowest_priority() -> None:
    arb = Tsc1Arbiter()
    arb.receive(0.0, 0x27, torque(10.0, priority=3), counter=0)
    assert resolve(arb, 0.001, pedal=True).override == OverrideMode.NO_OVERRIDE
    assert resolve(arb, 0.002, pedal=False).torque_pct == 10.0  # cruise does not out-ask
    arb.receive(0.005, 0x27, torque(10.0, priority=2), counter=1)
    assert resolve(arb, 0.006, pedal=True).torque_pct == 10.0


def test_limits_cap_driver_and_controller(engine: Engine) -> None:
    arb = Tsc1Arbiter()
    arb.receive(0.0, 0x03, limit(torque_pct=125.0))  # what real transmissions send
    d = resolve(arb, 0.001)
    assert engine_out(engine, d) == pytest.approx((DRIVER, TorqueMode.CRUISE))  # not binding
    arb.receive(0.005, 0x03, limit(torque_pct=25.0))
    d = resolve(arb, 0.006)
    assert d.controlling_sa == 0x03
    assert engine_out(engine, d) == pytest.approx((25.0, TorqueMode.TORQUE_LIMITING))
    # a torque controller is capped by another requester's limit
    arb.receive(0.007, 0x27, torque(60.0, priority=1))
    d = resolve(arb, 0.008)
    assert d.controlling_sa == 0x27 and d.torque_pct == 25.0
    # a speed limit cuts torque above it
    arb.receive(0.01, 0x0B, limit(speed_rpm=1000.0))
    arb.receive(0.01, 0x27, Tsc1Command.release())
    arb.receive(0.01, 0x03, limit(torque_pct=125.0))
    d = resolve(arb, 0.011)
    assert engine_out(engine, d, rpm=1100.0)[0] < 0
    assert engine_out(engine, d, rpm=900.0)[0] == pytest.approx(DRIVER)


def test_speed_control_passes_to_governor(engine: Engine) -> None:
    arb = Tsc1Arbiter()
    arb.receive(0.0, 0x03, Tsc1Command(OverrideMode.SPEED_CONTROL, speed_rpm=1500.0, priority=0))
    d = resolve(arb, 0.001)
    assert (d.override, d.speed_rpm) == (OverrideMode.SPEED_CONTROL, 1500.0)
    engine.reset(500.0)
    lo = engine_out(engine, d, rpm=1400.0)
    engine.reset(500.0)
    hi = engine_out(engine, d, rpm=1600.0)
    assert lo[0] > hi[0] and lo[1] == TorqueMode.TRANSMISSION


def test_timeout_returns_to_driver_and_records_fault() -> None:
    arb = Tsc1Arbiter(timeout_s=0.09)
    for k in range(5):
        arb.receive(0.01 * k, 0x27, torque(5.0, priority=1), counter=k)
    assert resolve(arb, 0.04 + 0.089).torque_pct == 5.0
    d = resolve(arb, 0.04 + 0.091)
    assert d.override == OverrideMode.NO_OVERRIDE and d.controlling_sa == 0
    assert len(arb.faults) == 1 and arb.faults[0].sa == 0x27
    assert arb.faults[0].kind == "timeout"
    assert arb.receive(0.2, 0x27, torque(5.0), counter=0)  # accepted again (no lockout)


def test_timeout_configurable_and_lockout() -> None:
    arb = Tsc1Arbiter(timeout_s=0.3, lockout_after_timeout=True)
    arb.receive(0.0, 0x27, torque(5.0))
    assert resolve(arb, 0.25).torque_pct == 5.0
    assert resolve(arb, 0.31).torque_pct is None
    assert not arb.receive(0.4, 0x27, torque(5.0))
    assert arb.counts.locked_out == 1
    arb.key_cycle()
    assert arb.receive(0.5, 0x27, torque(5.0))


@pytest.mark.parametrize(
    ("counter", "checksum_ok", "accepted", "reason"),
    [
        (1, True, True, None),
        (1, None, True, None),  # checksum field N/A (0xF): honoured
        (None, None, True, None),  # counter and checksum N/A (0xFF byte)
        (1, False, False, "checksum"),
        (0, True, False, "counter_repeat"),
        (9, True, False, "counter_invalid"),
    ],
)
def test_counter_and_checksum(counter, checksum_ok, accepted, reason) -> None:
    arb = Tsc1Arbiter()
    assert arb.receive(0.0, 0x27, torque(5.0), counter=0, checksum_ok=True)
    assert (
        arb.receive(0.01, 0x27, torque(7.0), counter=counter, checksum_ok=checksum_ok) is accepted
    )
    if reason:
        assert getattr(arb.counts, reason) == 1
    assert resolve(arb, 0.011).torque_pct == (7.0 if accepted else 5.0)


def test_wrong_destination_dropped() -> None:
    arb = Tsc1Arbiter(own_sa=0x00)
    assert not arb.receive(0.0, 0x27, torque(5.0), da=0x01)
    assert arb.counts.wrong_destination == 1
