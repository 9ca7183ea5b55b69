"""Time-coordinated Dubins rendezvous: assemble a formation from wherever the vehicles are
(pure; beyond the paper, whose scenarios start near the shape).

A virtual leader is at a rendezvous pose at time ``T`` and from then on flies at ``c`` along
the formation's heading; slot ``j``'s pose at ``T`` is the leader's pose plus the nominal
offset ``j``. Which vehicle takes which slot minimises the longest (then the total) Dubins
length, with :func:`scipy.optimize.linear_sum_assignment` on the n x n cost matrix of the batch
solver. ``T`` follows from the longest assigned path flown at the highest planning speed; each
vehicle then gets a curvature-bounded path whose length it flies in exactly ``T`` within
``[v_min, v_max]``: a loiter of ``theta`` on its start circle, then a Dubins word to its slot
(:mod:`gcs.planning.legs`).

Why such a path exists: the length ``f(theta) = R theta + L(pose(theta))`` never decreases
with ``theta`` (going on around the circle is one way to reach the slot from an earlier point
of it), and ``f(theta + 2 pi) = f(theta) + 2 pi R``; where ``f`` jumps over the whole speed
window the other direction, another word, a via pose or a slightly later ``T`` is taken.

Separation is planned for every pair (:mod:`gcs.planning.separation`): the vehicles in a
conflict are re-planned one by one, the least free first (the one whose shortest path leaves
the least of its speed window), each choosing among its candidate legs (either loiter
direction, longer paths, two-piece speed profiles that pass the same points earlier or later)
the first, in order of preference, that keeps ``safety (1 + margin)`` from every vehicle already
fixed. If none does, ``T`` grows, then the next rendezvous points are tried.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching
from scipy.spatial import cKDTree

from gcs.errors import InputError, expected
from gcs.planning import legs as lg
from gcs.planning.dubins import (
    TWO_PI,
    Path,
    Pose,
    Segment,
    _shortest_lengths,
    length_matrix,
    length_pairs,
    shortest,
)
from gcs.planning.legs import loiter_poses
from gcs.planning.separation import (
    boxes,
    clearance,
    clearance_matrix,
    clearance_rows,
    closest,
    pair_minima,
)

TURN_HEADROOM = 0.9  # plan arcs at 90 % of the turn-rate limit: the tracking law keeps the rest
# vehicles that bank to turn: each reversal between arcs takes a roll time the tracking law
# must make up (at 0.9 a J3Cub fell 40 m off its leg)
BANK_TURN_HEADROOM = 0.75
STRETCHES = (0.0, 0.2, 0.4, 0.6, 0.8, 0.95)  # where in its speed window a vehicle's length may lie
SEPARATION_DT_S = 0.5  # planned trajectories are sampled at this step (exact between samples)
SEPARATION_MARGIN = 0.1  # plan 10 % above the safety distance: what tracking may lose
REPAIR_PASSES = 3  # re-planning rounds over the vehicles still in conflict, per T
T_ATTEMPTS = 8  # later T tried (5 % each) when the rounds cannot clear every conflict
PAIR_REPAIRS = 20  # conflicts re-planned pair by pair, at most, per T
PAIR_OPTIONS = 60  # candidates per vehicle of a pair that keep clear of everyone else
MIN_CONFLICT_STEPS = 150  # vehicles re-planned by the min-conflicts search, at most, per T
CHUNK = 18  # candidate legs judged at once while re-planning one vehicle (two geometries' profiles)
EXTRA_CANDIDATES = 3  # later rendezvous points tried when the earliest cannot keep the safety distance
STAGE_STRETCHES = (1.0, 2.0, 3.0, 4.0)  # tried in turn until the legs keep the safety distance (1: direct)
THOROUGH_FROM = 3.0  # stretches below this get a short search (the next may not need one)
COMPRESSION_WINDOW = 0.8  # compression speeds use this share of the speed window
RENDEZVOUS_POINTS = 9  # rendezvous points on the heading line, 0 to 4 R ahead of the starts' centroid


@dataclass(frozen=True)
class VehiclePlan:
    """One vehicle's rendezvous: its slot, the path to the slot's pose at ``T``, its mean speed
    (path length / ``T``) and how it is flown: at that speed, or along a piecewise-linear arc
    length through ``knots`` ``(t_s, s_m)`` (speeds within the limits, ending at the path's
    length at ``T``)."""

    slot: int
    path: Path
    speed_mps: float
    loiter_rad: float  # the loiter on the start circle before the Dubins part (0: none)
    turn: int  # loiter direction: +1 left, -1 right (0: a via leg)
    knots: tuple[tuple[float, float], ...] = ()

    def progress(self, t_s: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Arc length and speed at ``t_s`` after the rendezvous start."""
        return leg_progress(self.path.length_m, self.speed_mps, self.knots, t_s)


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
    stage_t_s: float = math.nan  # when the stretched stage is reached (= t_s without one)
    stage_stretch: float = 1.0  # the stage's stretch along the heading (1: legs end in the slots)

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
                out[i] = vp.path.pose_at(vp.progress(t_s)[0])[0]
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
            _, v[i], w[i] = leg_reference(vp.path, vp.speed_mps, t_s, vp.knots)
        return poses, v, w

    def trajectories(self, dt_s: float = SEPARATION_DT_S) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Sample times (K,) over ``[0, T]`` and planned positions (n, K, 2)."""
        t = _times(self.t_s, dt_s)
        pos = np.stack([vp.path.pose_at(vp.progress(t)[0])[:, :2] for vp in self.vehicles])
        return t, pos


def leg_progress(
    length_m: float, speed_mps: float, knots: tuple[tuple[float, float], ...], t_s: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Arc length and speed at ``t_s`` along a leg of ``length_m`` flown in ``length / speed``
    through ``knots`` (none: at a constant speed); held at the end after it."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    dur = length_m / speed_mps
    kt = np.array([0.0, *(k[0] for k in knots), dur])
    ks = np.array([0.0, *(k[1] for k in knots), length_m])
    s = np.interp(np.clip(t, 0.0, dur), kt, ks)
    piece = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
    v = np.diff(ks)[piece] / np.maximum(np.diff(kt)[piece], 1e-12)
    return s, v


def leg_reference(
    path: Path, speed_mps: float, t_s: float, knots: tuple[tuple[float, float], ...] = ()
) -> tuple[NDArray[np.float64], float, float]:
    """One vehicle's planned pose ``(x, y, psi)``, speed and turn rate ``t_s`` after the
    rendezvous start, flying ``path`` in ``length / speed_mps`` through ``knots`` (its end pose
    after the end)."""
    s, v = leg_progress(path.length_m, speed_mps, knots, t_s)
    s_m, v_mps = float(s[0]), float(v[0])
    return path.pose_at(s_m)[0], v_mps, v_mps * _curvature_at(path, s_m)


def _curvature_at(path: Path, s_m: float) -> float:
    offset = 0.0
    for seg in path.segments:
        if s_m <= offset + seg.length_m:
            return seg.curvature_per_m
        offset += seg.length_m
    return 0.0


def _f1(start: Pose, goal: Pose, turn: int, r_m: float, theta: float) -> float:
    """Loiter ``theta`` then the shortest Dubins length (scalar)."""
    p = loiter_poses(np.asarray(start, dtype=float), turn, r_m, theta)
    _, a, b, c = _shortest_lengths(float(p[0]), float(p[1]), float(p[2]), *goal, r_m, True)
    return r_m * theta + a + b + c


def bottleneck(cost: NDArray[np.float64]) -> float:
    """The smallest ``c`` such that every vehicle can take a slot at a cost of at most ``c``
    (square ``cost``): perfect matchings of the graph ``cost <= c`` (Hopcroft-Karp), searched
    up from the bound every row and every column must reach."""

    def perfect(thr: float) -> bool:
        m = maximum_bipartite_matching(csr_matrix(cost <= thr), perm_type="column")
        return bool((m >= 0).all())

    lo = float(max(cost.min(axis=1).max(), cost.min(axis=0).max()))
    if perfect(lo):
        return lo
    step = max(abs(lo) * 1e-3, 1e-9)
    hi = lo + step
    while not perfect(hi):  # lo stays infeasible, hi grows until feasible
        lo, step = hi, 2.0 * step
        hi = lo + step
    vals = np.unique(cost[(cost > lo) & (cost <= hi)])  # the answer is one of these
    a, b = 0, len(vals) - 1
    while a < b:
        mid = (a + b) // 2
        if perfect(float(vals[mid])):
            b = mid
        else:
            a = mid + 1
    return float(vals[a])


def assign(cost: NDArray[np.float64], objective: str = "max") -> NDArray[np.int64]:
    """Slot of each vehicle minimising the total cost (``"sum"``) or the largest cost first and
    then the total among those (``"max"``, a bottleneck assignment)."""
    if objective not in ("max", "sum", "sumsq"):
        raise InputError(expected("objective", "'max', 'sum' or 'sumsq'", objective))
    if objective in ("sum", "sumsq"):
        _, cols = linear_sum_assignment(cost if objective == "sum" else cost * cost)
        return cols.astype(np.int64)
    thr = bottleneck(cost)
    big = float(cost.max()) * 10.0 + 1.0
    _, cols = linear_sum_assignment(np.where(cost <= thr, cost, big))
    return cols.astype(np.int64)


VIA_FRACTIONS = (0.25, 0.5, 0.75)  # where along start -> goal a via pose may lie
VIA_OFFSETS = 48  # lateral offsets tried per fraction, each side


def _via_totals(
    start: Pose, goal: Pose, r_m: float, his_m: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The via poses :func:`_solve_via` tries for each upper length ``his_m`` (W,) and their two
    legs' total lengths: (W, V, 3) poses, (W, V) totals, one batch call for all windows."""
    a = np.asarray(start[:2], dtype=float)
    b = np.asarray(goal[:2], dtype=float)
    d = b - a
    dist = float(np.hypot(*d))
    head = math.atan2(d[1], d[0]) if dist > 1e-9 else float(goal[2])
    u = np.array([math.cos(head), math.sin(head)])
    nrm = np.array([-u[1], u[0]])
    fx = np.asarray(VIA_FRACTIONS)
    vias = []
    for hi in np.atleast_1d(his_m):
        reach = max(float(hi) / 2.0, r_m)
        ys = np.concatenate(
            [
                np.linspace(reach / VIA_OFFSETS, reach, VIA_OFFSETS),
                -np.linspace(reach / VIA_OFFSETS, reach, VIA_OFFSETS),
            ]
        )
        xy = (a + fx[:, None, None] * d + ys[None, :, None] * nrm).reshape(-1, 2)
        vias.append(np.column_stack([xy, np.full(len(xy), head)]))
    v = np.concatenate(vias)
    m = len(v)
    ends = np.broadcast_to(np.asarray([start, goal], dtype=float)[:, None, :], (2, m, 3)).reshape(-1, 3)
    legs = length_pairs(np.concatenate([ends[:m], v]), np.concatenate([v, ends[m:]]), r_m)
    w = len(vias)
    return v.reshape(w, -1, 3), (legs[:m] + legs[m:]).reshape(w, -1)  # start -> via, via -> goal


