"""Time-coordinated Dubins rendezvous (pure): exact slot poses at one time T, lengths flown at
constant speeds within the limits, optimal slot assignment, honest closest approach."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from gcs.errors import ConfigError, InputError
from gcs.formation.shapes import square_triangle, triangle_lattice
from gcs.planning.dubins import batch, shortest
from gcs.planning.rendezvous import (
    TURN_HEADROOM,
    _f1,
    assign,
    closest_approach,
    plan_rendezvous,
)
from gcs.planning.wind import ground_speed_window

ROOT = Path(__file__).resolve().parents[1]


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


def _check_legs(
    p, starts, f, vmin: float, vmax: float, wmax: float, c: float, heading: float, frac: float = TURN_HEADROOM
) -> None:
    n = len(starts)
    assert sorted(p.assignment.tolist()) == list(range(n))
    for i, vp in enumerate(p.vehicles):
        end = np.array(vp.path.end)
        goal = p.slot_poses[i]
        assert np.allclose(end[:2], goal[:2], atol=1e-6), (i, end, goal)
        assert math.cos(end[2] - goal[2]) == pytest.approx(1.0, abs=1e-9)
        assert vp.speed_mps * p.t_s == pytest.approx(vp.path.length_m, rel=1e-9)
        # every piece of the speed profile within the limits, ending at the path's end at T
        ts = [0.0, *(k[0] for k in vp.knots), p.t_s]
        ss = [0.0, *(k[1] for k in vp.knots), vp.path.length_m]
        speeds = np.diff(ss) / np.diff(ts)
        assert np.all(speeds >= vmin - 1e-9) and np.all(speeds <= vmax + 1e-9), speeds
        assert vp.progress(p.t_s)[0][0] == pytest.approx(vp.path.length_m)
        assert all(seg.radius_m >= p.radius_m - 1e-9 for seg in vp.path.segments if seg.kind != "S")
        assert speeds.max() / p.radius_m <= wmax * frac + 1e-12  # turn rate within the limit
    # the slots at T are the formation: leader pose plus the nominal offsets, same heading
    off = f.positions_m - f.positions_m.mean(axis=0)
    assert np.allclose(p.slot_poses[np.argsort(p.assignment), :2], np.array(p.leader[:2]) + off, atol=1e-9)
    # planned poses: at 0 the starts, at T the slots, after T moving with the leader at c
    assert np.allclose(p.poses_at(0.0), starts, atol=1e-9)
    assert np.allclose(p.poses_at(p.t_s)[:, :2], p.slot_poses[:, :2], atol=1e-6)
    later = p.poses_at(p.t_s + 10.0)
    u = np.array([math.cos(heading), math.sin(heading)])
    assert np.allclose(later[:, :2] - p.slot_poses[:, :2], 10.0 * c * u)


@pytest.mark.deterministic
@pytest.mark.parametrize("case", range(len(CASES)))
@pytest.mark.parametrize("seed", [0, 1])
def test_every_vehicle_reaches_its_slot_pose_at_t_within_the_limits(case: int, seed: int) -> None:
    f, vmin, vmax, wmax, c, box = CASES[case]
    n = len(f.positions_m)
    starts = spaced_starts(n, box, 30.0, seed)
    p = plan_rendezvous(starts, f.positions_m, 0.4, vmin, vmax, wmax, c, safety_m=10.0)
    _check_legs(p, starts, f, vmin, vmax, wmax, c, 0.4)
    assert p.radius_m == pytest.approx(vmax / (TURN_HEADROOM * wmax))
    # direct legs (no stage): the plan is never earlier than the longest assigned shortest path at v_max
    d = plan_rendezvous(starts, f.positions_m, 0.4, vmin, vmax, wmax, c, safety_m=10.0, stretches=(1.0,))
    _check_legs(d, starts, f, vmin, vmax, wmax, c, 0.4)
    cost = batch(np.repeat(starts, n, 0), np.tile(d.slot_poses[np.argsort(d.assignment)], (n, 1)), d.radius_m)
    lb = cost.best_length_m.reshape(n, n)[np.arange(n), d.assignment].max() / vmax
    assert d.t_min_s == pytest.approx(lb) and lb - 1e-6 <= d.t_s and d.stage_t_s == pytest.approx(d.t_s)
    free = plan_rendezvous(starts, f.positions_m, 0.4, vmin, vmax, wmax, c, stretches=(1.0,))  # no separation
    assert free.t_min_s - 1e-6 <= free.t_s <= d.t_s + 1e-6


@pytest.mark.deterministic
def test_legs_for_aircraft_in_wind_keep_room_to_bank_and_speeds_each_reaches() -> None:
    """A wind of w narrows the ground speeds an aircraft holds on every course to
    [v_min + w, v_max - w] (c kept inside); legs turning at a fraction of omega_max leave the
    rest to the tracking law, and a fraction outside (0, 1] is refused by name."""
    assert ground_speed_window(20.0, 28.0, 24.0, 2.0) == (22.0, 26.0)
    assert ground_speed_window(20.0, 28.0, 24.0, 0.0) == (20.0, 28.0)
    # a wind that would close the window leaves a quarter of it, around c
    assert ground_speed_window(20.0, 28.0, 24.0, 6.0) == (23.0, 25.0)
    assert ground_speed_window(20.0, 28.0, 21.0, 2.0) == (21.0, 25.0)  # c stays inside
    f, vmin, vmax, wmax, c, box = CASES[0]
    starts = spaced_starts(len(f.positions_m), box, 30.0, 3)
    lo, hi = ground_speed_window(vmin, vmax, c, 0.5)
    p = plan_rendezvous(starts, f.positions_m, 0.4, lo, hi, wmax, c, safety_m=10.0, turn_fraction=0.75)
    _check_legs(p, starts, f, lo, hi, wmax, c, 0.4, frac=0.75)
    assert p.radius_m == pytest.approx(hi / (0.75 * wmax))
    for bad in (0.0, 1.5):
        with pytest.raises(InputError, match="turn_fraction: expected a fraction in"):
            plan_rendezvous(starts, f.positions_m, 0.4, lo, hi, wmax, c, turn_fraction=bad)


@pytest.mark.deterministic
@pytest.mark.parametrize("sigma", [2.0, 3.0])
def test_a_stretched_stage_compresses_into_the_formation_without_closing_in(sigma: float) -> None:
    f, vmin, vmax, wmax, c, box = CASES[0]
    n = len(f.positions_m)
    starts = spaced_starts(n, box, 30.0, 4)
    heading = 0.4
    p = plan_rendezvous(
        starts, f.positions_m, heading, vmin, vmax, wmax, c, safety_m=10.0, stretches=(sigma,)
    )
    _check_legs(p, starts, f, vmin, vmax, wmax, c, heading)
    assert p.stage_stretch == sigma and 0.0 < p.stage_t_s < p.t_s
    u = np.array([math.cos(heading), math.sin(heading)])
    nrm = np.array([-u[1], u[0]])
    off = (f.positions_m - f.positions_m.mean(axis=0))[p.assignment]  # each vehicle's slot offset
    stage = p.poses_at(p.stage_t_s)
    rel = stage[:, :2] - stage[:, :2].mean(axis=0)
    # the stage is the formation stretched sigma times along the heading, at the heading
    assert np.allclose(rel @ nrm, off @ nrm, atol=1e-6)
    assert np.allclose(rel @ u, sigma * (off @ u) - sigma * (off @ u).mean(), atol=1e-6)
    assert np.allclose(np.cos(stage[:, 2] - heading), 1.0)
    # from the stage on, nobody comes closer to anyone than in the formation itself
    d_form = np.linalg.norm(off[:, None] - off[None], axis=2)
    for t in np.linspace(p.stage_t_s, p.t_s, 40):
        q = p.poses_at(float(t))[:, :2]
        d = np.linalg.norm(q[:, None] - q[None], axis=2)
        assert np.all(d >= d_form - 1e-6)
        assert np.allclose(np.cos(p.poses_at(float(t))[:, 2] - heading), 1.0)


@pytest.mark.deterministic
def test_candidate_legs_sampled_as_arrays_are_the_paths_flown() -> None:
    from gcs.planning import legs as lg

    rng = np.random.default_rng(8)
    starts = np.column_stack([rng.uniform(-300, 300, (12, 2)), rng.uniform(-math.pi, math.pi, 12)])
    goals = np.column_stack([rng.uniform(200, 500, (12, 2)), np.full(12, 0.3)])
    r = 120.0
    table = lg.loiter_table(starts, goals, r)
    geo = lg.pick_loiters(table, np.full(12, 600.0), np.full(12, 1100.0), (0.0, 0.5, 0.9))
    assert set(geo.owner.tolist()) == set(range(12))  # every vehicle has a leg in this window
    s_m = np.linspace(0.0, 1.0, 50)[None, :] * geo.total_m[:, None]
    xy = lg.sample(starts, geo, r, s_m)
    for k in range(len(geo.owner)):
        path = lg.to_path(tuple(starts[geo.owner[k]]), geo, k, r)
        assert 600.0 - 1e-6 <= path.length_m <= 1100.0 + 1e-6
        assert np.allclose(path.end[:2], goals[geo.owner[k], :2], atol=1e-6)
        assert np.allclose(path.pose_at(s_m[k])[:, :2], xy[k], atol=1e-6)


@pytest.mark.deterministic
def test_chaotic_starts_never_hold_a_pair_that_cannot_turn_away() -> None:
    from gcs.model import _spaced_poses
    from gcs.planning.separation import escape_clearance

    r, need = 133.0, 11.0
    head_on = np.array([[0.0, 0.0, 0.0]]), np.array([25.0, 0.0, math.pi])
    parallel = np.array([[0.0, 0.0, 0.0]]), np.array([0.0, 25.0, 0.0])
    assert escape_clearance(*head_on, r)[0] < need  # 25 m nose to nose: nothing keeps 11 m
    assert escape_clearance(*parallel, r)[0] == pytest.approx(25.0)  # side by side: straight on
    poses = _spaced_poses(np.random.default_rng(1), 40, 250.0, 20.0, (-math.pi, math.pi), r, need)
    for i in range(1, 40):
        d = np.hypot(*(poses[:i, :2] - poses[i, :2]).T)
        assert d.min() >= 20.0
        assert escape_clearance(poses[:i], poses[i], r).min() >= need


@pytest.mark.deterministic
def test_while_the_plan_is_made_vehicles_on_a_collision_course_turn_away() -> None:
    from gcs.planning.separation import interval_min, lead_poses, lead_turns

    starts = np.array([[0.0, 0.0, 0.0], [120.0, 0.0, math.pi], [0.0, 300.0, 0.0]])  # two nose to nose
    r, c, lead = 60.0, 8.0, 10.0
    turns = lead_turns(starts, c, r, lead, enough_m=40.0)
    s = np.linspace(0.0, c * lead, 81)
    straight = lead_poses(starts, np.zeros(3, dtype=np.int64), r, s)[..., :2]
    flown = lead_poses(starts, turns, r, s)[..., :2]
    assert interval_min(straight[1] - straight[0])[0] < 1.0  # straight on they would meet
    assert interval_min(flown[1] - flown[0])[0] > 30.0
    assert turns[2] == 0  # nobody near: straight on
    # the poses at the end of the lead are where the turns take them (the plan starts there)
    end = lead_poses(starts, turns, r, c * lead)
    assert np.allclose(end[:, :2], flown[:, -1]) and end.shape == (3, 3)


def _lead_turns_every_pair(starts, c_mps, r_m, lead_s, enough_m, dt_s=0.25, rounds=3):
    """The lead-turn search as first written: every other vehicle, every choice, every round."""
    from gcs.planning.separation import interval_min, lead_poses

    n = len(starts)
    s = c_mps * np.append(np.arange(0.0, lead_s, dt_s), lead_s)
    modes = np.array([0, 1, -1])
    traj = np.stack([lead_poses(starts, np.full(n, m), r_m, s)[..., :2] for m in modes], axis=1)
    pick = np.zeros(n, dtype=np.int64)
    for _ in range(rounds):
        changed = False
        for i in range(n):
            others = traj[np.arange(n) != i, pick[np.arange(n) != i]]
            clr = np.array([interval_min(others - traj[i, m][None])[0].min() for m in range(3)])
            clr = np.minimum(clr, enough_m)
            best = int(np.argmax(clr))
            if clr[best] > clr[pick[i]] + 1e-9:
                pick[i], changed = best, True
        if not changed:
            break
    return modes[pick]


@pytest.mark.deterministic
def test_lead_turns_looking_only_at_pairs_within_reach_choose_as_every_pair_does() -> None:
    """Only pairs that start within ``enough + 2 c lead`` can decide a choice; the search that
    skips the others (and computes each pair's 3 x 3 closest approaches once) must choose
    exactly what the every-pair search chooses: crowds, sparse fleets, pairs at the reach."""
    from gcs.planning.separation import lead_turns

    rng = np.random.default_rng(11)
    turned = 0
    for _ in range(80):
        n = int(rng.integers(2, 30))
        spread = float(rng.choice([20.0, 60.0, 200.0, 800.0]))
        starts = np.column_stack([rng.uniform(-spread, spread, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
        c, r = float(rng.uniform(5.0, 15.0)), float(rng.uniform(30.0, 150.0))
        lead, enough = float(rng.choice([2.0, 5.0, 10.0])), float(rng.uniform(10.0, 60.0))
        want = _lead_turns_every_pair(starts, c, r, lead, enough)
        assert np.array_equal(lead_turns(starts, c, r, lead, enough), want)
        turned += int(np.any(want != 0))
    assert turned > 40  # most cases turn someone: the comparison is not all straight on
    # two nose to nose just inside the reach: they must still turn away from each other
    c, lead, enough = 10.0, 5.0, 30.0
    gap = enough + 2 * c * lead - 1.0
    starts = np.array([[0.0, 0.0, 0.0], [gap, 0.0, math.pi]])
    want = _lead_turns_every_pair(starts, c, 60.0, lead, enough)
    assert np.any(want != 0) and np.array_equal(lead_turns(starts, c, 60.0, lead, enough), want)


@pytest.mark.deterministic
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


@pytest.mark.deterministic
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


@pytest.mark.deterministic
def test_closest_approach_is_what_the_trajectories_do() -> None:
    f, vmin, vmax, wmax, c, box = CASES[0]
    starts = spaced_starts(16, box, 30.0, 3)
    p = plan_rendezvous(starts, f.positions_m, 0.0, vmin, vmax, wmax, c, safety_m=10.0)
    t = np.linspace(0.0, p.t_s, 4001)
    pos = np.stack([p.poses_at(tt)[:, :2] for tt in t])
    d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=3)
    d[:, np.arange(16), np.arange(16)] = np.inf
    brute = d.min()
    # exact between samples: only the chords of arcs (a few cm) apart from a dense check
    assert abs(p.min_separation_m - brute) <= 0.2
    free = plan_rendezvous(starts, f.positions_m, 0.0, vmin, vmax, wmax, c, stretches=(1.0,))
    sep, pair, _ = closest_approach(
        [v.path for v in free.vehicles], [v.speed_mps for v in free.vehicles], free.t_s
    )
    if all(not v.knots for v in free.vehicles):  # constant speeds: the same trajectories
        assert sep == pytest.approx(free.min_separation_m, abs=1e-6) and pair == free.closest_pair


@pytest.mark.deterministic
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


# ----------------------------------------------------------------------------- missions


def _cfg_text(**over: str) -> str:
    """``configs/cases/example1-16-chaotic.toml`` (the untuned case the bench flies too), with
    the given tables' bodies replaced."""
    import re

    text = (ROOT / "configs" / "cases" / "example1-16-chaotic.toml").read_text(encoding="utf-8")
    parts = re.split(r"(?m)^\[(\w+)\]\n", text)
    tables = {parts[k]: parts[k + 1].strip() for k in range(1, len(parts), 2)}
    tables.update(over)
    return 'name = "t"\n' + "".join(f"\n[{k}]\n{v}\n" for k, v in tables.items())


def _model(tmp_path, text: str):
    from gcs import config as config_mod
    from gcs import model, report
    from gcs.formation.cache import cached_design

    p = tmp_path / "s.toml"
    p.write_text(text)
    cfg = config_mod.load(p)
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    res = model.run(cfg, d)
    return cfg, res, report.metrics(res)


@pytest.mark.deterministic
def test_rendezvous_assembles_example1_from_a_chaotic_start_where_the_law_alone_does_not(tmp_path) -> None:
    """Example 1's formation and limits from +-200 m with any headings (issue: the law alone
    was not assembled after 600 s): the rendezvous brings every vehicle to its slot at T and
    the law finishes; slots are a permutation, the shape is exact in slot order."""
    cfg, res, m = _model(tmp_path, _cfg_text())
    assert cfg.assembly.method == "rendezvous" and cfg.assembly.repel  # the defaults of a new config
    assert m["converged"] and m["assembly_time_s"] < 200.0, m["assembly_time_s"]
    assert m["final_distance_error_max_m"] < 0.5
    slots = res.data["slot_of"].astype(int)
    assert sorted(slots.tolist()) == list(range(16)) and not np.array_equal(slots, np.arange(16))
    _, _, law = _model(tmp_path, _cfg_text(assembly='method = "law"\nrepel = false\ntimeout_s = 600.0'))
    assert not law["converged"]


@pytest.mark.deterministic
def test_rendezvous_assembles_the_ten_agent_case_of_the_issue(tmp_path) -> None:
    """10 agents, 30 m triangle, 12-22 m/s, 0.25 rad/s, c = 15 m/s, +-200 m: the law alone took
    660 s and passed two agents 0.16 m apart."""
    text = _cfg_text(
        formation='shape = "triangle"\nrows = 4\nspacing_m = 30.0\nheading_deg = 0.0',
        limits="v_min_mps = 12.0\nv_max_mps = 22.0\nomega_max_radps = 0.25",
        law="c_mps = 15.0\nm = 8.0",
        initial='mode = "chaotic"\ncentre_m = [0.0, 0.0]\nspread_m = 200.0\nseed = 1',
        report="safety_distance_m = 10.0",
    )
    _, _, m = _model(tmp_path, text)
    assert m["converged"] and m["assembly_time_s"] < 200.0, m["assembly_time_s"]
    assert m["min_interagent_distance_m"] > 1.0  # reported either way; the separation term acts below 10 m


@pytest.mark.deterministic
def test_chaotic_starts_keep_twice_the_safety_distance(tmp_path) -> None:
    from scipy.spatial.distance import pdist

    from gcs import config as config_mod
    from gcs import model

    p = tmp_path / "s.toml"
    p.write_text(_cfg_text())
    q, _ = model.initial_states(config_mod.load(p))
    assert pdist(q).min() >= 30.0
    p.write_text(_cfg_text(initial='mode = "chaotic"\nspread_m = 20.0\nmin_spacing_m = 50.0'))
    with pytest.raises(ConfigError, match=r"initial\.min_spacing_m"):
        model.initial_states(config_mod.load(p))


@pytest.mark.deterministic
def test_denser_graphs_are_faster(tmp_path) -> None:
    from gcs import config as config_mod
    from gcs.formation.gains import design

    p = tmp_path / "s.toml"
    p.write_text(_cfg_text(formation='shape = "lattice"\nrows = 4\ncols = 4\nspacing_m = 30.0'))
    sparse = config_mod.load(p).formation
    p.write_text(
        _cfg_text(
            formation='shape = "lattice"\nrows = 4\ncols = 4\nspacing_m = 30.0\n'
            "neighbours_within_spacings = 2.0"
        )
    )
    dense = config_mod.load(p).formation
    assert len(dense.edges) > len(sparse.edges)
    d_s = np.linalg.norm(
        sparse.positions_m[sparse.edges[:, 0]] - sparse.positions_m[sparse.edges[:, 1]], axis=1
    )
    d_d = np.linalg.norm(dense.positions_m[dense.edges[:, 0]] - dense.positions_m[dense.edges[:, 1]], axis=1)
    assert d_s.max() <= 30.0 + 1e-6 and d_d.max() <= 60.0 + 1e-6
    assert np.allclose(dense.distances_m, d_d)
    r_s = design(sparse, "sdp", 1.0).rate_per_s
    r_d = design(dense, "sdp", 1.0).rate_per_s
    assert r_d > 1.5 * r_s, (r_s, r_d)


@pytest.mark.deterministic
def test_gcs_check_says_what_cannot_be_flown(tmp_path) -> None:
    import json
    import subprocess
    import sys

    def check(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "gcs.cli", "check", *args], capture_output=True, text=True, timeout=300
        )

    ok = check("configs/paper-example1-16.toml", "--json")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    doc = json.loads(ok.stdout)
    assert doc["ok"] and {f["key"] for f in doc["findings"]} >= {"gain_rate_per_s", "turn_rate_margin"}
    # a 100-vehicle lattice whose rate is below 0.01 /s (assembled by the law: no 100-vehicle
    # rendezvous planned here; 5 x 20: 0.0043 /s with the sparse and the anchored formulation;
    # the issue's 10 x 10 is 0.034 /s sparse, 0.0102 /s anchored with the pinned solvers, 0.0051 /s
    # with cvxpy 1.8), and a rendezvous that cannot finish in time
    p = tmp_path / "bad.toml"
    p.write_text(
        _cfg_text(
            formation='shape = "lattice"\nrows = 5\ncols = 20\nspacing_m = 30.0',
            assembly='method = "law"\ntimeout_s = 20.0',
        )
    )
    bad = check(str(p), "--json")
    assert bad.returncode == 1, bad.stderr
    failed = {f["key"]: f for f in json.loads(bad.stdout)["findings"] if not f["ok"]}
    assert set(failed) == {"gain_rate_per_s"}, failed
    assert failed["gain_rate_per_s"]["value"] < 0.01
    assert "neighbours_within_spacings" in failed["gain_rate_per_s"]["problem"]
    p.write_text(_cfg_text(assembly="timeout_s = 20.0"))
    bad = check(str(p), "--json")
    failed = {f["key"]: f for f in json.loads(bad.stdout)["findings"] if not f["ok"]}
    assert bad.returncode == 1 and set(failed) == {"rendezvous_time_s"}, failed
    assert "timeout_s = 20" in failed["rendezvous_time_s"]["problem"]
    # starts too dense to keep apart (4 vehicles in a +-15 m box, safety 15 m): the planned
    # closest approach is flagged, with the pair (planned in about a second: the planner keeps
    # what the starts keep instead of searching for what no leg can give)
    p.write_text(
        _cfg_text(
            formation='shape = "square-triangle"\nrows = 2\nspacing_m = 40.0\nheading_deg = 180.0',
            initial='mode = "chaotic"\ncentre_m = [600.0, 0.0]\nspread_m = 15.0\nseed = 3\n'
            "min_spacing_m = 0.0",
        )
    )
    bad = check(str(p), "--json")
    failed = {f["key"]: f for f in json.loads(bad.stdout)["findings"] if not f["ok"]}
    assert bad.returncode == 1 and set(failed) == {"planned_closest_approach_m"}, bad.stdout
    assert failed["planned_closest_approach_m"]["value"] < 15.0
    assert "vehicles 1 and 3" in failed["planned_closest_approach_m"]["problem"]
    # the same problems as lines, one each (a small config: no 100-vehicle plan twice)
    p.write_text(_cfg_text(assembly="timeout_s = 20.0"))
    text = check(str(p))
    lines = [ln for ln in text.stdout.splitlines() if ln.startswith("gcs: check:")]
    assert text.returncode == 1 and any("timeout_s = 20" in ln for ln in lines), text.stdout
    p.write_text("name = 3\n")
    assert check(str(p)).returncode == 2


