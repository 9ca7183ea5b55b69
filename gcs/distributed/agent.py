"""One agent's controller, as a companion computer runs it (distributed mode).

The agent reads its own vehicle over MAVLink, publishes its state on Zenoh, keeps the newest
fresh state of each neighbour in its gain row, and computes its own ``(v, omega)`` with the
per-agent form of the law (:func:`gcs.formation.law.agent_step`; the agents of one process
in one vectorised :func:`gcs.formation.law.agents_step`). Everything it needs of the
design arrives in the supervisor's mission message (:mod:`gcs.bus.mission`): its gain row,
the law's parameters, the phase, the desired direction and, on the path, the path, its start
time and its own offset in the rigid formation.

:class:`AgentLaw` is pure (states in, command out); :class:`Agent` is the thin I/O around it
(one vehicle link, one Zenoh session); :func:`run_agents` is the process loop of ``gcs agent``.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fixedrate import FixedRateLoop
from gcs.bus.mission import MissionDecoder, MissionFollower, MissionMessage, decode_mission
from gcs.bus.zenoh import (
    AGENT_PHASES,
    FLAG_ACTIVE,
    FLAG_LINK_UP,
    FLAG_READY,
    AgentState,
    BusConfig,
    FleetLiveliness,
    LocalStates,
    NeighbourTable,
    StatePublisher,
    direct,
    health_key,
    mission_key,
    open_session,
)
from gcs.config import LiveConfig
from gcs.errors import GcsError, InputError
from gcs.formation.law import LawParams, agents_step
from gcs.formation.tracking import track
from gcs.link.frames import ned_to_planar, yaw_rate_to_omega
from gcs.link.mavlink import GUIDED, LOITER, RTL, LinkError, LinkSet, VehicleLink, vehicle_sysid
from gcs.link.tlog import TlogWriter
from gcs.link.transport import UdpHubs
from gcs.planning.reference import PathFollower, Reference
from gcs.planning.rendezvous import TURN_HEADROOM, leg_reference
from gcs.predict import MAX_PREDICT_S, carry, replay_one

log = logging.getLogger("gcs.distributed.agent")

FLYING = ("assemble", "path", "rendezvous")
RETRY_S = 1.0  # mode / arm requests to the own vehicle, at most once per this (real seconds)
HEALTH_PERIOD_S = 1.0
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # spreads the agents' once-a-second work over the second


@dataclass(frozen=True)
class AgentCommand:
    v_mps: float
    omega_radps: float
    p: tuple[float, float]  # the desired direction used (eq. 5)
    used: tuple[int, ...]  # the neighbours whose terms entered the sum
    law: bool = True  # False: a rendezvous leg (or straight at c), no neighbour terms


class AgentLaw:
    """Agent ``sysid``'s law: its own pose, its present neighbours' positions -> ``(v, omega)``.

    Pure apart from the path-following progress it carries from tick to tick (the same state
    the centralised :class:`gcs.mission.Mission` keeps per agent).
    """

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self._follower = PathFollower()  # path-tracking guidance, as the centralised mission
        self._ref_key: tuple[int, float, float] | None = None
        self._ref: Reference | None = None

    def _reference(self, mission: MissionMessage) -> Reference | None:
        """The mission's path reference (None off the path), built once per mission version."""
        if mission.phase != "path" or mission.path is None or mission.path_t0_s is None:
            return None
        key = (id(mission.path), mission.path_t0_s, mission.law.c_mps)
        if key != self._ref_key:
            self._ref_key, self._ref = key, Reference(mission.path, mission.law.c_mps, mission.path_t0_s)
        return self._ref

    def direction(self, mission: MissionMessage, t_s: float, x_m: float, y_m: float) -> np.ndarray:
        """The desired direction ``p_i``: the assembly direction, the path tangent at the
        reference point, or (path tracking) this agent's own guidance direction."""
        ref = self._reference(mission)
        if ref is None:
            return np.asarray(mission.p0, dtype=float)
        psi = float(ref.pose(t_s)[2])
        if not mission.tracking or mission.offsets_m is None or self.sysid not in mission.offsets_m:
            return np.array([math.cos(psi), math.sin(psi)])
        off = mission.offsets_m[self.sysid]
        centre = np.array([[x_m - off[0], y_m - off[1]]])
        return self._follower.directions(ref, t_s, centre, mission.law.c_mps, mission.lookahead_m)[0]

    def formation_motion_m(
        self, mission: MissionMessage, t_from_s: ArrayLike, t_to_s: ArrayLike
    ) -> NDArray[np.float64]:
        """How far the formation's reference moves from each mission time in ``t_from_s`` to
        ``t_to_s`` (one time, or one per row; at most ``MAX_PREDICT_S``), shape ``(k, 2)``:
        ``c p0`` times the interval while assembling, the path's own displacement (extended
        straight past its ends) on it. Rows are independent, so the neighbours of several agents
        that fly the same mission can be carried in one call.

        A rigidly translating formation moves every agent by exactly this much, so carrying a
        neighbour's sample by it (``[live] neighbour_prediction = "reference"``) needs nothing
        from the neighbour but its position: its commands since the sample, which nobody here
        knows, do not enter. Carrying by the neighbour's own last speed and turn rate instead
        feeds its command chatter back over the bus delay (measured: 100 ms of bus delay made
        the Example 1 formation oscillate at full speed, waypoint error 51-67 m)."""
        t_from_arr = np.asarray(t_from_s, dtype=float).reshape(-1)
        t_to = np.broadcast_to(np.asarray(t_to_s, dtype=float), t_from_arr.shape)
        t_from = t_to - np.clip(t_to - t_from_arr, -MAX_PREDICT_S, MAX_PREDICT_S)
        c = mission.law.c_mps
        ref = self._reference(mission)
        if ref is not None:
            ends, at = np.unique(t_to, return_inverse=True)  # each command time once
            xy = ref.position_extended(np.concatenate([t_from, ends]))
            return xy[t_from.size :][at] - xy[: t_from.size]
        return np.outer(t_to - t_from, np.asarray(mission.p0, dtype=float) * c)

    def rendezvous_command(
        self, mission: MissionMessage, t_s: float, x_m: float, y_m: float, psi_rad: float
    ) -> AgentCommand | None:
        """Phase ``rendezvous``: straight at ``c`` until this vehicle's leg starts (or while the
        plan is being made), then its leg tracked as the centralised mission tracks it; None
        from ``T`` on, when the law flies the slots."""
        law = mission.law
        legs, t0, dur = mission.legs, mission.rendezvous_t0_s, mission.rendezvous_t_s
        leg = None if legs is None else legs.get(self.sysid)
        if leg is None or t0 is None or dur is None or t_s < t0:
            # while it is planned: the lead turn the supervisor chose for this vehicle (else straight)
            turn = 0 if mission.lead_turns is None else mission.lead_turns.get(self.sysid, 0)
            omega = turn * TURN_HEADROOM * law.omega_max_radps  # radius c / (0.9 omega_max) at c
            return AgentCommand(law.c_mps, omega, (float(mission.p0[0]), float(mission.p0[1])), (), False)
        if t_s - t0 >= dur:
            return None
        pose, v_ref, w_ref = leg_reference(leg.path, leg.speed_mps, t_s - t0, leg.knots)
        v, w = track(
            np.array([[x_m, y_m]]),
            np.array([psi_rad]),
            pose[None, :],
            np.array([v_ref]),
            np.array([w_ref]),
            law,
        )
        return AgentCommand(float(v[0]), float(w[0]), (math.cos(pose[2]), math.sin(pose[2])), (), False)

    def terms(
        self,
        mission: MissionMessage,
        t_s: float,
        x_m: float,
        y_m: float,
        psi_rad: float,
        neighbours_m: Mapping[int, tuple[float, float]],
    ) -> LawTerms | AgentCommand | None:
        """What the law needs at mission time ``t_s`` (:class:`LawTerms`), a command that needs
        no law (a rendezvous leg), or None when the mission does not fly (or has no row for this
        agent). ``neighbours_m`` maps present neighbours to planar positions; an absent
        neighbour's terms are dropped, as the centralised step drops them."""
        row = mission.rows.get(self.sysid)
        if mission.phase not in FLYING or row is None:
            return None
        if mission.phase == "rendezvous":
            cmd = self.rendezvous_command(mission, t_s, x_m, y_m, psi_rad)
            if cmd is not None:
                return cmd
        sel = [k for k, j in enumerate(row.neighbours) if j in neighbours_m]
        rel = []
        for k in sel:
            xj, yj = neighbours_m[row.neighbours[k]]
            rel.append((xj - x_m, yj - y_m))
        p = self.direction(mission, t_s, x_m, y_m)
        return LawTerms(
            mission.law,
            psi_rad,
            rel,
            [row.a[k] for k in sel],
            [row.b[k] for k in sel],
            [row.d_star_m[k] for k in sel],
            (float(p[0]), float(p[1])),
            tuple(row.neighbours[k] for k in sel),
        )

    def command(
        self,
        mission: MissionMessage,
        t_s: float,
        x_m: float,
        y_m: float,
        psi_rad: float,
        neighbours_m: Mapping[int, tuple[float, float]],
    ) -> AgentCommand | None:
        """The command at mission time ``t_s`` (:meth:`terms`, then the law), or None."""
        t = self.terms(mission, t_s, x_m, y_m, psi_rad, neighbours_m)
        return law_commands([t])[0] if isinstance(t, LawTerms) else t  # raises on refused input


