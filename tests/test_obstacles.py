"""Obstacle checks are exact, and re-planning returns a path that clears every inflated circle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.errors import PlanningError
from gcs.planning import dubins as D
from gcs.planning.obstacles import Obstacle, min_clearance_m, plan, segment_distance_m

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core

OBSTACLES = (Obstacle(450.0, 100.0, 40.0), Obstacle(240.0, 225.0, 70.0))
START, GOAL = (500.0, 200.0, 0.0), (100.0, 100.0, math.radians(225.0))


def _dense_clearance(path: D.Path, obstacles) -> float:
    pts = path.pose_at(np.linspace(0.0, path.length_m, 20001))[:, :2]
    return min(float(np.min(np.hypot(pts[:, 0] - o.x_m, pts[:, 1] - o.y_m)) - o.radius_m) for o in obstacles)


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(["L", "R", "S"]),
    st.floats(0.1, 700.0),
    st.floats(5.0, 150.0),
    st.floats(-300, 300),
    st.floats(-300, 300),
)
def test_segment_distance_matches_dense_sampling(kind, length, radius, ox, oy) -> None:
    seg = D.Segment(kind, length, radius if kind != "S" else math.inf)
    pose = (10.0, -20.0, 0.7)
    exact = segment_distance_m(pose, seg, ox, oy)
    pts = D.advance(pose, seg, np.linspace(0.0, length, 40001))
    dense = float(np.min(np.hypot(pts[:, 0] - ox, pts[:, 1] - oy)))
    assert exact <= dense + 1e-9  # never over-estimates the clearance
    assert dense - exact < length / 40000 + 1e-6


def test_point_plan_matches_paper_and_inflated_plan_replans() -> None:
    direct = plan(START, GOAL, 90.0, OBSTACLES)
    assert direct.chosen == "RSL" and direct.method == "direct"
    verdict = {c.candidate.word: c.collides for c in direct.candidates if c.candidate.feasible}
    assert verdict["LSL"] and verdict["LSR"] and not verdict["RSL"]
    # a 10-agent formation of 20 m edges has radius 34.6 m: the paper's RSL (24 m clearance) is unsafe
    inflate = 34.64 + 5.0
    formation_plan = plan(START, GOAL, 90.0, OBSTACLES, inflate_m=inflate)
    assert formation_plan.method in ("via-point", "enlarged-radius")
    grown = [o.inflated(inflate) for o in OBSTACLES]
    assert _dense_clearance(formation_plan.path, grown) >= -1e-6
    assert min_clearance_m(formation_plan.path, grown) >= 0.0
    end = formation_plan.path.end
    assert math.hypot(end[0] - GOAL[0], end[1] - GOAL[1]) < 1e-6


def test_enlarged_radius_path_is_safe_and_curvature_bounded() -> None:
    from gcs.planning.obstacles import _enlarged_radius

    grown = [o.inflated(39.64) for o in OBSTACLES]
    p = _enlarged_radius(START, GOAL, 90.0, grown, 4.0, 31)
    if p is None:
        pytest.skip("no enlarged-radius solution for this query")
    assert min_clearance_m(p, grown) >= 0.0
    assert all(s.radius_m >= 90.0 for s in p.segments if s.kind != "S")
    end = p.end
    assert math.hypot(end[0] - GOAL[0], end[1] - GOAL[1]) < 1e-6


def test_start_inside_an_obstacle_is_refused() -> None:
    with pytest.raises(PlanningError, match="start: expected a pose outside obstacle 1"):
        plan((450.0, 100.0, 0.0), GOAL, 90.0, OBSTACLES)


def test_forced_unsafe_word_is_refused() -> None:
    with pytest.raises(PlanningError, match="word: LSL passes"):
        plan(START, GOAL, 90.0, OBSTACLES, word="LSL")
