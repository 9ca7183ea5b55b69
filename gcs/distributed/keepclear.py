"""Distributed agents keep clear of every vehicle near them: the safety filter of both modes
(:func:`gcs.formation.safety.safety_filter`) over the agents of one ``gcs agent`` process,
with every other vehicle of the fleet as traffic.

The law uses only an agent's graph neighbours; the filter sees the whole fleet. Each Zenoh
session of the process has one more :class:`~gcs.bus.zenoh.NeighbourTable`, following every
agent of the mission's rows (its own agents' states arrive through the session's
:class:`~gcs.bus.zenoh.LocalStates`, without Zenoh). A vehicle whose agent stopped publishing
(its token went, or its newest state is older than the stale window) while it flew the
formation is carried on from that state as its autopilot flies without commands
(``[live] lost_model``; docs/live.md): it is still in the air.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.bus.mission import MissionMessage
from gcs.bus.zenoh import AgentState, NeighbourTable
from gcs.distributed.law import AgentCommand, predicted_pose, predicted_position
from gcs.formation.lost import flies_straight, lost_vehicles
from gcs.formation.safety import Traffic, drift_margin_m, safety_filter
from gcs.formation.shapes import slot_shift_m

if TYPE_CHECKING:
    from gcs.distributed.agent import Agent, Tick


class KeepClear:
    """The fleet tables of a process's sessions, and the filter over its agents' commands."""

    def __init__(self) -> None:
        self._tables: dict[int, NeighbourTable] = {}

    def table(self, agent: Agent, mission: MissionMessage) -> NeighbourTable:
        """The table following every agent of ``mission`` on ``agent``'s session."""
        key = id(agent.session)
        ids = sorted(mission.rows)
        t = self._tables.get(key)
        if t is None or t.ids != ids:
            if t is not None:
                t.close()
            t = NeighbourTable(
                agent.session,
                agent.bus,
                0,  # no own id: the table follows the process's own agents too
                ids,
                clock=agent.wall,
                speedup=mission.speedup,
                local=agent.local,
                liveliness=agent.liveliness,
            )
            self._tables[key] = t
        elif t.speedup != mission.speedup:
            t.set_speedup(mission.speedup)
        return t

    def apply(self, ticks: Sequence[Tick], cmds: list[AgentCommand | None]) -> list[AgentCommand | None]:
        """``cmds`` with the safety filter applied to every agent that flies one (per session:
        the agents of a session decide together, in id order, against everyone else)."""
        groups: dict[int, list[int]] = {}
        for i, (tk, c) in enumerate(zip(ticks, cmds, strict=True)):
            m = tk.s.mission
            if m is not None and m.safety_m > 0.0 and id(tk.agent.session) not in groups:
                self.table(tk.agent, m)  # from the first mission on: who goes quiet later is known
            if c is not None and tk.s.own is not None and m is not None and m.safety_m > 0.0:
                groups.setdefault(id(tk.agent.session), []).append(i)
        out = list(cmds)
        for idx in groups.values():
            self._filter(ticks, out, idx)
        return out

    def _filter(self, ticks: Sequence[Tick], out: list[AgentCommand | None], idx: list[int]) -> None:
        first = ticks[idx[0]]
        mission = first.s.mission
        assert mission is not None
        agent = first.agent
        table = self.table(agent, mission)
        wall = first.s.wall_s + first.lead_s  # where the commands act
        speedup = agent.speedup
        mine = {ticks[i].agent.sysid for i in idx}
        fresh = {j: st for j, st in table.present(first.s.wall_s).items() if j not in mine}
        lost = {j: st for j, st in table.lost(first.s.wall_s).items() if j not in mine}
        traffic = _traffic(fresh, wall, speedup).plus(_lost(lost, wall, speedup, agent, mission))
        own = np.array([ticks[i].s.own[:3] for i in idx], dtype=float)  # type: ignore[index]
        cmd = [out[i] for i in idx]
        v = np.array([c.v_mps for c in cmd if c is not None])
        w = np.array([c.omega_radps for c in cmd if c is not None])
        v2, w2, changed = safety_filter(
            own[:, :2], own[:, 2], v, w, mission.safety_m, mission.law, traffic=traffic
        )
        for k in np.flatnonzero(changed):
            i, c = idx[k], cmd[k]
            assert c is not None
            out[i] = dataclasses.replace(c, v_mps=float(v2[k]), omega_radps=float(w2[k]))
            ticks[i].agent.stats.safety_interventions += 1

    def slot_shifts(self, ticks: Sequence[Tick]) -> None:
        """Each flying tick's ``slot_shift``: where the formation is, from every present
        vehicle of its session's table (:func:`slot_shift_m` over the mission's slots), so the
        agents of a fleet keep an absent neighbour's terms from one place, as the centralised
        mission does. Left None where nobody is absent or the mission has no slots."""
        done: dict[int, tuple[float, float] | None] = {}
        for tk in ticks:
            m, own = tk.s.mission, tk.s.own
            if m is None or own is None or m.offsets_m is None or tk.present is None or tk.table is None:
                continue
            if len(tk.present) == len(tk.table.ids):
                continue  # every neighbour present: no gap
            key = id(tk.agent.session)
            if key not in done:
                table = self.table(tk.agent, m)
                at = tk.s.wall_s + tk.lead_s
                xy = {
                    j: predicted_position(st, at, tk.agent.speedup)
                    for j, st in table.present(tk.s.wall_s).items()
                }
                for t2 in ticks:  # the session's own agents, where their commands act
                    if t2.s.own is not None and id(t2.agent.session) == key:
                        xy[t2.agent.sysid] = (t2.s.own[0], t2.s.own[1])
                ids = [j for j in xy if j in m.offsets_m]
                shift = slot_shift_m(
                    np.array([m.offsets_m[j] for j in ids]).reshape(-1, 2),
                    np.array([xy[j] for j in ids]).reshape(-1, 2),
                    np.ones(len(ids), dtype=bool),
                )
                done[key] = (float(shift[0]), float(shift[1])) if ids else None
            tk.slot_shift = done[key]

    def close(self) -> None:
        for t in self._tables.values():
            t.close()
        self._tables.clear()


