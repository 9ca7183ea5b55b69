"""Nominal formation geometries and their neighbour graphs (paper Fig. 8, Sec. 5).

A formation is the agents' nominal positions ``q*`` (an arbitrary embedding of the desired
shape, eq. 16), an undirected neighbour graph, and the desired distances ``d*_ij`` on its
edges. Agents are indexed 0..n-1 here; vehicle ``k`` (system id) is agent ``k - 1``.
Nominal positions are in the formation's own frame with its front toward ``+x``; use
:func:`rotated` to point the front along a heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError

from gcs.errors import InputError, Shown, expected


@dataclass(frozen=True, eq=False)
class Formation:
    """Nominal shape + undirected neighbour graph + desired edge distances."""

    name: str
    positions_m: NDArray[np.float64]  # (n, 2) nominal q*
    edges: NDArray[np.int64]  # (E, 2), i < j, sorted, unique
    distances_m: NDArray[np.float64]  # (E,) desired d*_ij
    graph: str = "given"  # where the edges came from: "given", or how they were generated

    @property
    def n(self) -> int:
        return int(self.positions_m.shape[0])

    @property
    def radius_m(self) -> float:
        """Largest distance of an agent from the formation centre (for obstacle inflation)."""
        c = self.positions_m.mean(axis=0)
        return float(np.max(np.linalg.norm(self.positions_m - c, axis=1)))

    def neighbours(self, i: int) -> NDArray[np.int64]:
        """Sorted neighbour indices of agent ``i``."""
        e = self.edges
        return np.sort(np.concatenate([e[e[:, 0] == i, 1], e[e[:, 1] == i, 0]]))

    def degrees(self) -> NDArray[np.int64]:
        return np.bincount(self.edges.ravel(), minlength=self.n)

    def triangles(self) -> NDArray[np.int64]:
        """All 3-cliques (i < j < k) of the graph, shape (T, 3)."""
        adj: list[set[int]] = [set() for _ in range(self.n)]
        for i, j in self.edges:
            adj[int(i)].add(int(j))
            adj[int(j)].add(int(i))
        tris = [
            (i, j, k) for i, j in ((int(a), int(b)) for a, b in self.edges) for k in adj[i] & adj[j] if k > j
        ]
        return np.array(sorted(tris), dtype=np.int64).reshape(-1, 3)

    def key(self) -> bytes:
        """Stable bytes identifying the formation (for design caches)."""
        return (
            np.round(self.positions_m, 9).astype("<f8").tobytes()
            + self.edges.astype("<i8").tobytes()
            + np.round(self.distances_m, 9).astype("<f8").tobytes()
        )


def make_formation(
    positions_m: ArrayLike,
    edges: ArrayLike,
    distances_m: ArrayLike | None = None,
    name: str = "formation",
) -> Formation:
    """Validate and build a :class:`Formation`.

    ``distances_m`` defaults to the nominal edge lengths. Raises :class:`InputError` naming
    the field for a wrong shape, a non-finite value, a self-loop, a repeated edge, an index
    out of range, two agents at one point, or a disconnected graph.
    """
    try:
        q = np.array(positions_m, dtype=float)
    except (TypeError, ValueError):
        raise InputError(expected("positions_m", "an (n, 2) array of numbers", positions_m)) from None
    if q.ndim != 2 or q.shape[1] != 2 or q.shape[0] < 3:
        raise InputError(expected("positions_m", "an (n, 2) array with n >= 3", Shown(f"shape {q.shape}")))
    if not np.all(np.isfinite(q)):
        raise InputError(expected("positions_m", "finite numbers", Shown("NaN or infinity")))
    n = q.shape[0]
    try:
        e = np.array(edges, dtype=np.int64)
    except (TypeError, ValueError):
        raise InputError(expected("edges", "an (E, 2) array of agent indices", edges)) from None
    if e.ndim != 2 or e.shape[1] != 2 or e.shape[0] == 0:
        raise InputError(
            expected("edges", "a non-empty (E, 2) array of agent indices", Shown(f"shape {e.shape}"))
        )
    if e.min() < 0 or e.max() >= n:
        raise InputError(f"edges: expected agent indices in 0..{n - 1}, got {int(e.min())}..{int(e.max())}")
    if np.any(e[:, 0] == e[:, 1]):
        k = int(np.flatnonzero(e[:, 0] == e[:, 1])[0])
        raise InputError(expected(f"edges[{k}]", "two different agents", e[k].tolist()))
    e = np.sort(e, axis=1)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e = e[order]
    dup = np.flatnonzero(np.all(e[1:] == e[:-1], axis=1))
    if dup.size:
        raise InputError(f"edges: expected each edge once, got agents {(e[dup[0]] + 1).tolist()} twice")
    nominal = np.linalg.norm(q[e[:, 1]] - q[e[:, 0]], axis=1)
    if np.any(nominal < 1e-9):
        k = int(np.argmin(nominal))
        raise InputError(
            expected(
                "positions_m", "distinct agent positions", Shown(f"agents {(e[k] + 1).tolist()} at one point")
            )
        )
    if distances_m is None:
        d = nominal
    else:
        d = np.array(distances_m, dtype=float).reshape(-1)
        if d.shape != (e.shape[0],):
            raise InputError(
                expected("distances_m", f"{e.shape[0]} distances, one per edge", Shown(f"{d.size}"))
            )
        d = d[order]
        if not np.all(np.isfinite(d) & (d > 0)):
            raise InputError(expected("distances_m", "positive finite distances", d.tolist()))
    graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    ncomp, labels = connected_components(graph, directed=False)
    if ncomp > 1:
        alone = (np.flatnonzero(labels != labels[0]) + 1).tolist()
        got = Shown(f"{ncomp} components (agents {alone[:8]} are cut off from agent 1)")
        raise InputError(expected("edges", "a connected neighbour graph", got))
    return Formation(name, q, e, d)


def _edges_at(q: NDArray[np.float64], lengths_m: tuple[float, ...]) -> NDArray[np.int64]:
    """All pairs whose distance equals one of ``lengths_m`` (to 1e-6 relative)."""
    diff = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=2)
    mask = np.zeros_like(diff, dtype=bool)
    for length in lengths_m:
        mask |= np.abs(diff - length) < 1e-6 * length
    i, j = np.nonzero(np.triu(mask, 1))
    return np.stack([i, j], axis=1)


def triangle_lattice(rows: int, spacing_m: float, name: str | None = None) -> Formation:
    """Equilateral triangle of ``rows`` rows (1, 2, ..., rows agents), all edges ``spacing_m``.

    ``rows=3`` is the paper's 6-agent formation (Fig. 8a, 10 m), ``rows=4`` its 10-agent one
    (Sec. 5.3, 20 m). Agent 0 is the apex at the front (+x).
    """
    _check_count(rows, "rows")
    h = spacing_m * math.sqrt(3.0) / 2.0
    q = np.array([(-r * h, (k - r / 2.0) * spacing_m) for r in range(rows) for k in range(r + 1)])
    return make_formation(q, _edges_at(q, (spacing_m,)), name=name or f"triangle-{len(q)}")


def square_triangle(rows: int, spacing_m: float, name: str | None = None) -> Formation:
    """Right-isosceles triangle on a square grid: rows of 1, 3, 5, ... agents.

    ``rows=4`` with 40 m is the paper's 16-agent formation (Fig. 8b): 40 m between agents
    inside, 40 sqrt(2) m along the two slanted boundary sides. The paper does not print the
    graph's interior edges; each interior 40 m square is split by one diagonal (away from
    the centre line) so the graph is a triangulation, which both gain designers need.
    """
    _check_count(rows, "rows")
    s = spacing_m
    pts = [(r, j) for r in range(rows) for j in range(-r, r + 1)]
    index = {p: k for k, p in enumerate(pts)}
    q = np.array([(-r * s, j * s) for r, j in pts], dtype=float)
    e: list[tuple[int, int]] = []
    for (r, j), k in index.items():
        for nb in ((r, j + 1), (r + 1, j)):
            if nb in index:
                e.append((k, index[nb]))
        # diagonals: the boundary sides and one per interior square, mirrored about j = 0
        for diag in ((r + 1, j + 1),) * (j >= 0) + ((r + 1, j - 1),) * (j <= 0):
            if diag in index:
                e.append((k, index[diag]))
    return make_formation(q, e, name=name or f"square-triangle-{len(q)}")


def parallelogram_lattice(rows: int, cols: int, spacing_m: float, name: str | None = None) -> Formation:
    """``rows x cols`` agents on a triangular lattice (a rigid triangulation), for scale tests."""
    _check_count(rows, "rows")
    _check_count(cols, "cols")
    h = spacing_m * math.sqrt(3.0) / 2.0
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    q = np.stack([-(r * h).ravel(), (c * spacing_m + r * spacing_m / 2.0).ravel()], axis=1)
    idx = r * cols + c
    e = [
        np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], axis=1),
        np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], axis=1),
        np.stack([idx[:-1, 1:].ravel(), idx[1:, :-1].ravel()], axis=1),
    ]
    return make_formation(q, np.concatenate(e), name=name or f"lattice-{rows}x{cols}")


def densified(formation: Formation, radius_m: float) -> Formation:
    """The same positions with every pair closer than ``radius_m`` (to 1e-6 relative) joined
    too: more edges make the law faster (a larger gain rate) at the cost of more neighbour
    traffic, so a designer can trade one for the other."""
    if not math.isfinite(radius_m) or radius_m <= 0:
        raise InputError(expected("radius_m", "a positive distance", radius_m))
    q = formation.positions_m
    diff = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=2)
    i, j = np.nonzero(np.triu(diff <= radius_m * (1.0 + 1e-6), 1))
    have = {(min(a, b), max(a, b)) for a, b in formation.edges.tolist()}
    extra = [(a, b) for a, b in zip(i.tolist(), j.tolist(), strict=True) if (a, b) not in have]
    if not extra:
        return formation
    e = np.concatenate([formation.edges, np.array(extra, dtype=np.int64)])
    d = np.concatenate([formation.distances_m, diff[tuple(np.array(extra).T)]])
    return make_formation(q, e, d, name=formation.name)


def rotated(formation: Formation, heading_rad: float) -> Formation:
    """The same formation with its front (+x of its frame) turned to ``heading_rad``."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    q = formation.positions_m @ np.array([[c, s], [-s, c]])
    return Formation(formation.name, q, formation.edges, formation.distances_m, formation.graph)


