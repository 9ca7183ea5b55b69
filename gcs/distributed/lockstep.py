"""A distributed run in lockstep (``Fleet.connect(..., distributed=True, lockstep=True)``): the
agents' own code (their links, neighbour tables, per-agent law, command profiles and safety
filter) on the pool's clock, in this process beside the supervisor, so a distributed run is
exact and the same on any machine.

Each tick is one control period of pool physics, every datagram it sent to the agents read,
every agent ticked in id order (:func:`~gcs.distributed.ticks.tick_agents`, as one ``gcs
agent`` process ticks its agents), and then the supervisor's tick. The agents and the
supervisor share one Zenoh session: the agents' states reach each other and the supervisor
in the publishing call (:class:`~gcs.bus.zenoh.LocalStates`), and what Zenoh carries (health
reports, mission versions, liveliness tokens) is waited for, in real time and bounded, before
the next step, so no delivery depends on how fast the machine is."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

from gcs.addressing import vehicle_sysid
from gcs.bus.mission import MissionDecoder
from gcs.bus.zenoh import BusConfig, FleetLiveliness, LocalStates
from gcs.config import ScenarioConfig
from gcs.distributed.agent import Agent
from gcs.distributed.keepclear import KeepClear
from gcs.distributed.ownfilter import OwnFilter
from gcs.distributed.supervisor import DistributedSupervisor
from gcs.distributed.ticks import tick_agents
from gcs.errors import GcsError, LinkError
from gcs.formation.gains import GainDesign
from gcs.link.linkset import LinkSet
from gcs.link.tlog import TlogWriter
from gcs.link.transport import UdpHubs
from gcs.link.vehicle import VehicleLink
from gcs.live.loop import Stepper

log = logging.getLogger("gcs.distributed.lockstep")
DELIVERY_TIMEOUT_REAL_S = 10.0  # what Zenoh carries inside this process arrives well within this


def _deliver(done: Callable[[], bool], what: Callable[[], str]) -> None:
    """Wait (real time, bounded) until ``done()``; a delivery that never came is an error."""
    t_end = time.monotonic() + DELIVERY_TIMEOUT_REAL_S
    while not done():
        if time.monotonic() > t_end:
            raise LinkError(f"lockstep: expected {what()} within {DELIVERY_TIMEOUT_REAL_S:g} s, got none")
        time.sleep(0.0005)


class LockstepAgents:
    """Every agent of the fleet in this process, on one session and one loop, on ``clock``."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        urls: list[str],
        session: Any,
        local: LocalStates,
        tokens: FleetLiveliness,
        clock: Callable[[], float],
        tlog_path: FsPath,
    ) -> None:
        live = cfg.live
        self.clock = clock
        hubs = UdpHubs.for_links(live.sockets)
        self.links = [
            VehicleLink(u, sysid=vehicle_sysid(k), source_system=live.sysid, hubs=hubs, clock=clock)
            for k, u in enumerate(urls, start=1)
        ]
        self.linkset = LinkSet(self.links, tlog=TlogWriter(tlog_path))
        self.linkset.clock = clock
        self.addrs = {lk.transport.sock.getsockname()[:2] for lk in self.links}
        self.keep = KeepClear()
        own = (
            OwnFilter(self.links, cfg.filter.noise)
            if cfg.filter.kind == "ctrv" and cfg.filter.agents
            else None
        )
        decode = MissionDecoder()
        self.agents = [
            Agent(
                k, lk, session, cfg.bus, live, 1.0, wall=clock, clock=clock, local=local, decode=decode,
                liveliness=tokens, own_filter=own,
            )
            for k, lk in enumerate(self.links, start=1)
        ]  # fmt: skip
        self.flying = list(self.agents)  # the agents still ticked (a killed one is not)

    def read(self, sent: dict[tuple[str, int], int], limit_s: float = 2.0) -> int:
        """Every datagram the pool's step sent to the agents' sockets (bounded); the shortfall."""
        expected = sum(n for addr, n in sent.items() if addr in self.addrs)
        got = self.linkset.poll(0.0)
        t_end = time.monotonic() + limit_s
        while got < expected and time.monotonic() < t_end:
            got += self.linkset.poll(0.005)
        return max(0, expected - got)

    def tick(self) -> None:
        """One tick of every agent still flying, in id order (:func:`tick_agents`)."""
        tick_agents(self.flying, self.keep)

    def kill(self, k: int) -> Agent:
        """Agent ``k`` stops as a killed process does: no more ticks, states, health or commands,
        and its liveliness token goes. Its vehicle flies on as its autopilot does without them."""
        a = self.agents[k - 1]
        if a not in self.flying:
            raise GcsError(f"kill: expected a flying agent, got agent {k}, already stopped")
        self.flying.remove(a)
        a.pub.close()  # the token with it
        a._mission_sub.undeclare()
        a._health.undeclare()
        return a

    def close(self) -> None:
        for a in self.flying:
            try:
                a.stop()
            except (OSError, GcsError) as exc:
                log.warning("agent %d: clean stop incomplete: %s", a.sysid, exc)
        for a in self.agents:
            if a not in self.flying and a.table is not None:
                a.table.close()
        self.keep.close()
        self.linkset.poll(0.0)
        self.linkset.close()