# ----------------------------------------------------------------------------- live


@pytest.mark.deterministic
def test_live_lockstep_rendezvous_flies_like_the_model(tmp_path) -> None:
    """Example 1's formation from a chaotic +-200 m start over the real pool and sockets,
    stepped by the bridge: rendezvous, law, path; the same phases and numbers close to the
    model run of the same config."""
    import dataclasses

    from gcs import config as config_mod
    from gcs import model, report
    from gcs.fleet import Fleet
    from gcs.formation.cache import cached_design

    cfg = config_mod.load("configs/rendezvous-16-chaotic.toml")
    # a path of 200 m straight and a half turn (483 m) instead of the config's 945 m: the
    # comparison is with the model of the same config, the suite's time goes to the rendezvous
    short = dataclasses.replace(cfg.path, goal=(-200.0, -180.0, 0.0), word="LSL")
    cfg = dataclasses.replace(cfg, path=short)
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    ref = report.metrics(model.run(cfg, d))
    with Fleet.connect(cfg, sim=True, lockstep=True, out_dir=tmp_path / "run") as fleet:
        fleet.arm()
        final = fleet.fly()
        m = fleet.write_report(compare_model=False, figures_png=False)
        plan = fleet.supervisor.mission.rendezvous
    assert final == "done" and m["converged"], m.get("events")
    assert plan is not None and sorted(plan.assignment.tolist()) == list(range(16))
    # measured (483 m path): live 81.6 s / 1.99 m against the model's 80.9 s / 2.04 m
    # (the 945 m path: 115.4 s / 1.04 m against 114.6 s / 1.04 m)
    assert abs(m["assembly_time_s"] - ref["assembly_time_s"]) < 0.2 * ref["assembly_time_s"]
    assert m["waypoint_error_max_m"] <= 2.98
    assert m["path_length_m"] == pytest.approx(483.0, abs=1.0)
    assert set(m["min_interagent_distance_by_phase_m"]) == {"rendezvous", "assemble", "path"}
    print(
        f"live lockstep rendezvous: {m['assembly_time_s']:.1f} s / {m['waypoint_error_max_m']} m, "
        f"model {ref['assembly_time_s']:.1f} s / {ref['waypoint_error_max_m']} m"
    )


