"""Time-coordinated Dubins rendezvous: assemble a formation from wherever the vehicles are
(pure; beyond the paper, whose scenarios start near the shape).

A virtual leader is at a rendezvous pose at time ``T`` and from then on flies at ``c`` along
the formation's heading; slot ``j``'s pose at ``T`` is the leader's pose plus the nominal
offset ``j``. Which vehicle takes which slot minimises the longest (then the total) Dubins
length, with :func:`scipy.optimize.linear_sum_assignment` on the n x n cost matrix of the batch
solver. ``T`` follows from the longest assigned path flown at the highest planning speed; each
vehicle then gets a curvature-bounded path of a length it flies in exactly ``T`` at a constant
speed within ``[v_min, v_max]``: a loiter of ``theta`` on its start circle, then the shortest
Dubins path from there to its slot.

Why that always exists: the length ``f(theta) = R theta + L(pose(theta))`` never decreases
with ``theta`` (going on around the circle is one way to reach the slot from an earlier point
of it), and ``f(theta + 2 pi) = f(theta) + 2 pi R``; so the smallest ``theta`` with
``f >= v_min T`` is found by bisection, and the end pose is exact (a Dubins path). Where ``f``
jumps over the whole speed window, the other loiter direction or a slightly later ``T`` is
taken. Pairwise separation over the planned trajectories is checked for every pair (a k-d tree
per time step) and conflicts are resolved by flipping a loiter direction or delaying ``T``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from gcs.errors import InputError, expected
from gcs.planning.dubins import (
    TWO_PI,
    WORDS,
    Path,
    Pose,
    Segment,
    _shortest_lengths,
    batch,
    shortest,
    word_path,
)

TURN_HEADROOM = 0.9  # plan arcs at 90 % of the turn-rate limit: the tracking law keeps the rest
GRID = 64  # loiter angles sampled per turn before the bisection
STRETCHES = (0.0, 0.15, 0.3, 0.5, 0.7, 0.9)  # where in its speed window a vehicle's length may lie
SEPARATION_DT_S = 0.25  # planned trajectories are checked for separation at this step


EXTRA_CANDIDATES = 3  # later rendezvous points tried when the earliest cannot keep the safety distance


@dataclass(frozen=True)
class VehiclePlan:
    """One vehicle's rendezvous: its slot, the path to the slot's pose at ``T`` and the constant
    speed that flies it in exactly ``T``."""

    slot: int
    path: Path
    speed_mps: float
    loiter_rad: float  # the loiter on the start circle before the Dubins part (0: none)
    turn: int  # loiter direction: +1 left, -1 right
    via: Pose | None = None  # a pose flown through instead of a loiter (None: none)


@dataclass(frozen=True)
class RendezvousPlan:
    """Where and when the formation is complete, and how every vehicle gets there."""

    t_s: float  # T: all slots reached at once (seconds after the plan's start)
    t_min_s: float  # the longest assigned shortest path at v_max: no plan with these slots is earlier
    leader: Pose  # the virtual leader's pose at T (the formation centre)
    c_mps: float  # the leader's speed after T
    radius_m: float  # turn radius of every planned arc
    slot_poses: NDArray[np.float64]  # (n, 3) each slot's pose at T
    vehicles: tuple[VehiclePlan, ...]  # one per vehicle, in vehicle order
    min_separation_m: float  # closest approach of any two vehicles over [0, T]
    closest_pair: tuple[int, int]
    closest_t_s: float
    safety_m: float

    @property
    def assignment(self) -> NDArray[np.int64]:
        """Slot of each vehicle."""
        return np.array([p.slot for p in self.vehicles])

    @property
    def separated(self) -> bool:
        return self.min_separation_m >= self.safety_m

    def poses_at(self, t_s: float) -> NDArray[np.float64]:
        """Planned pose ``(x, y, psi)`` of every vehicle at ``t_s`` (after ``T``: its slot,
        moving with the leader at ``c``); shape (n, 3)."""
        out = np.empty((len(self.vehicles), 3))
        for i, vp in enumerate(self.vehicles):
            if t_s <= self.t_s:
                out[i] = vp.path.pose_at(vp.speed_mps * max(t_s, 0.0))[0]
            else:
                x, y, psi = self.slot_poses[i]
                d = self.c_mps * (t_s - self.t_s)
                out[i] = (x + d * math.cos(psi), y + d * math.sin(psi), psi)
        return out

    def references(self, t_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Planned poses (n, 3), speeds (n,) and turn rates (n,) at ``t_s``: what a tracking law
        follows (feed-forward speed and curvature of the path at that point)."""
        poses = self.poses_at(t_s)
        v = np.empty(len(self.vehicles))
        w = np.empty(len(self.vehicles))
        for i, vp in enumerate(self.vehicles):
            if t_s > self.t_s:
                v[i], w[i] = self.c_mps, 0.0
                continue
            _, v[i], w[i] = leg_reference(vp.path, vp.speed_mps, t_s)
        return poses, v, w


