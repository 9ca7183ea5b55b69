"""Zenoh bus for the neighbour-state exchange: sessions, keys, state encoding, liveliness, staleness.

Keys (``shared/design.md``): ``formation/<fleet>/agent/<sysid>/state`` (one agent's own state),
``formation/<fleet>/mission``, liveliness tokens ``formation/<fleet>/alive/<sysid>``.

Sessions default to peer mode with multicast scouting off and explicit ``tcp/127.0.0.1``
endpoints (no router process on one machine); ``mode = "client"`` with ``connect`` pointing
at one or more routers spreads a fleet over several machines.

A state sample is 68 bytes, little-endian, versioned (:data:`STATE_FORMAT`); decoding
validates length, magic, version, ids, finiteness and the phase, and a bad sample is dropped
and counted, never raised. A neighbour is *present* while its liveliness token lives and its
newest sample is younger than ``stale_after_s``; sequence numbers drop stale and duplicated
samples.
"""

from __future__ import annotations

import heapq
import json
import math
import random
import struct
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.bus.endpoints import enable_readback, tune_transport
from gcs.bus.security import apply
from gcs.config.bus import BusConfig
from gcs.errors import GcsError

STATE_MAGIC = b"FS"
STATE_VERSION = 3
# magic, version, sysid, seq, t_send, x, y, psi, v, omega, t_mission, phase, flags, mission
# version, ahead (the state and t_mission refer to t_send + ahead: the sender's action time)
STATE_FORMAT = struct.Struct("<2sBBIdddddddBBHf")
#: phases an agent reports (index = the phase byte); the mission message uses the same names
AGENT_PHASES = ("standby", "ready", "assemble", "path", "hold", "done", "abort", "rendezvous")  # new go last
FLAG_ACTIVE = 1  # the vehicle is armed, in GUIDED, with valid telemetry: it flies the formation
FLAG_LINK_UP = 2  # the agent hears its vehicle
FLAG_READY = 4  # the vehicle is armed in GUIDED (whatever the phase)


def state_key(fleet: str, sysid: int) -> str:
    return f"formation/{fleet}/agent/{sysid}/state"


def alive_key(fleet: str, sysid: int | str) -> str:
    return f"formation/{fleet}/alive/{sysid}"


def mission_key(fleet: str) -> str:
    return f"formation/{fleet}/mission"


def health_key(fleet: str, sysid: int | str) -> str:
    """An agent's health report (JSON, about 1 Hz): loop, vehicle and neighbour-data counters."""
    return f"formation/{fleet}/agent/{sysid}/health"


@dataclass(frozen=True)
class AgentState:
    """One agent's state as published: planar frame (paper), with its sequence number and send time."""

    sysid: int
    seq: int
    t_send_s: float  # sender's wall clock
    x_m: float
    y_m: float
    psi_rad: float
    v_mps: float
    phase: int
    mission_version: int
    omega_radps: float = 0.0
    flags: int = FLAG_ACTIVE | FLAG_LINK_UP
    t_mission_s: float = 0.0  # the agent's mission clock at the instant the state refers to
    ahead_s: float = 0.0  # the state refers to t_send_s + ahead_s (wall seconds)

    @property
    def t_state_s(self) -> float:
        """The sender's wall-clock instant the state (and its mission time) refer to."""
        return self.t_send_s + self.ahead_s

    @property
    def active(self) -> bool:
        return bool(self.flags & FLAG_ACTIVE)

    def encode(self) -> bytes:
        return STATE_FORMAT.pack(
            STATE_MAGIC,
            STATE_VERSION,
            self.sysid,
            self.seq,
            self.t_send_s,
            self.x_m,
            self.y_m,
            self.psi_rad,
            self.v_mps,
            self.omega_radps,
            self.t_mission_s,
            self.phase,
            self.flags,
            self.mission_version,
            self.ahead_s,
        )


