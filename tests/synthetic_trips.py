"""TEST FIXTURE: a tiny synthetic trip generator for the model tests.

Not the virtual truck (that is ``replay.truck``/``replay.truck.fleet``): a few lines of
longitudinal physics at 10 Hz, enough for torque, engine speed and fuel to depend on
speed, acceleration, slope and the trip's mass, so that a model can learn something and
the sample primitives carry information (the mass) the latest data alone barely does.
The output goes through the real ``gateway.plan.accumulate.accumulate_arrays``.
"""

from __future__ import annotations

import numpy as np

from gateway.plan.accumulate import PrimitiveArrays, accumulate_arrays
from models.dataset import Trip

G = 9.81
R_WHEEL = 0.488
RATIO = 2.59  # top gear 1.00 x axle 2.59
T_REF = 2300.0  # Nm


def slope_fn(seed: int):
    rng = np.random.default_rng(seed + 1000)
    k = rng.uniform(2 * np.pi / 6000, 2 * np.pi / 1500, size=3)
    ph = rng.uniform(0, 2 * np.pi, size=3)
    amp = rng.uniform(0.005, 0.02, size=3)

    def slope(s):
        s = np.asarray(s, dtype=np.float64)
        return np.arctan(sum(a * np.sin(kk * s + p) for a, kk, p in zip(amp, k, ph, strict=True)))

    return slope


def synthetic_rows(seed: int, km: float, mass_t: float, dt: float = 0.1):
    """Update rows for ``accumulate_arrays`` and the road slope function."""
    rng = np.random.default_rng(seed)
    slope = slope_fn(seed)
    m = mass_t * 1000.0
    n = int(km * 1000.0 / 20.0 / dt) + 10
    t = np.arange(n) * dt
    v = np.empty(n)
    s = np.empty(n)
    v[0], s[0] = 22.0, 0.0
    target = 22.0 + np.cumsum(rng.normal(0, 0.02, n)).clip(-3, 3)
    for i in range(1, n):
        th = float(slope(s[i - 1]))
        acc = np.clip(0.05 * (target[i] - v[i - 1]), -0.4, 0.3) - 0.3 * np.sin(th)
        v[i] = max(5.0, v[i - 1] + acc * dt)
        s[i] = s[i - 1] + v[i - 1] * dt
    a = np.gradient(v, dt)
    th = slope(s)
    force = m * a + m * G * np.sin(th) + 0.5 * 1.188 * 6.0 * v**2 + m * G * 0.006
    omega = v / R_WHEEL * RATIO  # rad/s
    torque_nm = force * R_WHEEL / RATIO / 0.97
    T = np.clip(torque_nm / T_REF * 100.0, -12.0, 100.0)
    S = omega * 60.0 / (2 * np.pi)
    power_kw = np.maximum(T, 0.0) / 100.0 * T_REF * omega / 1000.0
    fuel = 2.5 + 0.22 * power_kw + rng.normal(0, 0.2, n).clip(-0.5, 0.5)
    keep = s <= km * 1000.0 + 100.0
    rows = {"t": t[keep], "v": v[keep], "T": T[keep], "S": S[keep], "fuel_rate": fuel[keep]}
    return rows, slope


def synthetic_prims(seed: int, km: float, mass_t: float) -> PrimitiveArrays:
    rows, slope = synthetic_rows(seed, km, mass_t)
    return accumulate_arrays(**rows, road=slope)


def synthetic_trips(n_trucks: int = 3, trips_per_truck: int = 3, km: float = 12.0,
                    seed: int = 0) -> list[Trip]:
    rng = np.random.default_rng(seed)
    trips = []
    for truck in range(n_trucks):
        for j in range(trips_per_truck):
            mass = float(rng.uniform(18.5, 36.0))
            k = truck * trips_per_truck + j
            trips.append(Trip(f"truck{truck}-trip{j}", f"truck{truck}",
                              synthetic_prims(seed * 100 + k, km, mass),
                              {"gross_mass_kg": 1000.0 * mass}))
    return trips
