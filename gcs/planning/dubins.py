"""Closed-form Dubins paths (paper Sec. 4.3, Tables 1-2, Algorithm 1).

Poses are ``(x_m, y_m, psi_rad)`` in the paper's planar frame: ``psi`` counter-clockwise
from ``+x``. A left turn (``L``) is counter-clockwise, a right turn (``R``) clockwise.

The paper's four CSC words are built from the tangent of two turning circles; this
module uses one closed form for all four, valid also for unequal circle radii (which the
obstacle re-planner needs for an enlarged start or end arc): with circle centres ``S``
and ``F``, turn signs ``d_s``, ``d_f`` (+1 left, -1 right) and radii ``r_s``, ``r_f``,
the tangent direction ``t`` and straight length ``L`` solve
``F - S = L t + k n(t)`` with ``k = d_f r_f - d_s r_s`` and ``n(t)`` the left normal, so
``L = sqrt(|F - S|^2 - k^2)`` and ``t = (L I - k J)(F - S) / |F - S|^2``.
For equal radii this is the paper's ``theta_mn = 0`` (LSL, RSR) and
``theta_mn = arcsin(2R / len_SF)`` (LSR, RSL). The CCC words (LRL, RLR) make short,
tight queries right as well.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.errors import InputError, Shown, expected

try:  # the single query compiled (setup.py); the same numbers as the Python code below
    from gcs.planning import _dubins_c as _compiled
except ImportError:  # not built (no C compiler at install): the Python code
    _compiled = None
COMPILED = _compiled is not None  # which one this process uses (bench/bench_core.py says it)

TWO_PI = 2.0 * math.pi
_ANGLE_SNAP = 1e-10
_SNAP = TWO_PI - _ANGLE_SNAP
WORDS: tuple[str, ...] = ("LSL", "LSR", "RSR", "RSL", "RLR", "LRL")
CSC_WORDS: tuple[str, ...] = WORDS[:4]
_TURN = {"L": 1, "R": -1, "S": 0}

Pose = tuple[float, float, float]


def _sweep(delta_rad: float) -> float:
    """Angle in ``[0, 2 pi)``, with round-off next to ``2 pi`` snapped to 0."""
    d = delta_rad % TWO_PI
    return 0.0 if d > TWO_PI - _ANGLE_SNAP else d


def _sweep_fast(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angles in ``[0, 2 pi)`` (round-off next to ``2 pi`` snapped to 0), in place; floor, not
    the slower ``np.mod``."""
    d -= TWO_PI * np.floor(d * (1.0 / TWO_PI))
    d *= d <= TWO_PI - _ANGLE_SNAP  # a product, not a masked store (NaN stays NaN)
    return d


def as_pose(value: ArrayLike, field: str = "pose") -> Pose:
    """Validate a ``(x_m, y_m, psi_rad)`` triple of finite numbers."""
    if type(value) is tuple and len(value) == 3:  # the common case, checked in a few bytecodes
        x, y, p = value
        # x - x is 0 exactly for a finite float, NaN for inf and NaN
        if type(x) is float and type(y) is float and type(p) is float and x - x == y - y == p - p == 0.0:
            return value
    try:
        if isinstance(value, tuple | list) and len(value) == 3:
            x, y, p = float(value[0]), float(value[1]), float(value[2])
        else:
            arr = np.asarray(value, dtype=float).reshape(-1)
            if arr.shape != (3,):
                raise ValueError
            x, y, p = float(arr[0]), float(arr[1]), float(arr[2])
    except (TypeError, ValueError):
        raise InputError(expected(field, "three numbers (x_m, y_m, psi_rad)", value)) from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(p)):
        raise InputError(expected(field, "three finite numbers (x_m, y_m, psi_rad)", value))
    return (x, y, p)


def _check_radius(radius_m: float, field: str = "radius_m") -> float:
    if type(radius_m) is float and 0.0 < radius_m < math.inf:
        return radius_m
    try:
        r = float(radius_m)
    except (TypeError, ValueError):
        raise InputError(expected(field, "a positive finite number of metres", radius_m)) from None
    if not (math.isfinite(r) and r > 0.0):
        raise InputError(expected(field, "a positive finite number of metres", radius_m))
    return r


