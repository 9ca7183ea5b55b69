"""Polygon no-fly zones, convex or not: exact distances from Dubins segments and points.

A polygon obstacle is its simple polygon grown by ``inflate_m`` (the Minkowski sum with a disc:
straight edges pushed out, corners rounded), so a point or a path is clear of it by its
distance to the polygon minus ``inflate_m``. The distance from a straight segment or an arc to
the polygon is exact: zero where the piece crosses an edge or lies inside, else the least over
the finite set of critical pairs (endpoints against edges, vertices against the piece, and for
an arc the foot of its centre on each edge), not over a polyline of samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.errors import InputError, expected

TWO_PI = 2.0 * math.pi


def _signed_area(v: NDArray[np.float64]) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _cross(ax: ArrayLike, ay: ArrayLike, bx: ArrayLike, by: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(ax) * np.asarray(by) - np.asarray(ay) * np.asarray(bx)


def segments_intersect(
    p0: NDArray[np.float64], p1: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Whether segment ``p0 p1`` (2,) meets each segment ``a[k] b[k]`` (k, 2), touching included."""
    d = p1 - p0
    e = b - a
    o1 = _cross(d[0], d[1], a[:, 0] - p0[0], a[:, 1] - p0[1])
    o2 = _cross(d[0], d[1], b[:, 0] - p0[0], b[:, 1] - p0[1])
    o3 = _cross(e[:, 0], e[:, 1], p0[0] - a[:, 0], p0[1] - a[:, 1])
    o4 = _cross(e[:, 0], e[:, 1], p1[0] - a[:, 0], p1[1] - a[:, 1])
    proper = (o1 * o2 <= 0.0) & (o3 * o4 <= 0.0)
    # collinear pieces meet only where their projections overlap
    col = (np.abs(o1) < 1e-12) & (np.abs(o2) < 1e-12)
    if col.any():
        ux = d if float(d @ d) > 0 else np.array([1.0, 0.0])
        t0, t1 = float(p0 @ ux), float(p1 @ ux)
        ta, tb = a @ ux, b @ ux
        lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
        overlap = np.maximum(lo, min(t0, t1)) <= np.minimum(hi, max(t0, t1)) + 1e-12
        proper = np.where(col, overlap, proper)
    return proper


