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
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.config import ScenarioConfig
from gcs.formation.gains import GainDesign
from gcs.link.frames import ned_to_planar
from gcs.link.mavlink import GUIDED, LOITER, RTL, LinkError, LinkHealth, LinkSet, VehicleLink
from gcs.mission import DONE, PATH, Mission
from gcs.model import Trajectory

log = logging.getLogger("gcs.supervisor")

REJOIN_RETRY_S = 1.0
MAX_PREDICT_S = 0.5


@dataclass
class LoopStats:
    ticks: int = 0
    late_ticks: int = 0
    max_late_s: float = 0.0
    receive_s: float = 0.0
    law_s: float = 0.0
    send_s: float = 0.0
    rejoins: int = 0
    downs: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)


class Supervisor:
    """Centralised mode: every agent's command in one step of the formation law."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        design: GainDesign,
        links: LinkSet,
        time_scale: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.links = links
        self.n = cfg.formation.n
        if len(links.links) != self.n:
            raise LinkError(f"vehicles: expected {self.n} links (one per agent), got {len(links.links)}")
        self.by_agent: list[VehicleLink] = links.links
        self.time_scale = time_scale
        self.clock = clock
        self.mission = Mission(cfg, design)
        self.traj = Trajectory()
        self.stats = LoopStats()
        self.state = "idle"  # idle, flying, paused, aborted, done
        self._t0_real: float | None = None
        self._paused_real = 0.0
        self._pause_started: float | None = None
        self._paused_vehicle = 0.0
        self._pause_vt: float | None = None
        self._last_hb = -math.inf
        self._rejoin_at: dict[int, float] = {}
        self._active = np.zeros(self.n, dtype=bool)
        self._rx_seen = 0.0
        self.vehicle_t0_s: float | None = None  # vehicles' boot time when the mission clock started
        self.last_command: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.heartbeat_s = 1.0 / time_scale  # 1 Hz of vehicle time
        links.heartbeat_s = self.heartbeat_s
        dt_tel = 1.0 / (cfg.live.telemetry_hz * time_scale)
        for lk in self.by_agent:
            lk.down_after_s = max(cfg.live.down_after_periods * dt_tel, cfg.live.min_down_after_s)
            lk.time_scale = time_scale

    # ------------------------------------------------------------------ setup

    def event(self, text: str) -> None:
        self.stats.events.append((self.mission_time(), text))
        log.info(text)

    def connect(self, timeout_s: float | None = None) -> None:
        """Wait for a heartbeat from every vehicle (expected system id k for agent k - 1)."""
        t = self.cfg.live.connect_timeout_s if timeout_s is None else timeout_s
        ok = self.links.wait(lambda: all(lk.tel.mode is not None for lk in self.by_agent), t)
        if not ok:
            missing = [lk.sysid or lk.url for lk in self.by_agent if lk.tel.mode is None]
            raise LinkError(
                f"connect: expected a heartbeat from every vehicle within {t:g} s, got none from {missing}"
            )
        wrong = [(k + 1, lk.sysid) for k, lk in enumerate(self.by_agent) if lk.sysid != k + 1]
        if wrong:
            raise LinkError(f"connect: expected system id k for agent k, got (agent, sysid) {wrong}")

    def prepare(self) -> None:
        """Telemetry rates, GUIDED, arm: every vehicle must ACCEPT (else :class:`LinkError` naming it)."""
        live = self.cfg.live
        lks = self.by_agent
        hz = live.telemetry_hz
        for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
            for lk in lks:
                lk.set_message_interval(msg_id, hz)
            self.links.command(
                lks,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                (msg_id, 1e6 / hz),
                live.ack_timeout_s / self.time_scale + 0.2,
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

    # ------------------------------------------------------------------ time

    def mission_time(self) -> float:
        """Seconds of vehicle time since the mission started, pauses excluded.

        The vehicles' own clock (``time_boot_ms``) is the time base, so the law and the path
        reference run in the time the vehicles fly in, whatever the pool's speed-up or lag; the
        local clock times the real-time factor stands in while no telemetry is fresh.
        """
        if self._t0_real is None:
            return 0.0
        vt = self.vehicle_time()
        if vt is None or self.vehicle_t0_s is None:
            now = self.clock()
            paused = self._paused_real + (
                now - self._pause_started if self._pause_started is not None else 0.0
            )
            return (now - self._t0_real - paused) * self.time_scale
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

    def abort(self) -> list[str]:
        """All vehicles RTL; disarm where the vehicle allows it. Returns what each vehicle refused."""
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
        for k, lk in enumerate(self.by_agent):
            r = lk.pending[mavlink.MAV_CMD_COMPONENT_ARM_DISARM].result
            if r != mavlink.MAV_RESULT_ACCEPTED:
                refused.append(f"vehicle {k + 1}: disarm refused ({lk.texts[-1] if lk.texts else r}); RTL")
        self.state = "aborted"
        self.event(
            "aborted: RTL, " + (f"{len(refused)} vehicles still flying" if refused else "all disarmed")
        )
        return refused

    def hold(self) -> None:
        """The last command of a clean stop: every vehicle loiters."""
        self._mode_all(LOITER)
        self.links.poll(0.0)

    # ------------------------------------------------------------------ loop

    def observe(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Planar positions (n, 2), headings (n,) and the active mask, each vehicle's latest
        telemetry predicted forward over its age (constant velocity and turn rate, at most 0.5 s)."""
        now = self.clock()
        tel = [lk.tel for lk in self.by_agent]
        # ages from arrival: one process reads all vehicles, so most arrival delay is common to
        # all and cancels in relative positions (the distributed agents need the vehicles' stamps)
        age_p = np.clip([(now - t.t_pos_s) * self.time_scale for t in tel], 0.0, MAX_PREDICT_S)
        age_a = np.clip([(now - t.t_att_s) * self.time_scale for t in tel], 0.0, MAX_PREDICT_S)
        north = np.array([t.north_m + t.vn_mps * a for t, a in zip(tel, age_p, strict=True)])
        east = np.array([t.east_m + t.ve_mps * a for t, a in zip(tel, age_p, strict=True)])
        yaw = np.array([t.yaw_rad + t.yaw_rate_radps * a for t, a in zip(tel, age_a, strict=True)])
        x, y, psi = ned_to_planar(north, east, yaw)
        q = np.stack([x, y], axis=1)
        active = np.array(
            [
                lk.is_up(now) and lk.tel.valid and lk.tel.armed and lk.tel.mode == GUIDED
                for lk in self.by_agent
            ]
        )
        return q, psi, active

    def vehicle_time(self) -> float | None:
        """The vehicles' clock now (median over links of their last ``time_boot_ms`` plus its age)."""
        now = self.clock()
        ts = [
            lk.tel.boot_ms / 1e3 + (now - lk.tel.t_pos_s) * self.time_scale
            for lk in self.by_agent
            if lk.tel.valid and now - lk.tel.t_pos_s < 2.0
        ]
        return float(np.median(ts)) if ts else None

    def _rejoin(self, active: NDArray[np.bool_]) -> None:
        now = self.clock()
        for k, lk in enumerate(self.by_agent):
            was = self._active[k]
            if was and not active[k]:
                self.stats.downs += 1
                why = (
                    "link DOWN" if not lk.is_up(now) else f"mode {lk.health(now).mode}, armed={lk.tel.armed}"
                )
                self.event(f"vehicle {k + 1} excluded from the formation ({why})")
            elif active[k] and not was and self.stats.ticks > 0:
                self.stats.rejoins += 1
                self.event(f"vehicle {k + 1} rejoined the formation")
            if not active[k] and lk.is_up(now) and now >= self._rejoin_at.get(k, -math.inf):
                lk.rejoin(self.cfg.live.telemetry_hz)
                self._rejoin_at[k] = now + REJOIN_RETRY_S
        self._active = active

    def _heartbeat(self, now: float) -> None:
        """The ground-station heartbeat, 1 Hz of vehicle time, to every vehicle."""
        if now - self._last_hb >= self.heartbeat_s:
            for lk in self.by_agent:
                lk.heartbeat()
            self._last_hb = now

    def _start_clock(self) -> None:
        self._t0_real = self.clock()
        self.vehicle_t0_s = self.vehicle_time()

    def _wait(self, timeout_s: float) -> None:
        self.links.poll(timeout_s)

    def _idle(self, now: float) -> None:
        """A paused tick: keep reading, keep the heartbeat."""
        self.links.poll(0.0)
        self._heartbeat(now)

    def states(self) -> dict[int, dict[str, Any]]:
        """Each vehicle's planar state, mode and whether it flies the formation."""
        q, psi, active = self.observe()
        out = {}
        for k, lk in enumerate(self.by_agent):
            t = lk.tel
            out[k + 1] = {
                "x_m": float(q[k, 0]),
                "y_m": float(q[k, 1]),
                "psi_rad": float(psi[k]),
                "speed_mps": float(math.hypot(t.vn_mps, t.ve_mps)),
                "omega_radps": -t.yaw_rate_radps,
                "mode": lk.health().mode,
                "armed": t.armed,
                "active": bool(active[k]),
                "heard_age_s": lk.health().last_heard_age_s,
                "loss": lk.seq.loss,
            }
        return out

    def health(self) -> dict[int, LinkHealth]:
        return {k + 1: lk.health() for k, lk in enumerate(self.by_agent)}

    def link_losses(self) -> list[float]:
        """MAVLink sequence loss per vehicle, as this process received it."""
        return [lk.seq.loss for lk in self.by_agent]

    def tick(self) -> str:
        """One control step; returns the mission phase."""
        t0 = time.perf_counter()
        self.links.poll(0.0)
        rx_between = self.links.rx_busy_s - self._rx_seen  # parsing done while waiting for this tick
        self._rx_seen = self.links.rx_busy_s
        now = self.clock()
        self._heartbeat(now)
        q, psi, active = self.observe()
        self._rejoin(active)
        t1 = time.perf_counter()
        t_m = self.mission_time()
        if not active.any():
            self.stats.receive_s += t1 - t0 + rx_between
            return self.mission.phase
        qq = np.where(active[:, None], q, 0.0)
        pp = np.where(active, psi, 0.0)
        cmd = self.mission.step(t_m, qq, pp, active)
        t2 = time.perf_counter()
        for k, lk in enumerate(self.by_agent):
            if active[k]:
                lk.velocity(float(cmd.v_mps[k]), float(cmd.omega_radps[k]))
        t3 = time.perf_counter()
        self.last_command = (cmd.v_mps, cmd.omega_radps)
        qa = np.where(active[:, None], q, np.nan)
        pa = np.where(active, psi, np.nan)
        self.traj.append(t_m, qa, pa, cmd.v_mps, cmd.omega_radps, cmd.phase, cmd.ref_pose)
        st = self.stats
        st.receive_s += t1 - t0 + rx_between
        st.law_s += t2 - t1
        st.send_s += t3 - t2
        return cmd.phase

    def run(
        self,
        until: Callable[[Supervisor], bool] | None = None,
        on_tick: Callable[[Supervisor], None] | None = None,
        max_time_s: float | None = None,
    ) -> str:
        """Fly at the fixed rate until the mission is done, ``until(self)`` is true, the operator
        aborts, or ``max_time_s`` of mission time pass. Returns the final state."""
        period = 1.0 / (self.cfg.live.rate_hz * self.time_scale)
        if self._t0_real is None:
            self._start_clock()
        if self.state == "idle":
            self.state = "flying"
        limit = self.cfg.max_time_s if max_time_s is None else max_time_s
        next_tick = self.clock()
        while self.state in ("flying", "paused"):
            now = self.clock()
            if now < next_tick:
                self._wait(next_tick - now)
                continue
            late = now - next_tick
            if late > period:
                self.stats.late_ticks += 1
            self.stats.max_late_s = max(self.stats.max_late_s, late)
            next_tick += period
            if now - next_tick > 1.0:
                next_tick = now + period  # far behind: resynchronise, the count above says so
            if self.state == "paused":
                self._idle(now)
                if on_tick is not None:
                    on_tick(self)
                if until is not None and until(self):
                    break
                continue
            phase = self.tick()
            self.stats.ticks += 1
            if on_tick is not None:
                on_tick(self)
            if phase == DONE:
                self.state = "done"
                self.hold()
                self.event("mission done: all vehicles LOITER")
                break
            if until is not None and until(self):
                break
            if self.mission_time() > limit:
                self.event(f"mission time limit {limit:g} s reached")
                break
        return self.state

    @property
    def phase(self) -> str:
        return self.mission.phase

    def progress(self) -> float:
        """Fraction of the path flown by the reference (0 before the path, 1 at the end)."""
        ref = self.mission.reference
        if ref is None or self.mission.phase not in (PATH, DONE):
            return 0.0
        return float(ref.arc_length_m(self.mission_time()) / max(ref.path.length_m, 1e-9))
