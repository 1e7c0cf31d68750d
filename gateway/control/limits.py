"""Command limits: the numeric envelope every TSC1 request must stay inside.

``Limits.apply`` clamps a request to the torque range, the engine-speed range and the
rate of change (per 10 ms, scaled by the real time since the previous request, from a
reference: the previous emitted request, or the engine's actual torque/speed at the
moment control starts). ``Limits.violations`` says which rule a request breaks (used
by the tests and as a self-check before a frame leaves).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command

RATE_PERIOD_S = 0.010
_TOL = 1e-9


@dataclass(frozen=True, slots=True)
class LimitConfig:
    min_torque_pct: float = 0.0  # 0 = coast on engine drag, never ask for negative torque
    max_torque_pct: float = 100.0
    max_torque_rate_pct_per_10ms: float = 2.0
    min_speed_rpm: float = 600.0
    max_speed_rpm: float = 1900.0
    max_speed_rate_rpm_per_10ms: float = 20.0

    def __post_init__(self) -> None:
        if not (-125.0 <= self.min_torque_pct < self.max_torque_pct <= 125.0):
            raise ValueError(f"torque limits out of order: {self}")
        if not (0.0 <= self.min_speed_rpm < self.max_speed_rpm <= 8031.875):
            raise ValueError(f"speed limits out of order: {self}")
        if not (self.max_torque_rate_pct_per_10ms > 0 and self.max_speed_rate_rpm_per_10ms > 0):
            raise ValueError(f"rate limits must be positive: {self}")

    @staticmethod
    def from_gateway(limits: Any) -> LimitConfig:
        """From ``gateway.service.config.LimitsConfig`` (torque fields; speed fields keep
        their defaults)."""
        return LimitConfig(
            min_torque_pct=float(limits.min_torque_pct),
            max_torque_pct=float(limits.max_torque_pct),
            max_torque_rate_pct_per_10ms=float(limits.max_torque_rate_pct_per_10ms),
        )


def _uses_torque(mode: OverrideMode) -> bool:
    return mode in (OverrideMode.TORQUE_CONTROL, OverrideMode.SPEED_TORQUE_LIMIT)


def _uses_speed(mode: OverrideMode) -> bool:
    return mode in (OverrideMode.SPEED_CONTROL, OverrideMode.SPEED_TORQUE_LIMIT)


def _finite(x: float | None) -> bool:
    return x is not None and math.isfinite(x)


class Limits:
    def __init__(self, config: LimitConfig | None = None) -> None:
        self.config = config or LimitConfig()

    def max_torque_step(self, dt: float) -> float:
        return self.config.max_torque_rate_pct_per_10ms * max(0.0, dt) / RATE_PERIOD_S

    def max_speed_step(self, dt: float) -> float:
        return self.config.max_speed_rate_rpm_per_10ms * max(0.0, dt) / RATE_PERIOD_S

    def clamp_torque(self, x: float) -> float:
        c = self.config
        return min(c.max_torque_pct, max(c.min_torque_pct, x))

    def clamp_speed(self, x: float) -> float:
        c = self.config
        return min(c.max_speed_rpm, max(c.min_speed_rpm, x))

    def apply(self, cmd: Tsc1Command, ref_torque: float | None, ref_speed: float | None,
              dt: float) -> Tsc1Command:
        """``cmd`` clamped; ``ref_*`` = the previous request (or actual values at engage).

        A NaN/missing value where the mode needs one is replaced by the reference (or
        the range's safe end), so nothing non-finite ever leaves; the supervisor
        disengages on NaN before it gets here.
        """
        if cmd.mode is OverrideMode.NO_OVERRIDE:
            return Tsc1Command.release()
        torque, speed = cmd.torque_pct, cmd.speed_rpm
        if _uses_torque(cmd.mode):
            torque = torque if _finite(torque) else (ref_torque if _finite(ref_torque)
                                                     else self.config.min_torque_pct)
            assert torque is not None
            if _finite(ref_torque):
                assert ref_torque is not None
                step = self.max_torque_step(dt)
                torque = min(ref_torque + step, max(ref_torque - step, torque))
            torque = self.clamp_torque(torque)
        else:
            torque = None
        if _uses_speed(cmd.mode):
            speed = speed if _finite(speed) else (ref_speed if _finite(ref_speed)
                                                  else self.config.min_speed_rpm)
            assert speed is not None
            if _finite(ref_speed):
                assert ref_speed is not None
                step = self.max_speed_step(dt)
                speed = min(ref_speed + step, max(ref_speed - step, speed))
            speed = self.clamp_speed(speed)
        else:
            speed = None
        return replace(cmd, torque_pct=torque, speed_rpm=speed)

    def violations(self, cmd: Tsc1Command, ref_torque: float | None = None,
                   ref_speed: float | None = None, dt: float | None = None) -> list[str]:
        """Rules ``cmd`` breaks (empty = fine). Rates are checked when ``dt`` is given."""
        c = self.config
        out: list[str] = []
        if cmd.mode is OverrideMode.NO_OVERRIDE:
            return out
        if _uses_torque(cmd.mode):
            t = cmd.torque_pct
            if not _finite(t):
                out.append("torque not finite")
            else:
                assert t is not None
                if t < c.min_torque_pct - _TOL or t > c.max_torque_pct + _TOL:
                    out.append(f"torque {t} outside [{c.min_torque_pct}, {c.max_torque_pct}]")
                if dt is not None and _finite(ref_torque):
                    assert ref_torque is not None
                    if abs(t - ref_torque) > self.max_torque_step(dt) + _TOL:
                        out.append(f"torque step {t - ref_torque:+.3f} in {dt:.4f} s")
        if _uses_speed(cmd.mode):
            s = cmd.speed_rpm
            if not _finite(s):
                out.append("speed not finite")
            else:
                assert s is not None
                if s < c.min_speed_rpm - _TOL or s > c.max_speed_rpm + _TOL:
                    out.append(f"speed {s} outside [{c.min_speed_rpm}, {c.max_speed_rpm}]")
                if dt is not None and _finite(ref_speed):
                    assert ref_speed is not None
                    if abs(s - ref_speed) > self.max_speed_step(dt) + _TOL:
                        out.append(f"speed step {s - ref_speed:+.3f} in {dt:.4f} s")
        return out