def points_to_segments_m(
    p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distance from each point ``p`` (n, 2) to each segment ``a b`` (k, 2): shape (n, k)."""
    e = b - a
    ee = np.maximum(np.einsum("kj,kj->k", e, e), 1e-300)
    rel = p[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nkj,kj->nk", rel, e) / ee, 0.0, 1.0)
    foot = a[None] + t[..., None] * e[None]
    return np.linalg.norm(p[:, None, :] - foot, axis=-1)


def _in_sweep(beta: NDArray[np.float64], phi0: float, turn: int, sweep: float) -> NDArray[np.bool_]:
    """Whether the directions ``beta`` from an arc's centre lie on the arc (``phi0`` its start
    direction, ``turn`` +1 counter-clockwise, ``sweep`` its angle)."""
    if sweep >= TWO_PI:
        return np.ones(np.shape(beta), dtype=bool)
    return np.mod(turn * (np.asarray(beta) - phi0), TWO_PI) <= sweep + 1e-12


@dataclass(frozen=True)
class PolygonObstacle:
    """A simple polygon (any number of vertices, convex or not) in the planar frame, grown by
    ``inflate_m``. Vertices are kept counter-clockwise."""

    vertices_m: tuple[tuple[float, float], ...]
    inflate_m: float = 0.0

    def __post_init__(self) -> None:
        raw = self.vertices_m
        try:
            v = np.array(raw, dtype=float)
        except (TypeError, ValueError):
            raise InputError(
                expected("obstacle.polygon_m", "a list of [x, y] vertices in metres", raw)
            ) from None
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
            raise InputError(expected("obstacle.polygon_m", "at least 3 [x, y] vertices", raw))
        if not np.all(np.isfinite(v)):
            raise InputError(expected("obstacle.polygon_m", "finite coordinates", raw))
        if not (math.isfinite(self.inflate_m) and self.inflate_m >= 0.0):
            raise InputError(expected("obstacle.inflate_m", "a finite number >= 0", self.inflate_m))
        n = len(v)
        for i in range(n):
            a, b = v[i], v[(i + 1) % n]
            if np.allclose(a, b):
                raise InputError(expected("obstacle.polygon_m", "distinct consecutive vertices", raw))
            others = [j for j in range(n) if j not in (i, (i + 1) % n, (i - 1) % n)]
            if others and segments_intersect(a, b, v[others], v[[(j + 1) % n for j in others]]).any():
                raise InputError(
                    expected("obstacle.polygon_m", "a simple polygon (edges that do not cross)", raw)
                )
        area = _signed_area(v)
        if abs(area) < 1e-9:
            raise InputError(expected("obstacle.polygon_m", "vertices enclosing an area", raw))
        if area < 0:
            v = v[::-1]
        object.__setattr__(self, "vertices_m", tuple((float(x), float(y)) for x, y in v))

    @cached_property
    def vertices(self) -> NDArray[np.float64]:
        v = np.array(self.vertices_m, dtype=float)
        v.flags.writeable = False
        return v

    @cached_property
    def box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The polygon's own bounding box (lower and upper corner)."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    @cached_property
    def edges(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each edge's start and end (k, 2), counter-clockwise."""
        v = self.vertices
        b = np.roll(v, -1, axis=0)
        b.flags.writeable = False
        return v, b

    def inflated(self, margin_m: float) -> PolygonObstacle:
        """The same polygon grown by ``margin_m`` more."""
        return PolygonObstacle(self.vertices_m, self.inflate_m + margin_m)

    def describe(self) -> str:
        v = self.vertices
        lo, hi = v.min(axis=0), v.max(axis=0)
        return (
            f"polygon of {len(v)} vertices within x {lo[0]:g}..{hi[0]:g}, y {lo[1]:g}..{hi[1]:g}, "
            f"grown by {self.inflate_m:.2f} m"
        )

    def contains(self, p: ArrayLike) -> NDArray[np.bool_]:
        """Whether each point (n, 2) is inside the polygon itself (even-odd rule)."""
        q = np.atleast_2d(np.asarray(p, dtype=float))
        lo, hi = self.box
        if len(q) == 1 and not (lo[0] <= q[0, 0] <= hi[0] and lo[1] <= q[0, 1] <= hi[1]):
            return np.zeros(1, dtype=bool)
        a, b = self.edges
        x, y = q[:, 0:1], q[:, 1:2]
        ay, by = a[None, :, 1], b[None, :, 1]
        straddle = (ay > y) != (by > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = a[None, :, 0] + (y - ay) * (b[None, :, 0] - a[None, :, 0]) / (by - ay)
        return (np.count_nonzero(straddle & (x < xc), axis=1) % 2) == 1

    def point_clearance_m(self, p: ArrayLike) -> NDArray[np.float64]:
        """Signed clearance of each point (n, 2): distance to the polygon minus ``inflate_m``
        (inside the polygon: minus the depth, then minus ``inflate_m``)."""
        q = np.atleast_2d(np.asarray(p, dtype=float))
        a, b = self.edges
        d = points_to_segments_m(q, a, b).min(axis=1)
        return np.where(self.contains(q), -d, d) - self.inflate_m

    def line_distance_m(self, p0: NDArray[np.float64], p1: NDArray[np.float64]) -> float:
        """Exact distance from the straight segment ``p0 p1`` to the polygon (0: it crosses an
        edge or lies inside)."""
        a, b = self.edges
        if segments_intersect(p0, p1, a, b).any() or bool(self.contains(p0)[0]):
            return 0.0
        ends = points_to_segments_m(np.stack([p0, p1]), a, b).min()
        verts = points_to_segments_m(a, p0[None], p1[None]).min()
        return float(min(ends, verts))

    def arc_distance_m(
        self, c: NDArray[np.float64], r_m: float, phi0: float, turn: int, sweep: float
    ) -> float:
        """Exact distance from an arc (centre ``c``, radius ``r_m``, from direction ``phi0``,
        ``turn`` +1 counter-clockwise, through ``sweep`` radians) to the polygon."""
        a, b = self.edges
        start = c + r_m * np.array([math.cos(phi0), math.sin(phi0)])
        end_dir = phi0 + turn * min(sweep, TWO_PI)
        end = c + r_m * np.array([math.cos(end_dir), math.sin(end_dir)])
        if bool(self.contains(start)[0]):
            return 0.0
        # the edges' crossings of the full circle, then whether one lies on the arc
        e = b - a
        f = a - c
        qa = np.einsum("kj,kj->k", e, e)
        qb = 2.0 * np.einsum("kj,kj->k", f, e)
        qc = np.einsum("kj,kj->k", f, f) - r_m * r_m
        disc = qb * qb - 4.0 * qa * qc
        hit = disc >= 0.0
        if hit.any():
            sq = np.sqrt(np.where(hit, disc, 0.0))
            for sign in (-1.0, 1.0):
                t = (-qb + sign * sq) / (2.0 * qa)
                on = hit & (t >= 0.0) & (t <= 1.0)
                if on.any():
                    pts = a[on] + t[on, None] * e[on]
                    if _in_sweep(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]), phi0, turn, sweep).any():
                        return 0.0
        best = float(points_to_segments_m(np.stack([start, end]), a, b).min())
        # each vertex against the arc
        rel = a - c
        rho = np.hypot(rel[:, 0], rel[:, 1])
        on_arc = _in_sweep(np.arctan2(rel[:, 1], rel[:, 0]), phi0, turn, sweep)
        to_ends = np.minimum(np.linalg.norm(a - start, axis=1), np.linalg.norm(a - end, axis=1))
        best = min(best, float(np.where(on_arc, np.abs(rho - r_m), to_ends).min()))
        # the foot of the centre on each edge, and the arc's point along it
        t = np.clip(-np.einsum("kj,kj->k", f, e) / np.maximum(qa, 1e-300), 0.0, 1.0)
        foot = a + t[:, None] * e
        fr = foot - c
        dist = np.hypot(fr[:, 0], fr[:, 1])
        interior = (t > 0.0) & (t < 1.0)
        normal = dist > 1e-12
        ok = interior & normal & _in_sweep(np.arctan2(fr[:, 1], fr[:, 0]), phi0, turn, sweep)
        if ok.any():
            best = min(best, float(np.abs(dist[ok] - r_m).min()))
        through = interior & ~normal  # an edge through the centre: the arc's points square to it
        if through.any():
            for k in np.flatnonzero(through):
                n_dir = math.atan2(e[k, 1], e[k, 0]) + math.pi / 2.0
                if _in_sweep(np.array([n_dir, n_dir + math.pi]), phi0, turn, sweep).any():
                    best = min(best, r_m)
        return best

    def segment_clearance_m(
        self, pose: tuple[float, float, float], kind: str, length_m: float, radius_m: float
    ) -> float:
        """Clearance of one path segment from ``pose``: its exact distance minus ``inflate_m``."""
        x0, y0, p0 = pose
        if kind == "S":
            p1 = np.array([x0 + length_m * math.cos(p0), y0 + length_m * math.sin(p0)])
            return self.line_distance_m(np.array([x0, y0]), p1) - self.inflate_m
        turn = 1 if kind == "L" else -1
        c = np.array([x0 - turn * radius_m * math.sin(p0), y0 + turn * radius_m * math.cos(p0)])
        phi0 = math.atan2(y0 - c[1], x0 - c[0])
        return self.arc_distance_m(c, radius_m, phi0, turn, length_m / radius_m) - self.inflate_m

    def corner_poses(self, offsets_m: tuple[float, ...]) -> NDArray[np.float64]:
        """Roadmap poses beyond each convex corner: at each of ``offsets_m`` from the grown
        polygon along the corner's outward bisector, heading along the rounded corner either
        way round (m, 3)."""
        v = self.vertices
        prev, nxt = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
        e_in, e_out = v - prev, nxt - v
        convex = _cross(e_in[:, 0], e_in[:, 1], e_out[:, 0], e_out[:, 1]) > 0.0  # a left turn, CCW
        out = []
        for k in np.flatnonzero(convex):
            u_in = e_in[k] / np.linalg.norm(e_in[k])
            u_out = e_out[k] / np.linalg.norm(e_out[k])
            n_in, n_out = np.array([u_in[1], -u_in[0]]), np.array([u_out[1], -u_out[0]])  # outward
            bis = n_in + n_out
            bis /= np.linalg.norm(bis)
            tangent = math.atan2(bis[0], -bis[1])  # the bisector turned left: counter-clockwise round
            for off in offsets_m:
                x, y = v[k] + bis * (self.inflate_m + off)
                out += [(x, y, tangent), (x, y, tangent + math.pi)]
        return np.array(out, dtype=float).reshape(-1, 3)
