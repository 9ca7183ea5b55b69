"""Distributed agents keep clear of every vehicle near them: the safety filter of both modes
(:func:`gcs.formation.safety.safety_filter`) over the agents of one ``gcs agent`` process,
with every other vehicle of the fleet as traffic, and the aircraft their vehicles' ADS-B
receivers report (:func:`gcs.link.adsb.adsb_traffic`, as centralised).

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
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from gcs.bus.mission import MissionMessage
from gcs.bus.zenoh import AgentState, NeighbourTable
from gcs.distributed.law import AgentCommand
from gcs.formation.lost import flies_straight, lost_vehicles
from gcs.formation.safety import Response, Traffic, drift_margin_m, safety_filter
from gcs.formation.shapes import slot_shift_m
from gcs.link.adsb import adsb_traffic
from gcs.link.commanding import response_of
from gcs.predict import carry

if TYPE_CHECKING:
    from gcs.distributed.agent import Agent, Tick


@dataclass(frozen=True)
class _Fleet:
    """A session's view of the fleet this tick: every vehicle publishing fresh states, carried
    in one call to where the commands act, and those that went quiet while flying."""

    ids: tuple[int, ...]
    xy_m: NDArray[np.float64]  # (k, 2)
    psi_rad: NDArray[np.float64]
    v_mps: NDArray[np.float64]
    omega_radps: NDArray[np.float64]
    age_s: NDArray[np.float64]  # vehicle s from each state to where the commands act
    lost: dict[int, AgentState]


class KeepClear:
    """The fleet tables of a process's sessions, and the filter over its agents' commands."""

    def __init__(self) -> None:
        self._tables: dict[int, NeighbourTable] = {}
        self._missions: dict[int, MissionMessage] = {}  # the mission each table was checked for
        self._views: dict[int, _Fleet] = {}  # this tick's, per session

    def table(self, agent: Agent, mission: MissionMessage) -> NeighbourTable:
        """The table following every agent of ``mission`` on ``agent``'s session."""
        key = id(agent.session)
        t = self._tables.get(key)
        if t is not None and self._missions.get(key) is mission:
            return t
        ids = sorted(mission.rows)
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
        self._missions[key] = mission
        return t

    def begin(self, ticks: Sequence[Tick]) -> None:
        """This tick's view of the fleet, once per session (the table made from the first
        mission on, so who goes quiet later is known), then each flying tick's
        ``slot_shift``: where the formation is, from every present vehicle and the session's
        own agents (:func:`slot_shift_m` over the mission's slots), so the agents of a fleet
        keep an absent neighbour's terms from one place, as the centralised mission does."""
        self._views = {}
        for tk in ticks:
            m, key = tk.s.mission, id(tk.agent.session)
            if m is None or (m.safety_m <= 0.0 and m.offsets_m is None) or key in self._views:
                continue
            self._views[key] = self._view(self.table(tk.agent, m), tk)
        for tk in ticks:
            m, view = tk.s.mission, self._views.get(id(tk.agent.session))
            if view is None or m is None or m.offsets_m is None or tk.s.own is None or tk.table is None:
                continue
            if tk.present is None or len(tk.present) == len(tk.table.ids):
                continue  # every neighbour present: no gap
            xy = dict(zip(view.ids, map(tuple, view.xy_m), strict=True))
            for t2 in ticks:  # the session's own agents, where their commands act
                if t2.s.own is not None and t2.agent.session is tk.agent.session:
                    xy[t2.agent.sysid] = (t2.s.own[0], t2.s.own[1])
            ids = [j for j in xy if j in m.offsets_m]
            shift = slot_shift_m(
                np.array([m.offsets_m[j] for j in ids]).reshape(-1, 2),
                np.array([xy[j] for j in ids]).reshape(-1, 2),
                np.ones(len(ids), dtype=bool),
            )
            tk.slot_shift = (float(shift[0]), float(shift[1])) if ids else None

    @staticmethod
    def _view(table: NeighbourTable, tk: Tick) -> _Fleet:
        wall, at = tk.s.wall_s, tk.s.wall_s + tk.lead_s
        sts = list(table.present(wall).values())
        age = np.array([(at - st.t_state_s) * tk.agent.speedup for st in sts])
        x, y, psi = carry(
            np.array([st.x_m for st in sts]),
            np.array([st.y_m for st in sts]),
            np.array([st.psi_rad for st in sts]),
            np.array([st.v_mps for st in sts]),
            np.array([st.omega_radps for st in sts]),
            age,
        )
        return _Fleet(
            tuple(st.sysid for st in sts),
            np.column_stack([x, y]).reshape(-1, 2),
            np.asarray(psi).reshape(-1),
            np.array([st.v_mps for st in sts]),
            np.array([st.omega_radps for st in sts]),
            age,
            table.lost(wall),
        )

    def apply(self, ticks: Sequence[Tick], cmds: list[AgentCommand | None]) -> list[AgentCommand | None]:
        """``cmds`` with the safety filter applied to every agent that flies one (per session:
        the agents of a session decide together, in id order, against everyone else)."""
        groups: dict[int, list[int]] = {}
        for i, (tk, c) in enumerate(zip(ticks, cmds, strict=True)):
            m = tk.s.mission
            if c is not None and tk.s.own is not None and m is not None and m.safety_m > 0.0:
                groups.setdefault(id(tk.agent.session), []).append(i)
        out = list(cmds)
        for key, idx in groups.items():
            if key in self._views:
                self._filter(ticks, out, idx, self._views[key])
        return out

    def _filter(
        self, ticks: Sequence[Tick], out: list[AgentCommand | None], idx: list[int], view: _Fleet
    ) -> None:
        first = ticks[idx[0]]
        mission = first.s.mission
        assert mission is not None
        mine = {ticks[i].agent.sysid for i in idx}
        keep = np.array([j not in mine for j in view.ids], dtype=bool)
        fresh = Traffic(
            view.xy_m[keep],
            view.psi_rad[keep],
            view.v_mps[keep],
            view.omega_radps[keep],
            drift_margin_m(view.age_s[keep]),
            tuple(f"vehicle {j}" for j, k in zip(view.ids, keep, strict=True) if k),
        )
        lost = {j: st for j, st in view.lost.items() if j not in mine}
        wall = first.s.wall_s + first.lead_s
        traffic = fresh.plus(_lost(lost, wall, first.agent.speedup, first.agent, mission))
        links = [ticks[i].agent.link for i in idx]  # other aircraft their ADS-B receivers heard
        heard = [
            (r, (lk.tel.origin_lat_deg, lk.tel.origin_lon_deg))
            for lk in links
            for r in lk.adsb.reports.values()
        ]
        adsb = adsb_traffic(heard, first.s.now_s + first.lead_s, first.agent.speedup) if heard else None
        if adsb is not None:
            traffic = traffic.plus(adsb)
            for i in idx:
                ticks[i].agent.stats.traffic_heard.update(adsb.ids)
        own = np.array([ticks[i].s.own[:3] for i in idx], dtype=float)  # type: ignore[index]
        cmd = [out[i] for i in idx]
        v = np.array([c.v_mps for c in cmd])  # type: ignore[union-attr]
        w = np.array([c.omega_radps for c in cmd])  # type: ignore[union-attr]
        lim = mission.law
        flown = np.array([ticks[i].agent.v_flown for i in idx]).reshape(-1, 2)
        unseen = ~np.isfinite(flown[:, 1])  # nothing judged yet: the limits
        flown[unseen] = (lim.v_min_mps, lim.v_max_mps)
        v2, w2, changed = safety_filter(
            own[:, :2],
            own[:, 2],
            v,
            w,
            mission.safety_m,
            lim,
            traffic=traffic,
            v_range_mps=flown,
            response=_response([ticks[i].agent for i in idx]),
        )
        for k in np.flatnonzero(changed):
            i, c = idx[k], cmd[k]
            assert c is not None
            out[i] = dataclasses.replace(c, v_mps=float(v2[k]), omega_radps=float(w2[k]))
            ticks[i].agent.stats.safety_interventions += 1

    def close(self) -> None:
        for t in self._tables.values():
            t.close()
        self._tables.clear()


def _response(agents: Sequence[Agent]) -> Response | None:
    """How the agents' vehicles answer a new command (:func:`response_of`, from what each flew
    when measured); an agent with no ArduPlane profile yet takes its commands at once."""
    lims = [
        None if a.commander is None or a.commander.profile == "velocity" else a.commander.limits
        for a in agents
    ]
    v = np.array([a.measured[0] for a in agents])
    return response_of(lims, v, np.array([a.measured[1] for a in agents]))


def _lost(
    states: dict[int, AgentState], wall_s: float, speedup: float, agent: Agent, mission: MissionMessage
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
        hold_mps=live.failsafe_hold_mps,
    )