@dataclass(frozen=True)
class LawTerms:
    """One agent's input to the law: its heading, desired direction and present neighbours'
    terms (relative position, gain block, desired distance), in its gain row's order."""

    law: LawParams
    psi_rad: float
    rel_m: list[tuple[float, float]]
    a: list[float]
    b: list[float]
    d_star_m: list[float]
    p: tuple[float, float]
    used: tuple[int, ...]


def law_commands(
    terms: Sequence[LawTerms], on_error: Callable[[int, InputError], None] | None = None
) -> list[AgentCommand | None]:
    """The commands of several agents' :class:`LawTerms`: one vectorised
    :func:`gcs.formation.law.agents_step` per set of law parameters, each agent's command what
    :func:`gcs.formation.law.agent_step` gives it alone.

    An agent whose terms the law refuses (a non-finite value) gets None and ``on_error(i,
    error)`` is called; the others of its batch get their commands all the same, so one agent's
    bad input never stops its process's other agents. Without ``on_error`` the error is raised.
    """
    out: list[AgentCommand | None] = [None] * len(terms)
    groups: dict[LawParams, list[int]] = {}
    for i, t in enumerate(terms):
        groups.setdefault(t.law, []).append(i)
    for law, idx in groups.items():
        try:
            v, w = _law_batch(law, [terms[i] for i in idx])
        except InputError:
            if on_error is None:
                raise
            for i in idx:  # find whose: each alone (the same numbers as in the batch)
                try:
                    (v1,), (w1,) = _law_batch(law, [terms[i]])
                except InputError as exc:
                    on_error(i, exc)
                    continue
                out[i] = AgentCommand(float(v1), float(w1), terms[i].p, terms[i].used)
            continue
        for k, i in enumerate(idx):
            out[i] = AgentCommand(float(v[k]), float(w[k]), terms[i].p, terms[i].used)
    return out


