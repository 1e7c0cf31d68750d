"""Property test (issue 20): random frames through the gateway core.

Random identifiers (29-bit, plus the PGNs the gateway decodes, at random priorities and
sources), DLC 0-8, random data, and transport-protocol traffic (BAM and RTS announcements,
TP.DT packets duplicated, out of order, with sequence 0) go through ``GatewayCore`` on
batches of 10 ms slots. Checked: no exception, bounded memory (every per-source table
stays within its bound, RSS growth small), and no TSC1 frame the limits would refuse
(torque and speed range, rate per slot, a valid checksum, only from the held address).

The CI part pushes ``NPC_RANDOM_FRAMES`` frames (default 50,000, a few seconds); the full
run of 10^6 frames (it prints its figures) is
``NPC_RANDOM_FRAMES=1000000 .venv/bin/python -m pytest -q -s``
``tests/gateway/service/test_random_frames.py``.
"""

from __future__ import annotations

import os
import resource
import time

import numpy as np

from gateway.control.limits import LimitConfig
from gateway.j1939 import pgns
from gateway.j1939.tsc1 import checksum_status, decode_tsc1
from gateway.j1939.tsc1_types import OverrideMode
from gateway.plan.testing import PhysicsTestDoublePredictor
from gateway.service.config import load_config
from gateway.service.core import GatewayCore
from replay.eval.closed_loop import route_from_road
from replay.truck.scenarios import demo_route

N_FRAMES = int(os.environ.get("NPC_RANDOM_FRAMES", "50000"))
PER_SLOT = 50  # frames per 10 ms slot: 5,000 frames/s (a flood, on purpose)
KNOWN = np.array([pgns.EEC1, pgns.EEC2, pgns.CCVS1, pgns.LFE1, pgns.ETC1, pgns.ETC2,
                  pgns.EBC1, pgns.ERC1, pgns.DM1, pgns.VDHR, pgns.TSC1 | 0x27,
                  pgns.ADDRESS_CLAIMED | 0xFF, pgns.REQUEST | 0xFF, pgns.TP_CM | 0xFF,
                  pgns.TP_DT | 0xFF, pgns.TP_CM | 0x27, pgns.TP_DT | 0x27], dtype=np.int64)


def _batch(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` identifiers, DLCs and 8-byte payloads (vectorised)."""
    ids = rng.integers(0, 1 << 29, n, dtype=np.int64)
    kind = rng.random(n)
    known = kind < 0.5
    prio = rng.integers(0, 8, n, dtype=np.int64)
    sa = rng.choice(np.array([0x00, 0x03, 0x0B, 0x31, 0x29, 0x27, 0x80, 0xFE, 0x2A]), n)
    ids[known] = (prio[known] << 26) | (rng.choice(KNOWN, known.sum()) << 8) | sa[known]
    dlc = np.where(rng.random(n) < 0.7, 8, rng.integers(0, 9, n))
    data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    tp = (ids >> 16) & 0xFF
    cm = tp == 0xEC  # TP.CM: mostly BAM / RTS with a plausible size and PGN
    data[cm, 0] = rng.choice(np.array([0x20, 0x10, 0x11, 0x13, 0xFF], dtype=np.uint8),
                             cm.sum())
    dt = tp == 0xEB  # TP.DT: sequence numbers 0..6 (duplicates, gaps, out of order)
    data[dt, 0] = rng.integers(0, 7, dt.sum(), dtype=np.uint8)
    return ids, dlc, data


def _check_frame(frame: tuple[int, bytes], core: GatewayCore, lim: LimitConfig,
                 last: dict[str, float | None]) -> None:
    arb, data = frame
    assert arb & 0xFF == core.claimer.address and (arb >> 8) & 0x3FF00 == pgns.TSC1
    assert checksum_status(arb, data) is True
    f = decode_tsc1(arb, data)
    cmd = f.command()
    if cmd.mode is OverrideMode.NO_OVERRIDE:
        last["torque"] = None
        return
    tq = cmd.torque_pct
    if tq is not None:
        assert lim.min_torque_pct - 0.125 <= tq <= lim.max_torque_pct + 0.125
        if last["torque"] is not None:
            assert abs(tq - last["torque"]) <= lim.max_torque_rate_pct_per_10ms + 0.25
    if cmd.speed_rpm is not None:
        assert lim.min_speed_rpm - 0.125 <= cmd.speed_rpm <= lim.max_speed_rpm + 0.125
    last["torque"] = tq


def run(n_frames: int, seed: int = 20) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    cfg = load_config(None, {"planner.target_speed_mps": 22.0})
    core = GatewayCore(cfg, PhysicsTestDoublePredictor(), route_from_road(demo_route()))
    lim = LimitConfig.from_gateway(cfg.limits)
    core.start(0.0)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t, done, sent = 0.0, 0, 0
    last: dict[str, float | None] = {"torque": None}
    wall0 = time.perf_counter()
    while done < n_frames:
        n = min(20_000, n_frames - done)
        ids, dlc, data = _batch(rng, n)
        ids_l, dlc_l, rows = ids.tolist(), dlc.tolist(), data.tobytes()
        for i in range(n):
            if i % PER_SLOT == 0:
                t += 0.01
                frame = core.tick(t)
                if frame is not None:
                    sent += 1
                    _check_frame(frame, core, lim, last)
                core.drain_tx()
                core.drain_outputs()
                if core.plan_due:
                    core.plan(t)
            core.on_frame(t + 1e-5 * (i % PER_SLOT), ids_l[i], rows[8 * i: 8 * i + dlc_l[i]])
        done += n
    wall = time.perf_counter() - wall0
    d = core.decoder
    assert d.counts.frames == d.counts.accounted() == n_frames
    assert d.transport.active_sessions <= d.transport.max_sessions
    assert d.transport.buffered_bytes() <= d.transport.max_sessions * 1785
    assert len(core.bus_health._per_id) <= core.bus_health.config.max_ids
    assert len(d.counts.short_by_pgn) <= len(d.table) and len(d._dm1_by_sa) <= 254
    assert len(core.supervisor.events) <= core.supervisor.config.events_kept
    growth_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    assert growth_mb < 100, growth_mb
    return {"frames": n_frames, "tsc1_frames": sent, "wall_s": wall, "rss_growth_mb": growth_mb,
            "short": d.counts.rejected["short"], "transport": d.counts.transport,
            "floods": core.bus_health.counts.floods, "sim_s": t}


def test_random_frames_never_crash_or_send_a_refused_tsc1() -> None:
    figures = run(N_FRAMES)
    print("random-frames:", figures)
    assert figures["frames"] == N_FRAMES