def decode_state(payload: bytes) -> AgentState | str:
    """The state in ``payload``, or the reason it was refused (a counter name)."""
    if len(payload) != STATE_FORMAT.size:
        return "bad_length"
    magic, version, sysid, seq, t, x, y, psi, v, w, tm, phase, flags, mv, ahead = STATE_FORMAT.unpack(payload)
    if magic != STATE_MAGIC:
        return "bad_magic"
    if version != STATE_VERSION:
        return "bad_version"
    if not 1 <= sysid <= 250:
        return "bad_sysid"
    if not all(math.isfinite(a) for a in (t, x, y, psi, v, w, tm, ahead)):
        return "non_finite"
    if not 0.0 <= ahead <= 10.0:
        return "bad_ahead"
    if phase >= len(AGENT_PHASES):
        return "bad_phase"
    return AgentState(sysid, seq, t, x, y, psi, v, phase, mv, w, flags, tm, float(ahead))


def direct(callback: Callable[[Any], Any]) -> Any:
    """``callback`` run on the Zenoh thread that received the sample, not handed to a Python
    thread of its own: an agent process subscribes some 50 keys, and a thread per subscriber
    (the default) contended for the interpreter with the control loop (16 agents at speed-up 2
    spent 68 % of a core per process, their ticks up to 0.9 s behind). Callbacks here only
    decode and store under a short lock."""
    import zenoh

    return zenoh.handlers.Callback(callback, indirect=False)


def open_session(
    bus: BusConfig,
    listen: Iterable[str] | None = None,
    connect: Iterable[str] | None = None,
    identity: str | None = None,
) -> Any:
    """A Zenoh session from the config (``listen`` / ``connect`` override its endpoints);
    ``identity`` (``supervisor``, ``agent-K``) picks its credentials from ``[bus.security]``."""
    import zenoh

    cfg = zenoh.Config()
    ls = list(bus.listen if listen is None else listen)
    cs = list(bus.connect if connect is None else connect)
    try:
        cfg.insert_json5("mode", json.dumps(bus.mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast_scouting))
        cfg.insert_json5("transport/link/tx/lease", json.dumps(bus.lease_ms))
        tune_transport(cfg)
        if bus.mode == "peer":
            cfg.insert_json5("listen/endpoints", json.dumps(ls))
            enable_readback(cfg, ls)
        cfg.insert_json5("connect/endpoints", json.dumps(cs))
        apply(cfg, bus.security, identity, any(e.startswith("tls/") for e in ls + cs))
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise GcsError(
            f"bus: could not open a Zenoh session ({bus.mode}, listen {ls}, connect {cs}): {exc}"
        ) from None


class AgeWindow:
    """The last ``size`` sample ages (s) in one preallocated array, for the health reports'
    quantiles: reading a 4,096-age deque into an array took 75 us a report, and 7 % of an agent
    process's main thread with 25 agents a process and 250 in all (py-spy --native)."""

    def __init__(self, size: int = 4096) -> None:
        self._a = np.empty(size)
        self._n = 0

    def append(self, age_s: float) -> None:
        self._a[self._n % self._a.size] = age_s
        self._n += 1

    def extend(self, ages_s: Iterable[float]) -> None:
        for a in ages_s:
            self.append(a)

    def clear(self) -> None:
        self._n = 0

    def values(self) -> NDArray[np.float64]:
        """The kept ages, in no particular order (a view: copy it to keep it)."""
        return self._a[: min(self._n, self._a.size)]

    def __len__(self) -> int:
        return min(self._n, self._a.size)

    def __iter__(self) -> Iterator[float]:
        return iter(self.values().tolist())


@dataclass
class NeighbourStats:
    """What a table received: samples, drops by reason, sequence gaps (lost samples), ages."""

    received: int = 0
    drops: dict[str, int] = field(default_factory=dict)
    gaps: int = 0  # samples missing between consecutive sequence numbers (lost on the way)
    ages_s: AgeWindow = field(default_factory=AgeWindow)

    @property
    def dropped(self) -> int:
        return sum(self.drops.values())

    @property
    def loss(self) -> float:
        n = self.received + self.gaps
        return self.gaps / n if n else 0.0

    def drop(self, reason: str) -> None:
        self.drops[reason] = self.drops.get(reason, 0) + 1

    def age_quantiles_ms(self, *qs: float) -> list[float | None]:
        """The ages (ms) at quantiles ``qs`` of the kept window: the sorted window's element
        ``int(q n)``, found by one partial sort for all of them (a health report's cost)."""
        a = self.ages_s.values()
        if not a.size:
            return [None] * len(qs)
        at = [min(a.size - 1, int(q * a.size)) for q in qs]
        part = np.partition(a, sorted(set(at)))
        return [1e3 * float(part[i]) for i in at]


