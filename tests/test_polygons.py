"""Polygon obstacles (gcs.planning.polygons, gcs.planning.roadmap): exact clearances of segments
and arcs on hand-made cases and against dense sampling, the roadmap planner's certificate,
config errors, and ``gcs check`` naming the obstacle that blocks the path."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from simtools import fly_lockstep_report

from gcs import config as config_mod
from gcs.errors import ConfigError, InputError, PlanningError
from gcs.planning.dubins import Path as DPath
from gcs.planning.dubins import Segment
from gcs.planning.obstacles import Obstacle, min_clearance_m, plan
from gcs.planning.polygons import PolygonObstacle, points_to_segments_m

pytestmark = pytest.mark.deterministic

ROOT = Path(__file__).resolve().parents[1]
SQUARE = PolygonObstacle(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)))
# a U open to the west: its notch is x 0..6, y -4..4
U = PolygonObstacle(
    ((0.0, -10.0), (10.0, -10.0), (10.0, 10.0), (0.0, 10.0), (0.0, 4.0), (6.0, 4.0), (6.0, -4.0), (0.0, -4.0))
)


def _line(p0: tuple[float, float], p1: tuple[float, float]) -> tuple[tuple[float, float, float], Segment]:
    psi = math.atan2(p1[1] - p0[1], p1[0] - p0[0])
    return (p0[0], p0[1], psi), Segment("S", math.hypot(p1[0] - p0[0], p1[1] - p0[1]))


def _arc(
    centre: tuple[float, float], r: float, from_deg: float, sweep_deg: float, kind: str = "L"
) -> tuple[tuple[float, float, float], Segment]:
    """An arc round ``centre`` from direction ``from_deg``, ``kind`` L (counter-clockwise) or R."""
    a = math.radians(from_deg)
    turn = 1 if kind == "L" else -1
    pose = (centre[0] + r * math.cos(a), centre[1] + r * math.sin(a), a + turn * math.pi / 2.0)
    return pose, Segment(kind, r * math.radians(sweep_deg), r)


def _clearance(ob: PolygonObstacle, piece: tuple[tuple[float, float, float], Segment]) -> float:
    pose, seg = piece
    return ob.segment_clearance_m(pose, seg.kind, seg.length_m, seg.radius_m)


@pytest.mark.parametrize(
    ("piece", "want"),
    [
        (_line((-5.0, 15.0), (15.0, 15.0)), 5.0),  # along the top edge, 5 m above it
        (_line((15.0, -5.0), (15.0, 15.0)), 5.0),  # beside the east edge
        (_line((20.0, 20.0), (13.0, 14.0)), 5.0),  # ends 3, 4 from the corner (10, 10)
        (_line((-5.0, 5.0), (15.0, 5.0)), 0.0),  # straight through
        (_line((2.0, 2.0), (8.0, 8.0)), 0.0),  # wholly inside
        (_arc((5.0, 5.0), 10.0, 0.0, 360.0), 10.0 - math.hypot(5.0, 5.0)),  # a circle round it
        (_arc((25.0, 5.0), 10.0, 90.0, 180.0), 5.0),  # its west half: (15, 5) faces the east edge
        (_arc((25.0, 5.0), 10.0, -90.0, 180.0), math.hypot(15.0, 5.0)),  # its east half: the ends count
        (_arc((25.0, 5.0), 10.0, 90.0, 180.0, "R"), math.hypot(15.0, 5.0)),  # clockwise: the east half
        (_arc((5.0, 5.0), 2.0, 0.0, 360.0), 0.0),  # inside
        (_arc((5.0, 20.0), 5.0, 180.0, 180.0), 5.0),  # the lower half, over the top edge
        (_arc((5.0, 14.0), 5.0, 180.0, 180.0), 0.0),  # dips 1 m into the square
    ],
)
def test_clearance_of_segments_and_arcs_from_a_square_is_exact(piece: tuple, want: float) -> None:
    assert _clearance(SQUARE, piece) == pytest.approx(want, abs=1e-9)


def test_the_notch_of_a_non_convex_polygon_is_free_space() -> None:
    # a line into the notch, 2 m from its sides and 1 m from its bottom
    assert _clearance(U, _line((-10.0, 0.0), (5.0, 0.0))) == pytest.approx(1.0, abs=1e-9)
    # a circle in the notch: 1 m from the notch's sides at y = +-4
    assert _clearance(U, _arc((3.0, 0.0), 3.0, 0.0, 360.0)) == pytest.approx(0.0, abs=1e-9)
    assert _clearance(U, _arc((2.5, 0.0), 2.5, 0.0, 360.0)) == pytest.approx(1.0, abs=1e-9)
    assert bool(U.contains([[3.0, 0.0]])[0]) is False and bool(U.contains([[8.0, 0.0]])[0]) is True
    grown = U.inflated(1.5)
    assert _clearance(grown, _line((-10.0, 0.0), (5.0, 0.0))) == pytest.approx(-0.5, abs=1e-9)
    assert grown.point_clearance_m([[3.0, 0.0]])[0] == pytest.approx(1.5)  # 3 m from the notch's end
    assert grown.point_clearance_m([[8.0, 0.0]])[0] < -1.5  # inside the polygon itself


def _random_polygon(rng: np.random.Generator) -> PolygonObstacle:
    """A star-shaped polygon (simple by construction), convex or not."""
    k = int(rng.integers(3, 11))
    ang = (np.arange(k) + rng.uniform(0.0, 0.4, k)) * 2.0 * math.pi / k  # gaps under pi: simple
    rad = rng.uniform(5.0, 30.0, k)
    c = rng.uniform(-20.0, 20.0, 2)
    return _star(c, ang, rad)


def _star(c: np.ndarray, ang: np.ndarray, rad: np.ndarray) -> PolygonObstacle:
    pts = c + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    return PolygonObstacle(tuple((float(x), float(y)) for x, y in pts))


def _sampled_distance(ob: PolygonObstacle, pose: tuple[float, float, float], seg: Segment, n: int) -> float:
    path = DPath(pose, (seg,))
    pts = path.pose_at(np.linspace(0.0, seg.length_m, n))[:, :2]
    a, b = ob.edges
    d = points_to_segments_m(pts, a, b).min(axis=1)
    return 0.0 if ob.contains(pts).any() else float(d.min())


def test_clearance_agrees_with_dense_sampling_on_random_polygons_and_pieces() -> None:
    """The exact distance is never above the densest sampled one, and the sampled one is above it
    by at most half a sample spacing (the spacing bounds how far the closest point lies from a
    sample); crossings are zero in both."""
    rng = np.random.default_rng(11)
    crossings = 0
    for _ in range(300):
        ob = _random_polygon(rng)
        pose = (*rng.uniform(-60.0, 60.0, 2), rng.uniform(-math.pi, math.pi))
        kind = str(rng.choice(["S", "L", "R"]))
        seg = Segment(
            kind, float(rng.uniform(5.0, 150.0)), float(rng.uniform(5.0, 60.0)) if kind != "S" else math.inf
        )
        n = 4001
        exact = ob.segment_clearance_m(pose, seg.kind, seg.length_m, seg.radius_m)
        sampled = _sampled_distance(ob, pose, seg, n)
        assert exact <= sampled + 1e-9
        assert sampled - exact <= 0.5 * seg.length_m / (n - 1) + 1e-6
        crossings += exact == 0.0
    assert 30 < crossings < 270  # both kinds of case were drawn


def _polygon_field(seed: int, n: int) -> list[PolygonObstacle]:
    """``n`` random polygons between x 150 and 850, none covering the line's ends."""
    rng = np.random.default_rng(seed)
    out: list[PolygonObstacle] = []
    while len(out) < n:
        k = int(rng.integers(3, 9))
        ang = (np.arange(k) + rng.uniform(0.0, 0.4, k)) * 2.0 * math.pi / k
        rad = rng.uniform(15.0, 45.0, k)
        c = np.array([rng.uniform(150.0, 850.0), rng.uniform(-150.0, 150.0)])
        out.append(_star(c, ang, rad))
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_roadmap_path_is_clear_of_every_grown_polygon(seed: int) -> None:
    """Through a field of 12 random polygons, many of them not convex: the plan is clear by the
    exact checks and by dense sampling, and no longer than twice the straight line."""
    field = _polygon_field(seed, 12)
    pl = plan((0.0, 0.0, 0.0), (1000.0, 0.0, 0.0), 40.0, field, inflate_m=15.0)
    assert pl.method in ("direct", "roadmap")
    assert pl.clearance_m >= -1e-9
    assert min_clearance_m(pl.path, pl.obstacles) >= -1e-9
    pts = pl.path.sample(0.25)[:, :2]
    for ob in pl.obstacles:
        assert ob.point_clearance_m(pts).min() >= -1e-6
    assert pl.path.length_m < 2000.0
    assert np.allclose(pl.path.end, (1000.0, 0.0, 0.0), atol=1e-6)


