"""Closest approach of planned trajectories (pure): every pair, not only neighbours.

Trajectories are positions sampled at common times; between two samples each relative position
is taken as moving on a straight line, and the exact minimum of that line is used, so a close
pass between samples is not missed (the chord of an arc of radius ``R`` flown for ``dt`` at
``v`` is off the arc by at most ``(v dt)^2 / (8 R)``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.planning.legs import advance


def interval_min(rel: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Smallest distance over ``rel`` (..., K, 2) relative positions, each interval between two
    samples taken as a straight line: the distance (...) and the interval index (...)."""
    if rel.shape[-2] < 2:
        d = np.linalg.norm(rel, axis=-1)
        return d.min(axis=-1), np.zeros(d.shape[:-1], dtype=np.int64)
    a = rel[..., :-1, :]
    e = rel[..., 1:, :] - a
    ee = np.einsum("...i,...i->...", e, e)
    lam = np.clip(-np.einsum("...i,...i->...", a, e) / np.maximum(ee, 1e-18), 0.0, 1.0)
    d = np.hypot(a[..., 0] + lam * e[..., 0], a[..., 1] + lam * e[..., 1])
    k = np.argmin(d, axis=-1)
    return np.take_along_axis(d, k[..., None], axis=-1)[..., 0], k


BLOCK = 16  # samples per time block of the bounding-box prefilter


