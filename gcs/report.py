"""Metrics, tables and figures of a run (paper Figs. 9, 11-13, 15, 17; Tables 3-4).

Works from a :class:`gcs.model.RunResult`'s arrays, so model runs and (later) live runs
recorded from telemetry share one report.

Waypoint position error (Tables 3-4): the path is split into ``waypoints`` equally spaced
points (start and end included, as the paper's Figs. 10b and 14c); agent ``k`` is expected
to pass through waypoint ``w`` shifted by its offset ``delta_k`` from the formation centre
(taken when the formation switched to the path: it moves as one rigid body). The error is
the closest approach of the agent's trajectory to that point.
"""

from __future__ import annotations

import json
import math
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.mission import ASSEMBLE, DONE, PATH, PHASES, RENDEZVOUS, distance_errors_m, wrap_rad
from gcs.model import RunResult, slot_ordered
from gcs.planning.dubins import Path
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
    on_path = data["phase"] == PHASES.index(PATH)
    e_path = (
        _nanmax(np.abs(np.stack([distance_errors_m(f.edges, f.distances_m, x) for x in q[on_path]])))
        if np.any(on_path)
        else None
    )
    clearance = None
    if cfg.obstacles:
        clearance = min(
            float(np.nanmin(np.linalg.norm(q - [ob.x_m, ob.y_m], axis=2) - ob.radius_m))
            for ob in cfg.obstacles
        )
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
        "final_distance_error_max_m": e_final_max,
        "final_heading_error_max_deg": (lambda h: None if h is None else math.degrees(h))(_nanmax(h_err[-1])),
        "assembly_time_s": result.assembly_time_s,
        "waypoint_error_max_m": max(max(v) for v in wp.values()) if wp else None,
        "waypoint_error_max_all_agents_m": max(max(v) for v in wp_all.values()) if wp_all else None,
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


def _path_xy(path: Path) -> NDArray[np.float64]:
    return path.sample(max(path.length_m / 400.0, 0.5))[:, :2]