def test_a_wall_across_the_path_is_flown_round() -> None:
    wall = PolygonObstacle(((400.0, -200.0), (430.0, -200.0), (430.0, 300.0), (400.0, 300.0)))
    pl = plan((0.0, 0.0, 0.0), (800.0, 0.0, 0.0), 50.0, [wall], inflate_m=20.0)
    assert pl.method == "roadmap" and pl.clearance_m >= -1e-9
    ys = pl.path.sample(1.0)[:, 1]
    assert ys.min() < -220.0  # round the south end, the shorter way
    # within a few per cent of the hand-computed bound: the two tangents to the grown wall's
    # south-west and south-east corners, plus the turns
    lower = math.hypot(400.0, 220.0) + 30.0 + math.hypot(370.0, 220.0)
    assert lower < pl.path.length_m < 1.1 * lower


def test_a_start_or_goal_inside_a_polygon_is_refused_by_name() -> None:
    with pytest.raises(PlanningError, match=r"goal: expected a pose outside obstacle 1 \(polygon of 4"):
        plan((-100.0, 5.0, 0.0), (5.0, 5.0, 0.0), 20.0, [SQUARE])
    with pytest.raises(PlanningError, match="start: expected a pose outside obstacle 2"):
        plan((-20.0, 0.0, 0.0), (100.0, 0.0, 0.0), 20.0, [SQUARE, Obstacle(-20.0, 0.0, 5.0)])