def leg_reference(path: Path, speed_mps: float, t_s: float) -> tuple[NDArray[np.float64], float, float]:
    """One vehicle's planned pose ``(x, y, psi)``, speed and turn rate ``t_s`` after the
    rendezvous start, flying ``path`` at ``speed_mps`` (its end pose after the end)."""
    s_m = speed_mps * max(t_s, 0.0)
    return path.pose_at(min(s_m, path.length_m))[0], speed_mps, speed_mps * _curvature_at(path, s_m)


def _curvature_at(path: Path, s_m: float) -> float:
    offset = 0.0
    for seg in path.segments:
        if s_m <= offset + seg.length_m:
            return seg.curvature_per_m
        offset += seg.length_m
    return 0.0


def loiter_poses(
    start: NDArray[np.float64], turn: ArrayLike, r_m: float, theta: ArrayLike
) -> NDArray[np.float64]:
    """Poses after turning ``theta`` (rad) on the start circle of radius ``r_m`` in direction
    ``turn`` (+1 left, -1 right); ``start`` (..., 3), broadcast with ``turn`` and ``theta``."""
    x0, y0, p0 = start[..., 0], start[..., 1], start[..., 2]
    d = np.asarray(turn, dtype=float)
    psi = p0 + d * np.asarray(theta, dtype=float)
    return np.stack(
        [x0 + d * r_m * (np.sin(psi) - np.sin(p0)), y0 - d * r_m * (np.cos(psi) - np.cos(p0)), psi], axis=-1
    )


def _f1(start: Pose, goal: Pose, turn: int, r_m: float, theta: float) -> float:
    """Loiter ``theta`` then the shortest Dubins length (scalar)."""
    p = loiter_poses(np.asarray(start, dtype=float), turn, r_m, theta)
    _, a, b, c = _shortest_lengths(float(p[0]), float(p[1]), float(p[2]), *goal, r_m, True)
    return r_m * theta + a + b + c


def assign(cost: NDArray[np.float64], objective: str = "max") -> NDArray[np.int64]:
    """Slot of each vehicle minimising the total cost (``"sum"``) or the largest cost first and
    then the total among those (``"max"``, a bottleneck assignment)."""
    if objective not in ("max", "sum"):
        raise InputError(expected("objective", "'max' or 'sum'", objective))
    if objective == "sum":
        _, cols = linear_sum_assignment(cost)
        return cols.astype(np.int64)
    vals = np.unique(cost)
    lo, hi = 0, len(vals) - 1
    while lo < hi:  # the smallest threshold that still allows a perfect matching
        mid = (lo + hi) // 2
        rows, cols = linear_sum_assignment(cost > vals[mid])
        if (cost[rows, cols] > vals[mid]).any():
            lo = mid + 1
        else:
            hi = mid
    big = float(vals[-1]) * 10.0 + 1.0
    _, cols = linear_sum_assignment(np.where(cost <= vals[lo], cost, big))
    return cols.astype(np.int64)


def _solve_theta(
    start: Pose, goal: Pose, turn: int, r_m: float, lo_m: float, hi_m: float
) -> tuple[float, str, float] | None:
    """A loiter angle and a Dubins word after it whose total length lies in ``[lo_m, hi_m]``,
    the shortest such (then the least loiter): ``(theta, word, length)``, or None.

    Any of the six words may follow the loiter (each ends exactly on the goal pose), so the
    lengths on offer are, for every loiter angle on a grid of one turn, six values, each
    repeating ``2 pi R`` further on per extra full turn; the speed window is far wider than
    the grid's step in length, and a word's length being continuous where it exists, a total
    inside the window is found wherever the shortest path alone jumps over it."""
    th = np.linspace(0.0, TWO_PI, GRID, endpoint=False)
    poses = loiter_poses(np.asarray(start, dtype=float), turn, r_m, th)
    res = batch(poses, np.broadcast_to(np.asarray(goal, dtype=float), poses.shape), r_m)
    base = r_m * th[:, None] + res.lengths_m  # (GRID, 6), inf where a word does not exist
    if base[0].min() >= lo_m:  # no loiter needed: the shortest path, if not too long
        length = float(base[0].min())
        return (0.0, WORDS[int(np.argmin(base[0]))], length) if length <= hi_m + 1e-9 else None
    turn_m = TWO_PI * r_m
    k = np.maximum(0.0, np.ceil((lo_m - base) / turn_m))  # full turns to reach lo_m
    total = base + k * turn_m
    ok = np.isfinite(total) & (total <= hi_m + 1e-9)
    if not ok.any():
        return None
    score = np.where(ok, total, np.inf)
    g, w = np.unravel_index(int(np.argmin(score)), score.shape)
    return float(th[g] + k[g, w] * TWO_PI), WORDS[int(w)], float(total[g, w])


