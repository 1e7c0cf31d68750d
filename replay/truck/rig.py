"""The virtual truck rig: plant + driver/cruise + virtual ECUs, as a pure core.

``TruckRig.step(t) -> list[Frame]`` advances the plant to bus time ``t`` in fixed steps
and returns the frames the ECUs send meanwhile (with their own timestamps);
``TruckRig.receive(t, arbitration_id, data)`` takes one frame from the bus (TSC1 to the
engine, requests for address claim, other nodes' address claims). Time is always an
argument: the same core runs under simulated time on a python-can ``virtual`` bus and in
real time as its own process (``replay.truck.runners``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from operator import itemgetter
from typing import TYPE_CHECKING

from gateway.errors import ConfigError
from gateway.j1939 import pgns
from gateway.j1939.address_claim import AddressClaimer, ClaimState
from gateway.j1939.ids import pgn_of
from gateway.j1939.tsc1 import decode_tsc1
from gateway.j1939.tsc1_types import OverrideMode
from replay.truck.cruise import Controller, DriverCommand
from replay.truck.ecus.nodes import ENGINE_SA, NODES, EcuConfig, Frame, TruckEcus, node_name
from replay.truck.ecus.tsc1 import Tsc1Arbiter
from replay.truck.engine import DemandSource
from replay.truck.params import TruckParams
from replay.truck.plant import Plant, PlantState, Road

if TYPE_CHECKING:
    from replay.truck.world import TripWorld

_frame_time = itemgetter(0)
_CONTROL_MODES = (OverrideMode.SPEED_CONTROL, OverrideMode.TORQUE_CONTROL)


@dataclass(frozen=True, slots=True)
class RigConfig:
    """Plant step, TSC1 behaviour and the ECUs' settings."""

    dt_s: float = 0.01  # plant step [s]
    tsc1_timeout_s: float = 0.090
    tsc1_lockout_after_timeout: bool = False
    ecus: EcuConfig = field(default_factory=EcuConfig)

    def __post_init__(self) -> None:
        if not 0.001 <= self.dt_s <= 0.1:
            raise ConfigError(f"rig plant step must be 1..100 ms, got {self.dt_s}")
        if not self.tsc1_timeout_s > 0:
            raise ConfigError(f"TSC1 timeout must be > 0 s, got {self.tsc1_timeout_s}")


@dataclass(slots=True)
class RigCounts:
    rx_frames: int = 0
    tsc1_frames: int = 0
    tsc1_other_destination: int = 0
    tsc1_malformed: int = 0
    requests: int = 0
    ignored: int = 0
    own_frames: int = 0
    tx_frames: int = 0


