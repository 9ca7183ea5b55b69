"""Obstacles: exact segment checks, safe selection and re-planning (paper Sec. 4.4, and beyond).

Every check is exact: an arc is tested against a circle through the distance from the
obstacle centre to the arc (not to a polyline), a straight segment through the distance to
the segment. When no Dubins word is safe the planner re-plans as the paper does:

* **via point** (Fig. 7a): a pose on a circle around the obstacle (its inflated radius plus
  a margin), tangent to that circle, splits the path into two Dubins paths; the via angle is
  searched and refined so the straight part grazes the obstacle;
* **enlarged radius** (Fig. 7b): the start or end arc of a CSC word gets a larger turning
  radius so it passes around the obstacle.

The shortest safe result of both is returned. Polygons (:mod:`gcs.planning.polygons`), and
circles neither re-plan passes, are planned round on a roadmap of their corners
(:mod:`gcs.planning.roadmap`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.errors import InputError, PlanningError, expected
from gcs.planning.dubins import (
    CSC_WORDS,
    WORDS,
    Candidate,
    Path,
    Pose,
    Segment,
    _check_radius,
    _sweep,
    as_pose,
    candidates,
    csc_lengths,
    word_path,
)
from gcs.planning.polygons import PolygonObstacle
from gcs.planning.roadmap import Roadmaps, roadmap_path


@dataclass(frozen=True)
class Obstacle:
    """A circular no-fly zone in the planar frame."""

    x_m: float
    y_m: float
    radius_m: float

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "radius_m"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise InputError(expected(f"obstacle.{name}", "a finite number", v))
        if self.radius_m <= 0:
            raise InputError(expected("obstacle.radius_m", "a positive radius in metres", self.radius_m))

    def inflated(self, margin_m: float) -> Obstacle:
        """The same obstacle grown by ``margin_m`` metres (formation radius plus safety margin)."""
        return Obstacle(self.x_m, self.y_m, self.radius_m + margin_m)

    def describe(self) -> str:
        return f"circle at ({self.x_m:g}, {self.y_m:g}), radius {self.radius_m:.2f} m"

    def segment_clearance_m(self, pose: Pose, kind: str, length_m: float, radius_m: float) -> float:
        """Clearance of one path segment from ``pose``: its exact distance minus the radius."""
        return segment_distance_m(pose, Segment(kind, length_m, radius_m), self.x_m, self.y_m) - self.radius_m

    def point_clearance_m(self, p: ArrayLike) -> NDArray[np.float64]:
        """Signed clearance of each point (n, 2) (negative inside)."""
        q = np.atleast_2d(np.asarray(p, dtype=float))
        return np.hypot(q[:, 0] - self.x_m, q[:, 1] - self.y_m) - self.radius_m

    def corner_poses(self, offsets_m: tuple[float, ...], n_around: int = 8) -> NDArray[np.float64]:
        """Roadmap poses round the circle: ``n_around`` directions at each of ``offsets_m``
        beyond it, heading along it either way round (m, 3)."""
        out = []
        for off in offsets_m:
            rho = self.radius_m + off
            for a in np.linspace(0.0, 2.0 * math.pi, n_around, endpoint=False):
                x, y = self.x_m + rho * math.cos(a), self.y_m + rho * math.sin(a)
                out += [(x, y, a + math.pi / 2.0), (x, y, a - math.pi / 2.0)]
        return np.array(out, dtype=float)


AnyObstacle = Obstacle | PolygonObstacle


def segment_distance_m(pose: Pose, segment: Segment, x_m: float, y_m: float) -> float:
    """Exact minimum distance from point ``(x_m, y_m)`` to a segment starting at ``pose``."""
    x0, y0, p0 = pose
    if segment.kind == "S":
        ux, uy = math.cos(p0), math.sin(p0)
        t = min(max((x_m - x0) * ux + (y_m - y0) * uy, 0.0), segment.length_m)
        return math.hypot(x_m - (x0 + t * ux), y_m - (y0 + t * uy))
    d, r = segment.turn, segment.radius_m
    cx, cy = x0 - d * r * math.sin(p0), y0 + d * r * math.cos(p0)
    sweep = segment.length_m / r
    phi0 = math.atan2(y0 - cy, x0 - cx)
    rho = math.hypot(x_m - cx, y_m - cy)
    if rho < 1e-12:
        return r
    beta = math.atan2(y_m - cy, x_m - cx)
    if sweep >= 2.0 * math.pi or _sweep(d * (beta - phi0)) <= sweep:
        return abs(rho - r)
    phi1 = phi0 + d * sweep
    ex, ey = cx + r * math.cos(phi1), cy + r * math.sin(phi1)
    return min(math.hypot(x_m - x0, y_m - y0), math.hypot(x_m - ex, y_m - ey))


def clearances_m(path: Path, obstacles: Sequence[AnyObstacle]) -> NDArray[np.float64]:
    """Clearance (exact distance minus the obstacle's radius or growth; negative or zero where
    it crosses) of each segment from each obstacle. Shape (n_segments, n_obstacles)."""
    starts = path.segment_starts()
    out = np.empty((len(path.segments), len(obstacles)))
    for i, seg in enumerate(path.segments):
        for j, ob in enumerate(obstacles):
            out[i, j] = ob.segment_clearance_m(starts[i], seg.kind, seg.length_m, seg.radius_m)
    return out


def min_clearance_m(path: Path, obstacles: Sequence[AnyObstacle]) -> float:
    """Smallest clearance of the whole path from any obstacle (+inf without obstacles)."""
    if not obstacles or not path.segments:
        return math.inf
    return float(clearances_m(path, obstacles).min())


@dataclass(frozen=True)
class CheckedCandidate:
    """A Dubins candidate with its collision verdict against the (inflated) obstacles."""

    candidate: Candidate
    clearance_m: float
    colliding_segments: tuple[int, ...]

    @property
    def collides(self) -> bool:
        return self.clearance_m < 0.0


@dataclass(frozen=True)
class Plan:
    """The planner's answer: every direct candidate checked, and the chosen safe path."""

    candidates: tuple[CheckedCandidate, ...]
    path: Path
    method: str  # "direct", "via-point", "enlarged-radius" or "roadmap"
    clearance_m: float
    obstacles: tuple[Obstacle, ...] = field(default=())

    @property
    def chosen(self) -> str:
        return self.path.word


