"""The plans a scenario's mission flies, from its configuration (pure): the formation's path
(:func:`plan_for`) and the rendezvous legs (:func:`rendezvous_for`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs.config import ScenarioConfig
from gcs.planning.obstacles import Plan, plan
from gcs.planning.rendezvous import TURN_HEADROOM, RendezvousPlan, plan_rendezvous
from gcs.planning.roadmap import Roadmaps
from gcs.planning.wind import ground_speed_window, wind_radius_m


def plan_for(
    cfg: ScenarioConfig,
    start: tuple[float, float, float],
    wind_mps: float = 0.0,
    speed_mps: float | None = None,
    roadmaps: Roadmaps | None = None,
) -> Plan:
    """Formation-aware plan from ``start`` to the goal: obstacles grown by the formation's
    radius plus the path margin, so every agent (not only the centre) clears them; in a wind of
    ``wind_mps``, turns of :func:`wind_radius_m` for a path flown at ``speed_mps`` (default c)."""
    assert cfg.path is not None
    return plan(
        start,
        cfg.path.goal,
        wind_radius_m(cfg.path.radius_m, cfg.law.c_mps, cfg.law.v_min_mps, wind_mps, speed_mps),
        cfg.obstacles,
        inflate_m=cfg.formation.radius_m + cfg.path.margin_m,
        word=cfg.path.word,
        margin_m=cfg.path.margin_m,
        roadmaps=roadmaps,
    )


def rendezvous_for(
    cfg: ScenarioConfig,
    heading_rad: float,
    starts: NDArray[np.float64],
    wind_mps: float = 0.0,
    turn_fraction: float | None = None,
) -> RendezvousPlan:
    """The rendezvous of ``cfg``'s formation from ``starts`` (n, 3) along ``heading_rad``, its
    legs timed at ground speeds every vehicle reaches in a wind of ``wind_mps`` and turning at
    ``turn_fraction`` of the turn-rate limit (``[assembly] turn_fraction`` wins; default
    ``TURN_HEADROOM``). A module-level function of picklable arguments, so a live supervisor
    can run it in a worker process."""
    law = cfg.law
    lo, hi = ground_speed_window(law.v_min_mps, law.v_max_mps, law.c_mps, wind_mps)
    return plan_rendezvous(
        starts,
        cfg.formation.positions_m,
        heading_rad,
        lo,
        hi,
        law.omega_max_radps,
        law.c_mps,
        safety_m=cfg.report.safety_distance_m,
        objective=cfg.assembly.objective,
        turn_fraction=cfg.assembly.turn_fraction or turn_fraction or TURN_HEADROOM,
    )
