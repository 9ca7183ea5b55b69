"""One tick of the agents of a ``gcs agent`` process together (:func:`tick_agents`): each
senses, publishes and sends on its own, and what they share (the neighbours carried by the
reference, the law) is computed once for all of them."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence

from gcs.distributed.agent import Agent, Tick
from gcs.distributed.keepclear import KeepClear
from gcs.distributed.law import AgentCommand, LawTerms, law_commands
from gcs.errors import InputError

log = logging.getLogger("gcs.distributed.agent")


def tick_agents(agents: Sequence[Agent], keep: KeepClear | None = None) -> list[AgentCommand | None]:
    """One tick of every agent in ``agents`` (the agents of one process), their commands.

    Each agent senses, publishes and sends on its own, as it would ticked alone; what
    the agents share is done once for all of them: the neighbours of agents flying the same
    mission are carried by its reference in one call, and the law runs vectorised over every
    agent (:func:`law_commands`). Each agent's command is what it would compute alone;
    ``keep`` then applies the safety filter over them, against every other vehicle.
    """
    t_fuse, fused = time.perf_counter(), set()
    for a in agents:  # each process filter fuses its vehicles' new samples once (ownfilter)
        f = a.own_filter
        if f is not None and id(f) not in fused:
            fused.add(id(f))
            if f.stale():
                f.update(a.speedup)
    fuse_s = time.perf_counter() - t_fuse
    ticks = []
    for a in agents:
        tk = a._tick_begin()
        tk.busy_s = time.perf_counter() - tk.t0_s
        ticks.append(tk)
    t_shared = time.perf_counter()
    groups: dict[int, list[Tick]] = {}  # agents of one process share the decoded mission
    for tk in ticks:
        if tk.t_from is not None:
            groups.setdefault(id(tk.s.mission), []).append(tk)
    for group in groups.values():
        mission = group[0].s.mission
        assert mission is not None
        moved = group[0].agent.law.formation_motion_m(
            mission,
            [t for tk in group for t in tk.t_from or ()],
            [tk.t_to for tk in group for _ in tk.t_from or ()],
        )
        k = 0
        for tk in group:
            n = len(tk.t_from or ())
            tk.moved, k = moved[k : k + n], k + n
    if keep is not None:  # the fleet seen once a session, and where the formation is (the gap kept)
        keep.begin(ticks)
    flying: list[Tick] = []
    terms: list[LawTerms] = []
    for tk in ticks:
        tk.agent._tick_terms(tk)
        if isinstance(tk.terms, LawTerms):
            flying.append(tk)
            terms.append(tk.terms)

    def refused(i: int, exc: InputError) -> None:  # said, counted; that agent sends nothing
        st = flying[i].agent.stats
        st.law_refusals += 1
        if st.law_refusals == 1 or st.law_refusals % 1000 == 0:
            log.warning(
                "agent %d: the law refused its input (%d times): %s",
                flying[i].agent.sysid,
                st.law_refusals,
                exc,
            )

    done = iter(law_commands(terms, refused))
    cmds = [next(done) if isinstance(tk.terms, LawTerms) else tk.terms for tk in ticks]
    if keep is not None:
        cmds = keep.apply(ticks, cmds)
    shared_s = (time.perf_counter() - t_shared + fuse_s) / max(len(ticks), 1)
    return [tk.agent._tick_end(tk, c, shared_s) for tk, c in zip(ticks, cmds, strict=True)]
