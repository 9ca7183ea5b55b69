"""Distributed mode: the supervisor publishes the mission and watches; agents fly.

:class:`DistributedSupervisor` computes no commands for the vehicles. It subscribes to every
agent's state, runs the same :class:`gcs.mission.Mission` phase logic on them (so the switch
from assembly to the path happens on the same test as in centralised runs), and publishes
each phase as a new version of the mission message (gain rows, law, direction, path, offsets,
mission clock). Agents acknowledge the version they fly in their state samples; the mission
is also served on a queryable and republished once a second, so a late or restarted agent
catches up.

The mission clock runs on the vehicles' time. Each version carries the supervisor's mission
time and wall clock at publication; an agent anchors its clock there and then counts its own
vehicle's ``time_boot_ms`` (:class:`gcs.distributed.law.MissionClock`), and publishes its mission time
in every state sample; the supervisor's mission time is the median of those (carried forward
over their age), so the path reference runs in the time the vehicles fly in even when a
simulator lags the wall clock. A pause publishes ``hold``: every agent loiters its vehicle and
its clock stands still until the next version. Hosts of one fleet need clocks synchronised
to a few milliseconds (NTP) only for the anchoring and the sample ages.

:class:`AgentProcesses` starts ``gcs agent`` processes (one per agent, or several agents per
process, each agent still with its own Zenoh session) and stops them.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.bus.mission import Leg, MissionMessage, gain_rows, offsets_dict
from gcs.bus.zenoh import (
    AGENT_PHASES,
    FLAG_LINK_UP,
    FLAG_READY,
    AgentState,
    BusConfig,
    FleetLiveliness,
    LocalStates,
    NeighbourTable,
    direct,
    health_key,
    mission_key,
)
from gcs.config import ScenarioConfig
from gcs.distributed.planinputs import PlanInputs
from gcs.errors import GcsError
from gcs.formation.gains import GainDesign
from gcs.live.loop import RENDEZVOUS_LEAD_REAL_S, RENDEZVOUS_LEAD_S, SupervisorLoop
from gcs.live.records import HealthRow, Observation, VehicleRow
from gcs.mission import ASSEMBLE, DONE, PATH, RENDEZVOUS, Command
from gcs.predict import carry
from gcs.stats import median

log = logging.getLogger("gcs.distributed.supervisor")

REPUBLISH_S = 1.0
SWITCH_MARGIN_REAL_S = 0.1  # the mission's way to every agent and its next tick (real seconds)


class DistributedSupervisor(SupervisorLoop):
    """Mission phases from the agents' published states; the mission out on the bus."""

    own_loop_commands = False  # the agents' loops command the vehicles: their lateness sets the pace

    def __init__(
        self,
        cfg: ScenarioConfig,
        design: GainDesign,
        session: Any,
        bus: BusConfig,
        speedup: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        local: LocalStates | None = None,
        liveliness: FleetLiveliness | None = None,
    ) -> None:
        """``local``, ``liveliness``: the session's :class:`LocalStates` and
        :class:`FleetLiveliness` where agents share the supervisor's session (lockstep runs)."""
        super().__init__(cfg, design, speedup, clock)
        self.session = session
        self.bus = bus
        self.wall = wall
        # the rendezvous is planned here, ahead and off the loop, and each agent gets its leg
        self.mission.plan_lead_s = max(RENDEZVOUS_LEAD_S, RENDEZVOUS_LEAD_REAL_S * speedup)
        self.mission.lead_manoeuvres = True
        self.mission.commands = False  # the agents compute theirs: phases and reference only
        self._lead_sent = False  # the lead turns went out with a mission version
        self._legs_sent: object | None = None  # the plan whose legs are on the bus
        self.rows = gain_rows(self.mission.graph)
        self._checked_reports: dict[int, float] = {}
        self._late_at_pace: dict[int, tuple[float, float]] = {}
        self._heard: set[str] = set()  # the ADS-B aircraft the agents said they keep clear of
        self._gap_seen: dict[int, float] = {}  # each agent's largest reported command gap so far
        self.inputs = PlanInputs(self.n)  # the sigmas and winds the agents report, for the plan
        self.version = 0
        self.published_phase = "standby"
        self.message: MissionMessage | None = None
        self._payload: bytes | None = None
        self._t_frozen: float | None = 0.0  # mission time while not running (before start, paused)
        self._t_last = 0.0
        self._last_publish = -math.inf
        self._excluded: set[int] = set()
        self._resume_phase = "assemble"
        self.table = NeighbourTable(
            session,
            bus,
            0,
            range(1, self.n + 1),
            clock=wall,
            speedup=speedup,
            local=local,
            liveliness=liveliness,
        )
        self.reports: dict[int, dict[str, Any]] = {}
        self._lock = threading.Lock()
        self._pub = session.declare_publisher(mission_key(bus.fleet))
        self._queryable = session.declare_queryable(mission_key(bus.fleet), self._on_query)
        self._health_sub = session.declare_subscriber(health_key(bus.fleet, "*"), direct(self._on_health))

    # ------------------------------------------------------------------ bus

    def _on_query(self, query: Any) -> None:
        payload = self._payload
        if payload is not None:
            query.reply(mission_key(self.bus.fleet), payload)

    def _on_health(self, sample: Any) -> None:
        try:
            h = json.loads(bytes(sample.payload.to_bytes()))
            sysid = int(h["sysid"])
        except (ValueError, KeyError, TypeError):
            log.warning("health report on %s refused: not the expected JSON", sample.key_expr)
            return
        if str(sample.key_expr).split("/")[3] != str(sysid):
            log.warning("health report on %s names agent %s: refused", sample.key_expr, sysid)
            return
        with self._lock:
            self.reports[sysid] = h

    def publish(self, phase: str | None = None) -> MissionMessage:
        """A new mission version for ``phase`` (default: the current one) on the bus."""
        phase = phase or self.published_phase
        m = self.mission
        ref = m.reference
        plan = m.rendezvous
        legs = None
        lead = None  # flown until the legs start, so also sent with them
        if phase == "rendezvous" and m.lead_turns.any():
            lead = {k + 1: int(t) for k, t in enumerate(m.lead_turns)}
        if plan is not None:
            legs = {
                k + 1: Leg(vp.slot, vp.path, vp.speed_mps, vp.knots) for k, vp in enumerate(plan.vehicles)
            }
        self.version += 1
        msg = MissionMessage(
            self.version,
            self.bus.fleet,
            phase,
            m.law_now() if phase == m.phase else self.cfg.law,  # c: the cruise in wind, the path's speed
            (float(m.p0[0]), float(m.p0[1])),
            self.rows,
            ref.path if ref is not None else None,
            ref.t0_s if ref is not None else None,
            # each vehicle's slot: where it is in the formation (on the path), else its nominal
            # place (an agent keeps an absent neighbour's terms from its slot)
            offsets_dict(m.slots_m()),
            self.mission.tracking,  # the config's, or engaged after a command gap
            self.cfg.tracking.lookahead_m,
            self.mission_time(),
            self.wall(),
            self.speedup,
            legs,
            m.rendezvous_t0_s if plan is not None else None,
            plan.t_s if plan is not None else None,
            lead,
            self.cfg.report.safety_distance_m if self.cfg.assembly.repel else 0.0,
        )
        self.message, self.published_phase = msg, phase
        self._payload = msg.encode()  # once: served to queries and republished as is
        self._put()
        self.event(f"mission version {self.version}: {phase}")
        return msg

    def publish_path(self) -> None:
        """A path set from outside (``Fleet.fly(path)``): a new version with it."""
        self.publish("path")

    def _put(self) -> None:
        assert self._payload is not None
        self._pub.put(self._payload)
        self._last_publish = self.clock()

    def acked(self, version: int | None = None) -> list[int]:
        """Agents whose newest state says they fly ``version`` (default: the newest) or later."""
        v = self.version if version is None else version
        return [j for j, s in self.table.present(active_only=False).items() if s.mission_version >= v]

    # ------------------------------------------------------------------ setup

    def _wait_for(self, done: Callable[[], bool], timeout_s: float) -> bool:
        t_end = self.clock() + timeout_s
        while not done():
            if self.clock() >= t_end:
                return False
            if self.message is not None and self.clock() - self._last_publish >= REPUBLISH_S:
                self._put()
            time.sleep(0.01)
        return True

    def connect(self, timeout_s: float | None = None) -> None:
        """Wait until every agent publishes (liveliness and a fresh state whose link is up)."""
        t = self.cfg.live.connect_timeout_s if timeout_s is None else timeout_s
        if self.message is None:
            self.publish("standby")

        def up() -> list[int]:
            p = self.table.present(active_only=False)
            return [k for k in range(1, self.n + 1) if k not in p or not p[k].flags & FLAG_LINK_UP]

        if not self._wait_for(lambda: not up(), t):
            raise GcsError(
                f"connect: expected every agent on the bus with its vehicle within {t:g} s, "
                f"got none (or no vehicle link) from agents {up()}"
            )

    def prepare(self) -> None:
        """Publish ``ready``: each agent sets its vehicle's telemetry rates, GUIDED, and arms it.
        Raises naming each agent whose vehicle is not armed in GUIDED in time."""
        self.publish("ready")
        t = (self.cfg.live.ack_timeout_s * (self.cfg.live.ack_retries + 1)) + 2.0

        def missing() -> list[int]:
            p, ok = self.table.present(active_only=False), set(self.acked())
            return [
                k for k in range(1, self.n + 1) if k not in ok or k not in p or not p[k].flags & FLAG_READY
            ]

        if not self._wait_for(lambda: not missing(), t + 1.0):
            why = []
            for k in missing():
                v = self.reports.get(k, {}).get("vehicle", {})
                text = f" ({v['text']})" if v.get("text") else ""
                why.append(f"agent {k}: mode {v.get('mode', '?')}, armed={v.get('armed', '?')}{text}")
            raise GcsError("arm: expected every vehicle armed in GUIDED, got " + "; ".join(why))

    # ------------------------------------------------------------------ time

    def _start_clock(self) -> None:
        self._t0_real = self.clock()
        self.publish("rendezvous" if self.mission.phase == RENDEZVOUS else "assemble")
        self._t_frozen = None

    def mission_time(self) -> float:
        """The agents' mission clock: median over agents flying the newest version of the
        mission time in their newest sample, carried forward over its age (never backwards)."""
        wall = self.wall()
        return self._mission_time(self.table.present(wall, active_only=False), wall)

    def _mission_time(self, p: dict[int, AgentState], wall: float) -> float:
        if self._t_frozen is not None:
            return self._t_frozen
        ts = [
            s.t_mission_s + (wall - s.t_state_s) * self.speedup
            for s in p.values()
            if s.mission_version == self.version
        ]
        if ts:
            t = median(ts)
        else:
            assert self.message is not None
            t = self.message.mission_time(wall)
        self._t_last = max(self._t_last, t)
        return self._t_last

    def vehicle_time(self) -> float | None:
        return None

    @property
    def vehicle_t0_s(self) -> float | None:  # type: ignore[override]
        """The vehicles' clock at mission time 0 (median of the agents' reports), so the run can
        be rebuilt from the agents' tlogs."""
        vals = [
            h["vehicle_minus_mission_s"]
            for h in self._reports().values()
            if h.get("vehicle_minus_mission_s") is not None
        ]
        return median(vals) if vals else None

    def _wait(self, timeout_s: float) -> None:
        time.sleep(max(0.0, min(timeout_s, 0.05)))

    def _idle(self, now: float) -> None:
        if self.clock() - self._last_publish >= REPUBLISH_S:
            self._put()

    # ------------------------------------------------------------------ operator actions

    def pause(self) -> None:
        if self.state != "flying":
            return
        self._resume_phase = self.published_phase
        self._t_frozen = self.mission_time()
        self.publish("hold")
        self.state = "paused"
        self.event("paused: every agent loiters its vehicle")

    def resume(self) -> None:
        if self.state != "paused":
            return
        self.publish(self._resume_phase)
        self._t_frozen = None
        self.state = "flying"
        self.event("resumed")

    def _abort_vehicles(self) -> list[str]:
        """Every agent sends its vehicle RTL and disarms it; those still armed after 2 s."""
        self.publish("abort")

        def armed() -> list[int]:
            return [
                k for k in range(1, self.n + 1) if self.reports.get(k, {}).get("vehicle", {}).get("armed")
            ]

        t_end = self.clock() + 2.0 + 2 * REPUBLISH_S
        while self.clock() < t_end:
            time.sleep(0.05)
            fresh = [
                k
                for k in range(1, self.n + 1)
                if self.reports.get(k, {}).get("mission_version", 0) >= self.version
            ]
            if len(fresh) == self.n and not armed():
                break
        return [f"vehicle {k}: still armed; RTL" for k in armed()]

    def hold(self) -> None:
        """The last word of a clean stop: every agent loiters its vehicle."""
        if self.published_phase not in ("hold", "done", "abort"):
            self.publish("hold")

    # ------------------------------------------------------------------ loop

    def observe(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Planar positions, headings and the active mask from the agents' newest fresh states,
        each carried from when its vehicle measured it to now (at most 0.5 s)."""
        wall = self.wall()
        return self._arrays(self.table.present(wall, active_only=False), wall)

    def _arrays(
        self, p: dict[int, AgentState], wall: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        q = np.full((self.n, 2), np.nan)
        psi = np.full(self.n, np.nan)
        active = np.zeros(self.n, dtype=bool)
        if not p:
            return q, psi, active
        # the agents' own prediction (predicted_pose), carried for all of them in one call
        idx = np.fromiter(p.keys(), dtype=np.int64, count=len(p)) - 1
        cols = np.array(
            [(s.x_m, s.y_m, s.psi_rad, s.v_mps, s.omega_radps, s.t_state_s) for s in p.values()]
        ).T
        x, y, h = carry(*cols[:5], (wall - cols[5]) * self.speedup)
        q[idx, 0], q[idx, 1], psi[idx] = x, y, h
        active[idx] = [s.active for s in p.values()]
        return q, psi, active

    def _transitions(self, active: NDArray[np.bool_], t_m: float) -> None:
        """Agents excluded and rejoined since the last tick, as events at the tick's mission
        time ``t_m`` (computing it again for each took a fifth of the supervisor's samples with
        250 agents on a saturated machine, where many come and go)."""
        for k in np.flatnonzero(self._active != active):
            if self._active[k] and not active[k]:
                self.stats.downs += 1
                self.event(f"agent {k + 1} excluded from the formation (no fresh active state)", t_m)
                self._excluded.add(int(k))
            elif active[k] and k in self._excluded:
                self._excluded.discard(int(k))
                self.stats.rejoins += 1
                self.event(f"agent {k + 1} rejoined the formation", t_m)
        self._active = active

    def _observe_tick(self) -> Observation:
        """The agents' newest states (one snapshot for the whole tick), the mission's
        transitions of who flies, and the mission time they imply."""
        if self.clock() - self._last_publish >= REPUBLISH_S:
            self._put()
        wall = self.wall()
        p = self.table.present(wall, active_only=False)
        q, psi, active = self._arrays(p, wall)
        t_m = self._mission_time(p, wall)
        self._transitions(active, t_m)
        ages = [(wall - s.t_send_s) * self.speedup for k, s in p.items() if active[k - 1]]
        return Observation(self.clock(), t_m, q, psi, active, max(ages, default=0.0), present=p)

    def _before_step(self, obs: Observation) -> None:
        self._check_agents(obs.t_m)
        said = self.inputs.apply(self.mission, obs.active, obs.now_s)
        if said:
            self.event(said)
        if self.mission.phase == ASSEMBLE:  # only the switch to the path needs it
            self.mission.switch_lead_s = self.switch_lead_s(obs.present)

    def _act(
        self, obs: Observation, cmd: Command, phase_before: str
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Publish what changed (the lead turns, the legs, the phase); this process commands
        nothing, so it records the agents' measured speeds and turn rates."""
        if self.mission.pending_rendezvous is not None and not self._lead_sent:
            self._lead_sent = True  # the agents turn away from each other while it is planned
            self.publish("rendezvous")
        if self.mission.rendezvous is not None and self._legs_sent is not self.mission.rendezvous:
            # the plan is in: every vehicle gets its leg and its slot's gain row
            self._legs_sent = self.mission.rendezvous
            self.rows = gain_rows(self.mission.graph, self.mission.vehicle_of)
            if cmd.phase == RENDEZVOUS:
                self.publish("rendezvous")
        if cmd.phase != phase_before:
            self.publish({ASSEMBLE: "assemble", PATH: "path", DONE: "done"}[cmd.phase])
        elif (
            cmd.phase == PATH
            and self.mission.tracking
            and self.message is not None
            and not self.message.tracking
        ):
            self.publish()  # guidance engaged (the filter moved a vehicle): every agent flies it
        p, active = obs.present, obs.active
        v = np.array([p[k].v_mps if active[k - 1] else np.nan for k in range(1, self.n + 1)])
        w = np.array([p[k].omega_radps if active[k - 1] else np.nan for k in range(1, self.n + 1)])
        return v, w

    def switch_lead_s(self, p: dict[int, AgentState]) -> float:
        """How long after this tick (vehicle s) a phase switch can act on every vehicle: the
        agents hear it over the bus, and the commands they send then act their loop delay later
        (each state says it: ``ahead_s``). Judged at the tick's mission time but started without
        this lead, the path began that much late for every vehicle (a loop delay of 300 ms made
        the formation turn onto the first arc 2-3 m late, the whole path shifted)."""
        ahead = max((s.ahead_s for s in p.values()), default=0.0)
        return self.speedup * (ahead + SWITCH_MARGIN_REAL_S) + 2.0 / self.cfg.live.rate_hz

    def agents_late(self) -> dict[int, tuple[float, float]]:
        """Each agent's newest report at the present pace: (its wall time, recent late fraction);
        kept by :meth:`_check_agents` as reports arrive (about once a second each)."""
        return self._late_at_pace

    def _apply_speedup(self, old: float, new: float) -> None:
        """The stale window follows, and a new mission version tells every agent the new pace."""
        super()._apply_speedup(old, new)
        self._late_at_pace = {}  # reports made at the old pace do not count at the new one
        self.table.set_speedup(new)
        self.publish()

    def _check_agents(self, t_m: float) -> None:
        """What the agents' health reports say about their own loops (once per new report);
        ``t_m``: the tick's mission time (computing it again for each report of a late agent
        took 45 % of the supervisor's samples with 250 agents, when many were late)."""
        with self._lock:
            reports = [
                (k, h) for k, h in self.reports.items() if h.get("wall_s") != self._checked_reports.get(k)
            ]
        for k, h in reports:
            self._checked_reports[k] = h.get("wall_s")
            loop = h.get("loop") or {}
            self.inputs.take(k, h)
            if 1 <= k <= self.n and isinstance(loop.get("safety_interventions"), int):
                self.mission.safety_interventions[k - 1] = loop["safety_interventions"]
            for who in loop.get("traffic") or ():
                if isinstance(who, str) and who not in self._heard:
                    self._heard.add(who)
                    self.event(f"traffic {who} reported (ADSB_VEHICLE): kept clear of (agent {k})", t_m)
            t, late = h.get("wall_s"), float(loop.get("recent_late_fraction", 0.0) or 0.0)
            if h.get("speedup") == self.speedup and isinstance(t, int | float):
                self._late_at_pace[k] = (float(t), late)
                self.pace_news = True
            if late > 0.01:
                self.degradation.raise_(
                    "agent_late_ticks",
                    f"agent {k}: {100 * loop['recent_late_fraction']:.1f} % of its recent control ticks late "
                    f"(its process does not get the CPU it needs)",
                    t_m,
                )
            gap = loop.get("max_command_gap_s", 0.0) or 0.0
            new_gap = gap > self._gap_seen.get(k, 0.0)  # the report's maximum grew: a gap just now
            self._gap_seen[k] = max(gap, self._gap_seen.get(k, 0.0))
            self.stats.max_command_gap_s = max(self.stats.max_command_gap_s, gap)
            if gap > self.cfg.live.command_ttl_s:
                long_failsafe = gap > self.cfg.live.command_ttl_s + self.cfg.live.guidance_after_failsafe_s
                if new_gap and long_failsafe and self.mission.engage_guidance(t_m):
                    self.publish()  # the agents fly path-tracking guidance from this version on
                    self.event("path-tracking guidance engaged for the rest of the path (command gap)")
                self.degradation.raise_(
                    "command_gap",
                    f"agent {k}'s vehicle went {gap:.2f} s (vehicle time) without a command, longer than "
                    f"its guided-command timeout ({self.cfg.live.command_ttl_s:g} s): it flew its failsafe",
                    t_m,
                )

    # ------------------------------------------------------------------ health

    def states(self) -> dict[int, VehicleRow]:
        q, psi, active = self.observe()
        p = self.table.present(active_only=False)
        out: dict[int, VehicleRow] = {}
        for k in range(1, self.n + 1):
            r = self.reports.get(k, {}).get("vehicle", {})
            s = p.get(k)
            out[k] = {
                "x_m": float(q[k - 1, 0]),
                "y_m": float(q[k - 1, 1]),
                "psi_rad": float(psi[k - 1]),
                "speed_mps": s.v_mps if s else math.nan,
                "omega_radps": s.omega_radps if s else math.nan,
                "mode": r.get("mode", "?"),
                "armed": bool(r.get("armed", False)),
                "active": bool(active[k - 1]),
                "heard_age_s": self.wall() - s.t_send_s if s else math.inf,
                "loss": float(r.get("loss", 0.0)),
                "phase": AGENT_PHASES[s.phase] if s else None,
                "mission_version": s.mission_version if s else None,
            }
        return out

    def _reports(self) -> dict[int, dict[str, Any]]:
        """A copy of each agent's last health report."""
        with self._lock:
            return {k: dict(v) for k, v in sorted(self.reports.items())}

    def health(self) -> dict[int, HealthRow]:
        """Each agent's last health report, as the row both modes give."""
        wall = self.wall()
        rows = {}
        for k, r in self._reports().items():
            veh = r.get("vehicle", {})
            rows[k] = HealthRow(
                k,
                bool(veh.get("up", False)),
                str(veh.get("mode", "?")),
                bool(veh.get("armed", False)),
                float(veh.get("loss", 0.0)),
                wall - float(r.get("wall_s", -math.inf)),
                report=r,
            )
        return rows

    def link_losses(self) -> list[float]:
        return [
            float(self.reports.get(k, {}).get("vehicle", {}).get("loss", 0.0)) for k in range(1, self.n + 1)
        ]

    def neighbour_metrics(self) -> dict[str, Any]:
        """Neighbour-data age and loss per agent (from the agents' health reports), and totals."""
        per: dict[str, Any] = {}
        p99s, drops, lost = [], 0, 0
        for k, h in sorted(self._reports().items()):
            nb = h.get("neighbours") or {}
            loop = h.get("loop") or {}
            per[str(k)] = {
                "received": nb.get("received", 0),
                "lost": nb.get("lost", 0),
                "loss": nb.get("loss", 0.0),
                "dropped": nb.get("dropped", 0),
                "age_p50_ms": nb.get("age_p50_ms"),
                "age_p99_ms": nb.get("age_p99_ms"),
                "max_used_age_ms": loop.get("max_used_age_ms"),
                "absent_ticks": loop.get("absent_ticks", 0),
                "commands": loop.get("commands", 0),
            }
            if nb.get("age_p99_ms") is not None:
                p99s.append(nb["age_p99_ms"])
            drops += nb.get("dropped", 0)
            lost += nb.get("lost", 0)
        return {
            "neighbour_age_p99_ms": max(p99s) if p99s else None,
            "neighbour_drops": drops,
            "neighbour_lost": lost,
            "neighbours_per_agent": per,
        }

    def close(self) -> None:
        self.table.close()
        self._health_sub.undeclare()
        self._queryable.undeclare()
        self._pub.undeclare()
