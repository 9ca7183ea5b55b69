"""The figures of a run (paper Figs. 9, 11-13, 15, 17): trajectories, errors, commands."""

from __future__ import annotations

from pathlib import Path as FsPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.model import RunResult
from gcs.phases import PHASES, RENDEZVOUS, distance_errors_m, wrap_rad
from gcs.planning.dubins import Path
from gcs.planning.reference import waypoints
from gcs.report.metrics import desired_heading_rad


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
    grow = f.radius_m + cfg.path.margin_m if cfg.path is not None else None
    for k, ob in enumerate(cfg.obstacles):
        _obstacle(ax, ob, grow, first=k == 0)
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


def _obstacle(ax: Any, ob: Any, grow_m: float | None, first: bool) -> None:
    """An obstacle, filled, and (``grow_m``) the outline it is planned round."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as PolygonPatch

    label = "obstacle" if first else None
    grown = "inflated by formation radius" if first else None
    if hasattr(ob, "vertices"):
        ax.add_patch(PolygonPatch(ob.vertices, closed=True, color="tab:red", alpha=0.3, label=label))
        if grow_m is not None:
            v = ob.vertices
            pad = max(float(np.ptp(v[:, 0])), float(np.ptp(v[:, 1]))) + 2.0 * grow_m
            xs = np.linspace(v[:, 0].min() - grow_m - 0.05 * pad, v[:, 0].max() + grow_m + 0.05 * pad, 160)
            ys = np.linspace(v[:, 1].min() - grow_m - 0.05 * pad, v[:, 1].max() + grow_m + 0.05 * pad, 160)
            gx, gy = np.meshgrid(xs, ys)
            d = ob.point_clearance_m(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
            ax.contour(gx, gy, d, levels=[grow_m], colors="tab:red", linestyles=":")
            if grown:
                ax.plot([], [], ":", color="tab:red", label=grown)
        return
    ax.add_patch(plt.Circle((ob.x_m, ob.y_m), ob.radius_m, color="tab:red", alpha=0.3, label=label))
    if grow_m is not None:
        ax.add_patch(
            plt.Circle(
                (ob.x_m, ob.y_m), ob.radius_m + grow_m, fill=False, ls=":", color="tab:red", label=grown
            )
        )