@dataclass(frozen=True, slots=True)
class Segment:
    """One piece of a path: ``kind`` is ``'L'``, ``'S'`` or ``'R'``; arcs carry a radius."""

    kind: str
    length_m: float
    radius_m: float = math.inf

    @property
    def turn(self) -> int:
        """+1 for a left (counter-clockwise) arc, -1 for right, 0 for straight."""
        return _TURN[self.kind]

    @property
    def curvature_per_m(self) -> float:
        """Signed curvature, positive counter-clockwise."""
        return 0.0 if self.kind == "S" else self.turn / self.radius_m


def advance(pose: Pose, segment: Segment, s_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Exact poses after travelling ``s_m`` (array) along ``segment`` from ``pose``; shape (N, 3)."""
    x0, y0, p0 = pose
    s = np.asarray(s_m, dtype=float)
    out = np.empty((s.size, 3))
    if segment.kind == "S":
        out[:, 0] = x0 + s * math.cos(p0)
        out[:, 1] = y0 + s * math.sin(p0)
        out[:, 2] = p0
        return out
    d, r = segment.turn, segment.radius_m
    psi = p0 + d * s / r
    out[:, 0] = x0 + d * r * (np.sin(psi) - math.sin(p0))
    out[:, 1] = y0 - d * r * (np.cos(psi) - math.cos(p0))
    out[:, 2] = psi
    return out


def _advance1(pose: Pose, segment: Segment, s_m: float) -> Pose:
    x0, y0, p0 = pose
    if segment.kind == "S":
        return (x0 + s_m * math.cos(p0), y0 + s_m * math.sin(p0), p0)
    d, r = segment.turn, segment.radius_m
    psi = p0 + d * s_m / r
    return (x0 + d * r * (math.sin(psi) - math.sin(p0)), y0 - d * r * (math.cos(psi) - math.cos(p0)), psi)


@dataclass(frozen=True)
class Path:
    """A curvature-bounded path: a start pose and a sequence of segments.

    Poses are exact anywhere along it (arcs are arcs, not polylines).
    """

    start: Pose
    segments: tuple[Segment, ...]
    word: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values: start pose, word, ``[kind, length_m, radius_m or None]`` segments."""
        return {
            "start": [float(x) for x in self.start],
            "word": self.word,
            "segments": [[g.kind, g.length_m, g.radius_m if g.kind != "S" else None] for g in self.segments],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Path:
        """The inverse of :meth:`to_dict`; KeyError, TypeError or ValueError on bad input."""
        start = tuple(float(x) for x in d["start"])
        if len(start) != 3 or not all(math.isfinite(x) for x in start):
            raise ValueError(f"path start: expected three finite numbers, got {d['start']!r}")
        segs = tuple(
            Segment(kind, float(ln), math.inf if r is None else float(r)) for kind, ln, r in d["segments"]
        )
        return cls(start, segs, str(d["word"]))  # type: ignore[arg-type]

    @cached_property
    def length_m(self) -> float:
        """Total length, the sum of the segment lengths."""
        return float(sum(seg.length_m for seg in self.segments))

    @cached_property
    def _layout(self) -> tuple[tuple[Pose, ...], NDArray[np.float64], NDArray[np.float64]]:
        """Each segment's start pose, its start and its end in arc length (computed once: a
        path is immutable, and the reference asks for poses every control tick)."""
        starts = [self.start]
        offsets, ends = [], []
        offset = 0.0
        for seg in self.segments:
            starts.append(_advance1(starts[-1], seg, seg.length_m))
            offsets.append(offset)
            ends.append(offset + seg.length_m)
            offset += seg.length_m
        return tuple(starts), np.array(offsets), np.array(ends)

    @property
    def segment_lengths_m(self) -> tuple[float, ...]:
        return tuple(seg.length_m for seg in self.segments)

    def segment_starts(self) -> list[Pose]:
        """Pose at the start of each segment, then the end pose (len = segments + 1)."""
        return list(self._layout[0])

    @property
    def end(self) -> Pose:
        return self.segment_starts()[-1]

    def pose_at(self, s_m: ArrayLike) -> NDArray[np.float64]:
        """Poses at arc lengths ``s_m`` (clipped to ``[0, length]``); shape (N, 3), psi unwrapped."""
        s = np.clip(np.atleast_1d(np.asarray(s_m, dtype=float)), 0.0, self.length_m)
        if not self.segments:
            return np.tile(np.asarray(self.start, dtype=float), (s.size, 1))
        starts, offsets, ends = self._layout
        # each length on the first segment that ends at or after it (the last takes the rest)
        k = np.minimum(np.searchsorted(ends, s, side="left"), len(self.segments) - 1)
        if s.size == 1:  # one query (the reference each tick): no masks
            j = int(k[0])
            return advance(starts[j], self.segments[j], s - offsets[j])
        out = np.empty((s.size, 3))
        for j in range(int(k.min()), int(k.max()) + 1):
            sel = k == j
            if sel.any():
                out[sel] = advance(starts[j], self.segments[j], s[sel] - offsets[j])
        return out

    def sample(self, spacing_m: float) -> NDArray[np.float64]:
        """Poses every ``spacing_m`` metres from start to end (end included); shape (N, 3)."""
        spacing = _check_radius(spacing_m, "spacing_m")
        n = max(1, math.ceil(self.length_m / spacing))
        return self.pose_at(np.linspace(0.0, self.length_m, n + 1))

    def then(self, other: Path) -> Path:
        """Concatenate ``other`` (which must start where this path ends)."""
        word = f"{self.word}|{other.word}" if self.word and other.word else self.word + other.word
        return Path(self.start, self.segments + other.segments, word)

    def translated(self, dx_m: float, dy_m: float) -> Path:
        x, y, p = self.start
        return Path((x + dx_m, y + dy_m, p), self.segments, self.word)


@dataclass(frozen=True)
class Candidate:
    """One Dubins word between two poses; ``path`` is None when the word is infeasible."""

    word: str
    path: Path | None

    @property
    def feasible(self) -> bool:
        return self.path is not None

    @property
    def length_m(self) -> float:
        return self.path.length_m if self.path is not None else math.inf


def _circle_centre(x: float, y: float, psi: float, turn: int, r: float) -> tuple[float, float]:
    return (x - turn * r * math.sin(psi), y + turn * r * math.cos(psi))


def _concentric(
    x0: float, y0: float, p0: float, x1: float, y1: float, p1: float, turn: int, r: float
) -> bool:
    """Whether the start and goal circles of ``turn`` are concentric by :func:`csc_lengths`' test
    (centres closer than 1e-9 m, in its world coordinates)."""
    sx, sy = _circle_centre(x0, y0, p0, turn, r)
    fx, fy = _circle_centre(x1, y1, p1, turn, r)
    dx, dy = fx - sx, fy - sy
    return dx * dx + dy * dy < 1e-18


def csc_lengths(
    start: Pose, goal: Pose, word: str, r_start_m: float, r_end_m: float
) -> tuple[float, float, float] | None:
    """Segment lengths of a CSC word with start/end circle radii; None if infeasible."""
    ds, df = _TURN[word[0]], _TURN[word[2]]
    x0, y0, p0 = start
    x1, y1, p1 = goal
    sx, sy = _circle_centre(x0, y0, p0, ds, r_start_m)
    fx, fy = _circle_centre(x1, y1, p1, df, r_end_m)
    dx, dy = fx - sx, fy - sy
    d2 = dx * dx + dy * dy
    k = df * r_end_m - ds * r_start_m
    l2sq = d2 - k * k
    if l2sq < 0.0:
        if l2sq < -1e-9 * max(1.0, d2):
            return None
        l2sq = 0.0
    straight = math.sqrt(l2sq)
    # concentric circles of equal signed radius: a single arc
    theta = p1 if d2 < 1e-18 else math.atan2(straight * dy - k * dx, straight * dx + k * dy)
    arc_s = r_start_m * _sweep(ds * (theta - p0))
    arc_f = r_end_m * _sweep(df * (p1 - theta))
    return (arc_s, straight, arc_f)


def _ccc_headings(phi: Any, alpha: Any, d_out: int) -> tuple[Any, Any]:
    """Headings at the two tangent points of a CCC word whose middle circle's centre lies at
    angle ``phi + alpha`` from the start circle's (``phi``: start to goal circle, ``cos alpha
    = d / 4R``). The three centres form an isosceles triangle (sides 2R, 2R, d), so the middle
    circle's centre sees the goal circle's at ``phi - alpha``: no trigonometry beyond ``phi``
    and ``alpha`` (floats or arrays)."""
    return phi + alpha + d_out * (math.pi / 2.0), phi - alpha - d_out * (math.pi / 2.0)


def ccc_lengths(start: Pose, goal: Pose, word: str, r_m: float) -> tuple[float, float, float] | None:
    """Segment lengths of the shorter of the two LRL (or RLR) solutions; None if infeasible."""
    d_out = _TURN[word[0]]
    x0, y0, p0 = start
    x1, y1, p1 = goal
    sx, sy = _circle_centre(x0, y0, p0, d_out, r_m)
    fx, fy = _circle_centre(x1, y1, p1, d_out, r_m)
    dx, dy = fx - sx, fy - sy
    d = math.hypot(dx, dy)
    if d > 4.0 * r_m or d < 1e-12:
        return None
    phi = math.atan2(dy, dx)
    alpha = math.acos(d / (4.0 * r_m))
    best: tuple[float, float, float] | None = None
    for sign in (1.0, -1.0):
        h1, h2 = _ccc_headings(phi, sign * alpha, d_out)
        lengths = (
            r_m * _sweep(d_out * (h1 - p0)),
            r_m * _sweep(-d_out * (h2 - h1)),
            r_m * _sweep(d_out * (p1 - h2)),
        )
        if best is None or sum(lengths) < sum(best):
            best = lengths
    return best


def word_path(
    start: Pose, goal: Pose, word: str, radius_m: float, r_end_m: float | None = None
) -> Path | None:
    """The path of one word (``r_end_m`` sets a different end-circle radius for CSC words)."""
    if word not in WORDS:
        raise InputError(expected("word", f"one of {', '.join(WORDS)}", word))
    r_end = radius_m if r_end_m is None else r_end_m
    if word in CSC_WORDS:
        lengths = csc_lengths(start, goal, word, radius_m, r_end)
        radii = (radius_m, math.inf, r_end)
    else:
        lengths = ccc_lengths(start, goal, word, radius_m)
        radii = (radius_m, radius_m, radius_m)
    if lengths is None:
        return None
    segs = tuple(Segment(kind, length, rad) for kind, length, rad in zip(word, lengths, radii, strict=True))
    return Path(start, segs, word)


def candidates(
    start: ArrayLike, goal: ArrayLike, radius_m: float, words: Sequence[str] = WORDS
) -> list[Candidate]:
    """Every requested word between two poses, feasible or not, in ``words`` order."""
    s, g, r = as_pose(start, "start"), as_pose(goal, "goal"), _check_radius(radius_m)
    return [Candidate(w, word_path(s, g, w, r)) for w in words]


def _shortest_lengths_py(
    x0: float, y0: float, p0: float, x1: float, y1: float, p1: float, r: float, ccc: bool
) -> tuple[int, float, float, float]:
    """Index into ``WORDS`` and segment lengths (metres) of the shortest word.

    The textbook closed forms in normalised coordinates (distance over radius, both headings
    from the line between the poses), with the trigonometry every word shares computed once:
    four sines and cosines, one arctangent per word pair (LSL with LRL, RSR with RLR), and the
    CCC words' middle arc taken longer than pi, as Dubins showed it is when a CCC word is
    shortest. :func:`batch` computes the same lengths in world coordinates."""
    dx, dy = x1 - x0, y1 - y0
    d = math.sqrt(dx * dx + dy * dy) / r
    phi = math.atan2(dy, dx)
    a = (p0 - phi) % TWO_PI
    b = (p1 - phi) % TWO_PI
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    # centres closer than 1e-9 m are concentric; near that bound the normalised distance and
    # :func:`csc_lengths`' world one round differently (a goal 1e-9 rad off: one said a full
    # circle, the other an arc of 1e-9), so there the world test decides, as for every other word
    near = 4e-18 / (r * r)
    # LSL: (X, Y) is the left circles' centre difference over r, in the frame of the line;
    # equal centres mean one arc, from heading a to heading b
    X, Y = d + sa - sb, cb - ca
    p2_lsl = X * X + Y * Y
    one_arc = p2_lsl < near and _concentric(x0, y0, p0, x1, y1, p1, 1, r)
    tl = b if one_arc else math.atan2(Y, X)
    t = (tl - a) % TWO_PI
    if t > _SNAP:
        t = 0.0
    q = (b - tl) % TWO_PI
    if q > _SNAP:
        q = 0.0
    p = math.sqrt(p2_lsl)
    best, bw, bt, bp, bq = t + p + q, 0, t, p, q
    # RSR
    X, Y = d - sa + sb, ca - cb
    p2_rsr = X * X + Y * Y
    one_arc = p2_rsr < near and _concentric(x0, y0, p0, x1, y1, p1, -1, r)
    tr = b if one_arc else math.atan2(Y, X)
    t = (a - tr) % TWO_PI
    if t > _SNAP:
        t = 0.0
    q = (tr - b) % TWO_PI
    if q > _SNAP:
        q = 0.0
    p = math.sqrt(p2_rsr)
    if t + p + q < best:
        best, bw, bt, bp, bq = t + p + q, 2, t, p, q
    # LSR and RSL: the straight is the tangent between circles whose centres are sqrt(X^2 + Y^2)
    # apart (tangent within round-off)
    for w, sgn in ((1, 1.0), (3, -1.0)):
        X, Y = d + sgn * (sa + sb), -sgn * (ca + cb)
        c2 = X * X + Y * Y
        p2 = c2 - 4.0
        if p2 < 0.0:
            if p2 < -1e-9 * max(1.0 / (r * r), c2):
                continue
            p2 = 0.0
        p = math.sqrt(p2)
        th = math.atan2(Y, X) - math.atan2(-2.0 * sgn, p)
        t = (sgn * (th - a)) % TWO_PI
        if t > _SNAP:
            t = 0.0
        q = (sgn * (th - b)) % TWO_PI
        if q > _SNAP:
            q = 0.0
        if t + p + q < best:
            best, bw, bt, bp, bq = t + p + q, w, t, p, q
    if ccc:
        # RLR and LRL on the RSR and LSL circles: their centres within 4 r (and apart)
        for w, c, t0, sgn in ((4, 1.0 - p2_rsr / 8.0, tr, -1.0), (5, 1.0 - p2_lsl / 8.0, tl, 1.0)):
            if not -1.0 <= c < 1.0:
                continue
            p = TWO_PI - math.acos(c)
            t = (sgn * (t0 - a) + 0.5 * p) % TWO_PI
            if t > _SNAP:
                t = 0.0
            q = (sgn * (b - a) - t + p) % TWO_PI
            if q > _SNAP:
                q = 0.0
            if t + p + q < best:
                best, bw, bt, bp, bq = t + p + q, w, t, p, q
    return bw, r * bt, r * bp, r * bq


# gcs/planning/_dubins_c.c is this function operation for operation (the same bits)
_shortest_lengths = _shortest_lengths_py if _compiled is None else _compiled.shortest_lengths


def shortest_word(
    start: ArrayLike, goal: ArrayLike, radius_m: float
) -> tuple[str, tuple[float, float, float]]:
    """Word and segment lengths of the shortest of the six words, without building a :class:`Path`."""
    if _compiled is not None:  # poses as tuples of three finite floats: checked and solved in C
        found = _compiled.shortest_word(start, goal, radius_m)
        if found is not None:
            return found
    s, g, r = as_pose(start, "start"), as_pose(goal, "goal"), _check_radius(radius_m)
    w, l1, l2, l3 = _shortest_lengths(*s, *g, r, True)
    return WORDS[w], (l1, l2, l3)


def shortest(start: ArrayLike, goal: ArrayLike, radius_m: float, words: Sequence[str] = WORDS) -> Path:
    """The shortest feasible path among ``words`` (all six by default)."""
    s, g, r = as_pose(start, "start"), as_pose(goal, "goal"), _check_radius(radius_m)
    if tuple(words) in (WORDS, CSC_WORDS):
        w, l1, l2, l3 = _shortest_lengths(*s, *g, r, len(words) == 6)
        word = WORDS[w]
        mid = r if w >= 4 else math.inf
        return Path(s, (Segment(word[0], l1, r), Segment(word[1], l2, mid), Segment(word[2], l3, r)), word)
    paths = [p for w in words if (p := word_path(s, g, w, r)) is not None]
    if not paths:
        raise InputError(expected("words", "at least one feasible word", list(words)))
    return min(paths, key=lambda p: p.length_m)


# ----------------------------------------------------------------------------- batch form


@dataclass(frozen=True)
class BatchResult:
    """Vectorised Dubins results for N queries over the six words (``WORDS`` order).

    ``segment_lengths_m`` has shape (N, 6, 3) with NaN for infeasible words;
    ``lengths_m`` (N, 6) with +inf for infeasible; ``best`` (N,) index of the shortest word.
    """

    segment_lengths_m: NDArray[np.float64]
    lengths_m: NDArray[np.float64]
    best: NDArray[np.int64]

    @property
    def best_length_m(self) -> NDArray[np.float64]:
        return self.lengths_m[np.arange(self.best.size), self.best]

    @property
    def best_word(self) -> list[str]:
        return [WORDS[i] for i in self.best]


def batch(starts: ArrayLike, goals: ArrayLike, radius_m: ArrayLike) -> BatchResult:
    """All six words for N queries at once (numpy, no Python loop over queries)."""
    S = np.asarray(starts, dtype=float)
    G = np.asarray(goals, dtype=float)
    if S.ndim != 2 or S.shape[1] != 3 or S.shape != G.shape:
        raise InputError(expected("starts/goals", "two (N, 3) arrays of equal shape", (S.shape, G.shape)))
    R = np.broadcast_to(np.asarray(radius_m, dtype=float), (S.shape[0],))
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(G))):
        raise InputError(expected("starts/goals", "finite numbers", Shown("non-finite values")))
    if not np.all((R > 0) & np.isfinite(R)):
        raise InputError(expected("radius_m", "positive finite radii", radius_m))
    n = S.shape[0]
    seg = np.full((n, 6, 3), np.nan)
    for a in range(0, n, BATCH_BLOCK):  # cache-sized blocks of queries
        b = min(n, a + BATCH_BLOCK)
        _batch_block(S[a:b], G[a:b], R[a:b], seg[a:b])
    totals = seg.sum(axis=2)  # a word that does not exist is NaN throughout, one that does has none
    totals[np.isnan(totals)] = np.inf
    return BatchResult(seg, totals, np.argmin(totals, axis=1))