def test_live_real_time_rendezvous_is_planned_off_the_loop(tmp_path) -> None:
    """Real time (coarse health only): the plan is made in a worker process while every vehicle
    flies straight at c, handed back, flown, and the formation assembles."""
    from gcs.fleet import Fleet

    p = tmp_path / "s.toml"
    from pathlib import Path

    text = Path("configs/paper-assembly-6.toml").read_text()
    text = text.replace('method = "law"', 'method = "rendezvous"').replace("repel = false", "repel = true")
    text = text.replace("safety_distance_m = 0.0", "safety_distance_m = 5.0").replace(
        "min_spacing_m = 0.0", ""
    )
    p.write_text(text)
    with Fleet.connect(p, sim=True, out_dir=tmp_path / "run", speedup=4.0) as fleet:
        sup = fleet.supervisor
        fleet.arm()
        t = fleet.assemble(timeout_s=300.0)
        events = [e for _, e in sup.stats.events]
    assert any(e.startswith("rendezvous: planning") for e in events), events
    assert any(e.startswith("rendezvous: T =") for e in events), events
    assert sup.mission.rendezvous is not None and sup.mission.rendezvous_t0_s is not None
    assert t >= sup.mission.rendezvous_t0_s + sup.mission.rendezvous.t_s


def test_distributed_rendezvous_each_agent_flies_its_leg_to_its_slot(tmp_path) -> None:
    """Distributed, real time over Zenoh: the supervisor plans off the loop, each agent gets its
    leg and its slot's gain row in the mission message, flies the leg, and at ``T`` every
    vehicle is near its slot (the law then assembles the formation)."""
    from pathlib import Path

    from gcs.fleet import Fleet

    text = Path("configs/paper-assembly-6.toml").read_text()
    text = text.replace('method = "law"', 'method = "rendezvous"')
    text = text.replace("safety_distance_m = 0.0", "safety_distance_m = 5.0").replace(
        "min_spacing_m = 0.0", ""
    )
    p = tmp_path / "s.toml"
    p.write_text(text)
    with Fleet.connect(p, sim=True, distributed=True, out_dir=tmp_path / "run", speedup=4.0) as fleet:
        sup = fleet.supervisor
        fleet.arm()
        t = fleet.assemble(timeout_s=300.0)
        plan, t0 = sup.mission.rendezvous, sup.mission.rendezvous_t0_s
        msg = sup.message
        m = fleet.write_report(compare_model=False, figures_png=False)
    events = [e for _, e in sup.stats.events]
    assert any(e.startswith("rendezvous: T =") for e in events), events
    assert any(e.endswith(": assemble") for e in events), events  # published at T
    assert plan is not None and t0 is not None and t >= t0 + plan.t_s
    assert msg is not None and msg.legs is not None and set(msg.legs) == set(range(1, 7))
    assert {k: g.slot for k, g in msg.legs.items()} == {k + 1: int(s) for k, s in enumerate(plan.assignment)}
    # where the vehicles were at T (the supervisor's record of the agents' states)
    tr = np.asarray(sup.traj.t_s)
    k_t = int(np.searchsorted(tr, t0 + plan.t_s))
    q_t = np.asarray(sup.traj.q_m)[k_t]
    miss = np.hypot(*(q_t - plan.poses_at(plan.t_s)[:, :2]).T)
    # at the legs' start every vehicle is where the plan starts it: the lead turns were flown
    k_0 = int(np.searchsorted(tr, t0))
    start_miss = np.hypot(*(np.asarray(sup.traj.q_m)[k_0] - plan.poses_at(0.0)[:, :2]).T)
    turns = sup.mission.lead_turns
    print(f"distributed rendezvous: lead turns {turns}, start miss {np.round(start_miss, 2)} m")
    assert turns.any() and np.nanmax(start_miss) < 3.0, (turns, start_miss)
    print(f"distributed rendezvous: miss at T {np.round(miss, 2)} m, assembled at {t:.1f} s")
    # measured over 5 runs: at most 0.32 m (before the plan waited for every vehicle to report,
    # 2 runs in 7 planned vehicles 5 and 6 from (0, 0) and missed by 65-143 m)
    assert np.nanmax(miss) < 2.0, miss
    assert m["assembly_time_s"] is not None and "rendezvous" in m["min_interagent_distance_by_phase_m"]