@pytest.mark.parametrize(
    ("vertices", "message"),
    [
        ([[0, 0], [1, 0]], "polygon_m: expected a list of at least 3"),
        ([[0, 0], [1, 0], ["a", 1]], r"polygon_m\[2\]: expected \[x, y\], two finite numbers"),
        ([[0, 0], [1, 0], [2, 0]], "polygon_m: expected vertices enclosing an area"),
        ([[0, 0], [10, 10], [10, 0], [0, 10]], "polygon_m: expected a simple polygon"),
    ],
)
def test_a_bad_polygon_is_refused_with_its_key(vertices: list, message: str) -> None:
    data = tomllib.loads((ROOT / "configs" / "paper-obstacles-10.toml").read_text())
    data["obstacles"].append({"polygon_m": vertices})
    with pytest.raises(ConfigError, match=r"obstacles\[2\]\." + message):
        config_mod.parse(data)


def test_a_table_with_both_a_circle_and_a_polygon_is_refused() -> None:
    data = tomllib.loads((ROOT / "configs" / "paper-obstacles-10.toml").read_text())
    data["obstacles"][0]["polygon_m"] = [[0, 0], [1, 0], [0, 1]]
    with pytest.raises(ConfigError, match=r"obstacles\[0\]: expected a circle .* or a polygon .*, got both"):
        config_mod.parse(data)
    with pytest.raises(InputError, match="polygon_m: expected at least 3"):
        PolygonObstacle(((0.0, 0.0), (1.0, 1.0)))  # type: ignore[arg-type]


