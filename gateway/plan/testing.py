"""Test doubles for the planning chain. Never used by the runtime or the shipped planner.

``PhysicsTestDoublePredictor`` stands in for the NVFormer in tests and in
``npc bench plan`` when no trained model is present (the bench says so). It is a
plain longitudinal-dynamics model of a 40 t-class truck in top gear with a simple
BSFC curve; it ignores the sample primitives and the latest data.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.features import DS, I_A, I_F, I_S, I_T, I_THETA, I_V, M
from gateway.plan.store import History

G = 9.80665


@dataclass(frozen=True, slots=True)
class TruckParams:
    mass_kg: float = 30_000.0
    crr: float = 0.006
    cda_m2: float = 6.0
    rho: float = 1.188
    r_dyn_m: float = 0.488
    ratio: float = 2.59  # top gear 1.00 x axle 2.59
    eta: float = 0.95
    ref_torque_nm: float = 2500.0
    drag_pct: float = -6.0  # engine drag at zero fuel
    bsfc_g_kwh: float = 195.0
    density_kg_l: float = 0.836


class PhysicsTestDoublePredictor:
    """TEST DOUBLE: physics instead of a learned model (``gateway.plan.predictor.Predictor``)."""

    name = "test-double"

    def __init__(self, params: TruckParams | None = None, ds: float = DS) -> None:
        self.params = params or TruckParams()
        self.ds = ds
        self.calls = 0

    def predict(self, samples: np.ndarray, latest: np.ndarray, futures: np.ndarray
                ) -> np.ndarray:
        self.calls += 1
        p = self.params
        fut = np.asarray(futures, dtype=np.float64)
        v, a, th = fut[..., 0], fut[..., 1], fut[..., 2]
        v_prev = np.sqrt(np.maximum(0.0, v * v - 2.0 * a * self.ds))
        vm = np.maximum(0.5 * (v + v_prev), 0.5)
        force = (p.mass_kg * a + p.mass_kg * G * (p.crr * np.cos(th) + np.sin(th))
                 + 0.5 * p.rho * p.cda_m2 * vm * vm)
        t_nm = np.where(force > 0, force * p.r_dyn_m / (p.ratio * p.eta),
                        force * p.r_dyn_m * p.eta / p.ratio)
        t_pct = np.clip(t_nm / p.ref_torque_nm * 100.0, p.drag_pct, 100.0)
        omega = vm / p.r_dyn_m * p.ratio  # rad/s
        rpm = omega * 60.0 / (2.0 * np.pi)
        power = np.maximum(t_pct, 0.0) / 100.0 * p.ref_torque_nm * omega  # W
        load = np.clip(t_pct / 100.0, 0.0, 1.0)
        bsfc = p.bsfc_g_kwh * (1.0 + 0.35 * (1.0 - load) ** 2) / 3.6e9  # kg/J
        dt = self.ds / vm
        fuel_l = power * bsfc * dt / p.density_kg_l
        out = np.stack([t_pct, rpm, fuel_l], axis=-1)
        return out.astype(np.float32)


def synthetic_history(n: int = 2200, seed: int = 0, v: float = 22.0) -> np.ndarray:
    """(n, 6) primitives of a rolling road at about ``v`` m/s, from the test double."""
    rng = np.random.default_rng(seed)
    s = np.arange(1, n + 1) * DS
    theta = 0.02 * np.sin(s / 1500.0) + 0.01 * np.sin(s / 430.0 + rng.uniform(0, 6))
    vv = v + 1.5 * np.sin(s / 900.0)
    vp = np.concatenate(([vv[0]], vv[:-1]))
    a = (vv * vv - vp * vp) / (2 * DS)
    fut = np.stack([vv, a, theta], axis=-1)[None]
    pred = PhysicsTestDoublePredictor().predict(np.zeros(0), np.zeros(0), fut)[0]
    return np.concatenate([fut[0], pred.astype(np.float64)], axis=1)



def driven_history(truck: Any, theta: np.ndarray, v: np.ndarray) -> History:
    """The 50 m points ``truck`` (a driveline model, e.g. ``PccVehicleModel``) leaves on
    ``theta`` (n,) at speeds ``v`` (n + 1 end points; the first is the start): torque,
    engine speed and fuel from its own transitions, gears by its own shift rule."""
    v0, v1 = v[:-1], v[1:]
    tr = truck.transitions(v0, v1, theta, DS)
    n = v1.shape[0]
    d = np.zeros((n, M))
    d[:, I_V] = v1
    d[:, I_A] = (v1 * v1 - v0 * v0) / (2.0 * DS)
    d[:, I_THETA] = theta
    d[:, I_T] = 100.0 * tr.torque_nm / truck.reference_torque_nm
    d[:, I_S] = tr.rpm
    d[:, I_F] = tr.fuel_l
    return History(d, DS * np.arange(1, n + 1, dtype=np.float64), np.ones(n, dtype=bool))