COLLINEAR_TOL = 1e-6  # a formation narrower than this share of its length is a line


def rigid_edges(positions_m: ArrayLike) -> NDArray[np.int64]:
    """The generated neighbour graph of a shape given only by its positions: the Delaunay
    triangulation's edges, a rigid triangulation in which every triangle shares an edge with
    another (what both gain designers need; docs/architecture.md, "Gain design"). A collinear
    shape (a line abreast or in trail) has no triangulation: its agents, in order along the
    line, are joined to the next two, so every three consecutive agents form a (degenerate)
    triangle, whose block still annihilates ``1`` and ``z*``. Raises :class:`InputError` for
    fewer than 3 agents or two agents at one point."""
    q = np.array(positions_m, dtype=float)
    if q.ndim != 2 or q.shape[1] != 2 or q.shape[0] < 3 or not np.all(np.isfinite(q)):
        raise InputError(expected("positions_m", "an (n, 2) array of finite numbers, n >= 3", Shown(q.shape)))
    if _collinear(q):
        centred = q - q.mean(axis=0)
        order = np.argsort(centred @ np.linalg.svd(centred, full_matrices=False)[2][0], kind="stable")
        pairs = [(order[k], order[k + d]) for d in (1, 2) for k in range(len(order) - d)]
    else:
        try:
            simplices = Delaunay(q).simplices
        except QhullError as exc:
            got = Shown(exc)
            raise InputError(expected("positions_m", "a shape that can be triangulated", got)) from None
        pairs = [(t[a], t[b]) for t in simplices for a, b in ((0, 1), (1, 2), (0, 2))]
    e = np.sort(np.array(pairs, dtype=np.int64), axis=1)
    return np.unique(e, axis=0)