BATCH_BLOCK = 4096  # queries per block of :func:`batch`


def _batch_block(
    S: NDArray[np.float64], G: NDArray[np.float64], R: NDArray[np.float64], seg: NDArray[np.float64]
) -> None:
    """:func:`batch` for one block, written into ``seg`` (b, 6, 3) (left NaN where a word does not exist)."""
    x0, y0, p0 = S.T
    x1, y1, p1 = G.T
    s0, c0, s1, c1 = np.sin(p0), np.cos(p0), np.sin(p1), np.cos(p1)
    centre_s = {d: (x0 - d * R * s0, y0 + d * R * c0) for d in (1, -1)}
    centre_g = {d: (x1 - d * R * s1, y1 + d * R * c1) for d in (1, -1)}
    for w_idx, word in enumerate(CSC_WORDS):
        ds, df = _TURN[word[0]], _TURN[word[2]]
        (sx, sy), (fx, fy) = centre_s[ds], centre_g[df]
        dx, dy = fx - sx, fy - sy
        d2 = dx * dx + dy * dy
        k = (df - ds) * R
        l2sq = d2 - k * k
        ok = l2sq >= -1e-9 * np.maximum(1.0, d2)
        straight = np.sqrt(np.maximum(l2sq, 0.0))
        theta = np.where(d2 < 1e-18, p1, np.arctan2(straight * dy - k * dx, straight * dx + k * dy))
        seg[:, w_idx, 0] = np.where(ok, R * _sweep_fast(ds * (theta - p0)), np.nan)
        seg[:, w_idx, 1] = np.where(ok, straight, np.nan)
        seg[:, w_idx, 2] = np.where(ok, R * _sweep_fast(df * (p1 - theta)), np.nan)
    for w_idx, word in ((4, "RLR"), (5, "LRL")):
        d_out = _TURN[word[0]]
        (sx, sy), (fx, fy) = centre_s[d_out], centre_g[d_out]
        dx, dy = fx - sx, fy - sy
        d = np.hypot(dx, dy)
        ok = (d <= 4.0 * R) & (d >= 1e-12)
        if not ok.any():
            continue
        idx = np.flatnonzero(ok)
        sx, sy, fx, fy, q0, q1, rr = sx[idx], sy[idx], fx[idx], fy[idx], p0[idx], p1[idx], R[idx]
        phi = np.arctan2(fy - sy, fx - sx)
        alpha = np.arccos(np.clip(d[idx] / (4.0 * rr), -1.0, 1.0))
        best_l = np.full((len(idx), 3), np.inf)
        for sign in (1.0, -1.0):
            h1, h2 = _ccc_headings(phi, sign * alpha, d_out)
            lens = np.stack(
                [
                    rr * _sweep_fast(d_out * (h1 - q0)),
                    rr * _sweep_fast(-d_out * (h2 - h1)),
                    rr * _sweep_fast(d_out * (q1 - h2)),
                ],
                axis=1,
            )
            better = lens.sum(axis=1) < best_l.sum(axis=1)
            best_l[better] = lens[better]
        seg[idx, w_idx] = best_l


