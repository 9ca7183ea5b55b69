"""One agent's controller, as a companion computer runs it (distributed mode): the thin I/O
around the pure :mod:`gcs.distributed.law`.

:class:`Agent` reads its own vehicle over MAVLink, publishes its state on Zenoh, keeps the newest
fresh state of each neighbour in its gain row, and computes its own ``(v, omega)`` with the law.
Everything it needs of the design arrives in the supervisor's mission message
(:mod:`gcs.bus.mission`): its gain row, the law's parameters, the phase, the desired direction
and, on the path, the path, its start time and its own offset in the rigid formation.
:func:`gcs.distributed.ticks.tick_agents` ticks the agents of one process together (one
:class:`Tick` each); the process loop of ``gcs agent`` is
:func:`gcs.distributed.main.run_agents`. Its own state is the process's
:class:`gcs.distributed.ownfilter.OwnFilter` estimate where one is given."""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.bus.mission import MissionFollower, MissionMessage, decode_mission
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
)
from gcs.config import LiveConfig
from gcs.distributed.law import (
    FLYING,
    AgentCommand,
    AgentLaw,
    LawTerms,
    MissionClock,
    predicted_position,
)
from gcs.distributed.ownfilter import OwnFilter
from gcs.distributed.tickdata import AgentStats, Sensed
from gcs.link.commanding import Commander, ProfileResolver, wind_known, wind_of
from gcs.link.frames import COURSE_MIN_SPEED_MPS, ned_to_planar, yaw_rate_to_omega
from gcs.link.ids import GUIDED, LOITER, RTL
from gcs.link.vehicle import VehicleLink
from gcs.predict import MAX_PREDICT_S, CommandHistory, replay_one

log = logging.getLogger("gcs.distributed.agent")
PROFILE_ASK_S = 0.3  # vehicle s between steps of resolving the command profile (caps, params)