def _solve_via(start: Pose, goal: Pose, r_m: float, lo_m: float, hi_m: float) -> tuple[Pose, float] | None:
    """A via pose beside the line from start to goal (heading along it) whose two shortest
    Dubins legs total a length in ``[lo_m, hi_m]``, the shortest such: for the short,
    nearly straight extensions a loiter cannot give (leaving the circle commits to a turn)."""
    vias, totals = _via_totals(start, goal, r_m, np.array([hi_m]))
    total = totals[0]
    ok = np.isfinite(total) & (total >= lo_m - 1e-9) & (total <= hi_m + 1e-9)
    if not ok.any():
        return None
    k = int(np.argmin(np.where(ok, total, np.inf)))
    return (float(vias[0, k, 0]), float(vias[0, k, 1]), float(vias[0, k, 2])), float(total[k])


VIA_LOOKAHEAD = 2  # windows of the T search judged at once for one vehicle's via legs


def _geometries(
    table: lg.LoiterTable,
    starts: NDArray[np.float64],
    goals: NDArray[np.float64],
    t_s: float,
    v_min_mps: float,
    v_max_mps: float,
    stretches: tuple[float, ...] = STRETCHES,
) -> lg.Geometry | None:
    """Every vehicle's candidate leg geometries at ``T = t_s``: loiters at each stretch, and via
    legs for a vehicle no loiter serves; None if some vehicle has none at this ``T``."""
    n = len(starts)
    lo = np.full(n, v_min_mps * t_s)
    hi = np.full(n, v_max_mps * t_s)
    geo = lg.pick_loiters(table, lo, hi, stretches)
    missing = np.setdiff1d(np.arange(n), geo.owner)
    if len(missing) == 0:
        return geo
    owners, paths = [], []
    for i in missing:
        for lam in sorted({0.0, 0.5} & set(stretches)):
            st = tuple(float(x) for x in starts[i])
            gl = tuple(float(x) for x in goals[i])
            via = _solve_via(st, gl, table.radius_m, lo[i] + lam * (hi[i] - lo[i]), hi[i])  # type: ignore[arg-type]
            if via is not None:
                owners.append(int(i))
                paths.append(shortest(st, via[0], table.radius_m).then(shortest(via[0], gl, table.radius_m)))
        if not owners or owners[-1] != i:
            return None  # this vehicle has no leg at this T
    return lg.concat([geo, lg.from_paths(owners, paths, 0.0)])