class NeighbourTable:
    """The newest valid state of each neighbour, their liveliness, and what was dropped.

    Zenoh delivers samples on its own threads; everything here is guarded by one lock.
    """

    def __init__(
        self,
        session: Any,
        bus: BusConfig,
        own_id: int,
        neighbours: Iterable[int],
        clock: Callable[[], float] = time.time,
        speedup: float = 1.0,
        local: LocalStates | None = None,
        liveliness: FleetLiveliness | None = None,
    ) -> None:
        """``speedup``: simulated seconds per real second, so a sample is stale after
        ``stale_periods`` publish periods of the vehicles' time. ``local``: the session's
        :class:`LocalStates`, through which its own agents' states arrive. ``liveliness``: the
        session's :class:`FleetLiveliness`, which tells the table its neighbours' tokens (else
        the table subscribes to the fleet's tokens itself)."""
        self.bus = bus
        self.own_id = own_id
        self.ids = sorted(set(neighbours) - {own_id})
        self.clock = clock
        self.stale_after_s = bus.stale_window_s(speedup)
        self.speedup = speedup
        self.lock = threading.Lock()
        self._held: list[tuple[float, int, AgentState]] = []  # injected delay: (release, order, state)
        self._held_order = 0
        self._rng = random.Random(own_id)
        self.latest: dict[int, tuple[AgentState, float]] = {}
        # the newest state of each agent whose token went, with when it went: a vehicle whose
        # agent died still flies (the safety filter keeps clear of it)
        self.gone: dict[int, tuple[AgentState, float]] = {}
        self.alive: set[int] = set()
        self.alive_changed_s: dict[int, float] = {}
        self.stats = NeighbourStats()
        self._subs = [
            session.declare_subscriber(state_key(bus.fleet, j), direct(self._on_state)) for j in self.ids
        ]
        self._liveliness = liveliness
        self._live = None
        if liveliness is None:
            self._live = session.liveliness().declare_subscriber(
                alive_key(bus.fleet, "*"), direct(self._on_alive), history=True
            )
        else:
            liveliness.add(self)
        self._local = local
        if local is not None:
            local.add(self)

    def set_speedup(self, speedup: float) -> None:
        """A new pace (the run's speed-up changed): the stale window follows, states stay."""
        with self.lock:
            self.speedup = speedup
            self.stale_after_s = self.bus.stale_window_s(speedup)

    def _on_state(self, sample: Any) -> None:
        key_id = str(sample.key_expr).split("/")[3]
        self.take(key_id, decode_state(bytes(sample.payload.to_bytes())))

    def take(self, key_id: str, st: AgentState | str) -> None:
        """A state decoded from a sample on neighbour ``key_id``'s key (or why it was refused),
        from Zenoh or from the session's :class:`LocalStates`: counted, held for an injected
        delay, or taken in."""
        now = self.clock()
        with self.lock:
            if isinstance(st, str):
                self.stats.drop(st)
                return
            if key_id != str(st.sysid) or st.sysid not in self.ids:
                self.stats.drop("wrong_key")
                return
            b = self.bus
            if b.inject_delay_ms or b.inject_jitter_ms:
                jit_ms = self._rng.uniform(-1.0, 1.0) * b.inject_jitter_ms
                hold_s = max(0.0, b.inject_delay_ms + jit_ms) / 1e3 / self.speedup
                self._held_order += 1
                heapq.heappush(self._held, (now + hold_s, self._held_order, st))
                return
            self._accept(st, now)

    def _accept(self, st: AgentState, now: float) -> None:
        """Take a decoded sample in (lock held): newest per neighbour, gaps and ages counted."""
        prev = self.latest.get(st.sysid)
        if prev is not None and st.seq <= prev[0].seq:
            self.stats.drop("stale_seq" if st.seq < prev[0].seq else "duplicate")
            return
        if prev is not None:
            self.stats.gaps += st.seq - prev[0].seq - 1
        self.latest[st.sysid] = (st, now)
        self.stats.received += 1
        self.stats.ages_s.append(max(0.0, now - st.t_send_s))

    def _release(self, now: float) -> None:
        """Injected delay: hand over the held samples that are due (lock held)."""
        while self._held and self._held[0][0] <= now:
            t_rel, _, st = heapq.heappop(self._held)
            self._accept(st, t_rel)

    def _on_alive(self, sample: Any) -> None:
        token = _token(sample)
        if token is not None:
            self.token(*token)

    def token(self, sysid: int, alive: bool, t_s: float | None = None) -> None:
        """Agent ``sysid``'s liveliness token came (``alive``) or went, at ``t_s`` (now when
        None); a neighbour's gone token forgets its stream, so a restarted agent's new sequence
        numbers count."""
        with self.lock:
            t = self.clock() if t_s is None else t_s
            if alive:
                self.alive.add(sysid)
                self.gone.pop(sysid, None)
            else:
                self.alive.discard(sysid)
                last = self.latest.pop(sysid, None)
                if last is not None:
                    self.gone[sysid] = (last[0], t)
            self.alive_changed_s[sysid] = t

    def present(self, now: float | None = None, active_only: bool = True) -> dict[int, AgentState]:
        """Neighbours whose token lives and whose newest sample is fresh (younger than the
        stale window, counted from the time the sample refers to) and, with
        ``active_only``, who say their vehicle flies the formation)."""
        now = self.clock() if now is None else now
        out = {}
        with self.lock:
            self._release(now)
            for j, (st, t_recv) in self.latest.items():
                # age from the sample's own time (a sender clock ahead of ours counts from arrival)
                age = now - min(st.t_send_s, t_recv)
                if j in self.alive and age <= self.stale_after_s and (st.active or not active_only):
                    out[j] = st
        return out

    def lost(self, now: float | None = None) -> dict[int, AgentState]:
        """The agents that were flying the formation and stopped publishing: their token went
        or their newest sample is older than the stale window; each one's newest state."""
        now = self.clock() if now is None else now
        out = {}
        with self.lock:
            self._release(now)
            for j, (st, _) in self.gone.items():
                if st.active:
                    out[j] = st
            for j, (st, t_recv) in self.latest.items():
                if st.active and now - min(st.t_send_s, t_recv) > self.stale_after_s:
                    out[j] = st
        return out

    def summary(self) -> dict[str, Any]:
        """Counters for health reports: received, lost (sequence gaps), dropped, ages (ms)."""
        with self.lock:
            s = self.stats
            p50, p99 = s.age_quantiles_ms(0.5, 0.99)
            return {
                "received": s.received,
                "lost": s.gaps,
                "loss": s.loss,
                "dropped": s.dropped,
                "drops": dict(s.drops),
                "age_p50_ms": p50,
                "age_p99_ms": p99,
                "alive": sorted(self.alive & set(self.ids)),
            }

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        if self._live is not None:
            self._live.undeclare()
        if self._liveliness is not None:
            self._liveliness.remove(self)
        if self._local is not None:
            self._local.remove(self)


