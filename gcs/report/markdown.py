"""report.md: the run's numbers in words, the waypoint table next to the paper's, the live run's section."""

from __future__ import annotations

from typing import Any

from gcs.model import RunResult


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


def live_markdown(m: dict[str, Any]) -> str:
    """The live run's section of report.md: loop, links, events and the difference to the model run."""
    lines = ["", "## Live run", ""]
    if m.get("interrupted"):
        lines += [
            f"**Interrupted by {m.get('interrupted_by')}**: every vehicle was sent RTL; what flew is below.",
            "",
        ]
    for key in (
        "vehicles",
        "control_rate_hz",
        "speedup",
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
