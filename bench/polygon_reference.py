"""How short the roadmap's path round polygon obstacles is: against a lower bound on every path
a vehicle can fly, the Euclidean shortest path round the same grown polygons.

A curvature-bounded path is a plane curve clear of the grown obstacles, so it is at least as
long as the shortest such curve with no bound on its curvature. That shortest curve wraps the
grown polygons' rounded convex corners and is found on a dense visibility graph: every corner's
arc sampled every ``--step-deg`` degrees, each pair of samples (and the start and the goal)
joined where the segment is tangent at both ends and clear by the exact checks. The samples'
chords cut the arcs by ``inflate (1 - cos(step / 2))``, so the bound is a lower bound to that
much. The ratio printed is the planner's length over the bound: 1.05 is within 5 %.

    .venv/bin/python bench/polygon_reference.py [CONFIG ...] [--step-deg 2]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from the root

from gcs import config as config_mod
from gcs.planning.fleetplans import plan_for
from gcs.planning.polygons import PolygonObstacle

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = (ROOT / "configs" / "polygons-16.toml",)


def corner_samples(ob: PolygonObstacle, step_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on each convex corner's arc of the grown polygon, and their outward normals."""
    v = ob.vertices
    prev, nxt = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
    pts, normals = [], []
    for k in range(len(v)):
        e_in, e_out = v[k] - prev[k], nxt[k] - v[k]
        if e_in[0] * e_out[1] - e_in[1] * e_out[0] <= 0.0:
            continue  # reflex: no shortest path touches it
        a0 = math.atan2(-e_in[0], e_in[1])  # the incoming edge's outward normal (CCW polygon)
        a1 = math.atan2(-e_out[0], e_out[1])
        sweep = (a1 - a0) % (2.0 * math.pi)
        n = max(1, math.ceil(sweep / math.radians(step_deg)))
        for a in a0 + sweep * np.arange(n + 1) / n:
            normals.append((math.cos(a), math.sin(a)))
            pts.append(v[k] + ob.inflate_m * np.array(normals[-1]))
    return np.array(pts).reshape(-1, 2), np.array(normals).reshape(-1, 2)


def lower_bound_m(
    start: np.ndarray, goal: np.ndarray, obstacles: list[PolygonObstacle], step_deg: float
) -> float:
    """The Euclidean shortest path from ``start`` to ``goal`` (2,) round the grown polygons."""
    chunks = [corner_samples(ob, step_deg) for ob in obstacles]
    pts = np.concatenate([np.array([start, goal])] + [c[0] for c in chunks])
    nrm = np.concatenate([np.zeros((2, 2))] + [c[1] for c in chunks])
    n = len(pts)
    d = pts[None, :, :] - pts[:, None, :]
    length = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d / length[..., None]
    tol = math.sin(math.radians(step_deg))  # tangent to within one sample
    tangent_i = np.abs(np.einsum("ijk,ik->ij", u, nrm)) <= tol
    tangent_j = np.abs(np.einsum("ijk,jk->ij", u, nrm)) <= tol
    ends = np.zeros(n, dtype=bool)
    ends[:2] = True
    ok = (tangent_i | ends[:, None]) & (tangent_j | ends[None, :]) & (length > 1e-9)
    ok &= np.triu(np.ones((n, n), dtype=bool), 1)
    slack = max(ob.inflate_m for ob in obstacles) * (1.0 - math.cos(math.radians(step_deg))) + 1e-6
    rows, cols, w = [], [], []
    for i, j in zip(*np.nonzero(ok), strict=True):
        a, b = pts[i], pts[j]
        if all(ob.line_distance_m(a, b) - ob.inflate_m >= -slack for ob in obstacles):
            rows.append(i)
            cols.append(j)
            w.append(length[i, j])
    g = coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr()
    dist = dijkstra(g, directed=False, indices=0)
    return float(dist[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("configs", nargs="*", default=[str(p) for p in DEFAULT])
    ap.add_argument("--step-deg", type=float, default=2.0)
    args = ap.parse_args()
    print("| config | polygons | planned m | method | planning s | lower bound m | ratio |")
    print("|---|---|---|---|---|---|---|")
    for path in args.configs:
        cfg = config_mod.load(path)
        assert cfg.path is not None
        t0 = time.perf_counter()
        pl = plan_for(cfg, cfg.path.start)
        planning_s = time.perf_counter() - t0
        polys = [ob for ob in pl.obstacles if isinstance(ob, PolygonObstacle)]
        if len(polys) != len(pl.obstacles):
            raise SystemExit(f"{path}: the bound is for polygons only")
        lb = lower_bound_m(np.array(cfg.path.start[:2]), np.array(cfg.path.goal[:2]), polys, args.step_deg)
        print(
            f"| {cfg.name} | {len(polys)} | {pl.path.length_m:.1f} | {pl.method} | {planning_s:.2f} "
            f"| {lb:.1f} | {pl.path.length_m / lb:.4f} |"
        )


if __name__ == "__main__":
    main()