def _token(sample: Any) -> tuple[int, bool] | None:
    """A liveliness sample as ``(sysid, alive)``; None for a key that names no agent."""
    try:
        sysid = int(str(sample.key_expr).rsplit("/", 1)[1])
    except ValueError:
        return None
    return sysid, str(sample.kind).endswith("PUT")


class _Followers:
    """The neighbour tables of a session that follow each agent (by its id)."""

    def __init__(self) -> None:
        self._by_id: dict[int, tuple[NeighbourTable, ...]] = {}

    def add(self, table: NeighbourTable) -> None:
        for j in table.ids:
            self._by_id[j] = (*self._by_id.get(j, ()), table)

    def remove(self, table: NeighbourTable) -> None:
        for j in table.ids:
            self._by_id[j] = tuple(t for t in self._by_id.get(j, ()) if t is not table)

    def of(self, sysid: int) -> tuple[NeighbourTable, ...]:
        return self._by_id.get(sysid, ())


class FleetLiveliness:
    """The fleet's liveliness tokens for the neighbour tables of one session: one subscriber
    (with its history) for all of them, each token handed to the tables that follow that agent.
    A table of its own would subscribe to every token of the fleet and take the history of
    all of them: with 25 agents a process and 250 in all, 6,250 callbacks a process when the
    tables are made as the flight starts, which held the agents' neighbour states for up to a
    second (docs/results.md). A table added later is told the tokens known so far,
    with the time each last changed."""

    def __init__(self, session: Any, bus: BusConfig, clock: Callable[[], float] = time.time) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self.alive: set[int] = set()
        self.changed_s: dict[int, float] = {}
        self._tables = _Followers()
        self._sub = session.liveliness().declare_subscriber(
            alive_key(bus.fleet, "*"), direct(self._on_alive), history=True
        )

    def _on_alive(self, sample: Any) -> None:
        token = _token(sample)
        if token is None:
            return
        sysid, alive = token
        now = self.clock()
        with self._lock:
            if alive:
                self.alive.add(sysid)
            else:
                self.alive.discard(sysid)
            self.changed_s[sysid] = now
            tables = self._tables.of(sysid)
        for t in tables:
            t.token(sysid, alive, now)

    def add(self, table: NeighbourTable) -> None:
        with self._lock:
            self._tables.add(table)
            for j in table.ids:
                if j in self.changed_s:
                    table.token(j, j in self.alive, self.changed_s[j])

    def remove(self, table: NeighbourTable) -> None:
        with self._lock:
            self._tables.remove(table)

    def close(self) -> None:
        self._sub.undeclare()