def _traffic(states: dict[int, AgentState], wall_s: float, speedup: float) -> Traffic:
    """Vehicles publishing fresh states, carried to ``wall_s`` on their speed and turn rate."""
    if not states:
        return Traffic.none()
    sts = list(states.values())
    pose = np.array([predicted_pose(st, wall_s, speedup) for st in sts])
    age = np.array([(wall_s - st.t_state_s) * speedup for st in sts])
    return Traffic(
        pose[:, :2],
        pose[:, 2],
        np.array([st.v_mps for st in sts]),
        np.array([st.omega_radps for st in sts]),
        drift_margin_m(age),
        tuple(f"vehicle {j}" for j in states),
    )


def _lost(
    states: dict[int, AgentState], wall_s: float, speedup: float, agent: Any, mission: MissionMessage
) -> Traffic:
    """Vehicles whose agents stopped publishing while they flew: from each one's last state,
    as its autopilot flies on without commands (its last command taken at that state)."""
    if not states:
        return Traffic.none()
    sts = list(states.values())
    age = np.array([(wall_s - st.t_state_s) * speedup for st in sts])
    live = agent.live
    profile = agent.commander.profile if agent.commander is not None else "velocity"
    return lost_vehicles(
        mission.law,
        flies_straight(live.lost_model, profile),
        live.command_ttl_s,
        live.failsafe_hold_s,
        live.failsafe_loiter_radius_m,
        np.array([(st.x_m, st.y_m) for st in sts]),
        np.array([st.psi_rad for st in sts]),
        np.array([st.v_mps for st in sts]),
        np.array([st.omega_radps for st in sts]),
        age,
        age,  # its last command went with its last state
        tuple(f"vehicle {j}" for j in states),
    )