def check(cand: Candidate, obstacles: Sequence[AnyObstacle]) -> CheckedCandidate:
    """Collision verdict of one candidate."""
    if cand.path is None:
        return CheckedCandidate(cand, -math.inf, ())
    if not obstacles:
        return CheckedCandidate(cand, math.inf, ())
    c = clearances_m(cand.path, obstacles)
    per_seg = c.min(axis=1)
    return CheckedCandidate(cand, float(per_seg.min()), tuple(int(i) for i in np.flatnonzero(per_seg < 0)))


def _safe_shortest(start: Pose, goal: Pose, r_m: float, obstacles: Sequence[AnyObstacle]) -> Path | None:
    paths = [p for w in WORDS if (p := word_path(start, goal, w, r_m)) is not None]
    for p in sorted(paths, key=lambda q: q.length_m):
        if min_clearance_m(p, obstacles) >= 0.0:
            return p
    return None


def _via_point(
    start: Pose, goal: Pose, r_m: float, obstacles: Sequence[AnyObstacle], margin_m: float, n_angles: int
) -> Path | None:
    """Paper Fig. 7a: two Dubins paths joined at a pose tangent to a circle around an obstacle."""
    best: Path | None = None

    def joined(ob: Obstacle, ang: float, turn: int) -> Path | None:
        rho = ob.radius_m + margin_m
        via = (ob.x_m + rho * math.cos(ang), ob.y_m + rho * math.sin(ang), ang + turn * math.pi / 2.0)
        a = _safe_shortest(start, via, r_m, obstacles)
        if a is None:
            return None
        b = _safe_shortest(via, goal, r_m, obstacles)
        return None if b is None else a.then(b)

    for ob in obstacles:
        for turn in (1, -1):
            angles = np.linspace(0.0, 2.0 * math.pi, n_angles, endpoint=False)
            scored = [(p.length_m, a) for a in angles if (p := joined(ob, float(a), turn)) is not None]
            if not scored:
                continue
            step = 2.0 * math.pi / n_angles
            _, a_best = min(scored)
            for _ in range(3):  # refine around the best angle
                step /= 4.0
                local = [a_best + k * step for k in range(-4, 5)]
                scored = [(p.length_m, a) for a in local if (p := joined(ob, a, turn)) is not None]
                _, a_best = min(scored)
            p = joined(ob, a_best, turn)
            if p is not None and (best is None or p.length_m < best.length_m):
                best = p
    return best


