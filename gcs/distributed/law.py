"""One agent's law, pure: its own pose and its present neighbours' positions in, ``(v, omega)``
out (:class:`AgentLaw`; :func:`law_commands` for the agents of one process in one vectorised
:func:`gcs.formation.law.agents_step`), its mission clock (:class:`MissionClock`) and a
neighbour's state carried to an instant (:func:`predicted_pose`). No socket, no clock: the
I/O around it is :mod:`gcs.distributed.agent`."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.errors import InputError
from gcs.formation.law import LawParams, agents_step
from gcs.formation.tracking import track
from gcs.planning.reference import PathFollower, Reference
from gcs.planning.rendezvous import TURN_HEADROOM, leg_reference
from gcs.predict import MAX_PREDICT_S, carry

if TYPE_CHECKING:
    from gcs.bus.mission import MissionMessage
    from gcs.bus.zenoh import AgentState

FLYING = ("assemble", "path", "rendezvous")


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
        slot_shift: tuple[float, float] | None = None,
    ) -> LawTerms | AgentCommand | None:
        """What the law needs at mission time ``t_s`` (:class:`LawTerms`), a command that needs
        no law (a rendezvous leg), or None when the mission does not fly (or has no row for this
        agent). ``neighbours_m`` maps present neighbours to planar positions; an absent
        neighbour's terms come from its slot (``offsets_m``; dropped without them)."""
        row = mission.rows.get(self.sysid)
        if mission.phase not in FLYING or row is None:
            return None
        if mission.phase == "rendezvous":
            cmd = self.rendezvous_command(mission, t_s, x_m, y_m, psi_rad)
            if cmd is not None:
                return cmd
        present = neighbours_m
        off = mission.offsets_m
        absent = [j for j in row.neighbours if j not in present]
        if absent and off is not None and self.sysid in off and all(j in off for j in absent):
            # the gap kept: an absent neighbour's terms from its slot where the formation is
            # (``slot_shift``: the process's estimate over the fleet; else this agent's own)
            mine = off[self.sysid]
            sx, sy = slot_shift if slot_shift is not None else (x_m - mine[0], y_m - mine[1])
            neighbours_m = {**present, **{j: (off[j][0] + sx, off[j][1] + sy) for j in absent}}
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
            tuple(row.neighbours[k] for k in sel if row.neighbours[k] in present),
        )

    def command(
        self,
        mission: MissionMessage,
        t_s: float,
        x_m: float,
        y_m: float,
        psi_rad: float,
        neighbours_m: Mapping[int, tuple[float, float]],
        slot_shift: tuple[float, float] | None = None,
    ) -> AgentCommand | None:
        """The command at mission time ``t_s`` (:meth:`terms`, then the law), or None."""
        t = self.terms(mission, t_s, x_m, y_m, psi_rad, neighbours_m, slot_shift)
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
