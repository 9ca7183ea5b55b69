"""Metrics of a run (paper Tables 3-4): errors, waypoint errors, closest approach; strict JSON.

Waypoint position error (Tables 3-4): the path is split into ``waypoints`` equally spaced
points (start and end included, as the paper's Figs. 10b and 14c); agent ``k`` is expected
to pass through waypoint ``w`` shifted by its offset ``delta_k`` from the formation centre
(taken when the formation switched to the path: it moves as one rigid body). The error is
the closest approach of the agent's trajectory to that point.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.mission import arrival_tol_m
from gcs.model import RENDEZVOUS_FIELDS, RunResult, slot_ordered
from gcs.phases import ASSEMBLE, DONE, PATH, PHASES, RENDEZVOUS, distance_errors_m, wrap_rad
from gcs.planning.reference import waypoints


def point_to_polyline_m(points: NDArray[np.float64], line: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance from each point (m, 2) to the polyline ``line`` (T, 2), exact per segment.

    Vertices with NaN (an agent absent for a while) break the line: segments touching them
    are left out, so a gap does not void the whole track; no finite vertex gives NaN."""
    a, b = line[:-1], line[1:]
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    a, b = a[ok], b[ok]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    finite = line[np.all(np.isfinite(line), axis=1)]
    out = np.full(len(points), np.nan)
    for k, pt in enumerate(points):
        if len(a):
            t = np.clip(np.sum((pt - a) * ab, axis=1) / L2, 0.0, 1.0)
            out[k] = float(np.min(np.linalg.norm(a + t[:, None] * ab - pt, axis=1)))
        elif len(finite):
            out[k] = float(np.min(np.linalg.norm(finite - pt, axis=1)))
    return out


def min_pair_distance_m(q: NDArray[np.float64]) -> float:
    """Smallest distance between any two agents over a (T, n, 2) trajectory (absent agents: NaN rows)."""
    from scipy.spatial import cKDTree

    best = math.inf
    for frame in q:
        pts = frame[np.all(np.isfinite(frame), axis=1)]
        if len(pts) < 2:
            continue
        d, _ = cKDTree(pts).query(pts, k=2)
        best = min(best, float(d[:, 1].min()))
    return best


def _nanmax(a: NDArray[np.float64]) -> float | None:
    a = np.asarray(a, dtype=float)
    return float(np.nanmax(a)) if np.any(np.isfinite(a)) else None


def waypoint_errors_m(result: RunResult, agents: list[int]) -> dict[int, list[float]] | None:
    """Per agent id (1-based): errors at waypoints 2..N of the flown path (Tables 3-4)."""
    if result.path is None or result.offsets_m is None or result.cfg.path is None:
        return None
    data = result.data
    on_path = np.isin(data["phase"], [PHASES.index(PATH), PHASES.index(DONE)])
    if not np.any(on_path):
        return None
    wps = waypoints(result.path, result.cfg.path.waypoints)[1:, :2]
    q = data["q_m"][on_path]
    return {
        a: [round(float(x), 4) for x in point_to_polyline_m(wps + result.offsets_m[a - 1], q[:, a - 1])]
        for a in agents
    }


def _left_the_path(result: RunResult) -> set[int]:
    """Slots (1-based) whose vehicle was not flying at the end of the path: excluded on it (a
    lost vehicle) and never back."""
    data = result.data
    on_path = np.flatnonzero(np.isin(data["phase"], [PHASES.index(PATH), PHASES.index(DONE)]))
    if len(on_path) == 0:
        return set()
    last = data["q_m"][on_path[-1]]
    return {int(k) + 1 for k in np.flatnonzero(~np.isfinite(last).all(axis=1))}


