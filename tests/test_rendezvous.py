"""Time-coordinated Dubins rendezvous (pure): exact slot poses at one time T, lengths flown at
constant speeds within the limits, optimal slot assignment, honest closest approach."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from gcs.errors import InputError
from gcs.formation.shapes import square_triangle, triangle_lattice
from gcs.planning.dubins import batch, shortest
from gcs.planning.rendezvous import (
    TURN_HEADROOM,
    _f1,
    assign,
    closest_approach,
    plan_rendezvous,
)


def spaced_starts(n: int, box_m: float, spacing_m: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        c = rng.uniform(-box_m, box_m, 2)
        if all(np.hypot(*(c - q)) >= spacing_m for q in pts):
            pts.append(c)
    return np.column_stack([np.array(pts), rng.uniform(-math.pi, math.pi, n)])


CASES = [  # formation, v_min, v_max, omega_max, c, box: none of them tuned for
    (square_triangle(4, 40.0), 8.0, 15.0, math.pi / 35, 8.0, 200.0),
    (triangle_lattice(4, 30.0), 12.0, 22.0, 0.25, 15.0, 200.0),
]


@pytest.mark.parametrize("case", range(len(CASES)))
@pytest.mark.parametrize("seed", [0, 1])
def test_every_vehicle_reaches_its_slot_pose_at_t_at_a_feasible_constant_speed(case: int, seed: int) -> None:
    f, vmin, vmax, wmax, c, box = CASES[case]
    n = len(f.positions_m)
    starts = spaced_starts(n, box, 30.0, seed)
    p = plan_rendezvous(starts, f.positions_m, 0.4, vmin, vmax, wmax, c, safety_m=10.0)
    assert sorted(p.assignment.tolist()) == list(range(n))
    # lower bound: the longest assigned shortest path at v_max; the plan is at most a little later
    cost = batch(np.repeat(starts, n, 0), np.tile(p.slot_poses[np.argsort(p.assignment)], (n, 1)), p.radius_m)
    lb = cost.best_length_m.reshape(n, n)[np.arange(n), p.assignment].max() / vmax
    assert p.t_min_s == pytest.approx(lb) and lb - 1e-6 <= p.t_s
    free = plan_rendezvous(starts, f.positions_m, 0.4, vmin, vmax, wmax, c)  # no separation asked
    assert free.t_min_s - 1e-6 <= free.t_s <= p.t_s + 1e-6
    assert p.radius_m == pytest.approx(vmax / (TURN_HEADROOM * wmax))
    for i, vp in enumerate(p.vehicles):
        end = np.array(vp.path.end)
        goal = p.slot_poses[i]
        assert np.allclose(end[:2], goal[:2], atol=1e-6), (i, end, goal)
        assert math.cos(end[2] - goal[2]) == pytest.approx(1.0, abs=1e-9)
        assert vp.speed_mps * p.t_s == pytest.approx(vp.path.length_m, rel=1e-9)
        assert vmin - 1e-9 <= vp.speed_mps <= vmax + 1e-9
        assert all(seg.radius_m >= p.radius_m - 1e-9 for seg in vp.path.segments if seg.kind != "S")
        assert vp.speed_mps / p.radius_m <= wmax * TURN_HEADROOM + 1e-12  # turn rate within the limit
    # the slots at T are the formation: leader pose plus the nominal offsets, same heading
    off = f.positions_m - f.positions_m.mean(axis=0)
    assert np.allclose(p.slot_poses[np.argsort(p.assignment), :2], np.array(p.leader[:2]) + off, atol=1e-9)
    # planned poses: at 0 the starts, at T the slots, after T moving with the leader at c
    assert np.allclose(p.poses_at(0.0), starts, atol=1e-9)
    assert np.allclose(p.poses_at(p.t_s)[:, :2], p.slot_poses[:, :2], atol=1e-6)
    later = p.poses_at(p.t_s + 10.0)
    assert np.allclose(
        later[:, :2] - p.slot_poses[:, :2], 10.0 * c * np.array([math.cos(0.4), math.sin(0.4)])
    )


def test_loiter_length_never_decreases_with_the_loiter_angle() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        start = tuple(rng.uniform(-300, 300, 3))
        goal = tuple(rng.uniform(-300, 300, 3))
        for turn in (1, -1):
            th = np.linspace(0.0, 4 * math.pi, 400)
            f = np.array([_f1(start, goal, turn, 120.0, t) for t in th])
            assert np.all(np.diff(f) >= -1e-6), (start, goal, turn)
            assert f[0] == pytest.approx(shortest(start, goal, 120.0).length_m)


def test_assignment_is_optimal_against_every_permutation() -> None:
    rng = np.random.default_rng(2)
    for _ in range(10):
        cost = rng.uniform(10, 500, (6, 6))
        perms = list(itertools.permutations(range(6)))
        best_sum = min(sum(cost[i, p[i]] for i in range(6)) for p in perms)
        best_max = min(max(cost[i, p[i]] for i in range(6)) for p in perms)
        s = assign(cost, "sum")
        m = assign(cost, "max")
        assert sum(cost[i, s[i]] for i in range(6)) == pytest.approx(best_sum)
        assert max(cost[i, m[i]] for i in range(6)) == pytest.approx(best_max)
        # among the bottleneck-optimal assignments, the smallest total
        tied = [p for p in perms if max(cost[i, p[i]] for i in range(6)) <= best_max + 1e-12]
        assert sum(cost[i, m[i]] for i in range(6)) == pytest.approx(
            min(sum(cost[i, p[i]] for i in range(6)) for p in tied)
        )
    with pytest.raises(InputError, match="objective"):
        assign(np.ones((2, 2)), "mean")


def test_closest_approach_is_what_the_trajectories_do() -> None:
    f, vmin, vmax, wmax, c, box = CASES[0]
    starts = spaced_starts(16, box, 30.0, 3)
    p = plan_rendezvous(starts, f.positions_m, 0.0, vmin, vmax, wmax, c, safety_m=10.0)
    t = np.linspace(0.0, p.t_s, 4001)
    pos = np.stack([p.poses_at(tt)[:, :2] for tt in t])
    d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=3)
    d[:, np.arange(16), np.arange(16)] = np.inf
    brute = d.min()
    # sampled at 0.25 s, vehicles at <= 15 m/s: within 2 * 15 * 0.125 m of the dense check
    assert brute - 1e-9 <= p.min_separation_m <= brute + 3.75
    sep, pair, _ = closest_approach([v.path for v in p.vehicles], [v.speed_mps for v in p.vehicles], p.t_s)
    assert sep == pytest.approx(p.min_separation_m) and pair == p.closest_pair


def test_bad_input_names_the_field() -> None:
    f = square_triangle(2, 40.0)
    with pytest.raises(InputError, match="starts/offsets_m"):
        plan_rendezvous(np.zeros((3, 2)), f.positions_m, 0.0, 8, 15, 0.1, 8)
    with pytest.raises(InputError, match="limits"):
        plan_rendezvous(np.zeros((4, 3)), f.positions_m, 0.0, 16, 15, 0.1, 8)
    bad = np.zeros((4, 3))
    bad[1, 0] = np.nan
    with pytest.raises(InputError, match="finite"):
        plan_rendezvous(bad, f.positions_m, 0.0, 8, 15, 0.1, 8)
