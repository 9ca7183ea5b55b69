"""A curvature-bounded shortest path around many obstacles, polygons or circles (pure).

A roadmap of poses: the start, the goal, and poses beyond each convex corner of every grown
polygon (and round every circle), heading along the corner either way round. Every ordered
pair is joined by its shortest Dubins path, and a lazy search finds the shortest chain: the
best chain by the pairs' lengths is checked exactly against every obstacle, a pair that
collides takes its shortest safe Dubins word (or none), and the search repeats until the best
chain is safe throughout. The result is then shortened locally by moving and turning each
via pose, keeping every piece safe. The answer is a certificate: each of its arcs and
segments is clear of every obstacle by the exact checks of :mod:`gcs.planning.polygons`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.csgraph import csgraph_from_dense, dijkstra

from gcs.planning.dubins import WORDS, Path, Pose, length_matrix, word_path
from gcs.planning.polygons import PolygonObstacle

MAX_ROUNDS = 2000  # lazy search rounds before giving up (each checks the best chain's new pairs)
REFINE_TURNS_DEG = (4.0, 1.0)  # heading moves tried at each via pose


def _clear(path: Path, obstacles: Sequence, bounds: NDArray[np.float64]) -> bool:
    """Whether ``path`` keeps a non-negative clearance from every obstacle. An obstacle whose
    bounding circle (``bounds`` rows: x, y, radius with its growth) lies beyond a segment's own
    bounding circle is passed without its exact check."""
    starts = path.segment_starts()
    for pose, seg in zip(starts, path.segments, strict=False):
        x0, y0, p0 = pose
        if seg.kind == "S":
            cx, cy = x0 + 0.5 * seg.length_m * math.cos(p0), y0 + 0.5 * seg.length_m * math.sin(p0)
            reach = 0.5 * seg.length_m
        else:
            d = seg.turn
            cx, cy = x0 - d * seg.radius_m * math.sin(p0), y0 + d * seg.radius_m * math.cos(p0)
            reach = seg.radius_m
        near = np.hypot(bounds[:, 0] - cx, bounds[:, 1] - cy) <= bounds[:, 2] + reach + 1e-9
        for k in np.flatnonzero(near):
            if obstacles[k].segment_clearance_m(pose, seg.kind, seg.length_m, seg.radius_m) < 0.0:
                return False
    return True


def bounding_circles(obstacles: Sequence) -> NDArray[np.float64]:
    """Each obstacle's bounding circle, its growth included: rows (x, y, radius)."""
    rows = []
    for ob in obstacles:
        if isinstance(ob, PolygonObstacle):
            v = ob.vertices
            c = 0.5 * (v.min(axis=0) + v.max(axis=0))
            rows.append((c[0], c[1], float(np.linalg.norm(v - c, axis=1).max()) + ob.inflate_m))
        else:
            rows.append((ob.x_m, ob.y_m, ob.radius_m))
    return np.array(rows, dtype=float).reshape(-1, 3)


def safe_piece(a: Pose, b: Pose, r_m: float, obstacles: Sequence, bounds: NDArray[np.float64]) -> Path | None:
    """The shortest Dubins word from ``a`` to ``b`` that is clear of every obstacle, or None."""
    paths = [p for w in WORDS if (p := word_path(a, b, w, r_m)) is not None]
    for p in sorted(paths, key=lambda q: q.length_m):
        if _clear(p, obstacles, bounds):
            return p
    return None


def corner_poses(r_m: float, obstacles: Sequence, margin_m: float) -> NDArray[np.float64]:
    """The corner poses of every obstacle at ``margin_m`` and at ``margin_m + r_m`` beyond it,
    less those inside some obstacle (m, 3)."""
    poses = np.concatenate([ob.corner_poses((margin_m, margin_m + r_m)) for ob in obstacles])
    inside = np.zeros(len(poses), dtype=bool)
    for ob in obstacles:
        inside |= ob.point_clearance_m(poses[:, :2]) < 0.0
    return poses[~inside]


@dataclass
class _Roadmap:
    """What does not depend on the start and the goal: the corner poses, their pairs' lengths
    (the shortest safe word's once checked, inf when none is safe) and the pieces checked."""

    corners: NDArray[np.float64]
    w: NDArray[np.float64]
    pieces: dict[tuple[int, int], Path | None] = field(default_factory=dict)


class Roadmaps:
    """The roadmaps made so far, each kept for its obstacles, turning radius and margin: held
    by a caller that plans more than once round the same obstacles (a mission plans its nominal
    path, then from where the formation assembled), so the second plan reuses every corner
    pair the first checked. Without one, each plan makes its own."""

    KEPT = 8  # roadmaps remembered, the oldest dropped first

    def __init__(self) -> None:
        self._maps: dict[tuple, _Roadmap] = {}

    def get(self, r_m: float, obstacles: Sequence, margin_m: float) -> _Roadmap:
        key = (tuple(obstacles), float(r_m), float(margin_m))
        rm = self._maps.get(key)
        if rm is None:
            rm = _new_roadmap(r_m, obstacles, margin_m)
            if len(self._maps) >= self.KEPT:
                self._maps.pop(next(iter(self._maps)))
            self._maps[key] = rm
        return rm