def metrics(result: RunResult, out_dir: str | None = None) -> dict[str, Any]:
    """The headline metrics object (``gcs model --json``); agents counted as slots."""
    result = slot_ordered(result)
    cfg, data = result.cfg, result.data
    q, psi = data["q_m"], data["psi_rad"]
    f = cfg.formation
    e_final = np.abs(distance_errors_m(f.edges, f.distances_m, q[-1]))
    e_final_max = _nanmax(e_final)
    h_err = np.abs(wrap_rad(psi - desired_heading_rad(result)[:, None]))
    agents = list(cfg.report.agents) or list(range(1, f.n + 1))
    wp = waypoint_errors_m(result, agents)
    wp_all = waypoint_errors_m(result, list(range(1, f.n + 1)))
    gone = _left_the_path(result)  # excluded on the path, never back: no waypoint of theirs counts
    flew = {k: v for k, v in (wp or {}).items() if k not in gone}
    flew_all = {k: v for k, v in (wp_all or {}).items() if k not in gone}
    on_path = data["phase"] == PHASES.index(PATH)
    e_path = (
        _nanmax(np.abs(np.stack([distance_errors_m(f.edges, f.distances_m, x) for x in q[on_path]])))
        if np.any(on_path)
        else None
    )
    clearance = None
    if cfg.obstacles:
        pts = q.reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        clearance = min(float(ob.point_clearance_m(pts).min()) for ob in cfg.obstacles) if len(pts) else None
    min_pair = min_pair_distance_m(q)
    by_phase = {
        ph: min_pair_distance_m(q[data["phase"] == PHASES.index(ph)])
        for ph in (RENDEZVOUS, ASSEMBLE, PATH)
        if np.any(data["phase"] == PHASES.index(ph))
    }
    out: dict[str, Any] = {
        "scenario": cfg.name,
        "n_agents": f.n,
        "seed": result.seed,
        "converged": result.assembly_time_s is not None,
        "completed": result.completed,
        "arrival_error_m": result.arrival_error_m,
        "arrival_tol_m": arrival_tol_m(cfg) if cfg.path is not None else None,
        "arrival": _arrival(result),
        "final_distance_error_max_m": e_final_max,
        "final_heading_error_max_deg": (lambda h: None if h is None else math.degrees(h))(_nanmax(h_err[-1])),
        "assembly_time_s": result.assembly_time_s,
        "waypoint_error_max_m": max(max(v) for v in flew.values()) if flew else None,
        "waypoint_error_max_all_agents_m": max(max(v) for v in flew_all.values()) if flew_all else None,
        "waypoint_error_left_out": sorted(gone) if wp_all else [],
        "waypoint_errors_m": {str(k): v for k, v in wp.items()} if wp else None,
        "distance_error_path_max_m": float(e_path) if e_path is not None else None,
        "heading_error_path_max_deg": (
            math.degrees(_nanmax(h_err[on_path]) or 0.0) if np.any(on_path) else None
        ),
        "min_interagent_distance_m": min_pair,
        "safety_distance_m": cfg.report.safety_distance_m,
        "min_interagent_distance_by_phase_m": by_phase,
        "safety_ok": min_pair >= cfg.report.safety_distance_m,
        "min_obstacle_clearance_m": clearance,
        "path_word": result.path.word if result.path else None,
        "path_length_m": result.path.length_m if result.path else None,
        "rendezvous": _rendezvous(data),
        "plan_method": result.plan_method,
        "plan_time_s": result.plan_time_s,
        "path_anchor_offset_m": result.anchor_offset_m,
        "gains_method": result.design.method,
        "gains_formulation": result.design.formulation,
        "gains_rate_per_s": result.design.rate_per_s,
        "duration_s": float(data["t_s"][-1]),
        "out_dir": out_dir,
    }
    return out


def _arrival(result: RunResult) -> str:
    """``in formation``, ``out of formation`` (done, but a vehicle missed its slot at the goal by
    more than the tolerance) or ``not arrived``."""
    if result.arrival_error_m is None:
        return "in formation" if result.completed else "not arrived"
    return "in formation" if result.completed else "out of formation"


def desired_heading_rad(result: RunResult) -> NDArray[np.float64]:
    """Per sample: the path reference's heading, or the assembly direction before the path."""
    cfg = result.cfg
    psi0 = cfg.path.start[2] if cfg.path is not None else cfg.heading_rad
    ref_psi = result.data["ref"][:, 2]
    return np.where(np.isnan(ref_psi), psi0, ref_psi)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def to_json(m: dict[str, Any]) -> str:
    """Strict JSON (non-finite numbers become null)."""
    return json.dumps(_jsonable(m), indent=2, allow_nan=False)


def _rendezvous(data: dict[str, NDArray[np.float64]]) -> dict[str, float | None] | None:
    """The rendezvous plan's figures (``gcs.model.RENDEZVOUS_FIELDS``), None without one."""
    row = data.get("rendezvous")
    if row is None:
        return None
    vals = np.asarray(row, dtype=float).ravel()
    return {k: float(v) if math.isfinite(v) else None for k, v in zip(RENDEZVOUS_FIELDS, vals, strict=True)}