LENGTH_BLOCK = 32768  # matrix entries per block of :func:`length_matrix` (cache-sized temporaries)


def length_matrix(starts: ArrayLike, goals: ArrayLike, radius_m: float) -> NDArray[np.float64]:
    """Shortest Dubins length from every start (n, 3) to every goal (m, 3), shape (n, m): the
    rendezvous cost matrix. The same lengths as :func:`batch` on the n m pairs (to round-off),
    without the per-query segments: each circle centre's trigonometry is computed once per
    pose, and the matrix is filled in blocks of rows small enough to stay in cache."""
    S = np.asarray(starts, dtype=float)
    G = np.asarray(goals, dtype=float)
    if S.ndim != 2 or S.shape[1] != 3 or G.ndim != 2 or G.shape[1] != 3:
        raise InputError(expected("starts/goals", "(n, 3) and (m, 3) poses", (S.shape, G.shape)))
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(G))):
        raise InputError(expected("starts/goals", "finite numbers", Shown("non-finite values")))
    r = _check_radius(radius_m)
    n, m = len(S), len(G)
    out = np.empty((n, m))
    sin0, cos0 = np.sin(S[:, 2]), np.cos(S[:, 2])
    sin1, cos1 = np.sin(G[:, 2]), np.cos(G[:, 2])
    cs = {d: (S[:, 0] - d * r * sin0, S[:, 1] + d * r * cos0) for d in (1, -1)}
    cg = {d: (G[:, 0] - d * r * sin1, G[:, 1] + d * r * cos1) for d in (1, -1)}
    step = max(1, LENGTH_BLOCK // max(m, 1))
    for a in range(0, n, step):
        b = min(n, a + step)
        out[a:b] = _length_block(
            S[a:b, 2, None],
            G[None, :, 2],
            {d: (c[0][a:b, None], c[1][a:b, None]) for d, c in cs.items()},
            {d: (c[0][None], c[1][None]) for d, c in cg.items()},
            r,
        )
    return out


def length_pairs(starts: ArrayLike, goals: ArrayLike, radius_m: float) -> NDArray[np.float64]:
    """Shortest Dubins length of each (start, goal) pair, shape (N,): :func:`batch`'s
    ``best_length_m`` (to round-off) without the per-query segments."""
    S = np.asarray(starts, dtype=float)
    G = np.asarray(goals, dtype=float)
    if S.ndim != 2 or S.shape[1] != 3 or S.shape != G.shape:
        raise InputError(expected("starts/goals", "two (N, 3) arrays of equal shape", (S.shape, G.shape)))
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(G))):
        raise InputError(expected("starts/goals", "finite numbers", Shown("non-finite values")))
    r = _check_radius(radius_m)
    out = np.empty(len(S))
    for a in range(0, len(S), LENGTH_BLOCK):
        s, g = S[a : a + LENGTH_BLOCK], G[a : a + LENGTH_BLOCK]
        sin0, cos0, sin1, cos1 = np.sin(s[:, 2]), np.cos(s[:, 2]), np.sin(g[:, 2]), np.cos(g[:, 2])
        cs = {d: (s[:, 0] - d * r * sin0, s[:, 1] + d * r * cos0) for d in (1, -1)}
        cg = {d: (g[:, 0] - d * r * sin1, g[:, 1] + d * r * cos1) for d in (1, -1)}
        out[a : a + LENGTH_BLOCK] = _length_block(s[:, 2], g[:, 2], cs, cg, r)
    return out