VIA_FRACTIONS = (0.25, 0.5, 0.75)  # where along start -> goal a via pose may lie
VIA_OFFSETS = 48  # lateral offsets tried per fraction, each side


def _solve_via(start: Pose, goal: Pose, r_m: float, lo_m: float, hi_m: float) -> tuple[Pose, float] | None:
    """A via pose beside the line from start to goal (heading along it) whose two shortest
    Dubins legs total a length in ``[lo_m, hi_m]``, the shortest such: for the short,
    nearly straight extensions a loiter cannot give (leaving the circle commits to a turn)."""
    a = np.asarray(start[:2], dtype=float)
    b = np.asarray(goal[:2], dtype=float)
    d = b - a
    dist = float(np.hypot(*d))
    head = math.atan2(d[1], d[0]) if dist > 1e-9 else float(goal[2])
    u = np.array([math.cos(head), math.sin(head)])
    nrm = np.array([-u[1], u[0]])
    reach = max(hi_m / 2.0, r_m)
    ys = np.concatenate(
        [
            np.linspace(reach / VIA_OFFSETS, reach, VIA_OFFSETS),
            -np.linspace(reach / VIA_OFFSETS, reach, VIA_OFFSETS),
        ]
    )
    vias = np.array([[*(a + fx * d + y * nrm), head] for fx in VIA_FRACTIONS for y in ys])
    m = len(vias)
    leg1 = batch(np.broadcast_to(np.asarray(start, dtype=float), (m, 3)), vias, r_m).best_length_m
    leg2 = batch(vias, np.broadcast_to(np.asarray(goal, dtype=float), (m, 3)), r_m).best_length_m
    total = leg1 + leg2
    ok = np.isfinite(total) & (total >= lo_m - 1e-9) & (total <= hi_m + 1e-9)
    if not ok.any():
        return None
    k = int(np.argmin(np.where(ok, total, np.inf)))
    return (float(vias[k, 0]), float(vias[k, 1]), float(vias[k, 2])), float(total[k])


def _vehicle_path(start: Pose, goal: Pose, turn: int, r_m: float, theta: float, word: str) -> Path:
    """Loiter ``theta`` on the start circle, then Dubins ``word`` to the goal."""
    p = loiter_poses(np.asarray(start, dtype=float), turn, r_m, theta)
    tail = word_path((float(p[0]), float(p[1]), float(p[2])), goal, word, r_m)
    assert tail is not None  # the word's length was finite at this angle
    if theta <= 0.0:
        return tail
    arc = Segment("L" if turn > 0 else "R", r_m * theta, r_m)
    return Path(start, (arc, *tail.segments), f"loiter-{arc.kind}|{tail.word}")


def closest_approach(
    paths: list[Path], speeds_mps: ArrayLike, t_end_s: float, dt_s: float = SEPARATION_DT_S
) -> tuple[float, tuple[int, int], float]:
    """Smallest distance between any two vehicles flying ``paths`` at ``speeds_mps`` over
    ``[0, t_end_s]`` (sampled every ``dt_s``), the pair and when."""
    t = _times(t_end_s, dt_s)
    v = np.asarray(speeds_mps, dtype=float)
    pos = np.stack([p.pose_at(v[i] * t)[:, :2] for i, p in enumerate(paths)], axis=1)
    return _closest(pos, t)


