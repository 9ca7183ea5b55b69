"""The ``gcs agent`` process loop: the agents of one process on one fixed-rate loop, their
links, Zenoh sessions and shared tables; its clocks are passed in."""

from __future__ import annotations

import gc
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

from gcs.addressing import vehicle_sysid
from gcs.bus.mission import MissionDecoder
from gcs.bus.zenoh import (
    BusConfig,
    FleetLiveliness,
    LocalStates,
    open_session,
)
from gcs.config import FilterConfig, LiveConfig
from gcs.distributed.agent import Agent
from gcs.distributed.keepclear import KeepClear
from gcs.distributed.ownfilter import OwnFilter
from gcs.distributed.ticks import tick_agents
from gcs.errors import GcsError, LinkError
from gcs.link.linkset import LinkSet
from gcs.link.tlog import TlogWriter
from gcs.link.transport import UdpHubs
from gcs.link.vehicle import VehicleLink
from sim.fixedrate import FixedRateLoop

log = logging.getLogger("gcs.distributed.agent")


def run_agents(
    live: LiveConfig,
    bus: BusConfig,
    ids: list[int],
    urls: list[str],
    speedup: float = 1.0,
    tlog_path: FsPath | None = None,
    stop: threading.Event | None = None,
    on_ready: Callable[[list[Agent]], None] | None = None,
    signing_key: bytes | None = None,
    clock: Callable[[], float] = time.monotonic,
    cpu_clock: Callable[[], float] = time.process_time,
    filt: FilterConfig | None = None,
) -> dict[int, dict[str, Any]]:
    """The ``gcs agent`` process: one :class:`Agent` per id (all on one Zenoh session, or each on
    its own when ``[bus.security]`` credentials name the agent), one loop at ``live.rate_hz`` of
    vehicle time until ``stop`` is set that ticks them together (:func:`tick_agents`). Returns
    each agent's final health report. ``clock`` is the monotonic clock of the health reports,
    ``cpu_clock`` the process CPU clock they quote; ``filt``: the scenario's ``[filter]`` (by
    default its defaults): with ``agents = true``, one :class:`OwnFilter` over all the process's
    vehicles."""
    if len(ids) != len(urls):
        raise GcsError(f"agent: expected one --vehicle URL per --id, got {len(urls)} for {len(ids)} ids")
    stop = stop or threading.Event()
    hubs = UdpHubs.for_links(live.sockets)
    links = [
        VehicleLink(u, sysid=vehicle_sysid(k), source_system=live.sysid, signing_key=signing_key, hubs=hubs)
        for k, u in zip(ids, urls, strict=True)
    ]
    linkset = LinkSet(links, tlog=TlogWriter(tlog_path) if tlog_path else None)
    linkset.heartbeat_s = 1.0 / speedup
    agents: list[Agent] = []
    sessions: list[Any] = []
    tokens: FleetLiveliness | None = None
    keep = KeepClear()  # the safety filter against every vehicle of the fleet
    try:
        if not linkset.wait(lambda: all(lk.tel.mode is not None for lk in links), live.connect_timeout_s):
            missing = [lk.sysid for lk in links if lk.tel.mode is None]
            raise LinkError(
                f"agent: expected a heartbeat from vehicles {ids} within {live.connect_timeout_s:g} s, "
                f"got none from {missing}"
            )
        shared = local = None
        decode = MissionDecoder()  # each mission payload decoded once for all the agents
        if not bus.security.per_identity:  # one session for the process: fewer threads and hops
            shared = open_session(bus, identity=f"agents-{ids[0]}-{ids[-1]}")
            sessions.append(shared)
            local = LocalStates()  # and its agents' states to each other without Zenoh
            tokens = FleetLiveliness(shared, bus)  # and one subscriber to the fleet's tokens
        filt = FilterConfig() if filt is None else filt
        own = OwnFilter(links, filt.noise) if filt.kind == "ctrv" and filt.agents else None
        for k, lk in zip(ids, links, strict=True):
            s = shared
            if s is None:
                s = open_session(bus, identity=f"agent-{k}")
                sessions.append(s)
            agents.append(
                Agent(
                    k, lk, s, bus, live, speedup, clock=clock, local=local, decode=decode, liveliness=tokens,
                    own_filter=own,
                )
            )  # fmt: skip
        gc.freeze()  # what exists now lives as long as the process: keep it out of collections
        if on_ready is not None:
            on_ready(agents)
        loop = FixedRateLoop(1.0 / (live.rate_hz * agents[0].speedup), clock)
        cpu0_s, cpu, cpu_next_s = cpu_clock(), 0.0, -math.inf

        def wait(timeout_s: float) -> None:
            if linkset.poll(timeout_s):
                for a in agents:
                    a.publish_state()

        while not stop.is_set():
            loop.set_period(1.0 / (live.rate_hz * agents[0].speedup), fresh_window=True)
            if not loop.due(wait=wait):
                continue
            late = loop.late_s > loop.period_s
            recent = loop.recent_late_fraction()
            with loop.tick():
                linkset.poll(0.0)
                now = clock()
                if now >= cpu_next_s:  # 10 times a second, for the health reports: reading it
                    # each tick took 12 % of the main thread's samples with 25 agents a process
                    # and 250 in all (the process CPU clock sums every thread's; py-spy --native)
                    cpu, cpu_next_s = cpu_clock() - cpu0_s, now + 0.1
                for a in agents:
                    a.stats.late_ticks += late
                    a.stats.recent_late_fraction = recent
                    a.stats.process_cpu_s = cpu
                tick_agents(agents, keep)
        return {a.sysid: a.health(clock()) for a in agents}
    finally:
        for a in agents:
            try:
                a.stop()
            except (OSError, GcsError) as exc:
                log.warning("agent %d: clean stop incomplete: %s", a.sysid, exc)
        keep.close()
        linkset.poll(0.0)
        linkset.close()
        if tokens is not None:
            tokens.close()