def _length_block(
    p0: NDArray[np.float64], p1: NDArray[np.float64], cs: dict, cg: dict, r: float
) -> NDArray[np.float64]:
    """:func:`length_matrix` for a block of rows: ``p0`` (b, 1), ``p1`` (1, m), circle centres
    by turn sign."""
    best = np.full(np.broadcast_shapes(p0.shape, p1.shape), np.inf)
    for word in CSC_WORDS:
        ds, df = _TURN[word[0]], _TURN[word[2]]
        dx = cg[df][0] - cs[ds][0]
        dy = cg[df][1] - cs[ds][1]
        d2 = dx * dx + dy * dy
        if ds == df:
            straight = np.sqrt(d2)
            theta = np.arctan2(dy, dx)
        else:
            k = (df - ds) * r
            l2sq = d2 - k * k
            straight = np.sqrt(np.maximum(l2sq, 0.0))
            theta = np.arctan2(straight * dy - k * dx, straight * dx + k * dy)
            straight[l2sq < -1e-9 * np.maximum(1.0, d2)] = np.inf
        same = d2 < 1e-18  # coincident circles: the straight has no direction, as in batch()
        if same.any():
            theta = np.where(same, p1, theta)
        total = r * _sweep_fast(ds * (theta - p0))
        total += straight
        total += r * _sweep_fast(df * (p1 - theta))
        np.minimum(best, total, out=best)
    # RLR, LRL: only where the two outer circles are within 4 R, and only where the best CSC is
    # longer than pi R: a CCC candidate's middle arc is longer than pi (Dubins), so elsewhere
    # it cannot win (the same minimum, without its arithmetic)
    can = best > math.pi * r
    for d_out in (-1, 1):
        dx = cg[d_out][0] - cs[d_out][0]
        dy = cg[d_out][1] - cs[d_out][1]
        dist2 = dx * dx + dy * dy
        idx = np.nonzero(can & (dist2 <= 16.0 * r * r) & (dist2 >= 1e-24))
        if len(idx[0]) == 0:
            continue
        sx = np.broadcast_to(cs[d_out][0], dist2.shape)[idx]
        sy = np.broadcast_to(cs[d_out][1], dist2.shape)[idx]
        fx, fy = sx + dx[idx], sy + dy[idx]
        q0 = np.broadcast_to(p0, dist2.shape)[idx]
        q1 = np.broadcast_to(p1, dist2.shape)[idx]
        phi = np.arctan2(fy - sy, fx - sx)
        alpha = np.arccos(np.clip(np.hypot(dx[idx], dy[idx]) / (4.0 * r), -1.0, 1.0))
        for sign in (1.0, -1.0):
            h1, h2 = _ccc_headings(phi, sign * alpha, d_out)
            total = r * _sweep_fast(d_out * (h1 - q0)) + r * _sweep_fast(-d_out * (h2 - h1))
            total += r * _sweep_fast(d_out * (q1 - h2))
            best[idx] = np.minimum(best[idx], total)
    return best