@pytest.mark.deterministic
def test_the_rendezvous_is_planned_only_once_every_vehicle_reports() -> None:
    """A vehicle not reporting yet has no measured pose: the plan waits (everyone straight at
    c) and names it, and is made as soon as all report."""
    from gcs import config
    from gcs.formation.gains import design
    from gcs.mission import RENDEZVOUS, Mission
    from gcs.model import initial_states

    cfg = config.load("configs/rendezvous-16-chaotic.toml")
    m = Mission(cfg, design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s))
    q, psi = initial_states(cfg)
    active = np.ones(cfg.formation.n, dtype=bool)
    active[[4, 5]] = False
    cmd = m.step(0.0, np.where(active[:, None], q, 0.0), psi, active)
    assert m.rendezvous is None and m.pending_rendezvous is None and m.rendezvous_waiting_for == [5, 6]
    assert (
        cmd.phase == RENDEZVOUS and np.allclose(cmd.v_mps, cfg.law.c_mps) and np.allclose(cmd.omega_radps, 0)
    )
    m.step(0.05, q, psi, np.ones(cfg.formation.n, dtype=bool))
    assert m.rendezvous is not None and m.rendezvous_waiting_for == []


@pytest.mark.deterministic
def test_bottleneck_is_the_smallest_largest_cost_of_any_assignment() -> None:
    """Against every permutation (n <= 6), with ties, and the assignment reaches it."""
    from gcs.planning.rendezvous import bottleneck

    rng = np.random.default_rng(4)
    for trial in range(60):
        n = int(rng.integers(1, 7))
        cost = np.round(rng.uniform(0.0, 20.0, (n, n)), trial % 2)
        brute = min(max(cost[i, p[i]] for i in range(n)) for p in itertools.permutations(range(n)))
        assert bottleneck(cost) == brute
        cols = assign(cost, "max")
        assert sorted(cols.tolist()) == list(range(n)) and cost[np.arange(n), cols].max() == brute


