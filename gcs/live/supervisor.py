"""The live formation supervisor: telemetry in, one vectorised law step, commands out.

A fixed-rate loop (``LiveConfig.rate_hz`` of vehicle time; ``speedup`` real-time factor when
the pool runs faster than real time) gathers the latest state of every vehicle through
:mod:`gcs.link.frames`, runs the same :class:`gcs.mission.Mission` as model runs, and sends
each active vehicle its ``(v, omega)``. Late ticks are counted.

An agent is *active* while its link is up, its telemetry is valid and it is armed in GUIDED.
Inactive agents are absent for the law (their neighbours drop their terms); a vehicle that
comes back (rebooted, or out of a failsafe) is put back in GUIDED and armed, and rejoins.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.addressing import vehicle_sysid
from gcs.config import ScenarioConfig
from gcs.errors import LinkError
from gcs.formation.gains import GainDesign
from gcs.formation.safety import speed_range_flown
from gcs.link.commanding import (
    AIR_STREAMS,
    PLANE_PARAMS,
    PLANE_STREAM_HZ,
    PLANE_STREAMS,
    Commander,
    air_relative,
    check_plane_limits,
    resolve,
    wind_of,
)
from gcs.link.frames import COURSE_MIN_SPEED_MPS, yaw_rate_to_omega
from gcs.link.ids import GUIDED, LOITER, RTL
from gcs.link.linkset import LinkSet
from gcs.link.telemetry import FleetTelemetry, LinkHealth
from gcs.link.vehicle import VehicleLink
from gcs.live.fence import sync_fence
from gcs.live.loop import RENDEZVOUS_LEAD_REAL_S, RENDEZVOUS_LEAD_S, Stepper, SupervisorLoop
from gcs.live.pools import TrueStates
from gcs.live.records import HealthRow, Observation, VehicleRow
from gcs.live.traffic import fleet_traffic
from gcs.live.truth import TruthCheck
from gcs.mission import ASSEMBLE, RENDEZVOUS, Command
from gcs.predict import MAX_PREDICT_S, CommandHistory, replay
from gcs.statefilter import Estimate, SampleFilter
from gcs.stats import median, nanmedian

log = logging.getLogger("gcs.live.supervisor")

REJOIN_RETRY_S = 1.0
RECEIVE_BUDGET_PERIODS = 0.5  # real time: a poll of the links reads for at most this share of a period


class Supervisor(SupervisorLoop):
    """Centralised mode: every agent's command in one step of the formation law."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        design: GainDesign,
        links: LinkSet,
        speedup: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        stepper: Stepper | None = None,
        truth: Callable[[], TrueStates] | None = None,
    ) -> None:
        """``stepper``: a lockstep pool; the supervisor then runs on its virtual clock (speed-up
        1) and steps it one control period per tick, so every number is exact. ``truth``: the
        pool's own states, for the run's report of the state errors."""
        if stepper is not None:
            clock, speedup = stepper.clock, 1.0
            for lk in links.links:
                lk.clock = clock
            links.clock = clock
            links.pump = self._step_pool
            self._own_addrs = {lk.transport.sock.getsockname()[:2] for lk in links.links}
        n = cfg.formation.n
        if len(links.links) != n:
            raise LinkError(f"vehicles: expected {n} links (one per agent), got {len(links.links)}")
        super().__init__(cfg, design, speedup, clock, stepper)
        self.links = links
        self.by_agent: list[VehicleLink] = links.links
        if stepper is None:  # real time: the rendezvous is planned ahead, in a worker process
            self.mission.plan_lead_s = max(RENDEZVOUS_LEAD_S, RENDEZVOUS_LEAD_REAL_S * speedup)
            self.mission.lead_manoeuvres = True
        self._last_cmd_t = np.full(self.n, np.nan)  # local time of each vehicle's last command
        # commands sent (local time, v, omega; NaN where not sent), replayed by the prediction
        self._cmd_hist: CommandHistory[NDArray[np.float64]] = CommandHistory()
        self._paused_real = 0.0
        self._pause_started: float | None = None
        self._paused_vehicle = 0.0
        self._pause_vt: float | None = None
        self._last_hb = -math.inf
        self._rejoin_at: dict[int, float] = {}
        self._rx_seen = 0.0
        self._shed_seen = self._spent_seen = self._drops_seen = 0
        self.vehicle_t0_s: float | None = None  # vehicles' boot time when the mission clock started
        self.last_command: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.commander = Commander("velocity", cfg.law.omega_max_radps)  # until prepare() resolves it
        # between the links and the law: each vehicle's samples fused (None: the samples as they came)
        self.filter = SampleFilter(n, cfg.filter.noise) if cfg.filter.kind == "ctrv" else None
        self.estimate: Estimate | None = None
        self.truth_check = TruthCheck(truth) if truth is not None else None
        self._raw: tuple[NDArray[np.float64], ...] = ()  # the latest samples, planar (x, y, vx, vy, t)
        self._motion: tuple[NDArray[np.float64], ...] = ()  # as measured: x, y, course, speed, omega, age
        self._flew = np.zeros(self.n, dtype=bool)  # vehicles that have flown the formation
        self._sent_t = np.full(self.n, -np.inf)  # local time of each vehicle's last command ever
        self._heard: set[str] = set()  # the ADS-B traffic said so far
        self.profile_note = ""
        self._real_time_follows(speedup)

    def _real_time_follows(self, speedup: float) -> None:
        """Heartbeat period, link-down times, the links' clocks and (real time) the links'
        receive budget at ``speedup``."""
        live = self.cfg.live
        self.heartbeat_s = 1.0 / speedup  # 1 Hz of vehicle time
        self.links.heartbeat_s = self.heartbeat_s
        if self.stepper is None:  # a poll reads for at most half a control period, arming too
            self.links.receive_budget_s = RECEIVE_BUDGET_PERIODS / (live.rate_hz * speedup)
        dt_tel = 1.0 / (live.telemetry_hz * speedup)
        for lk in self.by_agent:
            lk.down_after_s = max(live.down_after_periods * dt_tel, live.min_down_after_s)
            lk.speedup = speedup

    def _apply_speedup(self, old: float, new: float) -> None:
        super()._apply_speedup(old, new)
        self._real_time_follows(new)
        if self._t0_real is not None:  # the wall-clock stand-in for mission time stays continuous
            now = self.clock()
            run = now - self._t0_real - self._paused_real
            self._t0_real = now - self._paused_real - run * old / new

    def connect(self, timeout_s: float | None = None) -> None:
        """Wait for a heartbeat from every vehicle (agent k expects system id
        :func:`~gcs.link.ids.vehicle_sysid` ``(k)`` on its own link: k up to 250)."""
        t = self.cfg.live.connect_timeout_s if timeout_s is None else timeout_s
        ok = self.links.wait(lambda: all(lk.tel.mode is not None for lk in self.by_agent), t)
        if not ok:
            missing = [lk.sysid or lk.url for lk in self.by_agent if lk.tel.mode is None]
            raise LinkError(
                f"connect: expected a heartbeat from every vehicle within {t:g} s, got none from {missing}"
            )
        wrong = [(k + 1, lk.sysid) for k, lk in enumerate(self.by_agent) if lk.sysid != vehicle_sysid(k + 1)]
        if wrong:
            raise LinkError(
                f"connect: expected system id k for agent k (k - 250 above 250, and so on), "
                f"got (agent, sysid) {wrong[:10]}"
            )

    def prepare(self) -> None:
        """The command profile and the limits the vehicles hold, telemetry rates, GUIDED, arm:
        every vehicle must ACCEPT (else :class:`LinkError` naming it)."""
        live = self.cfg.live
        lks = self.by_agent
        hz = live.telemetry_hz
        self.commander = self._commander()
        streams = [(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, hz), (mavlink.MAVLINK_MSG_ID_ATTITUDE, hz)]
        if self.commander.reads_course:  # airspeed and wind, for the wind-aware set-points
            wanted = PLANE_STREAMS if self.commander.profile != "velocity" else AIR_STREAMS
            streams += [(msg_id, min(hz, PLANE_STREAM_HZ)) for msg_id in wanted]
        for msg_id, rate_hz in streams:
            self.links.command(  # sends it once to each vehicle and retries only the silent
                lks,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                (msg_id, 1e6 / rate_hz),
                live.ack_timeout_s / self.speedup + 0.2,
                live.ack_retries,
                "telemetry rate",
            )
        self.links.command(
            lks,
            mavlink.MAV_CMD_DO_SET_MODE,
            (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED),
            live.ack_timeout_s,
            live.ack_retries,
            "set GUIDED",
        )
        self.links.command(
            lks, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0), live.ack_timeout_s, live.ack_retries, "arm"
        )
        self.links.wait(
            lambda: all(lk.tel.armed and lk.tel.mode == GUIDED and lk.tel.valid for lk in lks), 5.0
        )
        sync_fence(self)  # [live] fence: read (planned round) or written

    # ------------------------------------------------------------------ time

    def mission_time(self, now: float | None = None) -> float:
        """Seconds of vehicle time since the mission started, pauses excluded.

        The vehicles' own clock (``time_boot_ms``) is the time base, so the law and the path
        reference run in the time the vehicles fly in, whatever the pool's speed-up or lag; the
        local clock times the real-time factor stands in while no telemetry is fresh.
        """
        if self._t0_real is None:
            return 0.0
        now = self.clock() if now is None else now
        vt = self.vehicle_time(now)
        if vt is None or self.vehicle_t0_s is None:
            paused = self._paused_real + (
                now - self._pause_started if self._pause_started is not None else 0.0
            )
            return (now - self._t0_real - paused) * self.speedup
        paused_v = self._paused_vehicle + (vt - self._pause_vt if self._pause_vt is not None else 0.0)
        return vt - self.vehicle_t0_s - paused_v

    # ------------------------------------------------------------------ operator actions

    def _mode_all(self, mode: int) -> None:
        for lk in self.by_agent:
            lk.set_mode(mode)

    def pause(self) -> None:
        """All vehicles loiter; the mission clock stops."""
        if self.state != "flying":
            return
        self._mode_all(LOITER)
        self._pause_started = self.clock()
        self._pause_vt = self.vehicle_time()
        self.state = "paused"
        self.event("paused: all vehicles LOITER")

    def resume(self) -> None:
        if self.state != "paused":
            return
        self.links.command(
            self.by_agent,
            mavlink.MAV_CMD_DO_SET_MODE,
            (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED),
            self.cfg.live.ack_timeout_s,
            self.cfg.live.ack_retries,
            "resume (GUIDED)",
        )
        assert self._pause_started is not None
        self._paused_real += self.clock() - self._pause_started
        self._pause_started = None
        vt = self.vehicle_time()
        if vt is not None and self._pause_vt is not None:
            self._paused_vehicle += vt - self._pause_vt
        self._pause_vt = None
        self.state = "flying"
        self.event("resumed")

    def _abort_vehicles(self) -> list[str]:
        """All vehicles RTL; disarm where the vehicle allows it."""
        self._mode_all(RTL)
        for lk in self.by_agent:
            lk.arm(False)
        self.links.wait(
            lambda: all(
                lk.pending[mavlink.MAV_CMD_COMPONENT_ARM_DISARM].result is not None for lk in self.by_agent
            ),
            2.0,
        )
        refused = []
        reasons = self.links.refusal_reasons(self.by_agent, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        for k, lk in enumerate(self.by_agent):
            r = lk.pending[mavlink.MAV_CMD_COMPONENT_ARM_DISARM].result
            if r != mavlink.MAV_RESULT_ACCEPTED:
                refused.append(f"vehicle {k + 1}: disarm refused ({reasons.get(lk.url) or r}); RTL")
        return refused

    def hold(self) -> None:
        """The last command of a clean stop: every vehicle loiters."""
        self._mode_all(LOITER)
        self.links.poll(0.0)

    # ------------------------------------------------------------------ loop

    def observe(
        self, now: float | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Planar positions (n, 2), headings (n,) and the active mask, every vehicle's latest
        telemetry carried from when the vehicle measured it (its ``time_boot_ms`` on the
        link's :class:`~gcs.link.estimators.VehicleClock`) to the one instant ``now``, so arrival
        jitter and delay do not enter the relative positions."""
        q, psi, active, _age = self._observe(self.clock() if now is None else now)
        return q, psi, active

    def _observe(
        self, now: float, lead_s: NDArray[np.float64] | float = 0.0, fleet: FleetTelemetry | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], float]:
        """:meth:`observe` with vehicle ``k`` carried to ``now + lead_s[k]`` (when a command
        sent now acts on it), and the age (vehicle s) of the oldest active vehicle's telemetry
        at that instant. Each link's lead and stamps share that link's clock mapping, so the
        mapping's offset cancels; commands act ``now - sent`` before the instant on every link.
        ``fleet``: the links' telemetry already read this tick."""
        ft = FleetTelemetry.of(self.by_agent) if fleet is None else fleet
        t_at = now + np.broadcast_to(np.asarray(lead_s, dtype=float), (self.n,))
        t_pos, t_att = ft.t_pos_meas_s, ft.t_att_meas_s
        age_p = (t_at - t_pos) * self.speedup
        age_a = (t_at - t_att) * self.speedup
        # the heading at the position's stamp, then both carried through the commands in flight
        x0, y0, vx, vy, psi0, omega = ft.planar(self.speedup)
        self._raw = (x0, y0, vx, vy, ft.pos_boot_s)
        if self.filter is not None:
            air, air_t = ft.airspeed_at_position(self.speedup)
            est = self.filter.observe(x0, y0, vx, vy, psi0, omega, ft.pos_boot_s, air, air_t)
            self.estimate = est
            ok = np.isfinite(est.x_m)
            x0, y0 = np.where(ok, est.x_m, x0), np.where(ok, est.y_m, y0)
            vx = np.where(ok, est.speed_mps * np.cos(est.course_rad), vx)
            vy = np.where(ok, est.speed_mps * np.sin(est.course_rad), vy)
            omega, psi0 = np.where(ok, est.omega_radps, omega), np.where(ok, est.heading_rad, psi0)
        course = self.commander.by_course(self.by_agent)
        if course.any():
            # a vehicle in wind: the law's unicycle moves along its course, not its heading
            moving = course & (np.hypot(vx, vy) > COURSE_MIN_SPEED_MPS)
            psi0 = np.where(moving, np.arctan2(vy, vx), psi0)
        # each vehicle's motion as measured: a vehicle that stops cooperating is carried on
        # from it as traffic (fleet_traffic), past the replay's one-second reach
        self._motion = (x0, y0, np.arctan2(vy, vx), np.hypot(vx, vy), omega, age_p)
        speedup = self.speedup
        since = now - MAX_PREDICT_S / speedup - float(np.max(t_at - now))
        hist = [h for h in self._cmd_hist if h[0] >= since]
        if hist and (now - hist[-1][0]) * speedup > self.cfg.live.command_ttl_s:
            hist = []  # not commanding (paused, stalled): the vehicles fly what they measured
        x, y, psi = replay(
            x0,
            y0,
            np.arctan2(vy, vx),
            psi0,
            np.hypot(vx, vy),
            omega,
            np.nan_to_num((t_pos - t_at) * speedup, neginf=-np.inf),
            0.0,
            np.array([(h[0] - now) * speedup for h in hist]),
            np.array([h[1] for h in hist]) if hist else np.zeros((0, self.n)),
            np.array([h[2] for h in hist]) if hist else np.zeros((0, self.n)),
        )
        q = np.stack([x, y], axis=1)
        active = ft.up(now) & ft.valid & ft.armed & ft.guided
        age = float(np.max(np.maximum(age_p, age_a)[active])) if active.any() else 0.0
        return q, psi, active, age

    def vehicle_time(self, now: float | None = None) -> float | None:
        """The vehicles' clock at local time ``now``: the median over fresh links of their
        vehicle clocks (each a jitter-free mapping of its ``time_boot_ms``)."""
        now = self.clock() if now is None else now
        isfinite = math.isfinite
        ts = [
            (now - c.offset_s) * c.speedup  # VehicleClock.vehicle_time, inline: the loop asks every tick
            for lk in self.by_agent
            for t, c in ((lk.tel, lk.vclock),)
            if c.offset_s is not None and now - t.t_pos_s < 2.0
            if isfinite(t.north_m) and isfinite(t.yaw_rad)  # Telemetry.valid
        ]
        return median(ts) if ts else None

    def _rejoin(self, active: NDArray[np.bool_]) -> None:
        now = self.clock()
        for k in np.flatnonzero((active != self._active) | ~active).tolist():  # the others: nothing to do
            lk = self.by_agent[k]
            was = self._active[k]
            if was and not active[k]:
                self.stats.downs += 1
                why = (
                    "link DOWN" if not lk.is_up(now) else f"mode {lk.health(now).mode}, armed={lk.tel.armed}"
                )
                self.event(f"vehicle {k + 1} excluded from the formation ({why}); the others keep clear")
            elif active[k] and not was and self.traj.t_s:  # not the first activation
                self.stats.rejoins += 1
                self.event(f"vehicle {k + 1} rejoined the formation")
            if not active[k] and lk.is_up(now) and now >= self._rejoin_at.get(k, -math.inf):
                lk.rejoin(self.cfg.live.telemetry_hz)
                self._rejoin_at[k] = now + REJOIN_RETRY_S
        self._active = active

    def _heartbeat(self, now: float) -> None:
        """The ground-station heartbeat and a ``TIMESYNC`` request, 1 Hz of vehicle time, to
        every vehicle."""
        if now - self._last_hb >= self.heartbeat_s:
            for lk in self.by_agent:
                lk.heartbeat()
                lk.timesync()
            self._last_hb = now

    def loop_delays_s(self, fleet: FleetTelemetry | None = None) -> NDArray[np.float64]:
        """Each link's ``TIMESYNC``-measured lead (local seconds from its states' stamps to when
        a command sent now acts; the median of the others where a link has none yet)."""
        ft = FleetTelemetry.of(self.by_agent) if fleet is None else fleet
        d = np.minimum(np.maximum(0.0, ft.loop_least_s + ft.offset_s), MAX_PREDICT_S / self.speedup)
        fill = nanmedian(d) if np.isfinite(d).any() else 0.0
        return np.where(np.isfinite(d), d, fill)

    def loop_delay_s(self) -> float:
        """Local seconds from a state's stamp to when a command computed from it takes effect:
        the median over links of their ``TIMESYNC``-measured delay (0 without answers), at most
        ``MAX_PREDICT_S`` of vehicle time."""
        ds = [d for lk in self.by_agent if (d := lk.loop_delay_s) is not None]
        return min(median(ds), MAX_PREDICT_S / self.speedup) if ds else 0.0

    def _start_clock(self) -> None:
        self._t0_real = self.clock()
        self.vehicle_t0_s = self.vehicle_time()

    def _wait(self, timeout_s: float) -> None:
        self.links.poll(timeout_s)

    def _idle(self, now: float) -> None:
        """A paused tick: keep reading, keep the heartbeat."""
        self.links.poll(0.0)
        self._heartbeat(now)

    def states(self) -> dict[int, VehicleRow]:
        """Each vehicle's planar state, mode and whether it flies the formation."""
        q, psi, active = self.observe()
        out: dict[int, VehicleRow] = {}
        for k, lk in enumerate(self.by_agent):
            t = lk.tel
            out[k + 1] = {
                "x_m": float(q[k, 0]),
                "y_m": float(q[k, 1]),
                "psi_rad": float(psi[k]),
                "speed_mps": float(math.hypot(t.vn_mps, t.ve_mps)),
                "omega_radps": float(yaw_rate_to_omega(t.yaw_rate_radps)),
                "mode": lk.health().mode,
                "armed": t.armed,
                "active": bool(active[k]),
                "heard_age_s": lk.health().last_heard_age_s,
                "loss": lk.seq.loss,
            }
        return out

    def health(self) -> dict[int, HealthRow]:
        """Each vehicle's link health."""
        now = self.clock()
        return {k + 1: _row(k + 1, lk.health(now)) for k, lk in enumerate(self.by_agent)}

    def link_losses(self) -> list[float]:
        """MAVLink sequence loss per vehicle, as this process received it."""
        return [lk.seq.loss for lk in self.by_agent]

    def _observe_tick(self) -> Observation:
        """Every state is carried to one instant, when this tick's commands take effect (its
        start plus the measured loop delay), and the mission time is the vehicles' clock at
        that instant."""
        links = self.links
        if self.stepper is None:  # real time: a poll reads at most its budget
            links.poll(0.0)
            drops = links.kernel_drops
            self.note_receive_backlog(
                links.shed_datagrams - self._shed_seen,
                links.budget_spent_polls - self._spent_seen,
                links.receive_budget_s,
                drops - self._drops_seen,
            )
            self._shed_seen, self._spent_seen = links.shed_datagrams, links.budget_spent_polls
            self._drops_seen = drops
        rx_between = links.rx_busy_s - self._rx_seen  # parsing done while waiting for this tick
        self._rx_seen = links.rx_busy_s
        now = self.clock()
        self._heartbeat(now)
        fleet = FleetTelemetry.of(self.by_agent)  # one read of every link's telemetry
        delays = self.loop_delays_s(fleet)
        leads = delays if self.cfg.live.delay_compensation else np.zeros(self.n)  # off: "states are now"
        q, psi, active, age = self._observe(now, leads, fleet)
        lead = median(leads)
        age += float(np.max(delays - leads)) * self.speedup  # the states' true age, said either way
        self._rejoin(active)
        return Observation(now, self.mission_time(now + lead), q, psi, active, age, rx_between)

    def _commander(self) -> Commander:
        """The profile ``[live] command`` asks for, or (``auto``) the one the vehicles' own
        ``AUTOPILOT_VERSION`` says they take; an ArduPlane profile reads each vehicle's
        airspeed envelope and bank limit first. Said at start."""
        live, lks = self.cfg.live, self.by_agent
        if live.command == "auto":
            self.links.command(
                lks,
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,),
                live.ack_timeout_s / self.speedup + 0.2,
                live.ack_retries,
                "autopilot version",
            )
            self.links.wait(lambda: all(lk.tel.capabilities is not None for lk in lks), 2.0)
        profile, why = resolve(live.command, lks)
        law = self.cfg.law
        limits = None
        if profile != "velocity":
            for lk in lks:
                lk.request_params(PLANE_PARAMS)
            self.links.wait(lambda: all(all(n in lk.params for n in PLANE_PARAMS) for lk in lks), 3.0)
            limits = check_plane_limits(lks, law.v_min_mps, law.v_max_mps)
        air = None
        if profile == "velocity" and air_relative(live.wind_compensation, lks):
            air = (law.v_min_mps, law.v_max_mps)
            why += "; its speeds are airspeeds, the wind compensated along each course"
        log.info("command profile: %s (%s)", profile, why)
        self.profile_note = f"{profile} ({why})"
        return Commander(profile, law.omega_max_radps, limits, air)

    def _before_step(self, obs: Observation) -> None:
        m = self.mission
        self._flew |= obs.active
        mo = self._motion
        lost = self._flew & ~obs.active & np.isfinite(mo[0]) if mo else np.zeros(self.n, dtype=bool)
        sigma = None if self.estimate is None else self.estimate.pos_sigma_m
        since = (obs.now_s - self._sent_t) * self.speedup
        m.response = self.commander.response(mo[3], mo[4]) if mo else None
        m.traffic = fleet_traffic(
            self.cfg,
            self.commander.profile,
            self.by_agent,
            lost,
            self._motion,
            since,
            sigma,
            obs.now_s,
            self.speedup,
        )  # the others keep clear of a vehicle that stopped cooperating, and of other aircraft
        for who in () if m.traffic is None else m.traffic.ids:
            if who.startswith("ICAO") and who not in self._heard:
                self._heard.add(who)
                self.event(f"traffic {who} reported (ADSB_VEHICLE): kept clear of")
        if self.truth_check is not None and self._raw:
            self.truth_check.sample(obs.t_m, obs.active, self.filter, self._raw)
        reads_course = self.commander.by_course(self.by_agent)
        if self.estimate is not None:
            est = self.estimate
            m.pos_sigma_m = est.pos_sigma_m
            m.heading_sigma_rad = np.where(reads_course, est.course_sigma_rad, est.heading_sigma_rad)
        if self._motion and len(self._cmd_hist):  # a vehicle that misses its speeds: from what it flies
            t_h, v_h = np.array([h[0] for h in self._cmd_hist]), np.array([h[1] for h in self._cmd_hist])
            lim = self.cfg.law
            m.v_range_mps = speed_range_flown(
                t_h, v_h, obs.now_s, self._motion[3], lim.v_min_mps, lim.v_max_mps, self.speedup
            )
        planning = m.phase == RENDEZVOUS and m.rendezvous is None and m.pending_rendezvous is None
        if planning or m.phase == ASSEMBLE:
            # vehicles that fly through the air: the legs are timed at ground speeds each reaches
            # on any course, and the path turns at radii each flies downwind; aircraft that bank
            # to turn leave room for the bank reversals
            air = reads_course & obs.active
            winds = np.array(
                [wind_of(lk, obs.now_s, self.speedup) for lk, p in zip(self.by_agent, air, strict=True) if p]
            ).reshape(-1, 2)  # (north, east) per vehicle flying through the air
            m.take_wind(winds, self.commander.profile != "velocity", self.commander.envelope_mps)
        flying = obs.active & np.isfinite(self._last_cmd_t)
        if flying.any():
            gaps = (obs.now_s - self._last_cmd_t[flying]) * self.speedup
            worst = int(np.argmax(gaps))
            self.note_command_gap(float(gaps[worst]), f"vehicle {int(np.flatnonzero(flying)[worst]) + 1}")

    def _act(
        self, obs: Observation, cmd: Command, phase_before: str
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Send each active vehicle its command; remember what was sent for the prediction."""
        active, now = obs.active, obs.now_s
        lks = [self.by_agent[k] for k in np.flatnonzero(active).tolist()]
        a = active  # each turns from its course where the command acts
        self.commander.send(lks, cmd.v_mps[a], cmd.omega_radps[a], now, self.speedup, obs.psi_rad[a])
        self._last_cmd_t = np.where(active, now, np.nan)
        self._sent_t = np.where(active, now, self._sent_t)  # each vehicle's last command, kept
        sent_v = np.where(active, cmd.v_mps, np.nan)
        self._cmd_hist.add(now, sent_v, np.where(active, cmd.omega_radps, np.nan), self.speedup)
        self.last_command = (cmd.v_mps, cmd.omega_radps)
        return cmd.v_mps, cmd.omega_radps

    def _due(self) -> bool:
        """Lockstep: one control period of pool physics, after which every datagram it sent is
        read (a lockstep tick is never late); else the fixed-rate loop's wait."""
        if self.stepper is None:
            return super()._due()
        self._step_pool()
        self.loop.mark()
        return True

    def _step_pool(self, limit_s: float = 2.0) -> None:
        """Lockstep: one control period of pool physics, then read every datagram it sent to
        our sockets (bounded; a shortfall is said)."""
        assert self.stepper is not None
        sent = self.stepper.step(1.0 / self.cfg.live.rate_hz)
        expected = sum(n for addr, n in sent.items() if addr in self._own_addrs)
        got = self.links.poll(0.0)
        t_end = time.monotonic() + limit_s
        while got < expected and time.monotonic() < t_end:
            got += self.links.poll(0.005)
        if got < expected:
            self.degradation.raise_(
                "lockstep_missing",
                f"lockstep: expected {expected} datagrams from the pool after a step, got {got}",
                self.mission_time(),
            )


def _row(agent: int, h: LinkHealth) -> HealthRow:
    return HealthRow(
        agent, h.up, h.mode, h.armed, h.loss, h.last_heard_age_s, h.telemetry_hz, h.command_age_s
    )