def _law_batch(law: LawParams, terms: Sequence[LawTerms]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One :func:`gcs.formation.law.agents_step` over ``terms`` (one set of law parameters)."""
    owner: list[int] = []
    rel: list[tuple[float, float]] = []
    a: list[float] = []
    b: list[float] = []
    d: list[float] = []
    for k, t in enumerate(terms):
        owner.extend([k] * len(t.rel_m))
        rel.extend(t.rel_m)
        a.extend(t.a)
        b.extend(t.b)
        d.extend(t.d_star_m)
    return agents_step(
        [t.psi_rad for t in terms],
        np.array(owner, dtype=np.int64),
        np.array(rel, dtype=float).reshape(-1, 2),
        a,
        b,
        d,
        law,
        [t.p for t in terms],
    )


class MissionClock:
    """An agent's mission clock: anchored to the supervisor's at each new mission version, then
    advanced by the agent's own vehicle clock (``time_boot_ms``), so the path reference runs in
    the time the vehicle flies in, whatever the wall clock or a lagging simulator do. It stands
    still while the mission holds; without vehicle time it falls back to the wall clock."""

    def __init__(self) -> None:
        self.version = -1
        self.t_anchor_s = 0.0
        self.vt_anchor_s: float | None = None
        self.held = False

    def anchor(self, mission: MissionMessage, wall_s: float, vehicle_s: float | None) -> None:
        self.version = mission.version
        self.held = mission.phase == "hold"
        self.t_anchor_s = mission.t_pub_s if self.held else mission.mission_time(wall_s)
        self.vt_anchor_s = vehicle_s

    def now(self, mission: MissionMessage, wall_s: float, vehicle_s: float | None) -> float:
        """Mission time now (anchoring first when ``mission`` is a new version)."""
        if mission.version != self.version:
            self.anchor(mission, wall_s, vehicle_s)
        if self.held:
            return self.t_anchor_s
        if vehicle_s is None or self.vt_anchor_s is None or vehicle_s < self.vt_anchor_s:
            # no vehicle clock, or it went back (a reboot): re-anchor on the wall clock
            self.anchor(mission, wall_s, vehicle_s)
            return self.t_anchor_s
        return self.t_anchor_s + (vehicle_s - self.vt_anchor_s)


def predicted_pose(st: AgentState, wall_s: float, speedup: float) -> tuple[float, float, float]:
    """A neighbour's ``(x_m, y_m, psi_rad)`` carried from the time its state refers to to
    ``wall_s`` along the exact arc of its speed and turn rate (:func:`gcs.predict.carry`, at
    most ``MAX_PREDICT_S`` of vehicle time either way)."""
    x, y, psi = carry(st.x_m, st.y_m, st.psi_rad, st.v_mps, st.omega_radps, (wall_s - st.t_state_s) * speedup)
    return float(x), float(y), float(psi)


def predicted_position(st: AgentState, wall_s: float, speedup: float) -> tuple[float, float]:
    """The position of :func:`predicted_pose`."""
    x, y, _ = predicted_pose(st, wall_s, speedup)
    return x, y


@dataclass(frozen=True)
class Sensed:
    """The own vehicle as one tick sees it, on the vehicle's clock."""

    mission: MissionMessage | None
    phase: str
    vt_meas: float  # vehicle time of the last position sample
    vt_now: float | None  # vehicle time now (None without telemetry)
    own: tuple[float, float, float, float, float] | None  # own_pose at vt_now
    active: bool
    flags: int
    t_m: float  # mission time now
    now_s: float  # the local clock and the wall clock this was sensed at
    wall_s: float


@dataclass
class AgentStats:
    ticks: int = 0
    late_ticks: int = 0
    commands: int = 0
    published: int = 0
    missions: int = 0
    max_used_age_ms: float = 0.0  # the oldest neighbour sample that entered a command
    absent_ticks: int = 0  # ticks that flew with at least one row neighbour absent
    busy_s: float = 0.0  # time spent in ticks (observe, publish, law, send)
    max_command_gap_s: float = 0.0  # longest time (vehicle s) the flying vehicle went without a command
    recent_late_fraction: float = 0.0  # of the loop's last window of ticks
    process_cpu_s: float = 0.0  # CPU time of the whole agent process (all its agents, all threads)
    law_refusals: int = 0  # ticks whose law input was refused (non-finite): no command sent


class Agent:
    """One agent: its vehicle link, its Zenoh session, its neighbour table and its law."""

    def __init__(
        self,
        sysid: int,
        link: VehicleLink,
        session: Any,
        bus: BusConfig,
        live: LiveConfig,
        speedup: float = 1.0,
        wall: Callable[[], float] = time.time,
        clock: Callable[[], float] = time.monotonic,
        local: LocalStates | None = None,
        decode: Callable[[bytes], MissionMessage | str] = decode_mission,
        liveliness: FleetLiveliness | None = None,
    ) -> None:
        """``local``, ``liveliness``: the :class:`LocalStates` and :class:`FleetLiveliness` of
        ``session`` when other agents share it; ``decode``: the process's
        :class:`gcs.bus.mission.MissionDecoder` (one decode of each mission payload for all its
        agents)."""
        self.sysid = sysid
        self.local = local
        self.liveliness = liveliness
        self.link = link
        self.session = session
        self.bus = bus
        self.live = live
        self.speedup = speedup
        self.wall = wall
        self.clock = clock
        self.law = AgentLaw(sysid)
        self.mclock = MissionClock()
        self._pub_boot = -1
        self._vehicle_minus_mission_s: float | None = None  # for rebuilding the run from tlogs
        self.follower = MissionFollower(decode)
        self.stats = AgentStats()
        self.table: NeighbourTable | None = None
        self.last_command: AgentCommand | None = None
        self._lock = threading.Lock()
        self._retry_at = -math.inf
        self._last_cmd_s: float | None = None
        self._cmd_hist: deque[tuple[float, float, float]] = deque()  # (local time, v, omega) sent
        # once-a-second work (heartbeat, health report) at a phase of its own: all the agents of a
        # process tick in one loop pass, so in step they made every twentieth tick of every process
        # several times a usual one, and on a loaded machine late (issue 11)
        self._phase = (sysid * GOLDEN) % 1.0
        self._last_hb = -math.inf
        self._last_health = -math.inf
        self._next_pub = -math.inf
        self._health_version = -1
        self.pub = StatePublisher(session, bus, sysid, clock=wall, local=local)
        self._health = session.declare_publisher(health_key(bus.fleet, sysid))
        self._mission_sub = session.declare_subscriber(mission_key(bus.fleet), direct(self._on_mission))
        self._follow_speedup(speedup)
        self.fetch_mission()

    def _follow_speedup(self, speedup: float) -> None:
        """The run's pace (at start, or a new one in the mission): link clock and down time."""
        self.speedup = self.link.speedup = speedup
        dt_tel = 1.0 / (self.live.telemetry_hz * speedup)
        self.link.down_after_s = max(self.live.down_after_periods * dt_tel, self.live.min_down_after_s)

    # ------------------------------------------------------------------ mission

    def _offer(self, payload: bytes) -> None:
        with self._lock:
            if self.follower.offer(payload):
                self.stats.missions += 1

    def _on_mission(self, sample: Any) -> None:
        self._offer(bytes(sample.payload.to_bytes()))

    def fetch_mission(self, timeout_s: float = 0.5) -> None:
        """Ask the supervisor's queryable for the current mission (a late or restarted agent)."""
        for reply in self.session.get(mission_key(self.bus.fleet), timeout=timeout_s):
            if reply.ok is not None:
                self._offer(bytes(reply.ok.payload.to_bytes()))

    @property
    def mission(self) -> MissionMessage | None:
        with self._lock:
            return self.follower.current

    def _table_for(self, mission: MissionMessage) -> NeighbourTable | None:
        row = mission.rows.get(self.sysid)
        if row is None:
            return None
        want = sorted(set(row.neighbours) - {self.sysid})
        if self.table is None or self.table.ids != want:
            if self.table is not None:
                self.table.close()
            self.table = NeighbourTable(
                self.session,
                self.bus,
                self.sysid,
                want,
                clock=self.wall,
                speedup=mission.speedup,
                local=self.local,
                liveliness=self.liveliness,
            )
        elif self.table.speedup != mission.speedup:  # a new pace: the neighbours' states stay
            self.table.set_speedup(mission.speedup)
        return self.table

    # ------------------------------------------------------------------ own vehicle

    def lead_s(self) -> float:
        """Local seconds from the own state's stamp to when a command sent now takes effect (the
        link's ``TIMESYNC``-measured loop delay; 0 without answers or with ``[live]
        delay_compensation = false``), at most ``MAX_PREDICT_S`` of vehicle time."""
        d = self.link.loop_delay_s if self.live.delay_compensation else None
        return 0.0 if d is None else min(d, MAX_PREDICT_S / self.speedup)

    def own_pose(self, t_local_s: float) -> tuple[float, float, float, float, float] | None:
        """``(x_m, y_m, psi_rad, speed_mps, omega_radps)`` of the own vehicle at local time
        ``t_local_s`` (on the clock its states are stamped in): the last measurement carried
        through the commands this agent sent that act by then (:func:`gcs.predict.replay`);
        speed and turn rate are the command acting then (measured before any). None without
        valid telemetry."""
        t = self.link.tel
        if not t.valid:
            return None
        speedup, lead = self.speedup, self.lead_s()
        t_pos, t_att = self.link.stamps()
        wr = t.yaw_rate_radps if math.isfinite(t.yaw_rate_radps) else 0.0
        vn = t.vn_mps if math.isfinite(t.vn_mps) else 0.0
        ve = t.ve_mps if math.isfinite(t.ve_mps) else 0.0
        x0, y0, psi_att = (float(a) for a in ned_to_planar(t.north_m, t.east_m, t.yaw_rad))
        omega = float(yaw_rate_to_omega(wr))
        skew = min(max((t_pos - t_att) * speedup, -1.0), 1.0) if math.isfinite(t_att) else 0.0
        # the commands acting by then, from the last one acting when the replay starts (the
        # measurement, at most MAX_PREDICT_S back): the replay skips the older ones anyway
        start = max(t_pos, t_local_s - MAX_PREDICT_S / speedup)
        hist = []
        for h in reversed(self._cmd_hist):
            if h[0] + lead > t_local_s:
                continue
            hist.append(h)
            if h[0] + lead <= start:
                break
        hist.reverse()
        if hist and (t_local_s - lead - hist[-1][0]) * speedup > self.live.command_ttl_s:
            hist = []  # not commanding: the vehicle flies what it measured
        speed = math.hypot(vn, ve)
        x, y, psi = replay_one(
            x0,
            y0,
            math.atan2(vn, ve),
            psi_att + omega * skew,
            speed,
            omega,
            (t_pos - t_local_s) * speedup,
            0.0,
            [((h[0] + lead - t_local_s) * speedup, h[1], h[2]) for h in hist],
        )
        if hist and hist[-1][0] + lead >= t_pos:
            speed, omega = hist[-1][1], hist[-1][2]
        return x, y, psi, speed, omega

    def vehicle_time(self, now: float) -> float | None:
        """The own vehicle's clock now: its last ``time_boot_ms`` plus the time since the vehicle
        measured it (the link's jitter-free stamp)."""
        t = self.link.tel
        if not t.valid or now - t.t_pos_s > 2.0:
            return None
        return t.boot_ms / 1e3 + (now - self.link.stamps()[0]) * self.speedup

    def vehicle_active(self, now: float) -> bool:
        t = self.link.tel
        return self.link.is_up(now) and t.valid and t.armed and t.mode == GUIDED

    def _request(self, now: float, phase: str) -> None:
        """Bring the vehicle to what the phase wants (GUIDED and armed, LOITER, or RTL)."""
        if now < self._retry_at or not self.link.is_up(now):
            return
        t, lk = self.link.tel, self.link
        if phase in ("ready", *FLYING):
            if t.mode == GUIDED and t.armed:
                return
            lk.rejoin(self.live.telemetry_hz)
        elif phase in ("hold", "done"):
            if t.mode in (LOITER, None) or not t.armed:
                return
            lk.set_mode(LOITER)
        elif phase == "abort":
            if t.mode != RTL:
                lk.set_mode(RTL)
            if t.armed:
                lk.arm(False)
            if t.mode == RTL and not t.armed:
                return
        else:
            return
        self._retry_at = now + RETRY_S

    # ------------------------------------------------------------------ one tick

    def _sense(self, now: float, wall: float) -> Sensed:
        """The own vehicle's state now and at its last measurement, on the vehicle's clock."""
        mission = self.mission
        phase = mission.phase if mission is not None else "standby"
        if mission is not None and mission.speedup != self.speedup:
            self._follow_speedup(mission.speedup)
        tel = self.link.tel
        vt_meas = tel.boot_ms / 1e3  # the vehicle's time of its last position sample
        vt_now = self.vehicle_time(now)
        lead = self.lead_s()
        own = None if vt_now is None else self.own_pose(now + lead)  # where the command will act
        active = own is not None and self.vehicle_active(now)
        flags = (
            (FLAG_ACTIVE if active and phase in FLYING else 0)
            | (FLAG_LINK_UP if self.link.is_up(now) else 0)
            | (FLAG_READY if active else 0)
        )
        t_m = 0.0 if mission is None or vt_now is None else self.mclock.now(mission, wall, vt_now)
        if mission is not None and vt_now is not None:
            self._vehicle_minus_mission_s = vt_now - t_m
        return Sensed(mission, phase, vt_meas, vt_now, own, active, flags, t_m, now, wall)

    def publish_state(self, sensed: Sensed | None = None) -> bool:
        """Publish the newest measurement if a new position sample arrived (at most
        ``publish_hz``). Called as soon as the link was read, so neighbours get it without
        waiting for this agent's tick; stamped with when the vehicle measured it (its clock on
        the local wall clock), so a neighbour carries it forward once, over its true age."""
        tel = self.link.tel
        if not tel.valid or tel.boot_ms == self._pub_boot:
            return False
        now, wall = (self.clock(), self.wall()) if sensed is None else (sensed.now_s, sensed.wall_s)
        pub_period = 1.0 / (self.bus.publish_hz * self.speedup)
        if now < self._next_pub - 0.5 * pub_period:
            return False
        s = sensed if sensed is not None else self._sense(now, wall)
        if s.own is None or s.vt_now is None:
            return False
        # the state where this agent's commands sent so far will have put the vehicle (its
        # action instant, ahead of now by the loop delay), so neighbours need not guess them:
        # the own pose the tick just sensed (own_pose at now + lead)
        lead = self.lead_s()
        meas = s.own
        self.pub.publish(
            *meas[:4],
            AGENT_PHASES.index(s.phase),
            self.follower.version,
            meas[4],
            s.flags,
            s.t_m + lead * self.speedup,
            t_s=wall,
            ahead_s=lead,
        )
        self._pub_boot = tel.boot_ms
        self._next_pub = max(self._next_pub + pub_period, now - pub_period)
        self.stats.published += 1
        return True

    def tick(self) -> AgentCommand | None:
        """Observe, compute, send (and publish if not yet done); returns the command sent.
        The agents of one process tick together, in :func:`tick_agents`."""
        return tick_agents([self])[0]

    def _tick_begin(self) -> _Tick:
        """A tick up to the law: heartbeat, sense, mode requests, publish, the present neighbours
        and the mission times their samples refer to."""
        t_busy = time.perf_counter()
        now, wall = self.clock(), self.wall()
        self.stats.ticks += 1
        if now - self._last_hb >= 1.0 / self.speedup:  # the ground-station heartbeat, 1 Hz vehicle
            self.link.heartbeat()
            self.link.timesync()
            self._last_hb = self._phased(self._last_hb, now, 1.0 / self.speedup)
        s = self._sense(now, wall)
        self._request(now, s.phase)
        self.publish_state(s)
        tk = _Tick(self, s, self.follower.version, t_busy)
        mission = s.mission
        if mission is None or s.phase not in FLYING or s.own is None or not s.active:
            return tk
        table = self._table_for(mission)
        if table is None:
            return tk
        tk.table, tk.present, tk.lead_s = table, table.present(wall), self.lead_s()
        tk.t_to = s.t_m + tk.lead_s * self.speedup
        if self.live.neighbour_prediction == "reference" and tk.present:
            tk.t_from = [
                tk.t_to - (wall + tk.lead_s - p.t_state_s) * self.speedup for p in tk.present.values()
            ]
        return tk

    def _tick_terms(self, tk: _Tick) -> None:
        """The neighbours where the command will act (``tk.moved``: carried by the reference),
        then the law's terms, or a command that needs none."""
        if tk.table is None or tk.t_to is None or tk.present is None:
            return
        s, own = tk.s, tk.s.own
        assert s.mission is not None and own is not None
        if tk.moved is not None:
            nb = {
                j: (p.x_m + float(d[0]), p.y_m + float(d[1]))
                for (j, p), d in zip(tk.present.items(), tk.moved, strict=True)
            }
        else:
            nb = {j: predicted_position(p, s.wall_s + tk.lead_s, self.speedup) for j, p in tk.present.items()}
        # the reference, own state and neighbours where the command will act
        tk.terms = self.law.terms(s.mission, tk.t_to, own[0], own[1], own[2], nb)

    def _tick_end(self, tk: _Tick, cmd: AgentCommand | None, shared_s: float) -> AgentCommand | None:
        """Send ``cmd`` and keep the counts; ``shared_s``: this agent's part of the batched work."""
        t_end = time.perf_counter()
        st, s, now = self.stats, tk.s, tk.s.now_s
        if cmd is not None and tk.table is not None and tk.present is not None:
            self.link.velocity(cmd.v_mps, cmd.omega_radps)
            self._cmd_hist.append((now, cmd.v_mps, cmd.omega_radps))
            while self._cmd_hist and self._cmd_hist[0][0] < now - 2.0 * MAX_PREDICT_S / self.speedup - 1.0:
                self._cmd_hist.popleft()
            if self._last_cmd_s is not None:
                gap = (now - self._last_cmd_s) * self.speedup
                st.max_command_gap_s = max(st.max_command_gap_s, gap)
            self._last_cmd_s = now
            st.commands += 1
            ages = [1e3 * (s.wall_s - tk.present[j].t_send_s) for j in cmd.used]
            if ages:
                st.max_used_age_ms = max(st.max_used_age_ms, max(ages))
            if cmd.law and len(cmd.used) < len(tk.table.ids):
                st.absent_ticks += 1
        self.last_command = cmd
        flying = s.mission is not None and s.phase in FLYING and s.active
        if cmd is None and not flying:
            # not flying: the next command starts a new count (a flying vehicle whose own state
            # is too old for a command keeps counting: after a stall that is the gap itself)
            self._last_cmd_s = None
        due = now - self._last_health >= HEALTH_PERIOD_S
        if due or tk.version != self._health_version:  # a new mission is answered at once
            self._health_version = tk.version
            self.publish_health(now)
            if due:
                self._last_health = self._phased(self._last_health, now, HEALTH_PERIOD_S)
        st.busy_s += tk.busy_s + shared_s + (time.perf_counter() - t_end)
        return cmd

    def health(self, now: float) -> dict[str, Any]:
        t, st = self.link.tel, self.stats
        h = self.link.health(now)
        return {
            "sysid": self.sysid,
            "wall_s": self.wall(),
            "mission_version": self.follower.version,
            "speedup": self.speedup,
            "vehicle_minus_mission_s": self._vehicle_minus_mission_s,
            "missions_refused": dict(self.follower.refused),
            "vehicle": {
                "up": h.up,
                "mode": h.mode,
                "armed": t.armed,
                "loss": h.loss,
                "text": self.link.texts[-1] if self.link.texts else None,  # its last STATUSTEXT
            },
            "loop": {
                "ticks": st.ticks,
                "late_ticks": st.late_ticks,
                "commands": st.commands,
                "published": st.published,
                "absent_ticks": st.absent_ticks,
                "max_used_age_ms": st.max_used_age_ms,
                "tick_cost_ms": 1e3 * st.busy_s / max(st.ticks, 1),
                "max_command_gap_s": st.max_command_gap_s,
                "recent_late_fraction": st.recent_late_fraction,
                "process_cpu_s": st.process_cpu_s,
                "law_refusals": st.law_refusals,
                "pid": os.getpid(),
            },
            "neighbours": None if self.table is None else self.table.summary(),
            "absent_since": {}
            if self.table is None
            else {  # its neighbours' (the liveliness table follows every agent of the fleet)
                str(j): self.table.alive_changed_s[j]
                for j in self.table.ids
                if j not in self.table.alive and j in self.table.alive_changed_s
            },
        }

    def publish_health(self, now: float) -> None:
        self._health.put(json.dumps(self.health(now)).encode())

    def _phased(self, last_s: float, now: float, period_s: float) -> float:
        """The ``last`` time for periodic work just done at ``now``: the first time it is set
        back by this agent's phase, so the next one comes at its own point of the period; after
        that the schedule keeps its phase (a report a tick late does not delay the next ones)
        unless it fell a period behind."""
        if last_s == -math.inf:
            return now - self._phase * period_s
        nxt = last_s + period_s
        return nxt if now - nxt < period_s else now

    def stop(self) -> None:
        """A clean stop: the vehicle loiters (when it was flying) and the bus declarations go."""
        t = self.link.tel
        if t.armed and t.mode == GUIDED:
            self.link.set_mode(LOITER)
        for x in (self.table, self.pub):
            if x is not None:
                x.close()
        self._mission_sub.undeclare()
        self._health.undeclare()


@dataclass
class _Tick:
    """One agent's tick between its phases (:func:`tick_agents`)."""

    agent: Agent
    s: Sensed
    version: int
    t0_s: float  # perf_counter at its start
    table: NeighbourTable | None = None
    present: dict[int, AgentState] | None = None
    lead_s: float = 0.0
    t_to: float | None = None  # the mission time the command acts at
    t_from: list[float] | None = None  # the mission times the neighbours' samples refer to
    moved: NDArray[np.float64] | None = None  # how far the formation moved since each sample
    terms: LawTerms | AgentCommand | None = None
    busy_s: float = 0.0  # time in this agent's own phases so far


def tick_agents(agents: Sequence[Agent]) -> list[AgentCommand | None]:
    """One tick of every agent in ``agents`` (the agents of one process), their commands.

    Each agent senses, publishes and sends on its own, as :meth:`Agent.tick` alone would; what
    the agents share is done once for all of them: the neighbours of agents flying the same
    mission are carried by its reference in one call, and the law runs vectorised over every
    agent (:func:`law_commands`). Each agent's command is what it would compute alone.
    """
    ticks = []
    for a in agents:
        tk = a._tick_begin()
        tk.busy_s = time.perf_counter() - tk.t0_s
        ticks.append(tk)
    t_shared = time.perf_counter()
    groups: dict[int, list[_Tick]] = {}  # agents of one process share the decoded mission
    for tk in ticks:
        if tk.t_from is not None:
            groups.setdefault(id(tk.s.mission), []).append(tk)
    for group in groups.values():
        mission = group[0].s.mission
        assert mission is not None
        moved = group[0].agent.law.formation_motion_m(
            mission,
            [t for tk in group for t in tk.t_from or ()],
            [tk.t_to for tk in group for _ in tk.t_from or ()],
        )
        k = 0
        for tk in group:
            n = len(tk.t_from or ())
            tk.moved, k = moved[k : k + n], k + n
    flying: list[_Tick] = []
    terms: list[LawTerms] = []
    for tk in ticks:
        tk.agent._tick_terms(tk)
        if isinstance(tk.terms, LawTerms):
            flying.append(tk)
            terms.append(tk.terms)

    def refused(i: int, exc: InputError) -> None:  # said, counted; that agent sends nothing
        st = flying[i].agent.stats
        st.law_refusals += 1
        if st.law_refusals == 1 or st.law_refusals % 1000 == 0:
            log.warning(
                "agent %d: the law refused its input (%d times): %s",
                flying[i].agent.sysid,
                st.law_refusals,
                exc,
            )

    done = iter(law_commands(terms, refused))
    cmds = [next(done) if isinstance(tk.terms, LawTerms) else tk.terms for tk in ticks]
    shared_s = (time.perf_counter() - t_shared) / max(len(ticks), 1)
    return [tk.agent._tick_end(tk, c, shared_s) for tk, c in zip(ticks, cmds, strict=True)]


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
) -> dict[int, dict[str, Any]]:
    """The ``gcs agent`` process: one :class:`Agent` per id (all on one Zenoh session, or each on
    its own when ``[bus.security]`` credentials name the agent), one loop at ``live.rate_hz`` of
    vehicle time until ``stop`` is set that ticks them together (:func:`tick_agents`). Returns
    each agent's final health report."""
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
        for k, lk in zip(ids, links, strict=True):
            s = shared
            if s is None:
                s = open_session(bus, identity=f"agent-{k}")
                sessions.append(s)
            agents.append(Agent(k, lk, s, bus, live, speedup, local=local, decode=decode, liveliness=tokens))
        gc.freeze()  # what exists now lives as long as the process: keep it out of collections
        if on_ready is not None:
            on_ready(agents)
        loop = FixedRateLoop(1.0 / (live.rate_hz * agents[0].speedup))
        cpu0_s, cpu, cpu_next_s = time.process_time(), 0.0, -math.inf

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
                now = time.monotonic()
                if now >= cpu_next_s:  # 10 times a second, for the health reports: reading it
                    # each tick took 12 % of the main thread's samples with 25 agents a process
                    # and 250 in all (the process CPU clock sums every thread's; py-spy --native)
                    cpu, cpu_next_s = time.process_time() - cpu0_s, now + 0.1
                for a in agents:
                    a.stats.late_ticks += late
                    a.stats.recent_late_fraction = recent
                    a.stats.process_cpu_s = cpu
                tick_agents(agents)
        return {a.sysid: a.health(time.monotonic()) for a in agents}
    finally:
        for a in agents:
            try:
                a.stop()
            except (OSError, GcsError) as exc:
                log.warning("agent %d: clean stop incomplete: %s", a.sysid, exc)
        linkset.poll(0.0)
        linkset.close()
        if tokens is not None:
            tokens.close()
        for s in sessions:
            s.close()