@pytest.mark.deterministic
def test_every_pair_closest_approach_matches_brute_force() -> None:
    """The k-d tree prefilter loses no pair: exact below the need (inf means >= need) and the
    overall closest approach equal to every pair solved exactly, between samples too."""
    from gcs.planning.separation import clearance_matrix, closest, interval_min, pair_minima

    rng = np.random.default_rng(5)
    for _ in range(30):
        n, k = int(rng.integers(2, 50)), int(rng.integers(1, 40))
        t = np.arange(k) * 0.5
        pos = rng.uniform(-200, 200, (n, 1, 2)) + rng.uniform(-15, 15, (n, 1, 2)) * t[None, :, None]
        pos = pos + rng.normal(0.0, 3.0, (n, k, 2))
        ref = np.full((n, n), math.inf)
        for i in range(n - 1):
            ref[i, i + 1 :] = ref[i + 1 :, i] = interval_min(pos[i + 1 :] - pos[i][None])[0]
        need = float(rng.uniform(5.0, 60.0))
        reach = float(np.sqrt((np.diff(pos, axis=1) ** 2).sum(axis=2)).max()) if k > 1 else 0.0
        pm = pair_minima(pos, need, reach)
        below = ref < need
        np.testing.assert_allclose(pm[below], ref[below], rtol=0.0, atol=1e-9)
        assert (pm[~below] >= need - 1e-9).all()
        d, (i, j), _ = closest(pos, t)
        assert d == pytest.approx(ref.min(), abs=1e-9) and ref[i, j] == pytest.approx(d, abs=1e-9)
        if n > 3:  # candidates (the first rows) against the others, bounding boxes per block
            m = clearance_matrix(pos[:3], pos[3:], need, reach)
            sub = ref[:3, 3:]
            np.testing.assert_allclose(m[sub < need], sub[sub < need], rtol=0.0, atol=1e-9)
            assert (m[sub >= need] >= need - 1e-9).all()


