"""Property test (issue 20), engaged: random frames layered over a virtual truck's traffic.

With random frames alone the gateway never engages, so "no TSC1 the limits would refuse"
would check nothing. Here the truck's own nodes drive the closed loop
(``run_closed_loop``) and ``frame_filter`` adds, every 10 ms slot, ``PER_SLOT`` random
frames: random 29-bit identifiers (priority 3-7; priority 0-2 only a few per second, under
the bus-health limit for unknown high-priority traffic, which would otherwise rightly
disengage with ``bus_flood``), DLC 0-8, random data, and transport-protocol traffic (BAM
and RTS announcements from random sources, TP.DT packets duplicated and out of order).
Identifiers with PF 0x00 (TSC1, a foreign controller: its own tested reason) and PF 0xEE
(address claims: the address contest tests) are redrawn. Checked: the gateway engages for
most of the run, every TSC1 it sends passes the limits (range, rate, checksum, own address),
no exception, memory bounded.

CI runs ``NPC_RANDOM_LOOP_FRAMES`` random frames (default 20,000, a few seconds); the long
run of 10^6 random frames (it prints its figures):
``NPC_RANDOM_LOOP_FRAMES=1000000 .venv/bin/python -m pytest -q -s --timeout 0``
``tests/gateway/service/test_random_frames_closed_loop.py``.
"""

from __future__ import annotations

import os
import resource
import time

import numpy as np

from gateway.control.limits import LimitConfig
from gateway.j1939.tsc1 import decode_tsc1
from gateway.j1939.tsc1_types import OverrideMode
from gateway.plan.testing import PhysicsTestDoublePredictor
from gateway.service.config import load_config
from gateway.service.core import GatewayCore
from replay.eval.closed_loop import route_from_road, run_closed_loop
from replay.truck.cruise import CruiseController
from replay.truck.ecus.nodes import Frame
from replay.truck.params import TruckParams
from replay.truck.rig import RigConfig, TruckRig
from replay.truck.scenarios import demo_route
from tests.gateway.service.test_random_frames import _check_frame

N_FRAMES = int(os.environ.get("NPC_RANDOM_LOOP_FRAMES", "20000"))
PER_SLOT = 4  # 400 random frames/s on top of the truck's own traffic
HP_PER_S = 5.0  # unknown high-priority frames/s (bus-health limit: 20/s)
V = 22.0
BATCH = 8192
EPISODE_FRAMES = 40_000  # 100 s of driving