def _collinear(q: NDArray[np.float64]) -> bool:
    sv = np.linalg.svd(q - q.mean(axis=0), compute_uv=False)
    return bool(sv[1] <= COLLINEAR_TOL * max(sv[0], 1e-12))


def generated(positions_m: ArrayLike, name: str) -> Formation:
    """A formation of ``positions_m`` with its generated rigid graph (:func:`rigid_edges`)."""
    f = make_formation(positions_m, rigid_edges(positions_m), name=name)
    how = "a chain along the line" if _collinear(f.positions_m) else "Delaunay"
    return Formation(f.name, f.positions_m, f.edges, f.distances_m, f"generated ({how})")


def v_shape(n: int, spacing_m: float, angle_deg: float = 45.0, name: str | None = None) -> Formation:
    """A V of ``n`` agents: the leader at the front (+x), then agents alternately on the left
    and right wing, each ``spacing_m`` behind and outboard of the one before it on its wing,
    the wings ``angle_deg`` from the direction of flight (half the V's opening)."""
    _check_count(n, "agents", low=3)
    a = math.radians(_angle(angle_deg, "angle_deg"))
    q = [(0.0, 0.0)]
    for k in range(1, n):
        step = (k + 1) // 2
        side = 1.0 if k % 2 else -1.0
        q.append((-step * spacing_m * math.cos(a), side * step * spacing_m * math.sin(a)))
    return generated(q, name or f"v-{n}")


