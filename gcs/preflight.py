"""Pre-flight check of a scenario (``gcs check``): can it be flown as configured? (pure)

Each finding is a number, the limit it is held to, and whether it passes. The numbers come
from the configuration, the gain design and the planners; nothing is flown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs.config import ScenarioConfig
from gcs.errors import PlanningError
from gcs.formation.gains import GainDesign
from gcs.formation.law import LawGraph, loop_gains_per_s, tuned_for_response
from gcs.profiles import ground_speed_range

MIN_RATE_PER_S = 0.01  # slower than this (a time constant above 100 s) the formation barely converges
ARDUPLANE_ROLL_TAU_S = 0.5  # ArduPlane's RLL2SRV_TCONST default: the turn lag of a plane not simulated here


def response_time_s(cfg: ScenarioConfig, lag_s: float | None = None) -> float:
    """How long after a command its vehicle answers it, as the law's loop sees it: half a
    control period (a held command) plus the vehicle's turn lag: ``lag_s`` (the vehicles' own,
    read at connect), else ``[sim]`` ``lag_omega_s`` of a unicycle or ``roll_tau_s`` of a fixed
    wing, else ArduPlane's default ``RLL2SRV_TCONST``."""
    s = cfg.sim
    if lag_s is not None:
        lag = lag_s
    elif s.vehicle == "unicycle" and not cfg.live.command.startswith("arduplane"):
        lag = s.lag_omega_s or 0.0
    else:
        lag = s.roll_tau_s if s.roll_tau_s is not None else ARDUPLANE_ROLL_TAU_S
    return 0.5 / cfg.live.rate_hz + lag


@dataclass(frozen=True)
class Finding:
    """One checked quantity."""

    key: str
    value: float | None
    limit: str  # what it is held to, in words
    ok: bool
    problem: str  # the one line said when it fails ("" when it passes)

    def as_dict(self) -> dict[str, object]:
        return {
            "key": self.key,
            "value": self.value,
            "limit": self.limit,
            "ok": self.ok,
            "problem": self.problem,
        }