def figures(result: RunResult, out: FsPath) -> list[FsPath]:
    """Write trajectories.png, errors.png and commands.png into ``out``; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg, data = result.cfg, result.data
    t, q = data["t_s"], data["q_m"]
    f = cfg.formation
    agents = list(cfg.report.agents) or list(range(1, min(f.n, 6) + 1))
    written = []

    fig, ax = plt.subplots(figsize=(9, 7))
    for i in range(f.n):
        ax.plot(q[:, i, 0], q[:, i, 1], lw=0.7, alpha=0.8)
    if result.path is not None:
        xy = _path_xy(result.path)
        ax.plot(
            xy[:, 0],
            xy[:, 1],
            "k--",
            lw=1.4,
            label=f"planned path ({result.path.word}, {result.path.length_m:.1f} m)",
        )
        if cfg.path is not None:
            wp = waypoints(result.path, cfg.path.waypoints)
            ax.plot(wp[:, 0], wp[:, 1], "ks", ms=5, label="waypoints")
    for k, ob in enumerate(cfg.obstacles):
        ax.add_patch(
            plt.Circle(
                (ob.x_m, ob.y_m),
                ob.radius_m,
                color="tab:red",
                alpha=0.3,
                label="obstacle" if k == 0 else None,
            )
        )
        if cfg.path is not None:
            ax.add_patch(
                plt.Circle(
                    (ob.x_m, ob.y_m),
                    ob.radius_m + f.radius_m + cfg.path.margin_m,
                    fill=False,
                    ls=":",
                    color="tab:red",
                    label="inflated by formation radius" if k == 0 else None,
                )
            )
    snaps = np.unique(np.linspace(0, len(t) - 1, 6).astype(int))
    rv = np.flatnonzero(data["phase"] == PHASES.index(RENDEZVOUS))
    if rv.size:  # the rendezvous: each start labelled with its assigned slot, and the slots at T
        for j in range(f.n):
            ax.annotate(str(j + 1), q[0, j], fontsize=6, color="tab:purple")
        legs = data.get("legs_m")
        if legs is not None:  # the planned legs: curvature-bounded, each flown in exactly T
            for j in range(len(legs)):
                label = "planned rendezvous legs" if j == 0 else None
                ax.plot(legs[j, :, 0], legs[j, :, 1], ":", lw=0.8, color="tab:purple", label=label)
        snaps = np.unique(np.append(snaps, min(rv[-1] + 1, len(t) - 1)))
        end = q[min(rv[-1] + 1, len(t) - 1)]
        ax.plot(end[:, 0], end[:, 1], "D", ms=4, color="tab:purple", label="slots at T (rendezvous)")
    for s in snaps:
        pts = q[s]
        for i, j in f.edges:
            ax.plot([pts[i, 0], pts[j, 0]], [pts[i, 1], pts[j, 1]], color="0.4", lw=0.5)
        ax.plot(pts[:, 0], pts[:, 1], "o", ms=3, color="0.1")
        ax.annotate(f"t={t[s]:.0f}s", pts.mean(axis=0), fontsize=7, color="tab:blue")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{cfg.name}: trajectories")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    written.append(out / "trajectories.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    e = np.stack([distance_errors_m(f.edges, f.distances_m, x) for x in q])
    chosen_edges = [k for k, (i, j) in enumerate(f.edges) if i + 1 in agents or j + 1 in agents][:6]
    for k in chosen_edges:
        i, j = f.edges[k]
        a1.plot(t, e[:, k], lw=1, label=f"e{i + 1},{j + 1}")
    a1.set_ylabel("distance error (m)")
    a1.legend(fontsize=7, ncol=3)
    psi_des = desired_heading_rad(result)
    for a in agents:
        a2.plot(t, np.degrees(wrap_rad(data["psi_rad"][:, a - 1] - psi_des)), lw=1, label=f"e{a}")
    a2.set_ylabel("heading error (deg)")
    a2.set_xlabel("t (s)")
    a2.legend(fontsize=7, ncol=4)
    for ax_ in (a1, a2):
        if result.assembly_time_s is not None:
            ax_.axvline(result.assembly_time_s, color="k", ls=":", lw=1)
        ax_.grid(alpha=0.3)
    a1.set_title(f"{cfg.name}: distance and heading errors (dotted: switch to path)")
    fig.tight_layout()
    written.append(out / "errors.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for a in agents:
        a1.plot(t, data["v_mps"][:, a - 1], lw=0.8, label=f"UAV{a}")
        a2.plot(t, data["omega_radps"][:, a - 1], lw=0.8)
    lim = cfg.law
    for y in (lim.v_min_mps, lim.v_max_mps):
        a1.axhline(y, color="k", ls=":", lw=0.8)
    for y in (-lim.omega_max_radps, lim.omega_max_radps):
        a2.axhline(y, color="k", ls=":", lw=0.8)
    a1.set_ylabel("v (m/s)")
    a2.set_ylabel("omega (rad/s)")
    a2.set_xlabel("t (s)")
    a1.legend(fontsize=7, ncol=4)
    a1.set_title(f"{cfg.name}: commands and their limits (dotted)")
    fig.tight_layout()
    written.append(out / "commands.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


def _bullet(m: dict[str, Any], key: str) -> str:
    v = m.get(key)
    return f"- {key}: {v:.4g}" if isinstance(v, float) else f"- {key}: {v}"


def markdown(m: dict[str, Any], result: RunResult) -> str:
    """A short human-readable report with the waypoint table next to the paper's."""
    lines = [f"# {m['scenario']}", ""]
    for key in (
        "n_agents",
        "seed",
        "converged",
        "assembly_time_s",
        "final_distance_error_max_m",
        "final_heading_error_max_deg",
        "path_word",
        "path_length_m",
        "plan_method",
        "distance_error_path_max_m",
        "waypoint_error_max_m",
        "min_interagent_distance_m",
        "min_obstacle_clearance_m",
        "gains_method",
        "gains_rate_per_s",
    ):
        lines.append(_bullet(m, key))
    wp = m.get("waypoint_errors_m")
    paper = result.cfg.report.paper_waypoint_errors_m
    if wp:
        n_wp = len(next(iter(wp.values())))
        lines += [
            "",
            "## Waypoint position error (m): ours / paper",
            "",
            "| UAV | " + " | ".join(f"wp{k + 2}" for k in range(n_wp)) + " | max |",
            "|---" * (n_wp + 2) + "|",
        ]
        for agent, errs in wp.items():
            ref = paper.get(int(agent))
            cells = [
                f"{x:.2f}" + (f" / {ref[k]:.2f}" if ref and k < len(ref) else "") for k, x in enumerate(errs)
            ]
            mx = f"{max(errs):.2f}" + (f" / {max(ref):.2f}" if ref else "")
            lines.append(f"| {agent} | " + " | ".join(cells) + f" | {mx} |")
    return "\n".join(lines) + "\n"


