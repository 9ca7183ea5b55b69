"""What both supervisors share (centralised: :class:`gcs.live.supervisor.Supervisor`;
distributed: :class:`gcs.distributed.supervisor.DistributedSupervisor`): the fixed-rate run
loop, the counters, the degradation record, the rendezvous planned off the loop, the console's
snapshot and the loop's metrics. A subclass supplies how the fleet is observed and commanded
(the members declared below); :class:`gcs.fleet.Fleet` and operator scripts use only this
interface, so they do not care which mode flies."""

from __future__ import annotations

import logging
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from gcs.config import ScenarioConfig
from gcs.errors import InputError, LinkError
from gcs.formation.gains import GainDesign
from gcs.live.pace import PaceDecision, PaceGovernor
from gcs.live.procs import call_in_subprocess
from gcs.live.records import Degradation, HealthRow, LoopStats, Observation, VehicleRow
from gcs.mission import DONE, PATH, Command, Mission
from gcs.model import Trajectory
from sim.fixedrate import FixedRateLoop, WindowedFlag

log = logging.getLogger("gcs.live")

RENDEZVOUS_LEAD_S = 10.0  # real-time runs plan the rendezvous this far ahead (vehicle s) ...
RENDEZVOUS_LEAD_REAL_S = 4.0  # ... and at least this much real time ahead
OVERLOAD_FRACTION = 0.01  # late ticks (or stale states) above this share of the last window: degraded
WINDOW_TICKS = 200
PACE_RETRY_S = 1.0  # a pace step the pool did not answer is asked again this often (real s)