def _new_roadmap(r_m: float, obstacles: Sequence, margin_m: float) -> _Roadmap:
    corners = corner_poses(r_m, obstacles, margin_m)
    w = length_matrix(corners, corners, r_m) if len(corners) else np.zeros((0, 0))
    np.fill_diagonal(w, np.inf)
    return _Roadmap(corners, w)


def roadmap_path(
    start: Pose,
    goal: Pose,
    r_m: float,
    obstacles: Sequence,
    margin_m: float,
    roadmaps: Roadmaps | None = None,
) -> tuple[Path, int] | None:
    """The shortest safe chain of Dubins paths from ``start`` to ``goal`` through the roadmap
    (``roadmaps``' own for these obstacles, else a new one), refined; with the number of pairs
    checked. None when no chain is safe."""
    bounds = bounding_circles(obstacles)
    rm = (roadmaps or Roadmaps()).get(r_m, obstacles, margin_m)
    ends = np.array([start, goal], dtype=float)
    poses = np.concatenate([ends, rm.corners])
    n = len(poses)
    w = np.full((n, n), np.inf)
    w[2:, 2:] = rm.w
    w[0, 1:] = length_matrix(ends[:1], poses[1:], r_m)[0]  # nothing returns to the start
    w[2:, 1] = length_matrix(rm.corners, ends[1:], r_m)[:, 0] if len(rm.corners) else w[2:, 1]
    own: dict[tuple[int, int], Path | None] = {}  # pieces from the start or to the goal
    for _ in range(MAX_ROUNDS):
        dist, pred = dijkstra(csgraph_from_dense(w, null_value=np.inf), indices=0, return_predecessors=True)
        if not math.isfinite(dist[1]):
            return None
        chain = [1]
        while chain[-1] != 0:
            chain.append(int(pred[chain[-1]]))
        chain.reverse()
        changed = False
        for i, j in itertools.pairwise(chain):
            corner = i >= 2 and j >= 2
            store = rm.pieces if corner else own
            key = (i - 2, j - 2) if corner else (i, j)
            if key in store:
                continue
            p = safe_piece(tuple(poses[i]), tuple(poses[j]), r_m, obstacles, bounds)
            store[key] = p
            new = math.inf if p is None else p.length_m
            if new > w[i, j] + 1e-9:
                changed = True
            w[i, j] = new
            if corner:
                rm.w[key] = new
        if not changed:
            via = [tuple(float(x) for x in poses[k]) for k in chain]
            return _refine(via, r_m, obstacles, bounds), len(own) + len(rm.pieces)
    return None


def _join(via: list[Pose], r_m: float, obstacles: Sequence, bounds: NDArray[np.float64]) -> Path | None:
    out: Path | None = None
    for a, b in itertools.pairwise(via):
        p = safe_piece(a, b, r_m, obstacles, bounds)
        if p is None:
            return None
        out = p if out is None else out.then(p)
    return out


def _refine(via: list[Pose], r_m: float, obstacles: Sequence, bounds: NDArray[np.float64]) -> Path:
    """Shorten the chain: each via pose turned, and moved along and across its heading, while
    both of its pieces stay safe and their sum falls; a via pose whose removal is safe and
    shorter goes."""

    def local(k: int, pose: Pose) -> float:
        a = safe_piece(via[k - 1], pose, r_m, obstacles, bounds)
        b = safe_piece(pose, via[k + 1], r_m, obstacles, bounds) if a is not None else None
        return math.inf if a is None or b is None else a.length_m + b.length_m

    k = 1
    while k < len(via) - 1:
        skip = safe_piece(via[k - 1], via[k + 1], r_m, obstacles, bounds)
        if skip is not None and skip.length_m <= local(k, via[k]):
            del via[k]
            k = max(1, k - 1)
            continue
        k += 1
    for _sweep in range(2):
        for k in range(1, len(via) - 1):
            best = local(k, via[k])
            for step_deg in REFINE_TURNS_DEG:
                moved = True
                while moved:
                    moved = False
                    x, y, psi = via[k]
                    dm = r_m * math.radians(step_deg)
                    c, s = math.cos(psi), math.sin(psi)
                    for cand in (
                        (x, y, psi + math.radians(step_deg)),
                        (x, y, psi - math.radians(step_deg)),
                        (x - s * dm, y + c * dm, psi),
                        (x + s * dm, y - c * dm, psi),
                    ):
                        cost = local(k, cand)
                        if cost < best - 1e-6:
                            best, via[k], moved = cost, cand, True
                            break
    path = _join(via, r_m, obstacles, bounds)
    assert path is not None  # every change kept both pieces safe
    return path