def plan_rendezvous(
    starts: ArrayLike,
    offsets_m: ArrayLike,
    heading_rad: float,
    v_min_mps: float,
    v_max_mps: float,
    omega_max_radps: float,
    c_mps: float,
    safety_m: float = 0.0,
    objective: str = "max",
    max_iterations: int = 40,
) -> RendezvousPlan:
    """Plan the rendezvous of ``starts`` (n, 3) into the shape ``offsets_m`` (n, 2, relative to
    the formation centre, already at ``heading_rad``). The rendezvous point lies ahead of the
    starts' centroid along ``heading_rad``, at the distance that gives the earliest ``T``."""
    s = np.asarray(starts, dtype=float)
    off = np.asarray(offsets_m, dtype=float)
    n = len(s)
    if s.ndim != 2 or s.shape[1] != 3 or off.shape != (n, 2) or n < 1:
        raise InputError(
            expected("starts/offsets_m", "(n, 3) poses and (n, 2) offsets", (s.shape, off.shape))
        )
    if not (np.isfinite(s).all() and np.isfinite(off).all()):
        raise InputError(expected("starts/offsets_m", "finite numbers", "non-finite values"))
    if not 0.0 < v_min_mps <= v_max_mps or omega_max_radps <= 0.0:
        raise InputError(
            expected(
                "limits", "0 < v_min <= v_max and omega_max > 0", (v_min_mps, v_max_mps, omega_max_radps)
            )
        )
    r = v_max_mps / (TURN_HEADROOM * omega_max_radps)
    u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    centroid = s[:, :2].mean(axis=0)
    off = off - off.mean(axis=0)
    starts_t = [(float(x), float(y), float(p)) for x, y, p in s]
    candidates = []
    for dist in np.linspace(0.0, 4.0 * r, 9):
        centre_d = centroid + dist * u
        slots_d = np.column_stack([centre_d + off, np.full(n, heading_rad)])
        cost = batch(np.repeat(s, n, axis=0), np.tile(slots_d, (n, 1)), r).best_length_m.reshape(n, n)
        cols_d = assign(cost, objective)
        t_min_d = max(float(cost[np.arange(n), cols_d].max()) / v_max_mps, 1e-6)
        # the earliest T every vehicle can fly: a short, nearly straight path cannot be made a
        # little longer under the turn radius (no curvature-bounded path has such a length), so
        # a vehicle close ahead of its slot may need T to grow until a whole loop fits its window
        t_d = t_min_d
        for _ in range(max_iterations):
            goals_d = [tuple(float(x) for x in slots_d[cols_d[i]]) for i in range(n)]
            if all(_one(starts_t[i], goals_d[i], 1, 0.0, r, t_d, v_min_mps, v_max_mps) for i in range(n)):
                break
            t_d *= 1.02
        key = (t_d, float(cost[np.arange(n), cols_d].sum()))
        candidates.append((key, centre_d, slots_d, cols_d, t_min_d))
    candidates.sort(key=lambda c: c[0])
    # the earliest rendezvous point whose legs can be made to keep the safety distance (local
    # changes first: loiter directions, longer legs, a later T); if none can, the plan with the
    # largest closest approach, said by ``min_separation_m``
    chosen = None
    for k_c, ((t_d, _), centre_d, slots_d, cols_d, t_min_d) in enumerate(candidates[: 1 + EXTRA_CANDIDATES]):
        goals = [tuple(float(x) for x in slots_d[cols_d[i]]) for i in range(n)]
        budget = max_iterations if k_c == 0 else max(4, max_iterations // 4)  # bounded planning time
        got = _deconflict(starts_t, goals, r, t_d, v_min_mps, v_max_mps, safety_m, budget)
        if got is None:
            continue
        if chosen is None or got[2] > chosen[0][2]:
            chosen = (got, centre_d, slots_d, cols_d, t_min_d)
        if got[2] >= safety_m:
            chosen = (got, centre_d, slots_d, cols_d, t_min_d)
            break
    if chosen is None:
        raise InputError(expected("rendezvous", "a feasible plan", "none within the iterations"))
    (t_s, built, sep, pair, when), centre, slots, cols, t_min = chosen
    vehicles = tuple(dataclasses.replace(b, slot=int(cols[i])) for i, b in enumerate(built))
    return RendezvousPlan(
        t_s=float(t_s),
        t_min_s=float(t_min),
        leader=(float(centre[0]), float(centre[1]), float(heading_rad)),
        c_mps=float(c_mps),
        radius_m=float(r),
        slot_poses=slots[cols],
        vehicles=vehicles,
        min_separation_m=float(sep),
        closest_pair=(int(pair[0]), int(pair[1])),
        closest_t_s=float(when),
        safety_m=float(safety_m),
    )


def _deconflict(
    starts_t: list[Pose],
    goals: list[Pose],
    r: float,
    t_s: float,
    v_min_mps: float,
    v_max_mps: float,
    safety_m: float,
    max_iterations: int,
) -> tuple[float, list[VehiclePlan], float, tuple[int, int], float] | None:
    """Legs from ``starts_t`` to ``goals`` in ``T = t_s`` (or a little later) whose closest
    approach keeps ``safety_m`` if local changes find one: for the closest pair, the other
    loiter direction or a longer, faster leg for either vehicle; when nothing local helps,
    everyone a little later. Returns the best ``(T, legs, closest, pair, when)`` seen."""
    n = len(starts_t)
    turns = np.ones(n, dtype=np.int64)
    stretch = np.zeros(n)
    best_plan: tuple | None = None
    for _ in range(max_iterations):
        built = [
            _one(starts_t[i], goals[i], int(turns[i]), stretch[i], r, t_s, v_min_mps, v_max_mps)
            for i in range(n)
        ]
        if any(b is None for b in built):  # a length jumped past a speed window: a little later
            t_s *= 1.02
            continue
        turns = np.array([b.turn for b in built], dtype=np.int64)
        times = _times(t_s)
        pos = np.stack([b.path.pose_at(b.speed_mps * times)[:, :2] for b in built], axis=1)
        sep, pair, when = _closest(pos, times)
        if best_plan is None or sep > best_plan[2]:
            best_plan = (t_s, built, sep, pair, when)
        if sep >= safety_m:
            break
        option, best_m = None, sep + 1e-6
        for k in pair:
            others = np.delete(pos, k, axis=1)
            for d in (int(turns[k]), -int(turns[k])):
                for lam in STRETCHES:
                    b = _one(starts_t[k], goals[k], d, lam, r, t_s, v_min_mps, v_max_mps, strict=True)
                    if b is None:
                        continue
                    pk = b.path.pose_at(b.speed_mps * times)[:, :2]
                    m = float(np.min(np.linalg.norm(others - pk[:, None, :], axis=2)))
                    if m > best_m:
                        option, best_m = (k, d, lam), m
        if option is None:
            t_s *= 1.03  # nothing local helps: everyone a little later (every loiter changes)
        else:
            k, d, lam = option
            turns[k], stretch[k] = d, lam
    return best_plan


def _times(t_end_s: float, dt_s: float = SEPARATION_DT_S) -> NDArray[np.float64]:
    return np.append(np.arange(0.0, t_end_s, dt_s), t_end_s)


def _closest(pos: NDArray[np.float64], times: NDArray[np.float64]) -> tuple[float, tuple[int, int], float]:
    """Closest approach over samples ``pos`` (K, n, 2): distance, pair, time (a k-d tree per sample)."""
    if pos.shape[1] < 2:
        return math.inf, (0, 0), 0.0
    best, pair, when = math.inf, (0, 1), 0.0
    for k in range(len(times)):
        d, idx = cKDTree(pos[k]).query(pos[k], k=2)
        i = int(np.argmin(d[:, 1]))
        if d[i, 1] < best:
            j = int(idx[i, 1])
            best, pair, when = float(d[i, 1]), (min(i, j), max(i, j)), float(times[k])
    return best, pair, when


def _one(
    start: Pose,
    goal: Pose,
    turn: int,
    stretch: float,
    r: float,
    t_s: float,
    v_min: float,
    v_max: float,
    strict: bool = False,
) -> VehiclePlan | None:
    """One vehicle's path with a length in its window ``[v_min T, v_max T]``, at least
    ``stretch`` of the way up it (slot not set): a loiter, the preferred direction first (only
    it if ``strict``), else a via pose; None if there is none at this ``T``."""
    lo, hi = v_min * t_s, v_max * t_s
    target = lo + stretch * (hi - lo)
    for d in (turn,) if strict else (turn, -turn):
        sol = _solve_theta(start, goal, d, r, target, hi)
        if sol is not None:
            theta, word, length = sol
            return VehiclePlan(-1, _vehicle_path(start, goal, d, r, theta, word), length / t_s, theta, d)
    via = _solve_via(start, goal, r, target, hi)
    if via is not None:
        pose, length = via
        path = shortest(start, pose, r).then(shortest(pose, goal, r))
        return VehiclePlan(
            -1, Path(path.start, path.segments, f"via|{path.word}"), length / t_s, 0.0, turn, pose
        )
    return None