@pytest.mark.deterministic
def test_starts_just_short_of_their_slots_get_a_plan() -> None:
    """250 vehicles within 20 m of a 30 m lattice's slots, headings within 30 degrees (the
    closed-loop bench's start), planned from where the 10 s lead takes them: the first T is
    small, and a vehicle just ahead of its slot needs T to grow until a loop fits its speed
    window. A fixed 40 steps of 2 % raised 'none within the iterations' here."""
    from gcs import config, model
    from gcs.planning.fleetplans import rendezvous_for

    cfg = config.parse(
        {
            "name": "near",
            "formation": {"shape": "lattice", "rows": 10, "cols": 25, "spacing_m": 30.0},
            "limits": {"v_min_mps": 8.0, "v_max_mps": 15.0, "omega_max_radps": math.pi / 35},
            "law": {"c_mps": 10.0, "m": 8.0},
            "initial": {"mode": "near-nominal", "spread_m": 20.0, "heading_spread_deg": 30.0, "seed": 3},
        }
    )
    from gcs.formation.gains import design
    from gcs.mission import Mission

    m = Mission(cfg, design(cfg.formation, "closed-form", 1.0))
    m.plan_lead_s, m.lead_manoeuvres = 10.0, True  # as a real-time supervisor plans
    q, psi = model.initial_states(cfg)
    _, starts = m.rendezvous_request(0.0, q, psi)
    plan = rendezvous_for(cfg, math.atan2(m.p0[1], m.p0[0]), starts)
    assert len(plan.vehicles) == 250 and plan.t_s >= plan.t_min_s > 0.0
    lim = cfg.law
    _check_legs(
        plan,
        starts,
        cfg.formation,
        lim.v_min_mps,
        lim.v_max_mps,
        lim.omega_max_radps,
        lim.c_mps,
        cfg.heading_rad,
    )