RETRY_S = 1.0  # mode / arm requests to the own vehicle, at most once per this (real seconds)
HEALTH_PERIOD_S = 1.0
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # spreads the agents' once-a-second work over the second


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
        own_filter: OwnFilter | None = None,
    ) -> None:
        """``local``, ``liveliness``: the :class:`LocalStates` and :class:`FleetLiveliness` of
        ``session`` when other agents share it; ``decode``: the process's
        :class:`gcs.bus.mission.MissionDecoder` (one decode of each mission payload for all its
        agents); ``own_filter``: the process's filter of its vehicles' states (one holding
        ``link``), None to fly each sample as it came."""
        self.sysid = sysid
        self.local = local
        self.liveliness = liveliness
        self.link = link
        self.own_filter = own_filter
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
        self._cmd_hist: CommandHistory[float] = CommandHistory()  # (local time, v, omega) sent
        self.commander: Commander | None = None  # the command profile, once resolved
        self._profile_at = -math.inf
        self._resolver = ProfileResolver(live.command, live.wind_compensation)
        # once-a-second work (heartbeat, health report) at a phase of its own: all the agents of a
        # process tick in one loop pass, so in step they made every twentieth tick of every process
        # several times a usual one, and on a loaded machine late
        self._phase = (sysid * GOLDEN) % 1.0
        self._last_hb = -math.inf
        self._last_health = -math.inf
        self._next_pub = -math.inf
        self._health_version = -1
        self._ready_said = False  # the plan_ready of the last health report
        self.health_wall_s: float | None = None  # the wall time of the last health report put
        self.v_flown = (0.0, math.inf)  # the speeds its vehicle is seen to fly (own_pose)
        self.measured = (math.nan, 0.0)  # its speed and turn rate when last measured (own_pose)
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
        e = None if self.own_filter is None else self.own_filter.of(self.link)
        if e is not None and e.boot_ms != t.boot_ms:  # fused at an earlier sample: from its stamp
            vc = self.link.vclock
            e = None if vc.offset_s is None else e
            t_pos = t_pos if e is None else vc.local_time(e.boot_ms / 1e3)
        if e is not None:  # the estimate at the last sample fused
            x0, y0, course, psi0 = e.x_m, e.y_m, e.course_rad, e.heading_rad
            speed, omega = e.speed_mps, e.omega_radps
        else:
            wr = t.yaw_rate_radps if math.isfinite(t.yaw_rate_radps) else 0.0
            vn = t.vn_mps if math.isfinite(t.vn_mps) else 0.0
            ve = t.ve_mps if math.isfinite(t.ve_mps) else 0.0
            x0, y0, psi_att = (float(a) for a in ned_to_planar(t.north_m, t.east_m, t.yaw_rad))
            omega = float(yaw_rate_to_omega(wr))
            skew = min(max((t_pos - t_att) * speedup, -1.0), 1.0) if math.isfinite(t_att) else 0.0
            speed, course, psi0 = math.hypot(vn, ve), math.atan2(vn, ve), psi_att + omega * skew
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
        m = self.follower.current  # a vehicle that misses its speeds is carried at what it flies
        lo, hi = self.v_flown = (0.0, math.inf) if m is None else self._cmd_hist.flown_mps(
            self.clock(), speed, m.law.v_min_mps, m.law.v_max_mps, speedup)  # fmt: skip
        if self.commander is not None and self.commander.reads_course and speed > COURSE_MIN_SPEED_MPS:
            psi0 = course  # an aircraft in wind moves along its course
        x, y, psi = replay_one(
            x0,
            y0,
            course,
            psi0,
            speed,
            omega,
            (t_pos - t_local_s) * speedup,
            0.0,
            [((h[0] + lead - t_local_s) * speedup, min(max(h[1], lo), hi), h[2]) for h in hist],
        )
        self.measured = (speed, omega)  # what it flew when measured (the safety filter's Response)
        if hist and hist[-1][0] + lead >= t_pos:
            speed, omega = min(max(hist[-1][1], lo), hi), hist[-1][2]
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
        if not self.link.is_up(now):
            return
        mission = self.mission
        unresolved = self.commander is None and not self._resolver.refused
        if unresolved and mission is not None and phase in ("ready", *FLYING) and now >= self._profile_at:
            self.commander = self._resolver.step(self.link, mission.law)  # as soon as answered
            self._profile_at = now + PROFILE_ASK_S / self.speedup
            if self.commander is not None:
                log.info("agent %d: %s (%s)", self.sysid, self.commander.profile, self._resolver.why)
        if now < self._retry_at:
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
            | (FLAG_READY if active and self.commander is not None else 0)  # ready: it can be commanded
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

    def _tick_begin(self) -> Tick:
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
        tk = Tick(self, s, self.follower.version, t_busy)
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

    def _tick_terms(self, tk: Tick) -> None:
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
        tk.terms = self.law.terms(s.mission, tk.t_to, own[0], own[1], own[2], nb, tk.slot_shift)

    def _tick_end(self, tk: Tick, cmd: AgentCommand | None, shared_s: float) -> AgentCommand | None:
        """Send ``cmd`` and keep the counts; ``shared_s``: this agent's part of the batched work."""
        t_end = time.perf_counter()
        st, s, now = self.stats, tk.s, tk.s.now_s
        if cmd is not None and tk.table is not None and tk.present is not None:
            if self.commander is None:  # not resolved yet: a velocity set-point (an ArduPlane ignores it)
                self.link.velocity(cmd.v_mps, cmd.omega_radps)
            else:
                self.commander.send(
                    [self.link],
                    np.array([cmd.v_mps]),
                    np.array([cmd.omega_radps]),
                    now,
                    self.speedup,
                    None if s.own is None else np.array([s.own[2]]),  # the course where it acts
                )
            self._cmd_hist.add(now, cmd.v_mps, cmd.omega_radps, self.speedup)
            if self._last_cmd_s is not None:
                gap = (now - self._last_cmd_s) * self.speedup
                st.max_command_gap_s = max(st.max_command_gap_s, gap)
            self._last_cmd_s = now
            st.commands += 1
            ages = [s.wall_s - tk.present[j].t_send_s for j in cmd.used]
            if ages:
                st.max_used_age_ms = max(st.max_used_age_ms, 1e3 * max(ages))
                st.stale_used += sum(a > tk.table.stale_after_s for a in ages)
            if cmd.law and len(cmd.used) < len(tk.table.ids):
                st.absent_ticks += 1
        self.last_command = cmd
        flying = s.mission is not None and s.phase in FLYING and s.active
        if cmd is None and not flying:
            # not flying: the next command starts a new count (a flying vehicle whose own state
            # is too old for a command keeps counting: after a stall that is the gap itself)
            self._last_cmd_s = None
        due = now - self._last_health >= HEALTH_PERIOD_S
        ready = self.plan_ready(now)  # said at once: the rendezvous plan waits for it
        if due or tk.version != self._health_version or ready != self._ready_said:
            self._health_version, self._ready_said = tk.version, ready
            self.publish_health(now)
            if due:
                self._last_health = self._phased(self._last_health, now, HEALTH_PERIOD_S)
        st.busy_s += tk.busy_s + shared_s + (time.perf_counter() - t_end)
        return cmd

    def filtered(self) -> dict[str, float] | None:
        """The own estimate's standard deviations (position, and the angle the law flies: the
        course for a vehicle that reads it, else the heading); None unfiltered."""
        sig = None if self.own_filter is None else self.own_filter.sigmas(self.link)
        if sig is None:
            return None
        course = self.commander is not None and self.commander.reads_course
        return {"pos_sigma_m": sig[0], "heading_sigma_deg": math.degrees(sig[1] if course else sig[2])}

    def wind(self, now: float) -> dict[str, Any] | None:
        """The own vehicle's wind and airspeed envelope where it flies through the air (its
        command profile reads the course), for the supervisor's planning; None otherwise."""
        c = self.commander
        if c is None or not c.reads_course or c.envelope_mps is None:
            return None
        wn, we = wind_of(self.link, now, self.speedup)
        return {
            "n_mps": wn,
            "e_mps": we,
            "measured": self.link.tel.valid and wind_known(self.link, now, self.speedup),
            "envelope_mps": list(c.envelope_mps),
            "banks": c.profile != "velocity",
        }

    def plan_ready(self, now: float) -> bool:
        """Whether the supervisor has what it plans this vehicle with: its command profile
        (or the reason there is none) and, where it flies through the air, a measured wind."""
        c = self.commander
        if c is None:
            return bool(self._resolver.refused)
        if not c.reads_course or c.envelope_mps is None:
            return True
        return self.link.tel.valid and wind_known(self.link, now, self.speedup)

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
                "command_profile": self.commander.profile if self.commander is not None else "",
                "profile_refused": self._resolver.refused,  # why no profile: then nothing is sent
                "published": st.published,
                "absent_ticks": st.absent_ticks,
                "max_used_age_ms": st.max_used_age_ms,
                "stale_used": st.stale_used,
                "tick_cost_ms": 1e3 * st.busy_s / max(st.ticks, 1),
                "max_command_gap_s": st.max_command_gap_s,
                "recent_late_fraction": st.recent_late_fraction,
                "process_cpu_s": st.process_cpu_s,
                "law_refusals": st.law_refusals,
                "safety_interventions": st.safety_interventions,
                "traffic": sorted(st.traffic_heard),
                "pid": os.getpid(),
            },
            "filter": self.filtered(),
            "wind": self.wind(now),
            "plan_ready": self.plan_ready(now),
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
        h = self.health(now)
        self._health.put(json.dumps(h).encode())
        self.health_wall_s = h["wall_s"]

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
class Tick:
    """One agent's tick between its phases (:func:`gcs.distributed.ticks.tick_agents`)."""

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
    slot_shift: tuple[float, float] | None = None  # where the formation is (the gap kept)
    busy_s: float = 0.0  # time in this agent's own phases so far