@dataclass
class _Legs:
    """The legs chosen at one ``T``: per vehicle a geometry of ``geo`` and its speed knot."""

    t_s: float
    geo: lg.Geometry
    pick: NDArray[np.int64]  # (n,) geometry index
    knot_t: NDArray[np.float64]  # (n,)
    knot_s: NDArray[np.float64]
    constant: NDArray[np.bool_]  # (n,) flown at a constant speed (no knot)
    sep_m: float
    pair: tuple[int, int]
    when_s: float


def _deconflict(
    starts: NDArray[np.float64],
    goals: NDArray[np.float64],
    table: lg.LoiterTable,
    t_s: float,
    v_min_mps: float,
    v_max_mps: float,
    need_m: float,
    attempts: int = T_ATTEMPTS,
    thorough: bool = True,
) -> _Legs | None:
    """Legs in ``T = t_s`` (or a little later) whose closest approach keeps ``need_m`` if the
    re-planning rounds find them; else the best seen."""
    n = len(starts)
    r = table.radius_m
    shortest_m = table.shortest_m
    best: _Legs | None = None
    for _ in range(attempts):
        geo = _geometries(table, starts, goals, t_s, v_min_mps, v_max_mps)
        if geo is None:  # a length jumped past a speed window: a little later
            t_s *= 1.02
            continue
        times = _times(t_s)
        total = geo.total_m
        kt, ks = lg.profile_knots(total, t_s, v_min_mps, v_max_mps, lg.PROFILES)  # (M, P)
        npro = len(lg.PROFILES)
        # each vehicle's candidates in order of preference: geometry rank, then profile
        order = np.lexsort((geo.rank, geo.owner))
        first = np.searchsorted(geo.owner[order], np.arange(n))
        cands = np.split(order, first[1:])
        pick = np.array([c[0] for c in cands])
        prof = np.zeros(n, dtype=np.int64)
        pos = _positions(starts, geo, r, pick, prof, kt, ks, t_s, times)
        need = need_m
        reach = v_max_mps * SEPARATION_DT_S  # half the most a relative position moves per sample
        pm = pair_minima(pos, need, reach) if need > 0.0 else None
        # least free first: the share of the speed window its shortest path leaves unused
        freedom = (v_max_mps * t_s - shortest_m) / max((v_max_mps - v_min_mps) * t_s, 1e-9)
        for _round in range(REPAIR_PASSES):
            if pm is None or pm.min() >= need:
                break
            bad = np.flatnonzero((pm < need).any(axis=1))
            fixed = np.ones(n, dtype=bool)
            fixed[bad] = False
            box = boxes(pos)
            for i in bad[np.argsort(freedom[bad], kind="stable")]:
                ci = np.repeat(cands[i], npro)
                pi = np.tile(np.arange(npro), len(cands[i]))
                best_i = (-1.0, 0, pos[i])
                for a in range(0, len(ci), CHUNK):  # in order of preference: the first that clears
                    cpos = _positions(
                        starts, geo, r, ci[a : a + CHUNK], pi[a : a + CHUNK], kt, ks, t_s, times
                    )
                    clr = clearance(cpos, pos[fixed], need, reach, box[fixed])
                    k = int(np.argmax(clr >= need)) if (clr >= need).any() else int(np.argmax(clr))
                    if clr[k] > best_i[0]:
                        best_i = (float(clr[k]), a + k, cpos[k])
                    if clr[k] >= need:
                        break
                _, k, pos[i] = best_i
                pick[i], prof[i] = ci[k], pi[k]
                fixed[i] = True
                box[i] = boxes(pos[i : i + 1])[0]
            pm = pair_minima(pos, need, reach)
        search = _Search(pos, pick, prof, cands, npro, need, reach, (starts, geo, r, kt, ks, t_s, times))
        for step in (_repair_pairs, _min_conflicts):  # pair by pair, then the min-conflicts search
            if thorough and pm is not None and pm.min() < need:
                pm = step(pm, search)
        sep, pair, when = closest(pos, times)
        got = _Legs(
            t_s,
            geo,
            pick.copy(),
            kt[pick, prof],
            ks[pick, prof],
            np.array([lg.PROFILES[p][1] == 0.0 for p in prof]),
            sep,
            pair,
            when,
        )
        if best is None or got.sep_m > best.sep_m:
            best = got
        if sep >= need:
            return got
        t_s *= 1.05
    return best