class VirtualClock:
    """The clock of a lockstep run: seconds of pool time, set by the stepper after each step."""

    def __init__(self, t_s: float = 0.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


class Stepper(Protocol):
    """What drives a lockstep pool: one control period of physics per call; returns how many
    datagrams the pool sent meanwhile to each ``(host, port)``, so they can all be read."""

    clock: VirtualClock

    def step(self, dt_s: float) -> dict[tuple[str, int], int]: ...


class SupervisorLoop(ABC):
    """The run loop and bookkeeping of a formation supervisor (either mode)."""

    cfg: ScenarioConfig
    mission: Mission
    traj: Trajectory
    n: int
    speedup: float
    clock: Callable[[], float]
    stepper: Stepper | None
    state: str  # idle, flying, paused, aborted, done
    vehicle_t0_s: float | None = None  # the vehicles' clock at mission time 0 (tlog replay)
    _t0_real: float | None
    _planner: Any
    _waited_for: list[int]
    # the started pool's speed-up setter (``gcs.live.pools.SimProcess.set_speedup``): set by the Fleet
    # on a real-time run of a pool it started, None where the vehicles keep their own time
    pool_speedup: Callable[[float], object] | None = None
    # whether this supervisor's own loop computes the commands, so its lateness sets the pace
    # (centralised); distributed, the agents' loops do, and the supervisor only watches
    own_loop_commands: bool = True

    def __init__(
        self,
        cfg: ScenarioConfig,
        design: GainDesign,
        speedup: float,
        clock: Callable[[], float],
        stepper: Stepper | None = None,
    ) -> None:
        """What both modes hold: the scenario, the mission, the trajectory, the state, the
        fixed-rate loop, the counters and the degradation record."""
        self.cfg = cfg
        self.n = cfg.formation.n
        self.speedup = speedup
        self.clock = clock
        self.stepper = stepper
        self.mission = Mission(cfg, design)
        self.traj = Trajectory()
        self.state = "idle"
        self._t0_real = None
        self._planner = None  # (future, t0, tic) while a rendezvous is being planned
        self._waited_for = []  # vehicles the rendezvous plan waits for (said once)
        self._active = np.zeros(self.n, dtype=bool)
        self.loop = FixedRateLoop(
            1.0 / (self.cfg.live.rate_hz * self.speedup),
            self.clock,
            window=WINDOW_TICKS,
            overload_fraction=OVERLOAD_FRACTION,
            on_overload=self._on_overload,
        )
        self.stats = LoopStats(self.loop.stats)
        self.degradation = Degradation(self._warn)
        self._stale = WindowedFlag(WINDOW_TICKS, OVERLOAD_FRACTION)
        self._behind = WindowedFlag(WINDOW_TICKS, OVERLOAD_FRACTION)
        live = self.cfg.live
        self.speedup_requested = self.speedup
        self.governor = (
            PaceGovernor(live.min_speedup, live.rate_hz, window_ticks=WINDOW_TICKS)
            if live.pace == "adaptive"
            else None
        )
        self.pace_changes: list[dict[str, Any]] = []
        self._ticks_at_pace = 0
        self.pace_news = False  # a report the governor has not seen (distributed: the agents')
        self._pace_pending: PaceDecision | None = None  # a step the pool has not answered yet
        self._pace_retry_at = -math.inf

    # ------------------------------------------------------------------ pace

    def set_speedup(self, speedup: float, reason: str = "asked by the operator") -> None:
        """Run the simulated pool at ``speedup`` from now on (the operator, or the pace
        governor); the vehicles fly on in their own time, the loops follow the new pace."""
        if self.stepper is not None:
            raise InputError("speedup: expected a real-time run, got a lockstep one (it runs at its steps)")
        if self.pool_speedup is None:
            raise InputError(
                "speedup: expected a run on a pool the bridge started (--sim), "
                "got vehicles that keep their own time"
            )
        if (
            isinstance(speedup, bool)
            or not isinstance(speedup, int | float)
            or not (math.isfinite(speedup) and 0 < speedup <= 100)
        ):
            raise InputError(f"speedup: expected a factor in (0, 100], got {speedup!r}")
        speedup = float(speedup)
        if speedup == self.speedup:
            return
        old = self.speedup
        t_m = self.mission_time()
        self.pool_speedup(speedup)  # the vehicles first: the loops then follow at the new pace
        self.speedup = speedup
        self.loop.set_period(1.0 / (self.cfg.live.rate_hz * speedup), fresh_window=True)
        self._ticks_at_pace = self.loop.stats.ticks
        if self.governor is not None:
            self.governor.changed(time.time())
        self._apply_speedup(old, speedup)
        self.pace_changes.append({"t_s": t_m, "from": old, "to": speedup, "reason": reason})
        self._warn(f"speed-up {old:g} -> {speedup:g}: {reason}")

    def _apply_speedup(self, old: float, new: float) -> None:
        """What a mode keeps in real time follows a new speed-up (called by :meth:`set_speedup`)."""
        self.mission.plan_lead_s = max(RENDEZVOUS_LEAD_S, RENDEZVOUS_LEAD_REAL_S * new)

    def agents_late(self) -> dict[int, tuple[float, float]]:
        """Agent id -> (wall time of its report, late fraction of its loop's recent ticks)."""
        return {}

    def _pace(self) -> None:
        """Ask the governor after a tick where there is news for it (this loop commands, so its
        own late fraction moves each tick, or an agent's report came in); slow the pool down
        when it says so."""
        if self.governor is None or self.pool_speedup is None or self.stepper is not None:
            return
        if self._pace_pending is not None:  # a step not answered yet: that one first
            self._apply_pace()
            return
        if not (self.own_loop_commands or self.pace_news):
            return
        self.pace_news = False
        d = self.governor.decide(
            time.time(),
            self.speedup,
            self.loop.recent_late_fraction() if self.own_loop_commands else 0.0,
            self.loop.stats.ticks - self._ticks_at_pace,
            self.agents_late(),
        )
        if d is not None:
            self.request_speedup(d.speedup, d.reason)

    def request_speedup(self, speedup: float, reason: str) -> None:
        """Slow (or speed) the pool to ``speedup`` as the pace governor does: a pool that does
        not answer does not end the run; the step is asked again until it does."""
        self._pace_pending = PaceDecision(speedup, reason)
        self._apply_pace()

    def _apply_pace(self) -> None:
        """Send the pending step to the pool. Unanswered (the pool may have applied it and the
        answer is lost), the same step is asked again every ``PACE_RETRY_S`` until answered,
        whatever the governor says meanwhile, so the pool and the loops never keep two paces;
        the run flies on at the old pace and says so."""
        d = self._pace_pending
        if d is None or time.monotonic() < self._pace_retry_at:
            return
        try:
            self.set_speedup(d.speedup, d.reason)
        except LinkError as exc:
            self._pace_retry_at = time.monotonic() + PACE_RETRY_S
            self.degradation.raise_(
                "pace_request",
                f"speed-up {self.speedup:g} -> {d.speedup:g} not applied ({exc}); asked again "
                f"every {PACE_RETRY_S:g} s",
                self.mission_time(),
            )
            return
        self._pace_pending = None
        self.degradation.clear("pace_request")

    def _warn(self, text: str) -> None:
        self.stats.events.append((self.mission_time(), text))
        log.warning(text)

    def _on_overload(self, on: bool, st: Any) -> None:
        period_ms = 1e3 * self.loop.period_s
        if on:
            self.degradation.raise_(
                "late_ticks",
                f"{100 * self.loop.recent_late_fraction():.1f} % of the last {WINDOW_TICKS} control ticks "
                f"started more than one period ({period_ms:.1f} ms real) late: this machine does not hold "
                f"{self.cfg.live.rate_hz:g} Hz at speed-up {self.speedup:g}",
                self.mission_time(),
            )
        else:
            self.degradation.clear("late_ticks")

    def note_state_age(self, age_s: float) -> None:
        """The oldest state (vehicle seconds) that entered this tick: above two control periods
        on more than 1 % of the recent ticks is degraded."""
        st = self.stats
        st.max_state_age_s = max(st.max_state_age_s, age_s)
        limit = 2.0 / self.cfg.live.rate_hz
        stale = age_s > limit
        st.stale_ticks += stale
        self._windowed(
            self._stale,
            "state_age",
            stale,
            lambda: (
                f"states up to {1e3 * age_s:.0f} ms old (vehicle time) entered the law on "
                f"{100 * self._stale.fraction:.1f} % of the recent ticks, more than two control periods "
                f"({1e3 * limit:.0f} ms): the telemetry or the bus is late"
            ),
        )

    def _windowed(self, flag: WindowedFlag, key: str, observed: bool, text: Callable[[], str]) -> None:
        """One tick's observation into ``flag``: the reason ``key`` is raised when the flag turns
        on (with ``text()``) and cleared when it turns off."""
        change = flag.add(observed)
        if change:
            self.degradation.raise_(key, text(), self.mission_time())
        elif change is False:
            self.degradation.clear(key)

    def note_receive_backlog(self, shed: int, spent: int, budget_s: float, dropped: int = 0) -> None:
        """Since the last tick: ``shed`` superseded state datagrams dropped unread, ``spent``
        polls that used up their receive budget (``budget_s`` real s) and ``dropped`` datagrams
        the kernel dropped on a full receive buffer. Any of them on more than 1 % of the recent
        ticks is degraded: the bridge does not keep up with its telemetry."""
        st = self.stats
        st.shed_datagrams += shed
        st.budget_spent_polls += spent
        st.kernel_drops += dropped
        self._windowed(
            self._behind,
            "receive_backlog",
            bool(shed or spent or dropped),
            lambda: (
                f"the bridge fell behind its telemetry on {100 * self._behind.fraction:.1f} % of "
                f"the recent ticks: {st.shed_datagrams} older state datagrams dropped unread (a newer "
                f"state of the same vehicle was waiting), the receive budget ({1e3 * budget_s:.1f} ms "
                f"real a poll) used up {st.budget_spent_polls} times, {st.kernel_drops} datagrams "
                "dropped by the kernel (a full receive buffer)"
            ),
        )

    def note_command_gap(self, gap_s: float, who: str) -> None:
        """A flying vehicle went ``gap_s`` vehicle seconds without a command."""
        st = self.stats
        st.max_command_gap_s = max(st.max_command_gap_s, gap_s)
        if gap_s > self.cfg.live.command_ttl_s:
            long_failsafe = gap_s > self.cfg.live.command_ttl_s + self.cfg.live.guidance_after_failsafe_s
            if long_failsafe and self.mission.engage_guidance(self.mission_time()):
                self.event("path-tracking guidance engaged for the rest of the path (after a command gap)")
            self.degradation.raise_(
                "command_gap",
                f"{who} went {gap_s:.2f} s (vehicle time) without a command, longer than the vehicles' "
                f"guided-command timeout ({self.cfg.live.command_ttl_s:g} s): they flew their failsafe",
                self.mission_time(),
            )

    # ------------------------------------------------------------------ the tick

    def tick(self) -> str:
        """One control period, the same in both modes: observe (:meth:`_observe_tick`), step the
        mission, act on its output (:meth:`_act`), record; returns the mission phase."""
        t0 = time.perf_counter()
        obs = self._observe_tick()
        t1 = time.perf_counter()
        self.stats.receive_s += t1 - t0 + obs.receive_s
        active = obs.active
        if not active.any():
            return self.mission.phase
        self.note_state_age(obs.age_s)
        self._before_step(obs)
        before = self.mission.phase
        cmd = self.mission.step(
            obs.t_m, np.where(active[:, None], obs.q_m, 0.0), np.where(active, obs.psi_rad, 0.0), active
        )
        while self.mission.notes:
            self.event(self.mission.notes.pop(0), obs.t_m)
        self._plan_off_loop()
        t2 = time.perf_counter()
        v_mps, omega_radps = self._act(obs, cmd, before)
        t3 = time.perf_counter()
        q = np.where(active[:, None], obs.q_m, np.nan)
        psi = np.where(active, obs.psi_rad, np.nan)
        self.traj.append(obs.t_m, q, psi, v_mps, omega_radps, cmd.phase, cmd.ref_pose)
        self.stats.law_s += t2 - t1
        self.stats.send_s += t3 - t2
        return cmd.phase

    @abstractmethod
    def _observe_tick(self) -> Observation:
        """Read the fleet for this tick: its states carried to when the tick's commands act."""

    def _before_step(self, obs: Observation) -> None:
        """What a mode checks between observing and stepping the mission (nothing by default)."""
        return None

    @abstractmethod
    def _act(
        self, obs: Observation, cmd: Command, phase_before: str
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Carry out the mission's output (send commands, publish the mission); returns the
        speeds and turn rates to record (commanded, or measured where this process commands
        nothing)."""

    def abort(self) -> list[str]:
        """RTL and disarm every vehicle; returns what each vehicle refused."""
        refused = self._abort_vehicles()
        self.state = "aborted"
        self.event(
            "aborted: RTL, " + (f"{len(refused)} vehicles still flying" if refused else "all disarmed")
        )
        return refused

    @abstractmethod
    def _abort_vehicles(self) -> list[str]:
        """Send every vehicle RTL and disarm it; one line per vehicle still armed."""

    # ------------------------------------------------------------------ setup

    def safety_interventions(self) -> dict[str, int]:
        """Per vehicle (1-based), the control ticks on which the safety filter changed its
        command (the distributed supervisor: as its agents report them)."""
        return {str(k + 1): int(c) for k, c in enumerate(self.mission.safety_interventions)}

    def event(self, text: str, t_s: float | None = None) -> None:
        """Record ``text`` at mission time ``t_s`` (default: now)."""
        self.stats.events.append((self.mission_time() if t_s is None else t_s, text))
        log.info(text)

    def _plan_off_loop(self) -> None:
        """A rendezvous the mission asked for is planned in a worker process (the loop keeps
        flying every vehicle straight at c meanwhile) and handed back when it is ready."""
        m = self.mission
        if m.rendezvous_waiting_for != self._waited_for:
            self._waited_for = list(m.rendezvous_waiting_for)
            if self._waited_for:
                self.event(f"rendezvous: waiting for vehicles {self._waited_for} to report before planning")
        if self._planner is None and m.pending_rendezvous is not None:
            t0, starts = m.pending_rendezvous
            heading = math.atan2(m.p0[1], m.p0[0])
            fut = call_in_subprocess(
                "gcs.planning.fleetplans",
                "rendezvous_for",
                self.cfg,
                heading,
                starts,
                m.wind_mps,
                m.turn_fraction,
            )
            self._planner = (fut, t0, time.perf_counter())
            self.event(
                f"rendezvous: planning for mission time {t0:.1f} s in a worker process"
                + (f", legs timed for a {m.wind_mps:.1f} m/s wind" if m.wind_mps > 0 else "")
            )
        elif self._planner is not None and self._planner[0].done():
            fut, t0, tic = self._planner
            self._planner = None
            plan = fut.result()
            m.set_rendezvous(plan, t0, time.perf_counter() - tic)
            late = self.mission_time() - t0
            self.event(
                f"rendezvous: T = {plan.t_s:.1f} s after {t0:.1f} s, planned closest approach "
                f"{plan.min_separation_m:.1f} m" + (f" (plan {late:.1f} s late)" if late > 0 else "")
            )

    def _due(self) -> bool:
        """Wait for the next tick on the fixed-rate loop (real time)."""
        return self.loop.due(wait=self._wait)

    def run(
        self,
        until: Callable[[SupervisorLoop], bool] | None = None,
        on_tick: Callable[[SupervisorLoop], None] | None = None,
        max_time_s: float | None = None,
    ) -> str:
        """Fly at the fixed rate until the mission is done, ``until(self)`` is true, the operator
        aborts, or ``max_time_s`` of mission time pass. Returns the final state."""
        self.loop.set_period(1.0 / (self.cfg.live.rate_hz * self.speedup))
        self.loop.restart()
        if self._t0_real is None:
            self._start_clock()
        if self.state == "idle":
            self.state = "flying"
        limit = self.cfg.max_time_s if max_time_s is None else max_time_s
        while self.state in ("flying", "paused"):
            if not self._due():
                continue
            now = self.clock()
            if self.state == "paused":
                self._idle(now)
                if on_tick is not None:
                    on_tick(self)
                if until is not None and until(self):
                    break
                continue
            with self.loop.tick():
                phase = self.tick()
            self._pace()
            if on_tick is not None:
                on_tick(self)
            if phase == DONE:
                self.state = "done"
                self.hold()
                self.event(f"mission done, {self.mission.arrival_text()}; all vehicles LOITER")
                break
            if self.mission.unreachable is not None:
                self.state = "stalled"
                self.hold()
                self.event(f"{self.mission.unreachable}; all vehicles LOITER")
                break
            if until is not None and until(self):
                break
            if self.mission_time() > limit:
                self.event(f"mission time limit {limit:g} s reached")
                break
        return self.state

    def snapshot(self) -> dict[str, Any]:
        """What the console shows (both modes; called at most a few times a second, outside
        the tick): one row per vehicle of :meth:`states` with its largest edge error."""
        from gcs.mission import distance_errors_m

        f = self.cfg.formation
        st = self.states()
        q = np.array([[s["x_m"], s["y_m"]] for s in st.values()])
        on = np.array([s["active"] for s in st.values()])
        e = np.abs(distance_errors_m(f.edges, f.distances_m, q))
        e[~(on[f.edges[:, 0]] & on[f.edges[:, 1]])] = np.nan
        rows = []
        for k, s in st.items():
            err = e[(f.edges[:, 0] == k - 1) | (f.edges[:, 1] == k - 1)]
            err = err[np.isfinite(err)]
            rows.append(
                {
                    "id": k,
                    "mode": s["mode"],
                    "armed": s["armed"],
                    "x": s["x_m"],
                    "y": s["y_m"],
                    "speed": s["speed_mps"],
                    "omega": s["omega_radps"],
                    "loss": s["loss"],
                    "age": s["heard_age_s"],
                    "err": float(err.max()) if err.size else None,
                    "active": s["active"],
                }
            )
        return {
            "name": self.cfg.name,
            "state": self.state,
            "phase": self.phase,
            "t_s": self.mission_time(),
            "ticks": self.stats.ticks,
            "late_ticks": self.stats.late_ticks,
            "progress": self.progress(),
            "rows": rows,
            "warnings": list(self.degradation.open.values()),
        }

    def loop_metrics(self) -> dict[str, Any]:
        """The loop's measurements and the degradation verdict, for metrics.json."""
        ls = self.loop.finish()
        st = self.stats
        return {
            "loop": ls.as_dict(),
            "stale_ticks": st.stale_ticks,
            "shed_datagrams": st.shed_datagrams,
            "receive_budget_spent_polls": st.budget_spent_polls,
            "kernel_receive_drops": st.kernel_drops,
            "max_state_age_ms": 1e3 * st.max_state_age_s,
            "max_command_gap_s": st.max_command_gap_s,
            "lockstep": self.stepper is not None,
            "pace": None if self.stepper is not None else self.cfg.live.pace,
            "speedup_requested": self.speedup_requested,
            "speedup_final": self.speedup,
            "pace_changes": self.pace_changes,
            **self.degradation.summary(),
        }

    @property
    def phase(self) -> str:
        return self.mission.phase

    def progress(self) -> float:
        """Fraction of the path flown by the reference (0 before the path, 1 at the end)."""
        ref = self.mission.reference
        if ref is None or self.mission.phase not in (PATH, DONE):
            return 0.0
        return float(ref.arc_length_m(self.mission_time()) / max(ref.path.length_m, 1e-9))

    # ------------------------------------------------------------------ what a mode supplies

    @abstractmethod
    def connect(self, timeout_s: float | None = None) -> None:
        """Wait until every vehicle (or agent) is heard."""

    @abstractmethod
    def prepare(self) -> None:
        """Telemetry rates, GUIDED, armed: every vehicle ready to fly (else a named error)."""

    @abstractmethod
    def mission_time(self) -> float:
        """Mission time now (vehicle seconds)."""

    @abstractmethod
    def vehicle_time(self) -> float | None:
        """The vehicles' clock now (None where the supervisor has no vehicle clock)."""

    @abstractmethod
    def pause(self) -> None:
        """Every vehicle loiters; the mission clock stops."""

    @abstractmethod
    def resume(self) -> None:
        """Back to the phase that was paused; the mission clock runs again."""

    @abstractmethod
    def hold(self) -> None:
        """The last word of a clean stop: every vehicle loiters."""

    @abstractmethod
    def observe(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Positions (n, 2), headings (n,) and the active mask now."""

    @abstractmethod
    def states(self) -> dict[int, VehicleRow]:
        """One row per vehicle (1-based): pose, speed, mode, armed, active, loss, heard age."""

    @abstractmethod
    def health(self) -> dict[int, HealthRow]:
        """One health row per vehicle (1-based), the same in both modes."""

    @abstractmethod
    def link_losses(self) -> list[float]:
        """Each vehicle's link loss, 0..1, in vehicle order."""

    def publish_path(self) -> None:
        """Tell the fleet the mission's path changed (distributed: a new mission version)."""
        return None  # centralised: the mission itself is the only copy

    def neighbour_metrics(self) -> dict[str, Any]:
        """The bus's figures for metrics.json (distributed only)."""
        return {}

    def close(self) -> None:
        """Release what the supervisor opened itself (distributed: its bus subscriptions)."""
        return None  # centralised: the fleet closes the links

    @abstractmethod
    def _start_clock(self) -> None:
        """Start the mission clock (the first :meth:`run`)."""

    @abstractmethod
    def _wait(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input between ticks."""

    @abstractmethod
    def _idle(self, now: float) -> None:
        """What a paused tick does (keep links and the bus alive)."""