class TruckRig:
    """A simulated truck on a J1939 bus: call ``step(t)`` with increasing bus times."""

    def __init__(
        self,
        params: TruckParams,
        road: Road,
        controller: Controller,
        config: RigConfig | None = None,
        *,
        v0: float = 0.0,
        s0: float = 0.0,
        start_t: float = 0.0,
        world: TripWorld | None = None,
    ) -> None:
        self.cfg = cfg = config or RigConfig()
        self.params = params
        self.plant = Plant(params, road, v0=v0, s0=s0, world=world)
        self.controller = controller
        self.arbiter = Tsc1Arbiter(
            own_sa=ENGINE_SA,
            timeout_s=cfg.tsc1_timeout_s,
            lockout_after_timeout=cfg.tsc1_lockout_after_timeout,
        )
        self.ecus = TruckEcus(params, cfg.ecus, start_t=start_t)
        self.counts = RigCounts()
        self.t = start_t
        self._t_plant = start_t
        self.command = DriverCommand()
        self.cruise_enabled = True
        # every virtual node claims its address at start and goes quiet if it loses it
        self.claimers = {sa: AddressClaimer(node_name(fn, sa), sa) for sa, fn in NODES}
        self._outbox: list[Frame] = []
        for c in self.claimers.values():
            self._outbox.extend(Frame(start_t, i, d) for i, d in c.start(start_t))
        self._silent: frozenset[int] = frozenset()
        self._claims_settled = False  # all nodes CLAIMED: no timers to poll
        self._overridden = False  # a TSC1 speed/torque control request is in force

    @property
    def state(self) -> PlantState:
        return self.plant.state

    def steady_torque_pct(self) -> float:
        """Engine torque [% of reference] that holds the present speed on the present road
        (road load through the driveline with 5 % losses, plus auxiliaries): what a cruise
        controller starting at speed should begin with (``CruiseController.reset``)."""
        st = self.plant.state
        p = self.params
        if st.gear <= 0 or st.engine_rpm <= 0:
            return 0.0
        ratio = p.overall_ratio(st.gear)
        omega = st.engine_rpm * math.pi / 30.0
        t_nm = self.plant.road_force() * p.wheel_radius_m / ratio / 0.95
        t_nm += p.aux_power_kw * 1e3 / omega
        return max(0.0, 100.0 * t_nm / p.engine.reference_torque_nm)

    # ------------------------------------------------------------------ core
    def step(self, t: float) -> list[Frame]:
        """Advance to bus time ``t``; the frames sent in ``(previous t, t]``."""
        out: list[Frame] = self._outbox
        self._outbox = []
        if not self._claims_settled:
            settled = True
            for c in self.claimers.values():
                out.extend(Frame(t, i, d) for i, d in c.poll(t))
                settled = settled and c.state is ClaimState.CLAIMED
            self._claims_settled = settled
        dt = self.cfg.dt_s
        plant = self.plant
        arb = self.arbiter
        ctrl = self.controller
        ecus = self.ecus
        while self._t_plant + dt <= t + 1e-9:
            st = plant.state
            cmd = ctrl.command(st, dt)
            self.command = cmd
            src = DemandSource.CRUISE if cmd.cruise_active else DemandSource.PEDAL
            t_next = self._t_plant + dt
            demand = arb.resolve(t_next, cmd.demand_pct, src, not cmd.cruise_active)
            overridden = demand.override in _CONTROL_MODES
            # while a TSC1 controls the engine the cruise integrator tracks what the engine
            # delivers; when that ends, the driver / cruise takes over bumplessly
            if overridden or self._overridden:
                cruise = getattr(ctrl, "cc", ctrl)  # a driver model holds its cruise as .cc
                follow = getattr(cruise, "track" if overridden else "reset", None)
                if follow is not None:
                    follow(st.torque_pct)
            self._overridden = overridden
            st = plant.step(
                dt,
                demand,
                brake=cmd.brake,
                retarder=cmd.retarder,
                clutch_pressed=cmd.clutch_pressed,
            )
            self._t_plant = t_next
            ecus.due(
                t_next,
                st,
                cmd.set_speed_mps if cmd.cruise_active else None,
                self.cruise_enabled,
                out,
            )
        self.t = t
        if len(out) > 1:
            out.sort(key=_frame_time)
        if self._silent:
            silent = self._silent
            out = [
                f
                for f in out
                if (f.arbitration_id & 0xFF) not in silent
                or (f.arbitration_id >> 8) & 0x3FF00 == pgns.ADDRESS_CLAIMED
            ]
        self.counts.tx_frames += len(out)
        return out

    def _update_silent(self) -> None:
        self._silent = frozenset(sa for sa, c in self.claimers.items() if c.address != sa)

    def receive(self, t: float, arbitration_id: int, data: bytes) -> None:
        """One frame from the bus at time ``t`` (anything; unknown frames are ignored)."""
        self.counts.rx_frames += 1
        pgn = pgn_of(arbitration_id)
        if (arbitration_id & 0xFF) in self.claimers and pgn != pgns.ADDRESS_CLAIMED:
            self.counts.own_frames += 1  # our own traffic echoed by the bus (multicast)
            return
        if pgn == pgns.TSC1:
            self.counts.tsc1_frames += 1
            da = (arbitration_id >> 8) & 0xFF
            if da != ENGINE_SA:
                self.counts.tsc1_other_destination += 1
                return
            if len(data) < 8:
                self.counts.tsc1_malformed += 1
                return
            f = decode_tsc1(arbitration_id, data)
            self.arbiter.receive(
                t, f.sa, f.command(), counter=data[7] & 0x0F, checksum_ok=f.checksum_ok, da=da
            )
            return
        if pgn in (pgns.REQUEST, pgns.ADDRESS_CLAIMED):
            self.counts.requests += 1
            for c in self.claimers.values():
                self._outbox.extend(Frame(t, i, d) for i, d in c.on_frame(t, arbitration_id, data))
            self._update_silent()
            self._claims_settled = False
            return
        self.counts.ignored += 1