class LocalStates:
    """The states a session's own agents publish, handed to the same session's neighbour tables
    in the publishing thread, decoded once (the agents of one ``gcs agent`` process share a
    session). Their publishers reach only other sessions (``allowed_destination=REMOTE``), so
    such a state is not routed through Zenoh, made into a sample and decoded again for each
    neighbour in the process (``bench/bench_bus.py``, "burst": 41-48 us a put against 124-142
    us; docs/bus.md). What a table sees is the same as over Zenoh: the decoded payload,
    refusals counted by reason, injected delay applied."""

    def __init__(self) -> None:
        self._tables = _Followers()

    def add(self, table: NeighbourTable) -> None:
        self._tables.add(table)

    def remove(self, table: NeighbourTable) -> None:
        self._tables.remove(table)

    def deliver(self, sysid: int, payload: bytes) -> None:
        """Agent ``sysid``'s state sample to every table of the session that follows it."""
        tables = self._tables.of(sysid)
        if tables:
            st, key_id = decode_state(payload), str(sysid)
            for t in tables:
                t.take(key_id, st)


class StatePublisher:
    """Publishes one agent's state with an increasing sequence number; holds its liveliness token."""

    def __init__(
        self,
        session: Any,
        bus: BusConfig,
        sysid: int,
        clock: Callable[[], float] = time.time,
        local: LocalStates | None = None,
    ) -> None:
        """``local``: the session's :class:`LocalStates`; the session's own neighbour tables
        then get the state from it, and Zenoh carries it only to other sessions."""
        import zenoh

        self.bus = bus
        self.sysid = sysid
        self.clock = clock
        self.seq = 0
        self.local = local
        # express: no batching; a state sample is small and latency matters more than throughput
        where = zenoh.Locality.REMOTE if local is not None else zenoh.Locality.ANY
        self.pub = session.declare_publisher(
            state_key(bus.fleet, sysid), express=True, allowed_destination=where
        )
        self.token = session.liveliness().declare_token(alive_key(bus.fleet, sysid))

    def publish(
        self,
        x_m: float,
        y_m: float,
        psi_rad: float,
        v_mps: float,
        phase: int = 0,
        mission_version: int = 0,
        omega_radps: float = 0.0,
        flags: int = FLAG_ACTIVE | FLAG_LINK_UP,
        t_mission_s: float = 0.0,
        t_s: float | None = None,
        ahead_s: float = 0.0,
    ) -> None:
        """``t_s``: the (wall clock) send time, default now; the state refers to
        ``t_s + ahead_s``."""
        self.seq += 1
        st = AgentState(
            self.sysid,
            self.seq,
            self.clock() if t_s is None else t_s,
            x_m,
            y_m,
            psi_rad,
            v_mps,
            phase,
            mission_version,
            omega_radps,
            flags,
            t_mission_s,
            ahead_s,
        )
        payload = st.encode()
        self.pub.put(payload)
        if self.local is not None:
            self.local.deliver(self.sysid, payload)

    def close(self) -> None:
        self.pub.undeclare()
        self.token.undeclare()