def boxes(pos: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per trajectory (n, K, 2) and block of samples: the bounding box, (n, blocks, 2, 2) as
    ``[lo, hi]`` (blocks overlap by one sample, as :func:`clearance` reads them)."""
    k_all = pos.shape[1]
    out = []
    for a in range(0, k_all, BLOCK):
        blk = pos[:, a : min(k_all, a + BLOCK + 1)]
        out.append(np.stack([blk.min(axis=1), blk.max(axis=1)], axis=1))
    return np.stack(out, axis=1)


def clearance(
    cands: NDArray[np.float64],
    others: NDArray[np.float64],
    need_m: float = math.inf,
    reach_m: float = 0.0,
    others_boxes: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Closest approach of each candidate trajectory (M, K, 2) to any of ``others`` (m, K, 2),
    shape (M,) (inf when there are no others). Exact (between samples too) wherever it is below
    ``need_m``; above, a sampled value or a lower bound may be returned: a pair farther apart
    than ``need_m + reach_m`` at every sample (``reach_m``: half the most the relative position
    moves between two samples) is never closer than ``need_m`` in between, and per block of
    samples, others whose bounding box stays that far from the candidates' are skipped."""
    out = np.full(len(cands), math.inf)
    if len(others) == 0:
        return out
    k_all = cands.shape[1]
    gap = need_m + reach_m
    if math.isfinite(gap) and others_boxes is None:
        others_boxes = boxes(others)
    for b, a in enumerate(range(0, k_all, BLOCK)):
        sl = slice(a, min(k_all, a + BLOCK + 1))  # blocks overlap by one sample: no interval lost
        c, o = cands[:, sl], others[:, sl]
        if others_boxes is not None:
            lo, hi = c.min(axis=(0, 1)), c.max(axis=(0, 1))
            olo, ohi = others_boxes[:, b, 0], others_boxes[:, b, 1]  # (m, 2)
            keep = np.all((olo <= hi + gap) & (ohi >= lo - gap), axis=1)
            if not keep.any():
                continue
            o = o[keep]
        dx = c[:, None, :, 0] - o[None, :, :, 0]
        dy = c[:, None, :, 1] - o[None, :, :, 1]
        d2 = (dx * dx + dy * dy).min(axis=2)  # (M, m') sampled
        np.minimum(out, np.sqrt(d2.min(axis=1)), out=out)
        ci, oi = np.nonzero(d2 < gap * gap)
        if len(ci):
            exact = interval_min(c[ci] - o[oi])[0]
            np.minimum.at(out, ci, exact)
    return out


def clearance_matrix(
    cands: NDArray[np.float64],
    others: NDArray[np.float64],
    need_m: float,
    reach_m: float,
    others_boxes: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Closest approach of each candidate (M, K, 2) to each of ``others`` (m, K, 2), shape
    (M, m): exact below ``need_m``; elsewhere a value of at least ``need_m`` (inf for an other
    whose bounding box stays ``need_m + reach_m`` from the candidates' in every block of
    samples, see :func:`clearance`)."""
    out = np.full((len(cands), len(others)), math.inf)
    if len(others) == 0:
        return out
    gap = need_m + reach_m
    boxes_o = boxes(others) if others_boxes is None else others_boxes
    k_all = cands.shape[1]
    for b, a in enumerate(range(0, k_all, BLOCK)):
        sl = slice(a, min(k_all, a + BLOCK + 1))
        c = cands[:, sl]
        lo, hi = c.min(axis=(0, 1)), c.max(axis=(0, 1))
        keep = np.flatnonzero(np.all((boxes_o[:, b, 0] <= hi + gap) & (boxes_o[:, b, 1] >= lo - gap), axis=1))
        if len(keep) == 0:
            continue
        o = others[keep, sl]
        rel = o[None, :, :, :] - c[:, None, :, :]  # (M, m', k, 2)
        d2 = (rel * rel).sum(axis=3)
        blk = np.sqrt(d2.min(axis=2))
        ci, oi = np.nonzero(blk < gap)
        if len(ci):
            blk[ci, oi] = np.minimum(blk[ci, oi], interval_min(rel[ci, oi])[0])
        out[:, keep] = np.minimum(out[:, keep], blk)
    return out


def near_pairs(pos: NDArray[np.float64], radius_m: float) -> NDArray[np.int64]:
    """Pairs ``(i < j)`` of trajectories ``pos`` (n, K, 2) closer than ``radius_m`` at some sample,
    shape (P, 2), sorted: one k-d tree (:class:`scipy.spatial.cKDTree`) per sample."""
    n = len(pos)
    found = [cKDTree(pos[:, k]).query_pairs(radius_m, output_type="ndarray") for k in range(pos.shape[1])]
    return _unique_pairs(found, n)


def _unique_pairs(found: list[NDArray], n: int) -> NDArray[np.int64]:
    """The distinct pairs ``(i < j)`` among per-sample pair lists, sorted, shape (P, 2)."""
    found = [f for f in found if len(f)]
    if n < 2 or not found:
        return np.zeros((0, 2), dtype=np.int64)
    allp = np.concatenate(found).astype(np.int64)
    key = np.unique(np.minimum(allp[:, 0], allp[:, 1]) * n + np.maximum(allp[:, 0], allp[:, 1]))
    return np.column_stack([key // n, key % n])


PAIR_CHUNK = 4096  # pairs evaluated exactly at once (memory: chunk x K x 2 floats)


def _pair_exact(
    pos: NDArray[np.float64], pairs: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """:func:`interval_min` of each pair's relative trajectory, in chunks: distances, intervals."""
    d = np.empty(len(pairs))
    k = np.empty(len(pairs), dtype=np.int64)
    for a in range(0, len(pairs), PAIR_CHUNK):
        pr = pairs[a : a + PAIR_CHUNK]
        d[a : a + PAIR_CHUNK], k[a : a + PAIR_CHUNK] = interval_min(pos[pr[:, 1]] - pos[pr[:, 0]])
    return d, k


def pair_minima(
    pos: NDArray[np.float64], need_m: float = math.inf, reach_m: float = 0.0
) -> NDArray[np.float64]:
    """Closest approach of every pair of trajectories ``pos`` (n, K, 2): symmetric (n, n) with
    inf on the diagonal; exact below ``need_m``, inf for a pair never within ``need_m + reach_m``
    at a sample (``reach_m``: half the most a relative position moves between two samples, so
    such a pair is never closer than ``need_m`` in between either)."""
    n = len(pos)
    out = np.full((n, n), math.inf)
    if math.isfinite(need_m):
        pairs = near_pairs(pos, need_m + reach_m)
        d, _ = _pair_exact(pos, pairs)
        out[pairs[:, 0], pairs[:, 1]] = d
        out[pairs[:, 1], pairs[:, 0]] = d
        return out
    for i in range(n - 1):
        d = clearance_rows(pos[i + 1 :], pos[i], need_m, reach_m)
        out[i, i + 1 :] = d
        out[i + 1 :, i] = d
    return out


def clearance_rows(
    rows: NDArray[np.float64], one: NDArray[np.float64], need_m: float = math.inf, reach_m: float = 0.0
) -> NDArray[np.float64]:
    """Closest approach of each of ``rows`` (m, K, 2) to the one trajectory ``one`` (K, 2)."""
    rel = rows - one[None]
    d = np.sqrt((rel * rel).sum(axis=2).min(axis=1))
    near = d < need_m + reach_m
    if near.any():
        d[near] = np.minimum(d[near], interval_min(rel[near])[0])
    return d


def closest(pos: NDArray[np.float64], times: NDArray[np.float64]) -> tuple[float, tuple[int, int], float]:
    """Closest approach over trajectories ``pos`` (n, K, 2) sampled at ``times`` (K,): the
    distance (exact between samples too), the pair ``(i < j)`` and when. The nearest neighbours
    at every sample bound it from above; only pairs within that bound plus half the most a
    relative position moves between samples can reach it, and only those are solved exactly."""
    n, k_all = pos.shape[0], pos.shape[1]
    if n < 2:
        return math.inf, (0, 0), 0.0
    trees = [cKDTree(pos[:, k]) for k in range(k_all)]
    sampled = min(float(t.query(pos[:, k], k=2)[0][:, 1].min()) for k, t in enumerate(trees))
    step = float(np.sqrt((np.diff(pos, axis=1) ** 2).sum(axis=2)).max()) if k_all > 1 else 0.0
    radius = sampled + step + 1e-9 * (1.0 + sampled)
    pairs = _unique_pairs([t.query_pairs(radius, output_type="ndarray") for t in trees], n)
    d, ks = _pair_exact(pos, pairs)
    best = int(np.argmin(d))
    i, j = int(pairs[best, 0]), int(pairs[best, 1])
    k = int(ks[best])
    rel = pos[j] - pos[i]
    a, e = rel[k], rel[k + 1] - rel[k] if k_all > 1 else rel[k] * 0.0
    ee = float(e @ e)
    lam = 0.0 if ee <= 0.0 else min(1.0, max(0.0, -float(a @ e) / ee))
    t_k = float(times[k]) + lam * (float(times[min(k + 1, k_all - 1)]) - float(times[k]))
    return float(d[best]), (i, j), t_k


def escape_clearance(
    others: NDArray[np.float64], pose: NDArray[np.float64], r_m: float, samples: int = 64
) -> NDArray[np.float64]:
    """How far apart ``pose`` (3,) and each of ``others`` (m, 3) can stay by flying away at one
    common speed: the best, over both vehicles turning left, right on circles of ``r_m`` or
    going straight, of the closest approach over one loop (``2 pi r_m`` of arc); shape (m,).
    A pair whose value is below the safety distance cannot be kept apart by any leg the
    rendezvous planner builds (arcs of ``r_m``), so chaotic starts never contain one."""
    s = np.linspace(0.0, 2.0 * math.pi * r_m, samples)
    modes = (1.0, -1.0, 0.0)

    def moves(p: NDArray[np.float64], d: float) -> NDArray[np.float64]:  # (..., samples, 2)
        return advance(p[:, None, :], np.full((len(p), 1), d), s[None, :], r_m)[..., :2]

    best = np.zeros(len(others))
    for di in modes:
        a = moves(pose[None, :], di)  # (1, S, 2)
        for dj in modes:
            b = moves(others, dj)  # (m, S, 2)
            best = np.maximum(best, interval_min(b - a)[0])
    return best


def lead_turns(
    starts: NDArray[np.float64],
    c_mps: float,
    r_m: float,
    lead_s: float,
    enough_m: float,
    dt_s: float = 0.25,
    rounds: int = 3,
) -> NDArray[np.int64]:
    """How each vehicle flies while a rendezvous is being planned: a turn of radius ``r_m`` left
    (+1), right (-1) or straight on (0), at ``c_mps`` for ``lead_s``, chosen so the closest
    approach of any two over the lead is as large as the three choices make it, up to
    ``enough_m`` (each vehicle in turn takes its best choice against the others', a few rounds;
    straight on where that is enough)."""
    n = len(starts)
    if n < 2 or lead_s <= 0.0:
        return np.zeros(n, dtype=np.int64)
    s = c_mps * np.append(np.arange(0.0, lead_s, dt_s), lead_s)
    modes = np.array([0, 1, -1])
    traj = np.stack(
        [lead_poses(starts, np.full(n, m), r_m, s)[..., :2] for m in modes], axis=1
    )  # (n, 3, K, 2)
    # Every sample (and every chord between two) lies within c lead of its start, so a pair that
    # starts further apart than enough + 2 c lead keeps more than ``enough_m`` whatever both fly:
    # only the closer pairs can decide a choice. Their closest approach for each of the 3 x 3
    # choices is computed once, in blocks; the rounds then only look it up.
    reach = enough_m + 2.0 * float(s[-1]) + 1e-6 * (1.0 + enough_m + float(s[-1]))
    pairs = cKDTree(np.asarray(starts, dtype=float)[:, :2]).query_pairs(reach, output_type="ndarray")
    clr_ij = np.empty((len(pairs), 3, 3))  # [pair, mode of i, mode of j]
    for a in range(0, len(pairs), 2048):
        i, j = pairs[a : a + 2048, 0], pairs[a : a + 2048, 1]
        rel = traj[j][:, None, :, :, :] - traj[i][:, :, None, :, :]  # (p, 3, 3, K, 2)
        clr_ij[a : a + 2048] = interval_min(rel)[0]
    # each side's view, grouped by vehicle: [its mode, the other's mode]
    own = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
    other = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
    views = np.concatenate([clr_ij, clr_ij.transpose(0, 2, 1)])
    order = np.argsort(own, kind="stable")
    cut = np.cumsum(np.bincount(own, minlength=n))[:-1]
    nb = np.split(other[order], cut)
    tab = np.split(views[order], cut)
    pick = np.zeros(n, dtype=np.int64)  # index into modes: straight on
    for _ in range(rounds):
        changed = False
        for i in range(n):
            if nb[i].size == 0:
                continue  # nobody within reach: every choice keeps enough, straight on stays
            clr = tab[i][np.arange(nb[i].size), :, pick[nb[i]]].min(axis=0)
            clr = np.minimum(clr, enough_m)
            best = int(np.argmax(clr))
            if clr[best] > clr[pick[i]] + 1e-9:
                pick[i], changed = best, True
        if not changed:
            break
    return modes[pick]


def lead_poses(
    starts: NDArray[np.float64], turns: NDArray[np.int64], r_m: float, s_m: NDArray[np.float64] | float
) -> NDArray[np.float64]:
    """Poses (n, K, 3) (or (n, 3) for a scalar ``s_m``) after ``s_m`` of arc along each vehicle's
    lead turn (:func:`lead_turns`) from ``starts`` (n, 3)."""
    s = np.atleast_1d(np.asarray(s_m, dtype=float))[None, :]
    out = advance(starts[:, None, :], np.asarray(turns, dtype=float)[:, None], s, r_m)
    return out[:, 0] if np.ndim(s_m) == 0 else out