@dataclass
class _Search:
    """The legs being chosen at one ``T``: every vehicle's positions, geometry and profile
    (changed in place), its candidates in order of preference, and how to sample them."""

    pos: NDArray[np.float64]  # (n, K, 2)
    pick: NDArray[np.int64]
    prof: NDArray[np.int64]
    cands: list[NDArray[np.int64]]
    npro: int
    need: float
    reach: float
    ctx: tuple  # (starts, geo, r, kt, ks, t_s, times) for _positions

    def options(self, k: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
        """Vehicle ``k``'s candidates (geometry, profile) in order of preference, and their positions."""
        ck = np.repeat(self.cands[k], self.npro)
        pk = np.tile(np.arange(self.npro), len(self.cands[k]))
        c = self.ctx
        return ck, pk, _positions(c[0], c[1], c[2], ck, pk, *c[3:])


def _min_conflicts(pm: NDArray[np.float64], st: _Search) -> NDArray[np.float64]:
    """Min-conflicts search over the vehicles still in conflict: one at a time (drawn with a
    fixed seed, never the one just moved) takes the candidate that conflicts with the fewest
    others (then the one farthest from them), even if that leaves a conflict for those others
    to resolve in turn; the state with the largest closest approach (then the fewest
    conflicts) is kept. Updates ``pos``, ``pick`` and ``prof`` in
    place; returns the pair minima."""
    pos, pick, prof, need, reach = st.pos, st.pick, st.prof, st.need, st.reach
    rng = np.random.default_rng(0)
    n = len(pos)
    box = boxes(pos)
    cand_pos: dict[int, tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]] = {}

    def score(m: NDArray[np.float64]) -> tuple[float, int]:  # larger is better
        return (min(float(m.min()), need), -int(np.triu(m < need, 1).sum()))

    best = (score(pm), pos.copy(), pick.copy(), prof.copy(), pm.copy())
    last = -1
    for _ in range(MIN_CONFLICT_STEPS):
        bad = np.flatnonzero((pm < need).any(axis=1))
        if len(bad) == 0:
            break
        pool = bad[bad != last] if len(bad) > 1 else bad
        i = int(rng.choice(pool))
        if i not in cand_pos:
            cand_pos[i] = st.options(i)
        ci, pi, cpos = cand_pos[i]
        rest = np.flatnonzero(np.arange(n) != i)
        d = clearance_matrix(cpos, pos[rest], need, reach, box[rest])  # (candidates, others)
        count = (d < need).sum(axis=1)
        worst = d.min(axis=1)
        k = int(np.lexsort((-worst, count))[0])
        pick[i], prof[i], pos[i] = ci[k], pi[k], cpos[k]
        pm[i, rest] = pm[rest, i] = d[k]
        box[i] = boxes(pos[i : i + 1])[0]
        last = i
        state = score(pm)
        if state > best[0]:
            best = (state, pos.copy(), pick.copy(), prof.copy(), pm.copy())
    _, pos[:], pick[:], prof[:], pm = best
    return pm


