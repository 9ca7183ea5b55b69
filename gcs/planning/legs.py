"""Rendezvous legs as arrays (pure): every curvature-bounded path of a prescribed length that a
vehicle could fly to its slot, many vehicles and many candidates at once.

A leg is a loiter of ``theta`` on the start circle followed by one of the six Dubins words to the
slot (or, where no loiter fits the speed window, two shortest paths through a via pose), flown
along a piecewise-linear arc-length profile ``s(t)`` that ends at the path's length at ``T``.
Geometry is held as segment turn signs (+1 left, -1 right, 0 straight) and lengths, all arcs of
one radius, so positions of thousands of candidate legs are sampled in a few numpy calls; a
:class:`~gcs.planning.dubins.Path` is built only for the legs finally flown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs.planning.dubins import TWO_PI, WORDS, Path, Segment, batch

GRID = 32  # loiter angles sampled per turn (the speed window is far wider than one step)
SEGMENTS = 7  # loiter + word: 4; via: up to 6; padded with empty straight segments
TURNS = (1, -1)  # loiter directions, in table order
_WORD_SIGNS = np.array([[{"L": 1, "R": -1, "S": 0}[c] for c in w] for w in WORDS])  # (6, 3)


@dataclass(frozen=True)
class LoiterTable:
    """For n (start, goal) pairs and both loiter directions: the total length of every word after
    each sampled loiter angle. ``base`` (n, 2, G, 6) is ``r theta + L_word`` (inf where a word does
    not exist), ``words`` (n, 2, G, 6, 3) the word's segment lengths."""

    theta_rad: NDArray[np.float64]  # (G,)
    base_m: NDArray[np.float64]
    words_m: NDArray[np.float64]
    radius_m: float

    @property
    def shortest_m(self) -> NDArray[np.float64]:
        """Shortest Dubins length of each pair (no loiter), shape (n,)."""
        return self.base_m[:, 0, 0, :].min(axis=1)


def loiter_poses(
    start: NDArray[np.float64], turn: NDArray | int, r_m: float, theta: NDArray | float
) -> NDArray:
    """Poses after turning ``theta`` (rad) on the start circle of radius ``r_m`` in direction
    ``turn`` (+1 left, -1 right); ``start`` (..., 3), broadcast with ``turn`` and ``theta``."""
    x0, y0, p0 = start[..., 0], start[..., 1], start[..., 2]
    d = np.asarray(turn, dtype=float)
    psi = p0 + d * np.asarray(theta, dtype=float)
    return np.stack(
        [x0 + d * r_m * (np.sin(psi) - np.sin(p0)), y0 - d * r_m * (np.cos(psi) - np.cos(p0)), psi], axis=-1
    )


def loiter_table(starts: NDArray[np.float64], goals: NDArray[np.float64], r_m: float) -> LoiterTable:
    """One batch Dubins call for all ``n x 2 x GRID`` loiter end poses to their goals."""
    n = len(starts)
    th = np.linspace(0.0, TWO_PI, GRID, endpoint=False)
    turns = np.array(TURNS, dtype=float)
    poses = loiter_poses(starts[:, None, None, :], turns[None, :, None], r_m, th[None, None, :])
    goals_b = np.broadcast_to(goals[:, None, None, :], poses.shape)
    res = batch(poses.reshape(-1, 3), goals_b.reshape(-1, 3), r_m)
    base = r_m * th[None, None, :, None] + res.lengths_m.reshape(n, 2, GRID, 6)
    return LoiterTable(th, base, res.segment_lengths_m.reshape(n, 2, GRID, 6, 3), r_m)


@dataclass(frozen=True)
class Geometry:
    """Candidate leg geometries, flattened: candidate ``k`` belongs to vehicle ``owner[k]``."""

    owner: NDArray[np.int64]  # (M,)
    signs: NDArray[np.float64]  # (M, SEGMENTS)
    lengths_m: NDArray[np.float64]  # (M, SEGMENTS)
    turn: NDArray[np.int64]  # loiter direction (+1/-1; via legs: 0)
    loiter_rad: NDArray[np.float64]  # loiter angle before the word (via legs: 0)
    word: NDArray[np.int64]  # index into WORDS (via legs: -1)
    rank: NDArray[np.float64]  # preference: smaller first (least stretch, preferred direction)

    @property
    def total_m(self) -> NDArray[np.float64]:
        return self.lengths_m.sum(axis=1)