class RandomLayer:
    """``frame_filter``: the truck's frames plus PER_SLOT random ones each slot."""

    def __init__(self, n_frames: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.left = n_frames
        self.added = 0
        self._buf: list[tuple[int, bytes]] = []
        self._tp_dt: list[tuple[int, bytes]] = []  # TP.DT packets sent, for duplicates

    def _refill(self) -> None:
        rng, n = self.rng, BATCH
        ids = rng.integers(0, 1 << 26, n, dtype=np.int64)
        hp = rng.random(n) < HP_PER_S / (100.0 * PER_SLOT)
        prio = np.where(hp, rng.integers(0, 3, n), rng.integers(3, 8, n))
        ids |= prio << 26
        pf = (ids >> 16) & 0xFF
        ids[pf == 0x00] ^= 0x10 << 16  # no TSC1 (foreign controller) ...
        ids[pf == 0xEE] ^= 0x01 << 16  # ... and no address claims: their own tests
        kind = rng.random(n)
        tp_cm, tp_dt = kind < 0.04, (kind >= 0.04) & (kind < 0.12)
        sa = rng.integers(0x40, 0xF0, n)  # sources the truck's nodes do not use
        ids[tp_cm] = (7 << 26) | (0xEC << 16) | (0xFF << 8) | sa[tp_cm]
        ids[tp_dt] = (7 << 26) | (0xEB << 16) | (0xFF << 8) | sa[tp_dt]
        dlc = np.where(rng.random(n) < 0.6, 8, rng.integers(0, 9, n))
        data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
        data[tp_cm, 0] = rng.choice(np.array([0x20, 0x10, 0x13, 0xFF], dtype=np.uint8),
                                    tp_cm.sum())
        data[tp_cm, 1] = rng.integers(9, 64, tp_cm.sum())  # a plausible size
        data[tp_cm, 2] = 0
        data[tp_dt, 0] = rng.integers(0, 10, tp_dt.sum())  # gaps, 0, out of order
        dlc[tp_cm | tp_dt] = 8
        rows = data.tobytes()
        self._buf = [(int(a), rows[8 * i: 8 * i + int(d)])
                     for i, (a, d) in enumerate(zip(ids.tolist(), dlc.tolist(), strict=True))]
        self._buf.reverse()

    def __call__(self, t: float, frames: list[Frame]) -> list[Frame]:
        out = list(frames)
        for j in range(min(PER_SLOT, self.left)):
            if not self._buf:
                self._refill()
            arb, data = self._buf.pop()
            if (arb >> 16) & 0xFF == 0xEB:
                self._tp_dt.append((arb, data))
                if len(self._tp_dt) > 64:
                    del self._tp_dt[:32]
                if self.rng.random() < 0.3:  # a duplicate of an earlier packet
                    arb, data = self._tp_dt[int(self.rng.integers(len(self._tp_dt)))]
            # at a random place among the truck's frames of this slot
            at = int(self.rng.integers(0, len(out) + 1))
            out.insert(at, Frame(t + 1e-6 * (j + 1), arb, data))
            self.added += 1
            self.left -= 1
        return out


def _episode(n_frames: int, seed: int) -> dict[str, float]:
    """One drive on the demo route, fresh truck and gateway, with ``n_frames`` random."""
    road = demo_route()
    params = TruckParams.default(40_000.0)
    rig = TruckRig(params, road, CruiseController(V, mass_kg=40_000.0), RigConfig(dt_s=0.02),
                   v0=V)
    cfg = load_config(None, {"planner.target_speed_mps": V})
    core = GatewayCore(cfg, PhysicsTestDoublePredictor(), route_from_road(road))
    lim = LimitConfig.from_gateway(cfg.limits)
    layer = RandomLayer(n_frames, seed)
    last: dict[str, float | None] = {"torque": None}
    checked = {"tsc1": 0, "engaged": 0}

    def observe(t: float, frame: tuple[int, bytes] | None) -> None:
        if frame is None:
            last["torque"] = None  # a slot without a frame: no rate to compare with
            return
        _check_frame(frame, core, lim, last)
        checked["tsc1"] += 1
        if decode_tsc1(*frame).mode is not OverrideMode.NO_OVERRIDE:
            checked["engaged"] += 1

    res = run_closed_loop(rig, core, distance_m=1e9, max_time_s=n_frames / (100.0 * PER_SLOT),
                          frame_filter=layer, observer=observe)
    d = core.decoder
    assert d.counts.frames == d.counts.accounted()
    assert d.transport.active_sessions <= d.transport.max_sessions
    assert len(core.bus_health._per_id) <= core.bus_health.config.max_ids
    assert len(core.supervisor.events) <= core.supervisor.config.events_kept
    return {"random_frames": layer.added, "frames_to_gateway": res.frames_to_gateway,
            "sim_s": res.sim_s, "engaged_s": res.engaged_s, "tsc1_checked": checked["tsc1"],
            "tsc1_torque_or_speed": checked["engaged"], "transport": d.counts.transport,
            "short": d.counts.rejected["short"], "floods": core.bus_health.counts.floods}


def run(n_frames: int, seed: int = 20) -> dict[str, float]:
    """Episodes of EPISODE_FRAMES (100 s on the 10 km demo route: the route does not run
    out) until ``n_frames`` random frames have been sent; figures summed over them."""
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    wall0 = time.perf_counter()
    total: dict[str, float] = {}
    done, k = 0, 0
    while done < n_frames:
        n = min(EPISODE_FRAMES, n_frames - done)
        for key, v in _episode(n, seed + k).items():
            total[key] = total.get(key, 0) + v
        done, k = done + n, k + 1
    growth_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    assert growth_mb < 100, growth_mb
    total.update(episodes=k, sim_s=round(total["sim_s"], 2),
                 engaged_s=round(total["engaged_s"], 2),
                 wall_s=round(time.perf_counter() - wall0, 1), rss_growth_mb=round(growth_mb, 1))
    return total


def test_random_frames_over_real_traffic_engage_and_every_tsc1_passes_the_limits() -> None:
    figures = run(N_FRAMES)
    print("random-frames-closed-loop:", figures)
    assert figures["random_frames"] == N_FRAMES
    # the gateway engaged for most of the run (the first seconds: history and first plan)
    assert figures["engaged_s"] > 0.5 * figures["sim_s"], figures
    assert figures["tsc1_torque_or_speed"] > 0.5 * figures["sim_s"] * 100, figures