def save_run(result: RunResult, out: FsPath) -> None:
    """Raw run data (``run.npz``) so the report can be rebuilt later."""
    arrays = dict(result.data)
    if result.offsets_m is not None:
        arrays["offsets_m"] = result.offsets_m
    np.savez_compressed(out / "run.npz", **arrays)


def from_tlog(result: RunResult, tlog_path: str | FsPath | list[FsPath]) -> RunResult:
    """The same run with positions and headings rebuilt from the vehicles' own telemetry in the
    tlog (or the tlogs of a distributed run's agent processes: ``LOCAL_POSITION_NED`` and
    ``ATTITUDE`` by ``time_boot_ms``), on the recorded tick times."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from gcs.link.frames import ned_to_planar
    from gcs.link.tlog import read
    from gcs.predict import MAX_PREDICT_S

    n = result.cfg.formation.n
    paths = [FsPath(p) for p in tlog_path] if isinstance(tlog_path, list) else [FsPath(tlog_path)]
    run_dir = paths[0].parent.parent if paths[0].parent.name == "agents" else paths[0].parent
    mission = json.loads((run_dir / "mission.json").read_text(encoding="utf-8"))
    t0 = mission.get("vehicle_time_at_start_s")
    if t0 is None:
        from gcs.errors import ConfigError

        raise ConfigError("mission.json: expected vehicle_time_at_start_s (a live run), got none")
    pos: dict[int, list[tuple[float, float, float]]] = {k: [] for k in range(1, n + 1)}
    att: dict[int, list[tuple[float, float]]] = {k: [] for k in range(1, n + 1)}
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    for _, frame in (rec for p in paths for rec in read(p)):
        for m in parser.parse_buffer(frame) or []:
            src = m.get_srcSystem() if hasattr(m, "get_srcSystem") else 0
            if src not in pos or m.get_srcComponent() != 1:
                continue
            if m.get_msgId() == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                pos[src].append((m.time_boot_ms / 1e3, m.x, m.y))
            elif m.get_msgId() == mavlink.MAVLINK_MSG_ID_ATTITUDE:
                att[src].append((m.time_boot_ms / 1e3, m.yaw))
    grid = result.data["t_s"] + t0
    q = np.full((len(grid), n, 2), np.nan)
    psi = np.full((len(grid), n), np.nan)
    for k in range(1, n + 1):
        if len(pos[k]) < 2 or len(att[k]) < 2:
            continue
        p = np.array(sorted(pos[k]))
        a = np.array(sorted(att[k]))
        # the ticks are stamped when their commands act (up to the loop delay after the last
        # sample): hold the last sample that long, no longer
        north = np.interp(grid, p[:, 0], p[:, 1], left=np.nan)
        east = np.interp(grid, p[:, 0], p[:, 2], left=np.nan)
        yaw = np.interp(grid, a[:, 0], np.unwrap(a[:, 1]), left=np.nan)
        stale = (grid > p[-1, 0] + MAX_PREDICT_S) | (grid > a[-1, 0] + MAX_PREDICT_S)
        north, east, yaw = (np.where(stale, np.nan, v) for v in (north, east, yaw))
        x, y, ps = ned_to_planar(north, east, yaw)
        q[:, k - 1, 0], q[:, k - 1, 1], psi[:, k - 1] = x, y, ps
    data = dict(result.data)
    data["q_m"], data["psi_rad"] = q, psi
    import dataclasses

    return dataclasses.replace(result, data=data)


def save_mission(result: RunResult, out: FsPath, extra: dict[str, Any] | None = None) -> None:
    """What ``gcs report`` needs besides the arrays: the flown path and the mission's events."""
    path = result.path
    doc = {
        "scenario": result.cfg.name,
        "seed": result.seed,
        "assembly_time_s": result.assembly_time_s,
        "plan_method": result.plan_method,
        "plan_time_s": result.plan_time_s,
        "anchor_offset_m": result.anchor_offset_m,
        "completed": result.completed,
        "gains": {
            "method": result.design.method,
            "formulation": result.design.formulation,
            "gain_max_per_s": result.design.gain_max,
        },
        "path": None if path is None else path.to_dict(),
        **(extra or {}),
    }
    (out / "mission.json").write_text(to_json(doc) + "\n", encoding="utf-8")