def preflight(cfg: ScenarioConfig, design: GainDesign) -> list[Finding]:
    """Every finding for ``cfg`` flown with ``design``, in a fixed order."""
    law = cfg.law
    out: list[Finding] = []
    f = cfg.formation
    out.append(
        Finding(
            "formation_graph_edges",
            float(len(f.edges)),
            f"informative: {f.graph} graph, {len(f.triangles())} triangles",
            True,
            "",
        )
    )
    rate = design.rate_per_s
    out.append(
        Finding(
            "gain_rate_per_s",
            rate,
            f">= {MIN_RATE_PER_S:g} /s",
            rate >= MIN_RATE_PER_S,
            f"gain rate {rate:.4g} /s (time constant {1 / rate if rate > 0 else math.inf:.0f} s) is "
            f"below {MIN_RATE_PER_S:g} /s: add edges ([formation] neighbours_within_spacings) or "
            "raise gain_max_per_s",
        )
    )
    out.append(Finding("time_constant_s", 1.0 / rate if rate > 0 else None, "1 / rate", True, ""))
    out.append(loop_gain(cfg, design))
    # steady lateral authority of the saturated law (eqs. 21-22): the heading leaves p by at
    # most asin(omega_max L / c), so a lateral error closes at most at omega_max L
    offset = math.degrees(math.asin(min(1.0, law.omega_max_radps * law.turn_length_m / law.c_mps)))
    out.append(Finding("max_heading_offset_deg", offset, "asin(omega_max L / c), informative", True, ""))
    lateral = law.c_mps * math.sin(math.radians(offset))
    out.append(Finding("lateral_correction_mps", lateral, "informative", True, ""))
    wind = math.hypot(cfg.sim.wind_n_mps, cfg.sim.wind_e_mps)
    if wind > 0:  # the simulated wind: can cruise be flown over the ground on every course?
        course = np.radians(np.arange(360.0))
        lo, hi = ground_speed_range(
            course,
            np.full(360, cfg.sim.wind_n_mps),
            np.full(360, cfg.sim.wind_e_mps),
            law.v_min_mps,
            law.v_max_mps,
        )
        with np.errstate(invalid="ignore"):
            margin = np.minimum(hi - law.c_mps, law.c_mps - lo)
        worst = int(np.nanargmin(margin)) if np.isfinite(margin).any() else 0
        bad = np.flatnonzero(~(margin >= 0.0))
        out.append(
            Finding(
                "wind_speed_margin_mps",
                float(np.nanmin(margin)) if np.isfinite(margin).any() else None,
                f">= 0 m/s: c over the ground on every course in {wind:g} m/s of wind "
                f"(least on course {worst} deg)",
                bad.size == 0,
                f"in the [sim] wind of {wind:g} m/s, c = {law.c_mps:g} m/s over the ground needs an "
                f"airspeed outside [{law.v_min_mps:g}, {law.v_max_mps:g}] m/s on courses {_ranges(bad)} deg "
                "(NED): widen the limits or change c",
            )
        )
    if cfg.path is not None:  # the formation translates along the path: every agent flies radius R
        r = cfg.path.radius_m
        margin = r * law.omega_max_radps / law.c_mps
        out.append(
            Finding(
                "turn_rate_margin",
                margin,
                ">= 1 (R omega_max >= c)",
                margin >= 1.0,
                f"path radius {r:g} m at c = {law.c_mps:g} m/s needs {law.c_mps / r:.4g} rad/s, more than "
                f"omega_max = {law.omega_max_radps:.4g} rad/s: raise [path] radius_m to >= "
                f"{law.c_mps / law.omega_max_radps:.1f} m or lower c",
            )
        )
        from gcs.planning.fleetplans import plan_for

        try:
            plan = plan_for(cfg, cfg.path.start)
        except PlanningError as e:
            out.append(_no_path(cfg, e))
            plan = None
        if cfg.obstacles and plan is not None:
            ok = plan.clearance_m >= 0.0
            out.append(
                Finding(
                    "obstacle_clearance_m",
                    plan.clearance_m,
                    ">= 0 m (formation radius and margin included)",
                    ok,
                    f"the planned path ({plan.method}) passes {-plan.clearance_m:.1f} m inside an obstacle "
                    "grown by the formation's radius: move the goal or the obstacles",
                )
            )
    if cfg.assembly.method == "rendezvous":
        from gcs import model
        from gcs.planning.fleetplans import rendezvous_for
        from gcs.planning.rendezvous import BANK_TURN_HEADROOM

        q, psi = model.initial_states(cfg)
        starts = np.column_stack([q, psi])
        psi0 = cfg.path.start[2] if cfg.path is not None else cfg.heading_rad
        # the plan the mission would fly: simulated ArduPlanes get legs timed for the [sim] wind
        plane = cfg.sim.autopilot == "arduplane" and cfg.live.command != "velocity"
        wind = math.hypot(cfg.sim.wind_n_mps, cfg.sim.wind_e_mps) if plane else 0.0
        rv = rendezvous_for(cfg, psi0, starts, wind, BANK_TURN_HEADROOM if plane else None)
        out.append(
            Finding(
                "rendezvous_time_s",
                rv.t_s,
                f"<= assembly timeout {cfg.assembly.timeout_s:g} s",
                rv.t_s <= cfg.assembly.timeout_s,
                f"the rendezvous takes {rv.t_s:.0f} s, longer than [assembly] timeout_s = "
                f"{cfg.assembly.timeout_s:g} s",
            )
        )
        safety = cfg.report.safety_distance_m
        out.append(
            Finding(
                "planned_closest_approach_m",
                rv.min_separation_m,
                f">= safety distance {safety:g} m",
                rv.min_separation_m >= safety,
                f"the planned rendezvous brings vehicles {rv.closest_pair[0] + 1} and "
                f"{rv.closest_pair[1] + 1} to {rv.min_separation_m:.1f} m at t = {rv.closest_t_s:.0f} s, "
                f"inside the safety distance {safety:g} m (the separation term will act): spread the "
                "starts or use altitude layers",
            )
        )
    return out


