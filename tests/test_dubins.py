"""Dubins planner: the paper's lengths, and invariants over generated queries."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from gcs.errors import InputError
from gcs.planning import dubins as D

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core

PAPER = [
    # Example 1 (Sec. 5.2, Fig. 10)
    ("0,0,180", "380,0,180", {"LSL": 945.4867, "RSR": 945.4867, "LSR": 1104.7414, "RSL": 1104.7414}),
    # Example 2 (Fig. 14), goal y = -100 (the paper's text dropped the minus sign)
    ("0,50,180", "350,-100,90", {"LSL": 690.9483, "RSL": 958.9849, "LSR": 1163.5421, "RSR": 1208.0569}),
]


def _plan_json(*args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "plan", *args, "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(out.stdout)


@pytest.mark.parametrize(("start", "goal", "lengths"), PAPER)
def test_gcs_plan_reproduces_paper_lengths(start: str, goal: str, lengths: dict[str, float]) -> None:
    obj = _plan_json(f"--start={start}", f"--goal={goal}", "--radius", "90")
    got = {c["word"]: c["length"] for c in obj["candidates"] if c["feasible"]}
    for word, length in lengths.items():
        assert got[word] == pytest.approx(length, abs=1e-4), word
    assert obj["length"] == pytest.approx(min(lengths.values()), abs=1e-4)
    for c in obj["candidates"]:
        if c["feasible"]:
            assert sum(c["segments"]) == pytest.approx(c["length"], rel=1e-12)
    assert obj["plan_time_s"] < 1.0


def test_obstacle_scenario_rsl_shortest_safe() -> None:
    obj = _plan_json(
        "--start=500,200,0",
        "--goal=100,100,225",
        "--radius",
        "90",
        "--obstacle",
        "450,100,40",
        "--obstacle",
        "240,225,70",
    )
    by_word = {c["word"]: c for c in obj["candidates"]}
    assert by_word["LSL"]["collides"] and by_word["LSR"]["collides"]
    assert not by_word["RSL"]["collides"] and not by_word["RSR"]["collides"]
    assert obj["chosen"] == "RSL" and obj["method"] == "direct"
    # the paper's RSL passes about 24 m from the first circle
    assert 20.0 < obj["clearance_m"] < 28.0


poses = st.tuples(
    st.floats(-500, 500, allow_nan=False),
    st.floats(-500, 500, allow_nan=False),
    st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False),
)
radii = st.floats(1.0, 200.0, allow_nan=False)


def _angle_err(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@settings(max_examples=300, deadline=None)
@given(poses, poses, radii)
def test_every_candidate_reaches_goal_with_bounded_curvature(s, g, r) -> None:
    cands = D.candidates(s, g, r)
    assert any(c.feasible for c in cands[:4])  # CSC always exists for equal radii
    for c in cands:
        if c.path is None:
            continue
        p = c.path
        assert p.length_m == pytest.approx(sum(p.segment_lengths_m), rel=1e-12, abs=1e-12)
        end = p.pose_at(p.length_m)[0]
        assert math.hypot(end[0] - g[0], end[1] - g[1]) < 1e-6 * max(1.0, r)
        assert _angle_err(end[2], g[2]) < 1e-6
        # sampled poses: curvature (heading change per metre) never above 1/R
        s_m = np.linspace(0.0, p.length_m, 201)
        pts = p.pose_at(s_m)
        dpsi = np.abs(np.diff(pts[:, 2]))
        assert np.all(dpsi <= np.diff(s_m) / r * (1 + 1e-9) + 1e-12)
        # and the positions move no faster than arc length (unit speed)
        chord = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
        assert np.all(chord <= np.diff(s_m) * (1 + 1e-9) + 1e-9)
        assert all(seg.radius_m >= r * (1 - 1e-12) for seg in p.segments if seg.kind != "S")


@settings(max_examples=300, deadline=None)
@given(poses, poses, radii)
@example((1.0, 0.0, 0.0), (1.0, 0.0, 1e-9), 1.0)  # found by hypothesis: a full circle was said
def test_shortest_is_no_longer_than_any_word(s, g, r) -> None:
    best = D.shortest(s, g, r)
    for c in D.candidates(s, g, r):
        assert best.length_m <= c.length_m + 1e-9


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(poses, poses, radii), min_size=1, max_size=40))
@example([((1.0, 0.0, 0.0), (1.0, 0.0, 1e-9), 1.0)])  # centres 1e-9 m apart: one arc, both solvers
def test_batch_equals_single(queries) -> None:
    S = np.array([q[0] for q in queries])
    G = np.array([q[1] for q in queries])
    R = np.array([q[2] for q in queries])
    res = D.batch(S, G, R)
    for k, (s, g, r) in enumerate(queries):
        for w, c in enumerate(D.candidates(s, g, r)):
            if c.path is None:
                assert math.isinf(res.lengths_m[k, w])
            else:
                np.testing.assert_allclose(res.segment_lengths_m[k, w], c.path.segment_lengths_m, atol=1e-7)
        assert res.best_length_m[k] == pytest.approx(D.shortest(s, g, r).length_m, abs=1e-7)


def test_pose_at_is_exact_on_arcs() -> None:
    # a full left circle of radius 50 from the origin heading +x: centre (0, 50)
    p = D.Path((0.0, 0.0, 0.0), (D.Segment("L", 2 * math.pi * 50, 50.0),), "L")
    s = np.linspace(0, p.length_m, 37)
    xy = p.pose_at(s)[:, :2]
    np.testing.assert_allclose(np.hypot(xy[:, 0], xy[:, 1] - 50.0), 50.0, atol=1e-9)


@pytest.mark.parametrize(
    ("start", "goal", "radius"),
    [((0, 0), (1, 1, 1), 10), ((0, 0, float("nan")), (1, 1, 1), 10), ((0, 0, 0), (1, 1, 1), -3)],
)
def test_bad_queries_name_the_field(start, goal, radius) -> None:
    with pytest.raises(InputError) as exc:
        D.shortest(start, goal, radius)
    assert any(f in str(exc.value) for f in ("start", "radius_m"))


@settings(max_examples=100, deadline=None)
@given(poses, poses, radii)
def test_shortest_word_matches_shortest(s, g, r) -> None:
    word, lengths = D.shortest_word(s, g, r)
    path = D.shortest(s, g, r)
    assert word == path.word
    np.testing.assert_allclose(lengths, path.segment_lengths_m, atol=1e-9)


@pytest.mark.parametrize("span_m", [5.0, 60.0, 400.0, 3000.0])
def test_length_matrix_is_the_batch_solver_on_every_pair(span_m: float) -> None:
    """The rendezvous cost matrix (blocked, shared trigonometry, CCC only within 4 R) and the
    paired lengths equal the six-word batch solver's shortest length on all n x m pairs, near
    and far, and refuse bad input by name."""
    rng = np.random.default_rng(int(span_m))
    n, m, r = 70, 90, 50.0
    a = np.column_stack([rng.uniform(-span_m, span_m, (n, 2)), rng.uniform(-7.0, 7.0, n)])
    b = np.column_stack([rng.uniform(-span_m, span_m, (m, 2)), rng.uniform(-7.0, 7.0, m)])
    b[:5] = a[:5]  # a goal on a start: zero length
    got = D.length_matrix(a, b, r)
    want = D.batch(np.repeat(a, m, axis=0), np.tile(b, (n, 1)), r).best_length_m.reshape(n, m)
    assert got.shape == (n, m)
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)
    assert np.allclose(np.diag(got[:5, :5]), 0.0, atol=1e-9)
    pairs = D.length_pairs(np.repeat(a, m, axis=0), np.tile(b, (n, 1)), r)  # the paired form
    np.testing.assert_allclose(pairs.reshape(n, m), want, rtol=0.0, atol=1e-9)
    with pytest.raises(InputError, match="starts/goals"):
        D.length_matrix(a[:, :2], b, r)
    with pytest.raises(InputError, match="radius_m"):
        D.length_matrix(a, b, 0.0)


def _hard_queries(rng: np.random.Generator) -> list[tuple[D.Pose, D.Pose, float]]:
    """Queries a shared-trigonometry solver gets wrong most easily: equal poses, equal positions
    or headings, goals a hair away or straight ahead, concentric and tangent circles, near and
    far, with small and large radii (3,000 of each span and radius)."""
    rows = []
    for span_m, r in ((2000.0, 90.0), (300.0, 90.0), (60.0, 50.0), (5.0, 50.0), (1e-6, 20.0), (200.0, 1.0)):
        s = np.column_stack([rng.uniform(-span_m, span_m, (3000, 2)), rng.uniform(-7.0, 7.0, 3000)])
        g = np.column_stack([rng.uniform(-span_m, span_m, (3000, 2)), rng.uniform(-7.0, 7.0, 3000)])
        g[:300] = s[:300]  # the same pose
        g[300:600, :2] = s[300:600, :2]  # the same position
        g[600:900, 2] = s[600:900, 2]  # the same heading
        g[900:1200] = s[900:1200] + [1e-7, 0.0, 1e-12]  # a hair away
        g[1200:1500] = s[1200:1500] + [0.0, 2.0 * r, 0.0]  # the left start circle is the right goal one
        g[1200:1500, 2] = s[1200:1500, 2] + math.pi  # ... turned round: concentric and tangent circles
        # straight ahead: arcs of zero within round-off (from 1 mm: closer, the batch solver's
        # circle centres, differences of numbers near r, lose the direction; the single query's
        # normalised forms do not)
        ahead = rng.uniform(1e-3, 1e-3 + 3.0 * span_m, 300)
        g[1500:1800] = s[1500:1800] + np.column_stack(
            [ahead * np.cos(s[1500:1800, 2]), ahead * np.sin(s[1500:1800, 2]), np.zeros(300)]
        )
        rows += [(tuple(map(float, a)), tuple(map(float, b)), r) for a, b in zip(s, g, strict=True)]
    return rows


def test_single_query_is_the_batch_solver_on_hard_queries() -> None:
    """The single query (normalised closed forms, trigonometry shared, CCC middle arc > pi) and
    the batch solver (world coordinates, every word, both CCC solutions) agree on the shortest
    length and word for queries a shared-trigonometry solver gets wrong most easily: equal
    poses, equal positions or headings, goals a hair away or straight ahead, concentric and
    tangent circles, near and far, with small and large radii."""
    rows = _hard_queries(np.random.default_rng(7))
    S = np.array([q[0] for q in rows])
    G = np.array([q[1] for q in rows])
    R = np.array([q[2] for q in rows])
    res = D.batch(S, G, R)
    got = [D.shortest_word(a, b, r) for a, b, r in rows]
    lengths = np.array([sum(seg) for _, seg in got])
    np.testing.assert_allclose(lengths, res.best_length_m, rtol=0.0, atol=1e-7)
    words = np.array([D.WORDS.index(w) for w, _ in got])
    tie = np.abs(res.lengths_m[np.arange(len(rows)), words] - res.best_length_m) <= 1e-7
    assert tie.all(), np.flatnonzero(~tie)[:5]
    assert (lengths[:300] == 0.0).all()  # nothing to fly between equal poses
    ahead = np.hypot(G[:, 0] - S[:, 0], G[:, 1] - S[:, 1]).reshape(6, 3000)[:, 1500:1800]
    np.testing.assert_allclose(lengths.reshape(6, 3000)[:, 1500:1800], ahead, rtol=1e-9, atol=1e-7)


@pytest.mark.skipif(
    not D.COMPILED, reason="the compiled Dubins query is not built (no C compiler at install)"
)
def test_the_compiled_single_query_gives_the_python_codes_bits() -> None:
    """gcs/planning/_dubins_c.c mirrors ``_shortest_lengths`` operation for operation: the same
    word and the same bits on the hard queries and on random ones, CCC words on and off, through
    ``shortest_word``'s checks (which fall back to Python for anything but tuples of floats)."""
    rng = np.random.default_rng(11)
    rows = _hard_queries(rng)
    far = rng.uniform(-5000.0, 5000.0, (20000, 6))
    far[:, 2::3] = rng.uniform(-20.0, 20.0, (20000, 2))  # headings, several turns round
    radii = rng.uniform(0.5, 300.0, 20000)
    rows += [
        ((a, b, c), (d, e, f), r) for (a, b, c, d, e, f), r in zip(far.tolist(), radii.tolist(), strict=True)
    ]
    for ccc in (True, False):
        got = [D._compiled.shortest_lengths(*s, *g, r, ccc) for s, g, r in rows]
        want = [D._shortest_lengths_py(*s, *g, r, ccc) for s, g, r in rows]
        diff = [k for k, (a, b) in enumerate(zip(got, want, strict=True)) if a != b]
        assert not diff, [(rows[k], got[k], want[k]) for k in diff[:3]]
    for s, g, r in rows[::7]:
        w, seg = D.shortest_word(s, g, r)
        k, *lengths = D._shortest_lengths_py(*s, *g, r, True)
        assert (w, seg) == (D.WORDS[k], tuple(lengths))
        assert D.shortest_word(list(s), np.array(g), int(r) or 1) == D.shortest_word(s, g, float(int(r) or 1))
    for bad in ((0.0, 0.0, math.nan), (0.0, math.inf, 0.0), (0.0, 0.0), (0.0, 0.0, 0.0, 0.0)):
        with pytest.raises(InputError, match="start"):
            D.shortest_word(bad, (1.0, 0.0, 0.0), 10.0)
    for r in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(InputError, match="radius_m"):
            D.shortest_word((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), r)
