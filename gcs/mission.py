"""Mission phases and the formation law for all agents: states in, commands out.

Phases (paper Fig. 3): ``assemble`` (formation control from any start while moving along the
path's start heading) -> ``path`` (the formation, now one rigid body, flies the Dubins path
planned once at the switch) -> ``done``. The switch happens when every distance error and
heading error has been within tolerance for ``dwell_s``, not after a fixed time.

No clocks and no I/O: the caller passes the time (an injected timer only measures planning).
Model runs and the live supervisor drive the same :class:`Mission`, so they give the same
commands for the same states.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from gcs.config import ScenarioConfig
from gcs.errors import PlanningError
from gcs.formation.gains import GainDesign
from gcs.formation.law import LawGraph, LawParams, formation_step, keep_gaps
from gcs.formation.safety import SAFETY_SIGMAS, Response, Traffic, safety_filter
from gcs.formation.shapes import fit_nominal
from gcs.phases import ASSEMBLE, DONE, PATH, RENDEZVOUS, Command, distance_errors_m, wrap_rad
from gcs.planning.dubins import Path
from gcs.planning.fleetplans import plan_for
from gcs.planning.obstacles import AnyObstacle, Plan
from gcs.planning.reference import PathFollower, Reference
from gcs.planning.rendezvous import BANK_TURN_HEADROOM, RendezvousPlan
from gcs.planning.roadmap import Roadmaps
from gcs.planning.wind import WIND_CALM_MPS, cruise_in_wind, path_speed_in_wind, wind_radius_m
from gcs.rendezvousphase import RendezvousPhase
from gcs.stats import median

ARRIVAL_GRACE_S = 60.0


def arrival_tol_m(cfg: ScenarioConfig) -> float:
    """How close to its slot every vehicle must be when the formation arrives, for it to arrive
    in shape: ``[path] arrival_tol_m``, by default a quarter of the smallest desired neighbour
    distance (a formation whose vehicles are off by less is plainly the shape it should be)."""
    tol = cfg.path.arrival_tol_m if cfg.path is not None else None
    return 0.25 * float(cfg.formation.distances_m.min()) if tol is None else tol


class Mission(RendezvousPhase):
    """Phase logic around the formation law (centralised form: all agents in one step)."""

    def __init__(
        self, cfg: ScenarioConfig, design: GainDesign, timer: Callable[[], float] = time.perf_counter
    ) -> None:
        """``timer`` only measures how long the planner takes (reported, never used to decide)."""
        self.cfg = cfg
        self.timer = timer
        self.design = design
        self.graph = LawGraph.build(cfg.formation, design)
        n = cfg.formation.n
        self.phase = RENDEZVOUS if cfg.assembly.method == "rendezvous" else ASSEMBLE
        self.rendezvous: RendezvousPlan | None = None
        self.rendezvous_t0_s: float | None = None
        self.rendezvous_done_s: float | None = None
        self._plan_samples = (np.zeros(0), np.zeros((0, 0, 2)))  # the plan every GUARD_STEP_S
        self.role_of = np.arange(n)  # vehicle i flies nominal slot role_of[i] (the law's agent)
        self.vehicle_of = np.arange(n)  # and slot j is flown by vehicle vehicle_of[j]
        self.repel_ticks = 0  # ticks on which the safety filter changed a command
        self.safety_interventions = np.zeros(n, dtype=np.int64)  # ticks it changed each vehicle's
        self.traffic: Traffic | None = None  # what the filter keeps clear of: lost vehicles, intruders
        self.rendezvous_plan_time_s: float | None = None
        self.plan_lead_s = 0.0  # live runs: plan this far ahead, off the control loop
        # live runs whose decisions act later than they are made (distributed agents hear the
        # switch over the bus and act a loop delay after that): the path starts this far after
        # the assembly is judged, where the formation will be then
        self.switch_lead_s = 0.0
        self.pending_rendezvous: tuple[float, NDArray[np.float64]] | None = None
        # live runs plan ahead; meanwhile each vehicle turns away from whoever is close
        # (centralised) or flies straight on at c (distributed agents: they do not get the turns)
        self.lead_manoeuvres = False
        self.lead_turns = np.zeros(n, dtype=np.int64)
        # False: the phases and the reference only, every command NaN (the distributed
        # supervisor, whose agents compute their own: the law and the separation term for the
        # whole fleet took a third of its main thread at 250 agents, for nothing)
        self.commands = True
        self.rendezvous_waiting_for: list[int] = []  # vehicles (1-based) not reporting yet
        # vehicles (1-based) whose planning inputs (a distributed agent's wind) are not in yet:
        # the plan waits for them as for a vehicle not reporting
        self.plan_hold: list[int] = []
        self.wind_mps = 0.0  # the strongest wind the vehicles report: the rendezvous is timed for it
        # the fleet's wind (planar, m/s) where the law's speeds are airspeeds (None: still air,
        # or vehicles that reach the law's speeds over the ground): the assembly cruises at
        # cruise_in_wind
        self.wind_xy_mps: NDArray[np.float64] | None = None
        self.air_speeds_mps: tuple[float, float] | None = None  # their airspeed envelope (None: the limits)
        self.turn_fraction: float | None = None  # of omega_max the legs turn at (None: TURN_HEADROOM)
        psi0 = cfg.path.start[2] if cfg.path is not None else cfg.heading_rad
        self.p0 = np.array([math.cos(psi0), math.sin(psi0)])
        self._ok_since: float | None = None
        self.assembly_time_s: float | None = None
        self.reference: Reference | None = None
        self.plan: Plan | None = None
        self.plan_time_s: float | None = None
        self.offsets_m: NDArray[np.float64] | None = None
        self.anchor_offset_m: float | None = None
        self.done_time_s: float | None = None
        self._follower = PathFollower()  # path-tracking guidance (beyond the paper)
        self._roadmaps = Roadmaps()  # the nominal plan's roadmap, reused by the plan at the switch
        self._nominal_plan = (
            plan_for(cfg, cfg.path.start, roadmaps=self._roadmaps) if cfg.path is not None else None
        )
        self.retimes = 0
        self.tracking = cfg.tracking.enabled  # path-tracking guidance (config, or engaged on a fault)
        self.guidance_engaged_s: float | None = None
        self._pushes_seen = 0  # the safety filter's interventions counted by the last tick
        self.retimed_s = 0.0  # total shift of the path reference's start (s)
        # the formation's shape error when it arrived (the largest vehicle's distance from its slot)
        self.arrival_error_m: float | None = None
        self.arrival_tol_m = arrival_tol_m(cfg)
        # the states' uncertainty (standard deviations per vehicle; None: exact states), set by
        # whoever filters them: the assembly's tolerances are at least cfg.filter.sigmas of it
        self.pos_sigma_m: NDArray[np.float64] | None = None
        self.v_range_mps: NDArray[np.float64] | None = None  # what each flies (safety_filter's)
        self.response: Response | None = None  # how each answers a new command (safety_filter's)
        self.heading_sigma_rad: NDArray[np.float64] | None = None
        self.notes: list[str] = []  # what the mission has to say (drained by the live loop)
        self.unreachable: str | None = None  # why the phase cannot be reached (the run stops)
        self.assembled_tol_m: float | None = None  # the distance tolerance the assembly ended on
        self._tols = (cfg.assembly.distance_tol_m, math.radians(cfg.assembly.heading_tol_deg))
        self._assemble_t0_s: float | None = None

    def add_obstacles(self, obstacles: Sequence[AnyObstacle]) -> None:
        """Plan round ``obstacles`` too (a fence read from the vehicles), before the path."""
        if not obstacles or self.cfg.path is None:
            return
        self.cfg = dataclasses.replace(self.cfg, obstacles=(*self.cfg.obstacles, *obstacles))
        self._nominal_plan = plan_for(self.cfg, self.cfg.path.start, roadmaps=self._roadmaps)

    @property
    def nominal_plan(self) -> Plan | None:
        """The plan between the configured start and goal (what ``gcs plan`` shows)."""
        return self._nominal_plan

    def errors(
        self,
        q: NDArray[np.float64],
        psi: NDArray[np.float64],
        p: NDArray[np.float64],
        active: NDArray[np.bool_] | None = None,
    ) -> tuple[float, float]:
        """Max |distance error| over live edges (m) and max |heading error| (rad)."""
        e = self.cfg.formation.edges
        qr = q[self.vehicle_of]  # the shape's edges join slots
        err = np.abs(distance_errors_m(e, self.cfg.formation.distances_m, qr))
        herr = np.abs(wrap_rad(psi - math.atan2(p[1], p[0])))
        if active is not None:
            ar = active[self.vehicle_of]
            err = err[ar[e[:, 0]] & ar[e[:, 1]]]
            herr = herr[active]
        return (float(err.max()) if err.size else 0.0, float(herr.max()) if herr.size else 0.0)

    def assembly_tolerances(self, active: NDArray[np.bool_] | None = None) -> tuple[float, float]:
        """The distance (m) and heading (rad) tolerances the assembly is judged by: the
        configured ones, widened to ``cfg.filter.sigmas`` standard deviations of the estimates
        they compare (of a relative position, ``sqrt(s_i^2 + s_j^2)`` over the live edges), so
        sensors that cannot show the configured tolerance do not stall the mission (a widened
        tolerance the assembly ends on is said in :attr:`notes`)."""
        a, k = self.cfg.assembly, self.cfg.filter.sigmas
        tol_d, tol_h = a.distance_tol_m, math.radians(a.heading_tol_deg)
        live = np.ones(self.cfg.formation.n, dtype=bool) if active is None else active
        if self.pos_sigma_m is not None:
            e = self.cfg.formation.edges
            sig = np.nan_to_num(self.pos_sigma_m, nan=0.0)[self.vehicle_of]
            lv = live[self.vehicle_of]
            on = lv[e[:, 0]] & lv[e[:, 1]]
            rel = np.sqrt(sig[e[on, 0]] ** 2 + sig[e[on, 1]] ** 2)
            if rel.size:
                tol_d = max(tol_d, k * float(rel.max()))
        if self.heading_sigma_rad is not None and live.any():
            tol_h = max(tol_h, k * float(np.nan_to_num(self.heading_sigma_rad, nan=0.0)[live].max()))
        self._tols = (tol_d, tol_h)
        return tol_d, tol_h

    def _uncertainty_text(self, active: NDArray[np.bool_] | None) -> str:
        if self.pos_sigma_m is None:
            return ""
        live = np.ones(self.cfg.formation.n, dtype=bool) if active is None else active
        sig = np.nan_to_num(self.pos_sigma_m, nan=0.0)[live]
        return f"; position estimates' sigma up to {float(sig.max()) if sig.size else 0.0:.2f} m"

    def _switch(self, t_s: float, q: NDArray[np.float64], active: NDArray[np.bool_] | None) -> None:
        self.assembly_time_s = t_s
        cfg = self.cfg
        self.assembled_tol_m = tol = self._tols[0]
        if tol > cfg.assembly.distance_tol_m:
            self.notes.append(
                f"assembly: judged within {tol:.2f} m, not {cfg.assembly.distance_tol_m:g} m: "
                f"{cfg.filter.sigmas:g} standard deviations of the estimated relative positions"
            )
        if cfg.path is None:
            self.phase, self.done_time_s = DONE, t_s
            return
        sel = slice(None) if active is None else active
        centre = q[sel].mean(axis=0)
        psi = math.atan2(self.p0[1], self.p0[0])
        # an assembled formation moves at c along p0: where its centre is when the path starts
        lead = max(0.0, self.switch_lead_s)
        start = centre + cfg.law.c_mps * lead * self.p0
        t0 = self.timer()
        speed = self.path_speed_mps()
        if speed != cfg.law.c_mps:
            self.notes.append(
                f"path: flown at {speed:.2f} m/s over the ground, not c = {cfg.law.c_mps:g} m/s: the "
                f"ground speed every vehicle reaches on every course in {self.wind_mps:.1f} m/s of wind"
            )
        radius = wind_radius_m(cfg.path.radius_m, cfg.law.c_mps, cfg.law.v_min_mps, self.wind_mps, speed)
        if radius > cfg.path.radius_m:
            self.notes.append(
                f"path: turns of radius {radius:.0f} m, not {cfg.path.radius_m:g} m: the vehicles cannot "
                f"fly those downwind in {self.wind_mps:.1f} m/s of wind"
            )
        if cfg.path.anchor == "translate":
            sx, sy, _ = cfg.path.start
            nominal = (
                self._nominal_plan
                if radius == cfg.path.radius_m
                else plan_for(cfg, cfg.path.start, self.wind_mps, speed, self._roadmaps)
            )
            assert nominal is not None
            path: Path = nominal.path.translated(start[0] - sx, start[1] - sy)
            self.plan = nominal
        else:
            try:
                pose = (float(start[0]), float(start[1]), psi)
                self.plan = plan_for(cfg, pose, self.wind_mps, speed, self._roadmaps)
            except PlanningError as e:  # said, and the run stops with the vehicles loitering
                self.unreachable = f"path: none from where the formation assembled: {e}"
                return
            path = self.plan.path
        self.plan_time_s = self.timer() - t0
        self.anchor_offset_m = float(math.hypot(start[0] - cfg.path.start[0], start[1] - cfg.path.start[1]))
        # before its start the reference points along p0 (the assembly's direction), so agents
        # that hear of the switch late still all begin the path at the same instant t_s + lead
        self.reference = Reference(path, speed, t_s + lead)
        self.offsets_m = q - centre
        if active is not None and not active.all():  # absent agents: their place in the fitted shape
            nominal = cfg.formation.positions_m[self.role_of]  # each vehicle's own slot
            self.offsets_m[~active] = fit_nominal(nominal, q, active)[~active] - centre
        self.phase = PATH

    def slots_m(self) -> NDArray[np.float64]:
        """Each vehicle's slot (n, 2): its offset from the formation's centre on the path,
        before it its nominal place (where the law keeps an absent vehicle's terms)."""
        return self.cfg.formation.positions_m[self.role_of] if self.offsets_m is None else self.offsets_m

    def shape_error_m(self, q: NDArray[np.float64], active: NDArray[np.bool_] | None = None) -> float:
        """On the path: the largest distance of a vehicle from its slot in the rigid formation
        where the formation is now (its centre the mean of the vehicles' own centre estimates,
        ``q - offsets``), so a formation late or early along its path has no shape error."""
        assert self.offsets_m is not None
        sel = slice(None) if active is None else np.asarray(active, dtype=bool)
        own = (q - self.offsets_m)[sel]
        return float(np.max(np.linalg.norm(own - own.mean(axis=0), axis=1))) if len(own) else 0.0

    @property
    def arrived_in_shape(self) -> bool:
        """Done, and every vehicle within ``arrival_tol_m`` of its slot when the formation arrived."""
        err = self.arrival_error_m
        return self.phase == DONE and (err is None or err <= self.arrival_tol_m)

    def arrival_text(self) -> str:
        """How the mission ended, in words (``arrived in formation`` or ``arrived out of formation``)."""
        if self.arrival_error_m is None:
            return "arrived" if self.phase == DONE else "not arrived"
        how = "in formation" if self.arrived_in_shape else "out of formation"
        return (
            f"arrived {how}: every vehicle within {self.arrival_error_m:.2f} m of its slot "
            f"(tolerance {self.arrival_tol_m:g} m)"
        )

    def along_track_m(
        self, t_s: float, q: NDArray[np.float64], active: NDArray[np.bool_] | None = None
    ) -> float:
        """How far the formation centre is ahead (+) of its path reference along the tangent."""
        assert self.reference is not None and self.offsets_m is not None
        sel = slice(None) if active is None else active
        centre = (q[sel] - self.offsets_m[sel]).mean(axis=0)
        x, y, psi = self.reference.pose(t_s)
        return float((centre[0] - x) * math.cos(psi) + (centre[1] - y) * math.sin(psi))

    def take_wind(
        self, winds_ne_mps: NDArray[np.float64], banks: bool, envelope_mps: tuple[float, float] | None
    ) -> None:
        """The fleet's wind from the vehicles that fly through the air (rows of (north, east),
        m/s): the strongest times the rendezvous legs and sizes the path's turns; the mean,
        where the vehicles' speeds are airspeeds in ``envelope_mps``, sets the assembly's cruise
        and the path's speed; aircraft that bank to turn (``banks``) turn their legs at
        ``BANK_TURN_HEADROOM``. A wind below ``WIND_CALM_MPS`` is still air."""
        w = np.asarray(winds_ne_mps, dtype=float).reshape(-1, 2)
        wind = float(np.max(np.hypot(w[:, 0], w[:, 1]))) if len(w) else 0.0
        self.wind_mps = wind if wind >= WIND_CALM_MPS else 0.0
        self.turn_fraction = BANK_TURN_HEADROOM if len(w) and banks else None
        if envelope_mps and len(w):
            wn, we = w.mean(axis=0)
            self.wind_xy_mps = None if math.hypot(wn, we) < WIND_CALM_MPS else np.array([we, wn])
            self.air_speeds_mps = envelope_mps

    def law_now(self) -> LawParams:
        """The law's parameters as the present phase flies them: ``c`` is the assembly's cruise
        in wind (:func:`cruise_in_wind`) or the path's speed (the reference's)."""
        law = self.cfg.law
        if self.wind_xy_mps is not None and self.phase == ASSEMBLE:
            return dataclasses.replace(
                law, c_mps=cruise_in_wind(law, self.p0, self.wind_xy_mps, self.air_speeds_mps)
            )
        if self.phase == PATH and self.reference is not None and self.reference.speed_mps != law.c_mps:
            return dataclasses.replace(law, c_mps=self.reference.speed_mps)
        return law

    def path_speed_mps(self) -> float:
        """The formation's ground speed along the path: ``c``, or where the law's speeds are
        airspeeds and a wind blows, :func:`path_speed_in_wind` (reachable on every course)."""
        if self.wind_xy_mps is None:
            return self.cfg.law.c_mps
        return path_speed_in_wind(self.cfg.law, self.wind_mps, self.air_speeds_mps)

    def _retime(self, t_s: float, q: NDArray[np.float64], active: NDArray[np.bool_] | None) -> None:
        """Beyond the paper: the law has no along-track feedback, and with ``v_min = c`` it
        cannot slow a formation that a disturbance pushed ahead (a controller stall longer
        than the vehicles' command timeout makes them fly their failsafe cruise). Left alone,
        the formation then turns late on every arc and the error grows along the path. When
        the centre is more than ``path.retime_ahead_m`` ahead, the reference's start time moves
        so the reference is where the formation is. Undisturbed runs of the paper's scenarios
        stay below 0.9 m ahead and are never re-timed; ``retime_ahead_m = 0`` turns it off."""
        lim = self.cfg.path.retime_ahead_m if self.cfg.path is not None else 0.0
        ref = self.reference
        if lim <= 0 or ref is None or ref.finished(t_s):
            return
        ahead = self.along_track_m(t_s, q, active)
        if ahead > lim:
            shift = ahead / ref.speed_mps
            self.reference = Reference(ref.path, ref.speed_mps, ref.t0_s - shift)
            self.retimes += 1
            self.retimed_s += shift

    def _arrived(self, t_s: float) -> bool:
        """With guidance the formation follows the path in space, not in time: the mission
        ends when the centres' progress reaches the path's end (at most ``ARRIVAL_GRACE_S``
        after the time reference did)."""
        s_m = self._follower.s_m
        if not self.tracking or s_m is None or self.reference is None:
            return True
        late = t_s - (self.reference.t0_s + self.reference.duration_s)
        return bool(median(s_m) >= self.reference.path.length_m - 1.0) or late > ARRIVAL_GRACE_S

    def engage_guidance(self, t_s: float) -> bool:
        """Switch to path-tracking guidance for the rest of the path (beyond the paper).

        The paper's law follows only the reference's direction, so a formation pushed off its
        path (vehicles flying their command-timeout failsafe straight on an arc) stays off it
        in parallel. The live supervisors call this when a vehicle went longer than its
        command timeout without a command; undisturbed runs never do. Returns True if it
        changed anything."""
        if self.tracking or self.phase != PATH:
            return False
        self.tracking, self.guidance_engaged_s = True, t_s
        return True

    def _guide_after_push(self, t_s: float) -> None:
        """A vehicle the safety filter moved on the path (its interventions, counted here or
        reported by the agents, grew): path-tracking guidance for the rest of the path
        (``[assembly] guidance_after_push``). The law alone brought a vehicle pushed 40 m aside
        back at about 0.25 m/s, its formation flying at v_min behind its reference meanwhile."""
        pushes = int(np.sum(self.safety_interventions))
        grew, self._pushes_seen = pushes > self._pushes_seen, pushes
        if grew and self.cfg.assembly.guidance_after_push and self.engage_guidance(t_s):
            self.notes.append(
                "path-tracking guidance engaged for the rest of the path (the safety filter moved a vehicle)"
            )

    def step(
        self,
        t_s: float,
        q: NDArray[np.float64],
        psi: NDArray[np.float64],
        active: NDArray[np.bool_] | None = None,
    ) -> Command:
        """Commands for time ``t_s`` from positions ``q`` (n, 2) and headings ``psi`` (n,); with
        :attr:`commands` False, the same phases and reference and NaN commands."""
        self._guide_after_push(t_s)
        cfg = self.cfg
        if self.phase == RENDEZVOUS:
            cmd = self._rendezvous_step(t_s, q, psi, active)
            if cmd is not None:
                return cmd if self.commands else self._uncommanded(cmd.phase, cmd.p, cmd.ref_pose)
        if self.phase == ASSEMBLE:
            if self._assemble_t0_s is None:
                self._assemble_t0_s = t_s
            d_err, h_err = self.errors(q, psi, self.p0, active)
            tol_d, tol_h = self.assembly_tolerances(active)
            ok = d_err < tol_d and h_err < tol_h
            if not ok and t_s - self._assemble_t0_s > cfg.assembly.timeout_s and self.unreachable is None:
                self.unreachable = (
                    f"assembly not reached in {cfg.assembly.timeout_s:g} s: distance error {d_err:.2f} m "
                    f"(tolerance {tol_d:.2f} m), heading error {math.degrees(h_err):.1f} deg "
                    f"(tolerance {math.degrees(tol_h):.1f} deg){self._uncertainty_text(active)}"
                )
            if not ok:
                self._ok_since = None
            elif self._ok_since is None:
                self._ok_since = t_s
            if self._ok_since is not None and t_s - self._ok_since >= cfg.assembly.dwell_s:
                self._switch(t_s, q, active)
        if self.phase == PATH:
            assert self.reference is not None and self.offsets_m is not None
            self._retime(t_s, q, active)
            if self.reference.finished(t_s) and self._arrived(t_s):
                self.phase, self.done_time_s = DONE, t_s
                self.arrival_error_m = self.shape_error_m(q, active)
        ref_pose = None
        if self.phase == PATH or (self.phase == DONE and self.reference is not None):
            assert self.reference is not None and self.offsets_m is not None
            ref_pose = self.reference.pose(t_s)
            p = np.array([math.cos(ref_pose[2]), math.sin(ref_pose[2])])
            if self.tracking and self.phase == PATH:
                p = self._follower.directions(
                    self.reference,
                    t_s,
                    q - self.offsets_m,
                    self.reference.speed_mps,
                    cfg.tracking.lookahead_m,
                )
        else:
            p = self.p0
        if not self.commands:
            return self._uncommanded(self.phase, p, ref_pose)
        order = self.vehicle_of  # the law's agents are the slots
        ar = None if active is None else active[order]
        p_r = p[order] if p.ndim == 2 else p  # per-vehicle guidance directions follow their vehicles
        law = self.law_now()
        if ar is not None and not ar.all():  # the gap kept, as a distributed agent keeps it
            v_r, w_r = keep_gaps(self.graph, q[order], psi[order], ar, p_r, law, self.slots_m()[order])
        else:
            v_r, w_r = formation_step(q[order], psi[order], self.graph, law, p_r, None, ar)
        v, omega = np.empty_like(v_r), np.empty_like(w_r)
        v[order], omega[order] = v_r, w_r
        v, omega = self._separate(q, psi, v, omega, active)
        return Command(v, omega, self.phase, p, ref_pose)

    def _uncommanded(
        self, phase: str, p: NDArray[np.float64], ref_pose: NDArray[np.float64] | None
    ) -> Command:
        nan = np.full(self.cfg.formation.n, math.nan)
        return Command(nan, nan.copy(), phase, p, ref_pose)

    def _separate(
        self,
        q: NDArray[np.float64],
        psi: NDArray[np.float64],
        v: NDArray[np.float64],
        omega: NDArray[np.float64],
        active: NDArray[np.bool_] | None,
        predicted: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The safety filter (``[assembly] repel``, :func:`safety_filter`), last on every
        command: pairs predicted within the safety distance (plus a margin and 3 sigma of each
        estimate) of each other or of ``traffic``; the commands unchanged when nobody is (or
        when no commands are wanted). Each vehicle it changes is counted."""
        if not self.cfg.assembly.repel or not self.commands:
            return v, omega
        sig = np.zeros(len(q)) if self.pos_sigma_m is None else np.nan_to_num(self.pos_sigma_m)
        v2, w2, changed = safety_filter(
            q,
            psi,
            v,
            omega,
            self.cfg.report.safety_distance_m,
            self.cfg.law,
            active,
            predicted_m=predicted,
            traffic=self.traffic,
            margin_m=SAFETY_SIGMAS * sig,
            v_range_mps=self.v_range_mps,
            response=self.response,
        )
        if changed.any():
            self.repel_ticks += 1
            self.safety_interventions += changed
        return v2, w2