def test_check_names_the_obstacle_that_makes_the_path_impossible() -> None:
    """A goal at the bottom of a pocket too narrow to turn in: without the pocket's polygon the
    path plans, so ``gcs check`` names it."""
    from gcs.formation.cache import cached_design
    from gcs.preflight import preflight

    data = tomllib.loads((ROOT / "configs" / "paper-obstacles-10.toml").read_text())
    # a pocket opening east, 80 m wide inside, round the goal (100, 100) heading 225 deg
    data["obstacles"].append(
        {"polygon_m": [[0, 40], [220, 40], [220, 50], [40, 50], [40, 150], [220, 150], [220, 160], [0, 160]]}
    )
    cfg = config_mod.parse(data)
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    bad = [f for f in preflight(cfg, d) if not f.ok]
    assert [f.key for f in bad] == ["path_planned"], [f.problem for f in bad]
    assert "without obstacle 3 (polygon of 8 vertices" in bad[0].problem, bad[0].problem


def _six_round_polygons(tmp_path: Path, tracking: bool, shift_m: float, spread_m: float = 300.0) -> Path:
    """Six vehicles from a chaotic start (``spread_m``), a path through three polygons on the
    straight line to the goal (a U, an L, a triangle), the polygons ``shift_m`` further along."""
    import tomli_w

    doc = tomllib.loads((ROOT / "configs" / "sweeps" / "lattice-chaotic.toml").read_text())
    doc["initial"].update(seed=1, spread_m=spread_m)
    doc["law"]["path_tracking"] = tracking
    goal = 1300.0 + shift_m
    doc["path"] = {"start": [0.0, 0.0, 0.0], "goal": [goal, 0.0, 0.0], "radius_m": 150.0, "margin_m": 5.0}
    polys = [
        [[350, -60], [470, -60], [470, 180], [350, 180], [350, 120], [420, 120], [420, 0], [350, 0]],
        [[650, -200], [700, -200], [700, -20], [800, -20], [800, 30], [650, 30]],
        [[950, 60], [1100, 0], [1000, 200]],
    ]
    doc["obstacles"] = [{"polygon_m": [[x + shift_m, y] for x, y in pg]} for pg in polys]
    p = tmp_path / "polygons.toml"
    p.write_text(tomli_w.dumps(doc))
    return p


def test_a_fleet_flies_round_polygons_over_the_pool_in_lockstep(tmp_path: Path) -> None:
    """Over real UDP to the pool on its clock: the path is the roadmap's, and every vehicle
    keeps the path margin from every polygon itself. Law-only: the paper's law on the path
    (0.45 m waypoint error, 5.97 m from the polygons; with tracking 0.016 m and 5.73 m)."""
    m = fly_lockstep_report(_six_round_polygons(tmp_path, False, 300.0, spread_m=120.0), tmp_path / "run")
    assert m["completed"], m["events"]
    assert m["plan_method"] == "roadmap"
    assert m["min_obstacle_clearance_m"] >= 5.0  # every vehicle keeps the path margin
    assert m["min_interagent_distance_m"] >= 10.0
    print(
        f"polygons (law-only): waypoint {m['waypoint_error_max_m']} m, "
        f"obstacle clearance {m['min_obstacle_clearance_m']:.2f} m, "
        f"closest {m['min_interagent_distance_m']:.2f} m, "
        f"path {m['path_length_m']:.0f} m planned in {m['plan_time_s']:.2f} s"
    )


def test_a_formation_that_assembles_inside_a_grown_polygon_stops_and_says_why(tmp_path: Path) -> None:
    """The assembly does not plan round obstacles: this start assembles with the formation's
    centre 355 m along, inside the U grown by the formation's radius. No path can start there;
    the run ends with the vehicles loitering and the report names the obstacle."""
    m = fly_lockstep_report(_six_round_polygons(tmp_path, False, 0.0), tmp_path / "run")
    assert not m["completed"] and m["final_state"] == "stalled"
    why = m["phase_unreachable"]
    assert why.startswith(
        "path: none from where the formation assembled: start: expected a pose outside obstacle 1"
    ), why