class LockstepSupervisor(DistributedSupervisor):
    """The distributed supervisor of a lockstep run: it steps the pool, ticks the agents and
    waits for the bus's deliveries (see the module); the rendezvous is planned in the loop."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        design: GainDesign,
        session: Any,
        bus: BusConfig,
        stepper: Stepper,
        urls: list[str],
        tlog_path: FsPath,
    ) -> None:
        clock = stepper.clock
        self.local = LocalStates()
        self.tokens = FleetLiveliness(session, bus, clock=clock)
        super().__init__(cfg, design, session, bus, 1.0, clock, clock, self.local, self.tokens)
        self.stepper = stepper
        self.agents = LockstepAgents(cfg, urls, session, self.local, self.tokens, clock, tlog_path)
        _deliver(
            lambda: self.tokens.alive >= set(range(1, self.n + 1)),
            lambda: (
                f"the liveliness tokens of agents {sorted(set(range(1, self.n + 1)) - self.tokens.alive)}"
            ),
        )

    # ------------------------------------------------------------------ the lockstep tick

    def _lockstep_tick(self) -> None:
        """The mission delivered, one period of physics, the agents' ticks, their reports delivered."""
        flying = self.agents.flying
        v = self.version
        _deliver(
            lambda: all(a.follower.version >= v for a in flying),
            lambda: f"mission version {v} at agents {[a.sysid for a in flying if a.follower.version < v]}",
        )
        short = self.agents.read(self.stepper.step(1.0 / self.cfg.live.rate_hz))
        if short:
            self.degradation.raise_(
                "lockstep_missing",
                f"lockstep: {short} datagrams from the pool not read after a step",
                self.mission_time(),
            )
        self.agents.tick()

        def reported(a: Agent) -> bool:
            return a.health_wall_s is None or self.reports.get(a.sysid, {}).get("wall_s") == a.health_wall_s

        _deliver(
            lambda: all(reported(a) for a in flying),
            lambda: f"the health reports of agents {[a.sysid for a in flying if not reported(a)]}",
        )

    def _due(self) -> bool:
        self._lockstep_tick()
        self.loop.mark()
        return True

    def _wait_for(self, done: Callable[[], bool], timeout_s: float) -> bool:
        t_end = self.clock() + timeout_s
        while not done():
            if self.clock() >= t_end:
                return False
            self._lockstep_tick()
            if self.message is not None and self.clock() - self._last_publish >= 1.0:
                self._put()
        return True

    def _abort_vehicles(self) -> list[str]:
        self.publish("abort")

        def armed() -> list[int]:
            return [
                k for k in range(1, self.n + 1) if self.reports.get(k, {}).get("vehicle", {}).get("armed")
            ]

        self._wait_for(lambda: not armed(), 4.0)
        return [f"vehicle {k}: still armed; RTL" for k in armed()]

    def _plan_off_loop(self) -> None:
        """The rendezvous the mission asks for, planned now (the run waits for it), so the legs
        reach the agents at the same mission time on every machine."""
        m = self.mission
        if m.pending_rendezvous is None or m.rendezvous is not None:
            super()._plan_off_loop()
            return
        t0, starts = m.pending_rendezvous
        tic = time.perf_counter()
        plan = m.compute_rendezvous(starts)
        m.set_rendezvous(plan, t0, time.perf_counter() - tic)
        self.event(
            f"rendezvous: T = {plan.t_s:.1f} s after {t0:.1f} s, planned closest approach "
            f"{plan.min_separation_m:.1f} m"
            + (f", legs timed for a {m.wind_mps:.1f} m/s wind" if m.wind_mps > 0 else "")
        )

    def kill(self, k: int) -> None:
        """Agent ``k``'s process killed (tests, sweeps): see :meth:`LockstepAgents.kill`; the
        run goes on once every table heard its token go."""
        self.agents.kill(k)
        _deliver(lambda: k not in self.tokens.alive, lambda: f"agent {k}'s token gone")
        self.event(f"agent {k}'s process killed")

    def close(self) -> None:
        try:
            self.agents.close()
        finally:
            super().close()
            self.tokens.close()