@dataclass(frozen=True)
class LoopFit:
    """The law's loop gain against its vehicles' response (see
    :func:`gcs.formation.law.tuned_for_response`) and the law suggested for that response."""

    k_per_s: float  # the largest agent's loop gain K
    agent: int  # which (1-based)
    response_s: float  # tau
    gain_max_per_s: float  # suggested
    m: float
    turn_length_m: float

    @property
    def k_tau(self) -> float:
        return self.k_per_s * self.response_s


def loop_fit(
    cfg: ScenarioConfig, design: GainDesign, lag_s: float | None = None, delay_s: float = 0.0
) -> LoopFit:
    """:class:`LoopFit` of ``cfg`` flown with ``design`` by vehicles answering in
    :func:`response_time_s` plus ``delay_s`` (a loop delay not compensated)."""
    law = cfg.law
    blocks, distance = loop_gains_per_s(LawGraph.build(cfg.formation, design), law)
    worst = int(np.argmax(blocks + distance))
    tau = response_time_s(cfg, lag_s) + delay_s
    g, m, length = tuned_for_response(
        float(blocks[worst]), float(distance[worst]), tau, law.c_mps, law.m, cfg.gains.gain_max_per_s
    )
    return LoopFit(float(blocks[worst] + distance[worst]), worst + 1, tau, g, m, length)


def loop_gain(cfg: ScenarioConfig, design: GainDesign, lag_s: float | None = None) -> Finding:
    """The finding of :func:`loop_fit`: ``K tau < 1``."""
    f = loop_fit(cfg, design, lag_s)
    value = f.k_tau
    return Finding(
        "loop_gain",
        value,
        "< 1: K tau, the law's gain from a position error (K, 1/s, its largest: agent "
        f"{f.agent}) times the vehicle's response time (tau {f.response_s:.3g} s)",
        value < 1.0,
        f"agent {f.agent}'s law answers a position error at {f.k_per_s:.3g} /s, and its vehicle "
        f"answers a command in about {f.response_s:.3g} s: the loop is unstable (K tau = {value:.3g} >= 1), "
        "the commands chatter between their limits and the shape weaves; for this response try "
        f"[gains] gain_max_per_s = {f.gain_max_per_s:.3g}, [law] m = {f.m:.4g}, "
        f"turn_length_m = {f.turn_length_m:.3g}",
    )


def _ranges(degrees: np.ndarray) -> str:
    """``[3, 4, 5, 9]`` as ``"3-5, 9"``."""
    out: list[str] = []
    start = prev = None
    for d in map(int, degrees):
        if start is None:
            start = prev = d
        elif d == prev + 1:
            prev = d
        else:
            out.append(f"{start}-{prev}" if start != prev else f"{start}")
            start = prev = d
    if start is not None:
        out.append(f"{start}-{prev}" if start != prev else f"{start}")
    return ", ".join(out)


def _no_path(cfg: ScenarioConfig, error: PlanningError) -> Finding:
    """The path cannot be planned: the finding names each obstacle without which it could."""
    import dataclasses

    from gcs.planning.fleetplans import plan_for

    assert cfg.path is not None
    blame = []
    for k, ob in enumerate(cfg.obstacles):
        rest = cfg.obstacles[:k] + cfg.obstacles[k + 1 :]
        try:
            plan_for(dataclasses.replace(cfg, obstacles=rest), cfg.path.start)
        except PlanningError:
            continue
        blame.append(f"obstacle {k + 1} ({ob.describe()})")
    why = (
        f"; without {' or '.join(blame)} it could be planned: move or remove it"
        if blame
        else "; no single obstacle is the cause"
        if cfg.obstacles
        else ""
    )
    return Finding("path_planned", None, "a safe path from start to goal", False, f"path: {error}{why}")