def load_run(run_dir: str | FsPath) -> RunResult:
    """Rebuild a :class:`RunResult` from a run folder (``scenario.toml``, ``mission.json``, ``run.npz``)."""
    from gcs import config
    from gcs.errors import ConfigError
    from gcs.formation.cache import cached_design

    d = FsPath(run_dir)
    for name in ("scenario.toml", "mission.json", "run.npz"):
        if not (d / name).exists():
            raise ConfigError(f"run folder: expected {name} in {str(d)!r}, got no such file")
    cfg = config.load(d / "scenario.toml")
    doc = json.loads((d / "mission.json").read_text(encoding="utf-8"))
    arrays = dict(np.load(d / "run.npz"))
    offsets = arrays.pop("offsets_m", None)
    g = doc["gains"]
    design = cached_design(
        cfg.formation, g["method"], g["gain_max_per_s"], g["formulation"] if g["method"] == "sdp" else "auto"
    )
    path = None if doc["path"] is None else Path.from_dict(doc["path"])
    return RunResult(
        cfg=cfg,
        design=design,
        data=arrays,
        assembly_time_s=doc["assembly_time_s"],
        path=path,
        offsets_m=offsets,
        plan_method=doc["plan_method"],
        plan_time_s=doc["plan_time_s"],
        anchor_offset_m=doc["anchor_offset_m"],
        completed=doc["completed"],
        seed=doc["seed"],
    )


def live_markdown(m: dict[str, Any]) -> str:
    """The live run's section of report.md: loop, links, events and the difference to the model run."""
    lines = ["", "## Live run", ""]
    for key in (
        "vehicles",
        "control_rate_hz",
        "time_scale",
        "ticks",
        "late_ticks",
        "max_late_ms",
        "link_loss_max",
        "excluded_events",
        "rejoin_events",
        "final_state",
        "tlog",
    ):
        lines.append(_bullet(m, key))
    cost = m.get("tick_cost_ms") or {}
    if cost:
        lines.append("- tick cost (ms): " + ", ".join(f"{k} {v:.3f}" for k, v in cost.items()))
    if m.get("model"):
        lines += ["", "| metric | live | model | live - model |", "|---|---|---|---|"]
        for k, mv in m["model"].items():
            lv, dv = m.get(k), m["live_minus_model"].get(k)

            def f(x):
                return "-" if x is None else (f"{x:.3f}" if isinstance(x, float) else str(x))

            lines.append(f"| {k} | {f(lv)} | {f(mv)} | {f(dv)} |")
    per = m.get("neighbours_per_agent")
    if per:
        lines += [
            "",
            f"Neighbour data over Zenoh (worst agent's age p99 {m.get('neighbour_age_p99_ms') or 0:.2f} ms, "
            f"{m.get('neighbour_drops', 0)} samples refused, {m.get('neighbour_lost', 0)} lost):",
            "",
            "| agent | received | lost | loss | refused | age p50 (ms) | age p99 (ms) | oldest used (ms) "
            "| ticks with a neighbour absent |",
            "|---|---|---|---|---|---|---|---|---|",
        ]

        def g(x: Any) -> str:
            return "-" if x is None else f"{x:.2f}"

        for k, r in per.items():
            lines.append(
                f"| {k} | {r['received']} | {r['lost']} | {100 * r['loss']:.2f} % | {r['dropped']} | "
                f"{g(r['age_p50_ms'])} | {g(r['age_p99_ms'])} | {g(r['max_used_age_ms'])} | "
                f"{r['absent_ticks']} |"
            )
    if m.get("events"):
        lines += ["", "Events:", ""] + [f"- t = {e['t_s']:.1f} s: {e['event']}" for e in m["events"]]
    return "\n".join(lines) + "\n"


def write(result: RunResult, out_dir: str | FsPath) -> dict[str, Any]:
    """Write metrics.json, report.md, run.npz and the PNG figures; return the metrics."""
    out = FsPath(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = metrics(result, str(out))
    figures(slot_ordered(result), out)
    save_run(result, out)
    save_mission(result, out)
    if result.cfg.source and not (out / "scenario.toml").exists():
        import shutil

        shutil.copy(result.cfg.source, out / "scenario.toml")
    (out / "metrics.json").write_text(to_json(m) + "\n", encoding="utf-8")
    (out / "report.md").write_text(markdown(m, result), encoding="utf-8")
    return m