def _enlarged_radius(
    start: Pose, goal: Pose, r_m: float, obstacles: Sequence[AnyObstacle], max_factor: float, steps: int
) -> Path | None:
    """Paper Fig. 7b: CSC words whose start and/or end arc uses a larger turning radius."""
    best: Path | None = None
    factors = np.linspace(1.0, max_factor, steps)
    for word in CSC_WORDS:
        for fs in factors:
            for ff in factors:
                lengths = csc_lengths(start, goal, word, r_m * fs, r_m * ff)
                if lengths is None or (best is not None and sum(lengths) >= best.length_m):
                    continue
                segs = (
                    Segment(word[0], lengths[0], r_m * fs),
                    Segment("S", lengths[1]),
                    Segment(word[2], lengths[2], r_m * ff),
                )
                p = Path(start, segs, word)
                if min_clearance_m(p, obstacles) >= 0.0:
                    best = p
    return best


def plan(
    start: ArrayLike,
    goal: ArrayLike,
    radius_m: float,
    obstacles: Sequence[AnyObstacle] = (),
    inflate_m: float = 0.0,
    word: str | None = None,
    margin_m: float = 5.0,
    via_angles: int = 72,
    max_radius_factor: float = 4.0,
    radius_steps: int = 31,
    roadmaps: Roadmaps | None = None,
) -> Plan:
    """Plan a safe curvature-bounded path between two poses around obstacles.

    Parameters
    ----------
    start, goal : (x_m, y_m, psi_rad)
    radius_m : minimum turning radius R (paper: the control bound ``k = 1/R``).
    obstacles : circles to avoid; each is grown by ``inflate_m`` (formation radius + margin).
    inflate_m : growth applied to every obstacle before any check.
    word : force one Dubins word (e.g. the paper flies RSR in Example 1, LSR in Example 2);
        it must be feasible and safe.
    margin_m : clearance kept by re-planned via points beyond the inflated radius.
    roadmaps : the caller's roadmaps (:class:`~gcs.planning.roadmap.Roadmaps`), reused by its
        next plan round the same obstacles.

    Raises
    ------
    PlanningError
        If start or goal lies inside an inflated obstacle, a forced word is infeasible or
        unsafe, or no re-planning strategy finds a safe path.
    """
    s, g = as_pose(start, "start"), as_pose(goal, "goal")
    r = _check_radius(radius_m)
    if not (math.isfinite(inflate_m) and inflate_m >= 0):
        raise InputError(expected("inflate_m", "a finite number >= 0", inflate_m))
    obs = tuple(ob.inflated(inflate_m) for ob in obstacles)
    for k, ob in enumerate(obs):
        for name, pose in (("start", s), ("goal", g)):
            if float(ob.point_clearance_m(pose[:2])[0]) < 0.0:
                raise PlanningError(
                    f"{name}: expected a pose outside obstacle {k + 1} ({ob.describe()}), "
                    f"got ({pose[0]:g}, {pose[1]:g})"
                )
    checked = tuple(check(c, obs) for c in candidates(s, g, r))
    if word is not None:
        match = [c for c in checked if c.candidate.word == word]
        if not match:
            raise PlanningError(expected("word", f"one of {', '.join(WORDS)}", word))
        c = match[0]
        if c.candidate.path is None:
            raise PlanningError(f"word: {word} is infeasible between these poses")
        if c.collides:
            raise PlanningError(
                f"word: {word} passes {-c.clearance_m:.2f} m inside an (inflated) obstacle; "
                "leave the word unset to let the planner re-plan"
            )
        return Plan(checked, c.candidate.path, "direct", c.clearance_m, obs)
    safe = sorted(
        (c for c in checked if c.candidate.feasible and not c.collides), key=lambda c: c.candidate.length_m
    )
    if safe:
        best = safe[0]
        assert best.candidate.path is not None
        return Plan(checked, best.candidate.path, "direct", best.clearance_m, obs)
    circles = all(isinstance(ob, Obstacle) for ob in obs)
    options = (
        [
            (p, m)
            for p, m in (
                (_via_point(s, g, r, obs, margin_m, via_angles), "via-point"),
                (_enlarged_radius(s, g, r, obs, max_radius_factor, radius_steps), "enlarged-radius"),
            )
            if p is not None
        ]
        if circles
        else []
    )
    if not options:  # polygons, or circles the paper's two re-plans do not pass
        found = roadmap_path(s, g, r, obs, margin_m, roadmaps)
        if found is not None:
            options = [(found[0], "roadmap")]
    if not options:
        raise PlanningError(
            "obstacles: expected at least one safe path around the inflated obstacles, got none "
            f"(all {len(WORDS)} Dubins words"
            + (f", via points, radii up to {max_radius_factor:g} R" if circles else "")
            + " and the roadmap round every corner collide)"
        )
    path, method = min(options, key=lambda pm: pm[0].length_m)
    return Plan(checked, path, method, min_clearance_m(path, obs), obs)