def pick_loiters(
    table: LoiterTable, lo_m: NDArray[np.float64], hi_m: NDArray[np.float64], stretches: tuple[float, ...]
) -> Geometry:
    """For every vehicle, direction and stretch ``lam``: the shortest loiter + word whose total
    lies in ``[lo + lam (hi - lo), hi]`` (then the least loiter), as geometries. A word's length
    after the loiter repeats ``2 pi r`` further per extra full turn, so full turns are added where
    the window lies beyond one turn. Combinations with no such length are left out."""
    r = table.radius_m
    n = table.base_m.shape[0]
    lam = np.asarray(stretches, dtype=float)
    target = lo_m[:, None] + lam[None, :] * (hi_m - lo_m)[:, None]  # (n, S)
    base = table.base_m[:, :, None, :, :]  # (n, 2, 1, G, 6)
    tgt = target[:, None, :, None, None]
    k = np.maximum(0.0, np.ceil((tgt - base) / (TWO_PI * r) - 1e-12))
    total = base + k * TWO_PI * r  # (n, 2, S, G, 6)
    ok = np.isfinite(total) & (total <= hi_m[:, None, None, None, None] + 1e-9) & (total >= tgt - 1e-9)
    score = np.where(ok, total, np.inf).reshape(n, 2, len(lam), -1)
    flat = np.argmin(score, axis=3)  # (n, 2, S): shortest, and for ties the first (least loiter)
    best = np.take_along_axis(score, flat[..., None], axis=3)[..., 0]
    g, w = np.unravel_index(flat, (GRID, 6))
    kk = np.take_along_axis(k.reshape(n, 2, len(lam), -1), flat[..., None], axis=3)[..., 0]
    ii, dd, ss = np.nonzero(np.isfinite(best))
    gi, wi = g[ii, dd, ss], w[ii, dd, ss]
    theta = table.theta_rad[gi] + kk[ii, dd, ss] * TWO_PI
    turn = np.array(TURNS)[dd]
    word_len = table.words_m[ii, dd, gi, wi]  # (M, 3)
    signs = np.zeros((len(ii), SEGMENTS))
    lengths = np.zeros((len(ii), SEGMENTS))
    signs[:, 0] = turn
    lengths[:, 0] = r * theta
    signs[:, 1:4] = _WORD_SIGNS[wi]
    lengths[:, 1:4] = word_len
    # preference: least stretch first, then the direction whose shortest loiter is shorter
    pref = np.argmin(best[:, :, 0] if len(lam) else np.zeros((n, 2)), axis=1)  # (n,)
    rank = ss * 2.0 + (dd != pref[ii])
    return Geometry(
        ii.astype(np.int64), signs, lengths, turn.astype(np.int64), theta, wi.astype(np.int64), rank
    )