def _repair_pairs(pm: NDArray[np.float64], st: _Search) -> NDArray[np.float64]:
    """Re-plan the two vehicles of each remaining conflict together: of the candidates of each
    that keep ``need`` from everyone else, the most preferred pair that keeps it from each other.
    Updates ``pos``, ``pick`` and ``prof`` in place; returns the new pair minima."""
    pos, pick, prof, need, reach = st.pos, st.pick, st.prof, st.need, st.reach
    n = len(pos)
    tried: set[tuple[int, int]] = set()
    for _ in range(PAIR_REPAIRS):
        iu, ju = np.nonzero(np.triu(pm < need, 1))
        todo = [(int(i), int(j)) for i, j in zip(iu, ju, strict=True) if (int(i), int(j)) not in tried]
        if not todo:
            break
        i, j = min(todo, key=lambda ij: pm[ij])
        tried.add((i, j))
        rest = np.ones(n, dtype=bool)
        rest[[i, j]] = False
        opts = []
        for k in (i, j):
            ck, pk, cpos = st.options(k)
            ok = np.flatnonzero(clearance(cpos, pos[rest], need, reach) >= need)[:PAIR_OPTIONS]
            opts.append((ck[ok], pk[ok], cpos[ok]))
        (ci, pi, ai), (cj, pj, aj) = opts
        if len(ci) == 0 or len(cj) == 0:
            continue
        cross = np.stack([clearance(aj, ai[a : a + 1], need, reach) for a in range(len(ai))])  # (ai, aj)
        ok_a, ok_b = np.nonzero(cross >= need)
        if len(ok_a) == 0:
            continue
        best = int(np.argmin(ok_a + ok_b))  # the most preferred of both together
        a, b = int(ok_a[best]), int(ok_b[best])
        pick[i], prof[i], pos[i] = ci[a], pi[a], ai[a]
        pick[j], prof[j], pos[j] = cj[b], pj[b], aj[b]
        pm[i] = pm[:, i] = clearance_rows(pos, pos[i], need, reach)
        pm[j] = pm[:, j] = clearance_rows(pos, pos[j], need, reach)
        pm[i, i] = pm[j, j] = math.inf
    return pm