def echelon(n: int, spacing_m: float, angle_deg: float = 45.0, name: str | None = None) -> Formation:
    """An echelon of ``n`` agents: each ``spacing_m`` behind and to the right of the one before
    it, on a line ``angle_deg`` from the direction of flight (negative: to the left)."""
    _check_count(n, "agents", low=3)
    a = math.radians(_angle(angle_deg, "angle_deg", signed=True))
    q = [(-k * spacing_m * math.cos(a), -k * spacing_m * math.sin(a)) for k in range(n)]
    return generated(q, name or f"echelon-{n}")


def line_abreast(n: int, spacing_m: float, name: str | None = None) -> Formation:
    """``n`` agents side by side, ``spacing_m`` apart, across the direction of flight."""
    _check_count(n, "agents", low=3)
    q = [(0.0, (k - (n - 1) / 2.0) * spacing_m) for k in range(n)]
    return generated(q, name or f"line-{n}")


def circle(n: int, radius_m: float, name: str | None = None) -> Formation:
    """``n`` agents evenly on a circle of ``radius_m``, the first at the front (+x)."""
    _check_count(n, "agents", low=3)
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise InputError(expected("radius_m", "a positive radius", radius_m))
    t = 2.0 * math.pi * np.arange(n) / n
    q = np.stack([radius_m * np.cos(t), radius_m * np.sin(t)], axis=1)
    return generated(q, name or f"circle-{n}")


def _angle(value: float, field: str, signed: bool = False) -> float:
    lo = -89.0 if signed else 1.0
    if not (math.isfinite(value) and lo <= value <= 89.0 and (not signed or abs(value) >= 1.0)):
        raise InputError(expected(field, f"an angle in {'+-' if signed else ''}1..89 degrees", value))
    return value


def _check_count(value: object, field: str, low: int = 2) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise InputError(expected(field, f"an integer >= {low}", value))


def fit_nominal(
    nominal_m: NDArray[np.float64], q: NDArray[np.float64], active: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """The nominal shape rotated and translated (no reflection, no scaling) onto the active agents
    in the least-squares sense (Kabsch); positions for every agent, shape (n, 2)."""
    a = nominal_m[active] - nominal_m[active].mean(axis=0)
    b = q[active] - q[active].mean(axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, d]) @ u.T
    return (nominal_m - nominal_m[active].mean(axis=0)) @ rot.T + q[active].mean(axis=0)


def slot_shift_m(
    slots_m: NDArray[np.float64], q_m: NDArray[np.float64], present: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """Where the formation is: the translation (2,) that best puts the slots ``slots_m`` (n, 2)
    on the present vehicles ``q_m`` (n, 2) (least squares: their mean offset from their
    slots; zero when none is present). An absent vehicle's slot is ``slots_m + shift``: the
    law keeps its terms from there, the same place for every agent in both modes."""
    sel = np.asarray(present, dtype=bool)
    if not sel.any():
        return np.zeros(2)
    return np.asarray(
        (np.asarray(q_m, dtype=float)[sel] - np.asarray(slots_m, dtype=float)[sel]).mean(axis=0)
    )