def loiter_feasible(
    table: LoiterTable, lo_m: NDArray[np.float64], hi_m: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Whether each vehicle has some loiter + word (full turns added) of a total length in
    ``[lo, hi]``: :func:`pick_loiters` at stretch 0 finds a geometry for it, shape (n,)."""
    r = table.radius_m
    n = table.base_m.shape[0]
    base = table.base_m.reshape(n, -1)
    lo, hi = lo_m[:, None], hi_m[:, None]
    k = np.maximum(0.0, np.ceil((lo - base) / (TWO_PI * r) - 1e-12))
    total = base + k * TWO_PI * r
    return (np.isfinite(total) & (total <= hi + 1e-9) & (total >= lo - 1e-9)).any(axis=1)


def from_paths(owner: list[int], paths: list[Path], rank: float) -> Geometry:
    """Geometries of ready-made paths (via legs), all arcs of the table's radius."""
    m = len(paths)
    signs = np.zeros((m, SEGMENTS))
    lengths = np.zeros((m, SEGMENTS))
    for k, p in enumerate(paths):
        for j, seg in enumerate(p.segments):
            signs[k, j] = seg.turn
            lengths[k, j] = seg.length_m
    return Geometry(
        np.asarray(owner, dtype=np.int64),
        signs,
        lengths,
        np.zeros(m, dtype=np.int64),
        np.zeros(m),
        np.full(m, -1, dtype=np.int64),
        np.full(m, rank),
    )


def concat(parts: list[Geometry]) -> Geometry:
    return Geometry(*(np.concatenate([getattr(p, f) for p in parts]) for f in Geometry.__dataclass_fields__))


def take(g: Geometry, idx: NDArray[np.int64]) -> Geometry:
    return Geometry(*(getattr(g, f)[idx] for f in Geometry.__dataclass_fields__))


def to_path(start: tuple[float, float, float], g: Geometry, k: int, r_m: float) -> Path:
    """The :class:`Path` of candidate ``k`` (empty segments dropped)."""
    segs = tuple(
        Segment("S" if s == 0 else ("L" if s > 0 else "R"), float(ln), float("inf") if s == 0 else r_m)
        for s, ln in zip(g.signs[k], g.lengths_m[k], strict=True)
        if ln > 0.0
    )
    if g.word[k] >= 0:
        name = WORDS[int(g.word[k])]
        name = f"loiter-{'L' if g.turn[k] > 0 else 'R'}|{name}" if g.loiter_rad[k] > 0 else name
    else:
        name = "via"
    return Path(start, segs, name)


def sample(
    starts: NDArray[np.float64], g: Geometry, r_m: float, s_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Positions (M, Q, 2) of candidates ``g`` from their owners' ``starts`` at arc lengths
    ``s_m`` (M, Q) (clipped to each path)."""
    m = len(g.owner)
    s = np.clip(s_m, 0.0, g.total_m[:, None])
    cum = np.cumsum(g.lengths_m, axis=1)
    poses = np.empty((m, SEGMENTS, 3))  # pose at the start of each segment
    p = starts[g.owner].astype(float)
    for j in range(SEGMENTS):
        poses[:, j] = p
        p = advance(p, g.signs[:, j], g.lengths_m[:, j], r_m)
    idx = np.minimum((s[:, :, None] > cum[:, None, :]).sum(axis=2), SEGMENTS - 1)  # (M, Q)
    rows = np.arange(m)[:, None]
    offset = (cum - g.lengths_m)[rows, idx]
    at = advance(poses[rows, idx], g.signs[rows, idx], s - offset, r_m)
    return at[..., :2]


def advance(p: NDArray, sign: NDArray, ds: NDArray, r_m: float) -> NDArray:
    """Poses after ``ds`` along an arc of radius ``r_m`` turning ``sign`` (0: a straight line)."""
    x, y, psi = p[..., 0], p[..., 1], p[..., 2]
    turn = sign != 0
    d = np.where(turn, sign, 1.0)
    psi1 = np.where(turn, psi + d * ds / r_m, psi)
    x1 = np.where(turn, x + d * r_m * (np.sin(psi1) - np.sin(psi)), x + ds * np.cos(psi))
    y1 = np.where(turn, y - d * r_m * (np.cos(psi1) - np.cos(psi)), y + ds * np.sin(psi))
    return np.stack([x1, y1, psi1], axis=-1)


# ----------------------------------------------------------------------------- timing

# two-piece speed profiles, (knot at this fraction of T, share of the available speed change in
# the first piece): the same path reached at the same T, passing any point earlier or later
PROFILES: tuple[tuple[float, float], ...] = (
    (0.5, 0.0),
    (0.5, 1.0),
    (0.5, -1.0),
    (0.25, 1.0),
    (0.25, -1.0),
    (0.75, 1.0),
    (0.75, -1.0),
    (0.5, 0.5),
    (0.5, -0.5),
)


def profile_knots(
    length_m: NDArray[np.float64], t_s: float, v_min_mps: float, v_max_mps: float, profiles: tuple
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Knot ``(t_a, s_a)`` of each two-piece profile for legs of ``length_m`` (M,) flown in ``T``:
    first ``v1 = L/T + delta`` until ``t_a``, then the speed that ends at ``L`` at ``T``; both
    within ``[v_min, v_max]``. Shapes (M, P)."""
    L = length_m[:, None]
    vbar = L / t_s
    frac = np.array([p[0] for p in profiles])[None, :]
    share = np.array([p[1] for p in profiles])[None, :]
    ratio = (1.0 - frac) / frac
    up = np.minimum(v_max_mps - vbar, (vbar - v_min_mps) * ratio)
    down = np.minimum(vbar - v_min_mps, (v_max_mps - vbar) * ratio)
    delta = np.where(share >= 0, share * np.maximum(up, 0.0), share * np.maximum(down, 0.0))
    t_a = frac * t_s
    return np.broadcast_to(t_a, delta.shape).copy(), (vbar + delta) * t_a


def progress(
    length_m: NDArray[np.float64], t_s: float, knot_t: NDArray, knot_s: NDArray, times: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Arc length at ``times`` (K,) along legs with one knot each, shape (..., K)."""
    L, ta, sa = (np.asarray(a, dtype=float)[..., None] for a in (length_m, knot_t, knot_s))
    first = sa / np.maximum(ta, 1e-12) * times
    second = sa + (L - sa) / np.maximum(t_s - ta, 1e-12) * (times - ta)
    return np.where(times <= ta, first, second)