def _positions(
    starts: NDArray[np.float64],
    geo: lg.Geometry,
    r_m: float,
    gidx: NDArray[np.int64],
    pidx: NDArray[np.int64],
    kt: NDArray[np.float64],
    ks: NDArray[np.float64],
    t_s: float,
    times: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Positions (len(gidx), K, 2) of geometries ``gidx`` flown with profiles ``pidx``."""
    sub = lg.take(geo, gidx)
    s = lg.progress(sub.total_m, t_s, kt[gidx, pidx], ks[gidx, pidx], times)
    return lg.sample(starts, sub, r_m, s)


def closest_approach(
    paths: list[Path], speeds_mps: ArrayLike, t_end_s: float, dt_s: float = SEPARATION_DT_S
) -> tuple[float, tuple[int, int], float]:
    """Smallest distance between any two vehicles flying ``paths`` at constant ``speeds_mps``
    over ``[0, t_end_s]`` (sampled every ``dt_s``, exact between samples), the pair and when."""
    t = _times(t_end_s, dt_s)
    v = np.asarray(speeds_mps, dtype=float)
    pos = np.stack([p.pose_at(v[i] * t)[:, :2] for i, p in enumerate(paths)])
    return closest(pos, t)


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
    stretches: tuple[float, ...] | None = None,
    turn_fraction: float = TURN_HEADROOM,
) -> RendezvousPlan:
    """Plan the rendezvous of ``starts`` (n, 3) into the shape ``offsets_m`` (n, 2, relative to
    the formation centre, already at ``heading_rad``). The rendezvous point lies ahead of the
    starts' centroid along ``heading_rad``, at the distance that gives the earliest ``T``; the
    legs keep ``safety_m (1 + SEPARATION_MARGIN)`` between every pair where they can
    (``min_separation_m`` says what they keep). Arcs turn at ``turn_fraction`` of the
    turn-rate limit at ``v_max``: the tracking law keeps the rest to correct with."""
    s = np.asarray(starts, dtype=float)
    off = np.asarray(offsets_m, dtype=float)
    n = len(s)
    if s.ndim != 2 or s.shape[1] != 3 or off.shape != (n, 2) or n < 1:
        raise InputError(
            expected("starts/offsets_m", "(n, 3) poses and (n, 2) offsets", (s.shape, off.shape))
        )
    if not (np.isfinite(s).all() and np.isfinite(off).all()):
        raise InputError(expected("starts/offsets_m", "finite numbers", "non-finite values"))
    if not 0.0 < v_min_mps < v_max_mps or omega_max_radps <= 0.0:
        raise InputError(
            expected("limits", "0 < v_min < v_max and omega_max > 0", (v_min_mps, v_max_mps, omega_max_radps))
        )
    stretches = STAGE_STRETCHES if stretches is None else stretches
    if not stretches or any(not (math.isfinite(x) and x >= 1.0) for x in stretches):
        raise InputError(expected("stretches", "stage stretches >= 1", stretches))
    if not 0.0 < turn_fraction <= 1.0:
        raise InputError(expected("turn_fraction", "a fraction in (0, 1]", turn_fraction))
    r = v_max_mps / (turn_fraction * omega_max_radps)
    u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    nrm = np.array([-u[1], u[0]])
    off = off - off.mean(axis=0)
    along, across = off @ u, off @ nrm
    need = safety_m * (1.0 + SEPARATION_MARGIN)
    if need > 0.0 and n > 1:
        # starts already closer than that: no leg can undo it at t = 0, and the search for a
        # plan that does would run all its rounds (75 s for 16 vehicles). Keep at least what
        # the starts keep instead; the plan's closest approach says the rest
        d0 = float(cKDTree(s[:, :2]).query(s[:, :2], k=2)[0][:, 1].min())
        need = min(need, d0 - 1e-6)
    best = None
    for k_s, sigma in enumerate(stretches):
        tau, d_back, v_c = compression(along, sigma, c_mps, v_min_mps, v_max_mps)
        stage_off = np.outer(sigma * along - d_back, u) + np.outer(across, nrm)
        last = k_s == len(stretches) - 1 or sigma >= THOROUGH_FROM
        got = _plan_to_stage(
            s, stage_off, heading_rad, r, v_min_mps, v_max_mps, need, objective, max_iterations, last
        )
        if best is None or got[0].sep_m > best[0][0].sep_m:
            best = (got, sigma, tau, d_back, v_c)
        if got[0].sep_m >= need:
            break
    assert best is not None
    (legs, centre, cols, t_min), sigma, tau, d_back, v_c = best
    t_stage = legs.t_s
    leader = centre + c_mps * tau * u  # the stage (d_back behind the leader) was placed about it
    slots = np.column_stack([leader + off, np.full(n, heading_rad)])
    vehicles = []
    for i in range(n):
        k, j = int(legs.pick[i]), int(cols[i])
        path = lg.to_path(tuple(float(x) for x in s[i]), legs.geo, k, r)  # type: ignore[arg-type]
        knots: tuple[tuple[float, float], ...] = (
            () if legs.constant[i] else ((float(legs.knot_t[i]), float(legs.knot_s[i])),)
        )
        if tau > 0.0:  # then straight along the heading into the slot, at this slot's speed
            lead_m = path.length_m
            path = Path(path.start, (*path.segments, Segment("S", float(v_c[j] * tau))), f"{path.word}|S")
            knots = (*knots, (float(t_stage), float(lead_m)))
        vehicles.append(
            VehiclePlan(
                j,
                path,
                path.length_m / (t_stage + tau),
                float(legs.geo.loiter_rad[k]),
                int(legs.geo.turn[k]),
                knots,
            )
        )
    plan = RendezvousPlan(
        t_s=float(t_stage + tau),
        t_min_s=float(t_min + tau),
        leader=(float(leader[0]), float(leader[1]), float(heading_rad)),
        c_mps=float(c_mps),
        radius_m=float(r),
        slot_poses=slots[cols],
        vehicles=tuple(vehicles),
        min_separation_m=math.inf,
        closest_pair=(0, 0),
        closest_t_s=0.0,
        safety_m=float(safety_m),
        stage_t_s=float(t_stage),
        stage_stretch=float(sigma),
    )
    t, pos = plan.trajectories()  # the whole of [0, T], compression included: what is reported
    sep, pair, when = closest(pos, t)
    return dataclasses.replace(plan, min_separation_m=sep, closest_pair=pair, closest_t_s=when)


def compression(
    along_m: NDArray[np.float64], sigma: float, c_mps: float, v_min_mps: float, v_max_mps: float
) -> tuple[float, float, NDArray[np.float64]]:
    """The stage's compression into the formation: slots at along-track offsets ``along_m`` are
    reached from a stage stretched ``sigma`` times along the heading and ``d_back`` behind, every
    vehicle straight along the heading at its own constant speed for ``tau``. Returns ``(tau,
    d_back, speeds)``: the shortest ``tau`` whose speeds stay within ``COMPRESSION_WINDOW`` of the
    speed window around its middle (``sigma = 1``: no compression, ``tau = 0``). In the frame
    moving with the formation each vehicle goes straight from ``sigma x`` to ``x`` in the same
    time, so no two come closer than they are in the formation."""
    gain = (1.0 - sigma) * along_m  # relative move of each slot's vehicle, ahead positive
    lo, hi = float(gain.min()), float(gain.max())
    if sigma <= 1.0 or hi - lo <= 1e-9:
        return 0.0, 0.0, np.full(len(along_m), c_mps)
    tau = (hi - lo) / (COMPRESSION_WINDOW * (v_max_mps - v_min_mps))
    v_mid = 0.5 * (v_min_mps + v_max_mps)
    d_back = tau * (v_mid - c_mps) - 0.5 * (lo + hi)
    return tau, d_back, c_mps + (gain + d_back) / tau


def _plan_to_stage(
    s: NDArray[np.float64],
    off: NDArray[np.float64],
    heading_rad: float,
    r: float,
    v_min_mps: float,
    v_max_mps: float,
    need: float,
    objective: str,
    max_iterations: int,
    thorough: bool = True,
) -> tuple[_Legs, NDArray[np.float64], NDArray[np.int64], float]:
    """Legs from ``s`` into the shape ``off`` (centred) at the heading, at the earliest feasible
    time: ``(legs, centre, slot of each vehicle, earliest time)``."""
    n = len(s)
    u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    centroid = s[:, :2].mean(axis=0)
    # every rendezvous point's earliest time by its assignment alone (a lower bound of its T)
    pre = []
    for idx, dist in enumerate(np.linspace(0.0, 4.0 * r, RENDEZVOUS_POINTS)):
        centre_d = centroid + dist * u
        slots_d = np.column_stack([centre_d + off, np.full(n, heading_rad)])
        cost = length_matrix(s, slots_d, r)
        cols_d = None if objective == "max" else assign(cost, objective)
        worst = bottleneck(cost) if cols_d is None else float(cost[np.arange(n), cols_d].max())
        pre.append((max(worst / v_max_mps, 1e-6), idx, centre_d, slots_d, cost, cols_d))
    pre.sort(key=lambda c: (c[0], c[1]))

    def evaluate(item: tuple) -> tuple:
        t_min_d, idx, centre_d, slots_d, cost, cols_d = item
        cols_d = assign(cost, objective) if cols_d is None else cols_d
        goals_d = slots_d[cols_d]
        table = lg.loiter_table(s, goals_d, r)
        # the earliest T every vehicle can fly: a short, nearly straight path cannot be made a
        # little longer under the turn radius (no curvature-bounded path has such a length), so
        # a vehicle close ahead of its slot may need T to grow until a whole loop fits its window
        t_d = _earliest_t(table, s, goals_d, t_min_d, v_min_mps, v_max_mps, max_iterations)
        key = (t_d, float(cost[np.arange(n), cols_d].sum()), idx)
        return (key, centre_d, slots_d, cols_d, t_min_d, table)

    def ordered() -> Iterator[tuple]:
        """The points in order of (T, total length), each evaluated only once no point not yet
        evaluated can come before it (its T is at least its lower bound)."""
        heap: list[tuple] = []
        i = 0
        while i < len(pre) or heap:
            while i < len(pre) and (not heap or pre[i][0] <= heap[0][0][0]):
                heapq.heappush(heap, evaluate(pre[i]))
                i += 1
            yield heapq.heappop(heap)

    # the earliest rendezvous point whose legs keep the safety distance; if none does, the plan
    # with the largest closest approach
    chosen = None
    for k_c, ((t_d, _, _), centre_d, slots_d, cols_d, t_min_d, table) in enumerate(
        itertools.islice(ordered(), 1 + (EXTRA_CANDIDATES if thorough else 0))
    ):
        attempts = T_ATTEMPTS if k_c == 0 else max(2, T_ATTEMPTS // 4)  # bounded planning time
        attempts = attempts if thorough else 1
        got = _deconflict(s, slots_d[cols_d], table, t_d, v_min_mps, v_max_mps, need, attempts, thorough)
        if got is None:
            continue
        if chosen is None or got.sep_m > chosen[0].sep_m:
            chosen = (got, centre_d, cols_d, t_min_d)
        if got.sep_m >= need:
            break
    if chosen is None:
        raise InputError(expected("rendezvous", "a feasible plan", "none within the iterations"))
    return chosen


def _earliest_t(
    table: lg.LoiterTable,
    starts: NDArray[np.float64],
    goals: NDArray[np.float64],
    t_s: float,
    v_min_mps: float,
    v_max_mps: float,
    max_iterations: int,
) -> float:
    """From ``t_s`` on, 2 % at a time, the first ``T`` at which every vehicle has a leg
    (:func:`_geometries` at stretch 0 is not None): the loiters judged at once, a via leg
    looked for only for the vehicles no loiter serves, several steps of ``T`` in one call.

    At least ``max_iterations`` steps, and as many as reach the ``T`` at which every vehicle
    surely has a loiter: a speed window ``(v_max - v_min) T`` of a whole loop ``2 pi R``, with
    ``v_max T`` beyond its shortest path (starts near the slots have a small first ``T``, and
    a loop at v_min may take many times it)."""
    sure = max(TWO_PI * table.radius_m / (v_max_mps - v_min_mps), float(table.shortest_m.max()) / v_max_mps)
    steps = max(max_iterations, math.ceil(math.log(max(sure, t_s) / t_s) / math.log(1.02)) + 2)
    ts = [t_s]
    for _ in range(steps - 1):
        ts.append(ts[-1] * 1.02)
    via_ok: dict[tuple[int, int], bool] = {}

    def has_via(i: int, j: int) -> bool:
        if (i, j) not in via_ok:
            js = list(range(j, min(len(ts), j + VIA_LOOKAHEAD)))
            lo = np.array([v_min_mps * ts[x] for x in js])
            hi = np.array([v_max_mps * ts[x] for x in js])
            _, tot = _via_totals(tuple(starts[i]), tuple(goals[i]), table.radius_m, hi)  # type: ignore[arg-type]
            ok = (np.isfinite(tot) & (tot >= lo[:, None] - 1e-9) & (tot <= hi[:, None] + 1e-9)).any(axis=1)
            via_ok.update({(i, x): bool(o) for x, o in zip(js, ok, strict=True)})
        return via_ok[(i, j)]

    for j, t in enumerate(ts):
        lo, hi = v_min_mps * t, v_max_mps * t
        miss = np.flatnonzero(~lg.loiter_feasible(table, np.full(len(starts), lo), np.full(len(starts), hi)))
        if all(has_via(int(i), j) for i in miss):
            return t
    return ts[-1] * 1.02


def _times(t_end_s: float, dt_s: float = SEPARATION_DT_S) -> NDArray[np.float64]:
    return np.append(np.arange(0.0, t_end_s, dt_s), t_end_s)
