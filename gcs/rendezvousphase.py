"""The rendezvous phase of :class:`gcs.mission.Mission` (pure): the time-coordinated legs
from wherever the vehicles are, planned from the states at the plan's start (ahead, off the
loop, in live runs), flown by leg tracking with the safety filter until ``T``."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.formation.safety import GUARD_STEP_S, Response, guard_times
from gcs.formation.tracking import track
from gcs.phases import ASSEMBLE, RENDEZVOUS, Command
from gcs.planning.fleetplans import rendezvous_for
from gcs.planning.rendezvous import SEPARATION_MARGIN, TURN_HEADROOM, RendezvousPlan
from gcs.planning.separation import lead_poses, lead_turns


class RendezvousPhase:
    """The rendezvous methods of :class:`gcs.mission.Mission` (its state lives there)."""

    cfg: Any
    p0: NDArray[np.float64]
    phase: str
    rendezvous: RendezvousPlan | None
    rendezvous_t0_s: float | None
    rendezvous_done_s: float | None
    _plan_samples: tuple[NDArray[np.float64], NDArray[np.float64]]
    role_of: NDArray[np.int64]
    vehicle_of: NDArray[np.int64]
    pending_rendezvous: tuple[float, NDArray[np.float64]] | None
    rendezvous_waiting_for: list[int]
    plan_hold: list[int]
    plan_lead_s: float
    lead_manoeuvres: bool
    lead_turns: NDArray[np.int64]
    rendezvous_plan_time_s: float | None
    wind_mps: float
    turn_fraction: float | None
    timer: Any
    response: Response | None
    _separate: Callable[..., tuple[NDArray[np.float64], NDArray[np.float64]]]  # Mission's safety filter

    def _planned_ahead(self, t_rel_s: float, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where each vehicle will be over the separation term's horizon if it keeps its
        tracking error of now: its planned positions ahead (after ``T``: its slot moving with
        the leader), plus ``q`` minus its planned position now; shape (n, K, 2)."""
        plan = self.rendezvous
        assert plan is not None
        t, pos = self._plan_samples
        lag = 0.0 if self.response is None else self.response.lag_s
        when = t_rel_s + guard_times(self.cfg.report.safety_distance_m, self.cfg.law, lag_s=lag)
        inside = np.minimum(when, t[-1])
        k = np.clip(np.searchsorted(t, inside, side="right") - 1, 0, len(t) - 2)
        lam = ((inside - t[k]) / np.maximum(t[k + 1] - t[k], 1e-12))[None, :, None]
        ahead = pos[:, k] * (1.0 - lam) + pos[:, k + 1] * lam  # (n, K, 2)
        u = np.array([math.cos(plan.leader[2]), math.sin(plan.leader[2])])
        ahead = ahead + (plan.c_mps * np.maximum(when - t[-1], 0.0))[None, :, None] * u
        return ahead + (q - ahead[:, 0])[:, None, :]

    def rendezvous_request(
        self, t_s: float, q: NDArray[np.float64], psi: NDArray[np.float64]
    ) -> tuple[float, NDArray[np.float64]]:
        """When the rendezvous starts and from which poses: ``plan_lead_s`` after ``t_s``, every
        vehicle flown straight at ``c`` until then (what :meth:`step` commands meanwhile)."""
        c, lead = self.cfg.law.c_mps, self.plan_lead_s
        now = np.column_stack([q, psi])
        if self.lead_manoeuvres:  # turn away from whoever is close rather than straight on
            r = self.lead_radius_m
            enough = 2.0 * self.cfg.report.safety_distance_m * (1.0 + SEPARATION_MARGIN)
            self.lead_turns = lead_turns(now, c, r, lead, enough)
            return t_s + lead, lead_poses(now, self.lead_turns, r, c * lead)
        self.lead_turns = np.zeros(len(q), dtype=np.int64)
        ahead = q + c * lead * np.column_stack([np.cos(psi), np.sin(psi)])
        return t_s + lead, np.column_stack([ahead, psi])

    @property
    def lead_radius_m(self) -> float:
        """Radius of the lead turns: the tightest at ``c`` within 90 % of the turn-rate limit."""
        return self.cfg.law.c_mps / (TURN_HEADROOM * self.cfg.law.omega_max_radps)

    def _lead_command(
        self, q: NDArray[np.float64], psi: NDArray[np.float64], active: NDArray[np.bool_] | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """While the plan is being made: ``c`` and each vehicle's lead turn (none: straight)."""
        n = len(q)
        c = self.cfg.law.c_mps
        turns = self.lead_turns if len(self.lead_turns) == n else np.zeros(n)
        return self._separate(q, psi, np.full(n, c), turns * c / self.lead_radius_m, active)

    def compute_rendezvous(self, starts: NDArray[np.float64]) -> RendezvousPlan:
        """The rendezvous plan from ``starts`` (n, 3) (pure; may run off the control loop)."""
        heading = math.atan2(self.p0[1], self.p0[0])
        return rendezvous_for(self.cfg, heading, starts, self.wind_mps, self.turn_fraction)

    def set_rendezvous(self, plan: RendezvousPlan, t0_s: float, plan_time_s: float | None = None) -> None:
        """Fly ``plan`` from mission time ``t0_s``: the law's agents become the slots."""
        self.rendezvous, self.rendezvous_t0_s = plan, t0_s
        t, pos = plan.trajectories(GUARD_STEP_S)  # sampled once: the separation term reads ahead
        self._plan_samples = (t, pos)
        self.rendezvous_plan_time_s = plan_time_s
        self.role_of = plan.assignment.copy()
        self.vehicle_of = np.argsort(self.role_of)
        self.pending_rendezvous = None

    def plan_rendezvous(self, t_s: float, q: NDArray[np.float64], psi: NDArray[np.float64]) -> RendezvousPlan:
        """Plan the rendezvous from these states now (model runs: no lead) and fly it."""
        t0, starts = self.rendezvous_request(t_s, q, psi)
        tic = self.timer()
        plan = self.compute_rendezvous(starts)
        self.set_rendezvous(plan, t0, self.timer() - tic)
        return plan

    def _rendezvous_step(
        self,
        t_s: float,
        q: NDArray[np.float64],
        psi: NDArray[np.float64],
        active: NDArray[np.bool_] | None,
    ) -> Command | None:
        """Follow the planned rendezvous paths until ``T``; then the law takes over (None).

        With ``plan_lead_s > 0`` (live runs) the plan is requested, not made: the caller finds
        it in ``pending_rendezvous`` ``(t0, starts)``, computes it off the loop and hands it
        back with :meth:`set_rendezvous`; until ``t0`` every vehicle flies straight at ``c``,
        which is where the plan starts them from."""
        if self.rendezvous is None:
            missing = [] if active is None else [int(k) + 1 for k in np.flatnonzero(~np.asarray(active))]
            missing = sorted({*missing, *self.plan_hold})
            self.rendezvous_waiting_for = missing
            if missing and self.pending_rendezvous is None:
                # the plan starts every vehicle from where it is: wait (straight at c) until all
                # report, rather than plan a vehicle from a position nobody measured
                n = len(q)
                v, omega = self._separate(q, psi, np.full(n, self.cfg.law.c_mps), np.zeros(n), active)
                return Command(v, omega, RENDEZVOUS, self.p0, None)
            if self.plan_lead_s <= 0.0:
                self.plan_rendezvous(t_s, q, psi)
            else:
                if self.pending_rendezvous is None:
                    self.pending_rendezvous = self.rendezvous_request(t_s, q, psi)
                v, omega = self._lead_command(q, psi, active)
                return Command(v, omega, RENDEZVOUS, self.p0, None)
        plan, t0 = self.rendezvous, self.rendezvous_t0_s
        assert plan is not None and t0 is not None
        t_rel = t_s - t0
        if t_rel < 0.0:  # planned ahead: the lead turns until the plan's start
            v, omega = self._lead_command(q, psi, active)
            return Command(v, omega, RENDEZVOUS, self.p0, None)
        if t_rel >= plan.t_s:
            self.phase, self.rendezvous_done_s = ASSEMBLE, t_s
            return None
        ref, v_ref, w_ref = plan.references(t_rel)
        v, omega = track(q, psi, ref, v_ref, w_ref, self.cfg.law)
        ahead = self._planned_ahead(t_rel, q) if self.cfg.assembly.repel else None
        v, omega = self._separate(q, psi, v, omega, active, ahead)
        return Command(v, omega, RENDEZVOUS, self.p0, None)
