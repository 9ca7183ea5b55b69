"""Shapes a user writes: the built-in V, echelon, line and circle, explicit positions without
edges (the generated rigid graph), and such a shape flown from a chaotic start through the
rendezvous and a turning path with path tracking, arriving in formation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from gcs import config, model
from gcs.errors import ConfigError
from gcs.formation import shapes as S
from gcs.formation.cache import cached_design
from gcs.formation.gains import design_closed_form, design_sdp
from gcs.mission import Mission
from gcs.report import metrics

pytestmark = pytest.mark.deterministic

V7 = [[0.0, 0.0], [-30.0, 30.0], [-30.0, -30.0], [-60.0, 60.0], [-60.0, -60.0], [-90.0, 90.0], [-90.0, -90.0]]

SCENARIO = """
name = "v7"

[formation]
shape = "explicit"
positions_m = {positions}

[limits]
v_min_mps = 10.0
v_max_mps = 18.0
omega_max_radps = 0.15

[law]
c_mps = 12.0
m = 10.0
path_tracking = {tracking}

[initial]
mode = "chaotic"
centre_m = [0.0, 0.0]
spread_m = 250.0
heading_spread_deg = 180.0
seed = {seed}

[assembly]
method = "rendezvous"
distance_tol_m = 0.5
heading_tol_deg = 2.0
dwell_s = 2.0
timeout_s = 900.0

[path]
start = [0.0, 0.0, 0.0]
goal = [1200.0, 600.0, 90.0]
radius_m = 120.0

[run]
dt_s = 0.05
max_time_s = 2000.0

[report]
safety_distance_m = 10.0
"""


def _cfg(tmp_path: Path, text: str) -> config.ScenarioConfig:
    p = tmp_path / "s.toml"
    p.write_text(text, encoding="utf-8")
    return config.load(p)


@pytest.mark.parametrize(
    "formation",
    [
        S.v_shape(7, 42.43),
        S.v_shape(12, 30.0, angle_deg=30.0),
        S.echelon(5, 30.0),
        S.echelon(6, 30.0, angle_deg=-60.0),
        S.line_abreast(6, 30.0),
        S.circle(8, 60.0),
        S.generated(V7, "v7"),
    ],
    ids=lambda f: f.name,
)
def test_built_in_and_generated_shapes_have_a_verified_design(formation: S.Formation) -> None:
    """Each generated graph is a triangulation (E = 3n - 3 - h for a planar one; a line's chain
    has 2n - 3 edges) on which both designers give a verified design: kernel exactly
    span{1, z*}, every other eigenvalue stable."""
    n = formation.n
    if formation.graph == "generated (a chain along the line)":
        assert len(formation.edges) == 2 * n - 3 and len(formation.triangles()) == n - 2
    else:
        assert formation.graph == "generated (Delaunay)"
        q = formation.positions_m
        eq = ConvexHull(q).equations  # points on the boundary, those on a hull edge included
        boundary = int(np.sum(np.any(np.abs(q @ eq[:, :2].T + eq[:, 2]) < 1e-6 * np.ptp(q), axis=1)))
        assert len(formation.edges) == 3 * n - 3 - boundary
    for d in (design_closed_form(formation), design_sdp(formation, 1.0)):
        assert d.verification.ok, d.verification
        assert d.rate_per_s > 0


def test_the_v_is_what_its_parameters_say() -> None:
    f = S.v_shape(5, 20.0, angle_deg=30.0)
    q = f.positions_m
    assert q[0].tolist() == [0.0, 0.0]
    a = math.radians(30.0)
    assert q[1] == pytest.approx([-20 * math.cos(a), 20 * math.sin(a)])  # left wing
    assert q[2] == pytest.approx([-20 * math.cos(a), -20 * math.sin(a)])  # right wing
    assert q[4] == pytest.approx([-40 * math.cos(a), -40 * math.sin(a)])
    e = S.echelon(4, 10.0, angle_deg=-45.0).positions_m
    assert e[3] == pytest.approx([-30 / math.sqrt(2), 30 / math.sqrt(2)])  # negative: to the left
    c = S.circle(4, 5.0).positions_m
    assert np.linalg.norm(c, axis=1) == pytest.approx([5.0] * 4)


def test_explicit_positions_without_edges_get_the_generated_graph(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path, SCENARIO.format(positions=V7, tracking="true", seed=1))
    f = cfg.formation
    assert f.graph == "generated (Delaunay)" and f.n == 7
    assert np.array_equal(f.edges, S.rigid_edges(f.positions_m))


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            'shape = "explicit"\npositions_m = [[0, 0], [1, 0], [0, 1]]\ndistances_m = [1, 1, 1]',
            "formation.distances_m: expected edges to go with it",
        ),
        ('shape = "v"\nagents = 2\nspacing_m = 10.0', "formation.agents: expected an integer >= 3"),
        ('shape = "v"\nagents = 5\nspacing_m = 10.0\nangle_deg = 95.0', "formation.angle_deg: expected"),
        ('shape = "circle"\nagents = 5', "formation.radius_m: expected a value"),
        (
            'shape = "explicit"\npositions_m = [[0, 0], [1, 0], [1, 0]]',
            "formation.positions_m: expected distinct",
        ),
    ],
)
def test_a_bad_shape_is_one_clear_line(tmp_path: Path, table: str, message: str) -> None:
    text = f'name = "bad"\n[formation]\n{table}\n[limits]\nv_min_mps = 1.0\nv_max_mps = 2.0\n'
    text += "omega_max_radps = 0.5\n[law]\nc_mps = 1.5\n"
    with pytest.raises(ConfigError, match=message):
        _cfg(tmp_path, text)


def test_built_in_shapes_load_from_a_config(tmp_path: Path) -> None:
    base = "[limits]\nv_min_mps = 1.0\nv_max_mps = 2.0\nomega_max_radps = 0.5\n[law]\nc_mps = 1.5\n"
    for table, n in (
        ('shape = "v"\nagents = 9\nspacing_m = 30.0\nangle_deg = 40.0', 9),
        ('shape = "echelon"\nagents = 4\nspacing_m = 30.0', 4),
        ('shape = "line"\nagents = 5\nspacing_m = 30.0', 5),
        ('shape = "circle"\nagents = 6\nradius_m = 50.0', 6),
    ):
        cfg = _cfg(tmp_path, f'name = "s"\n[formation]\n{table}\n{base}')
        assert cfg.formation.n == n and cfg.formation.graph.startswith("generated")


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 3])
def test_a_users_v_from_a_chaotic_start_flies_its_turning_path_in_shape(tmp_path: Path, seed: int) -> None:
    """The V that broke up: 7 agents, 180 m span, +-250 m chaotic start, the rendezvous, a
    turning path, path tracking on. The rendezvous gives the vehicles other slots than their
    numbers, and the path-tracking directions, one a vehicle, must reach the law in the law's
    (slot) order: handed over in vehicle order, the formation flew 681 m off its waypoints
    (seed 1) and still said ``completed``."""
    cfg = _cfg(tmp_path, SCENARIO.format(positions=V7, tracking="true", seed=seed))
    design = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    result = model.run(cfg, design)
    assert not np.array_equal(result.data["slot_of"], np.arange(7)), "the rendezvous kept every slot"
    m = metrics(result)
    assert m["completed"] and m["arrival"] == "in formation", m["arrival_error_m"]
    assert m["waypoint_error_max_all_agents_m"] <= 2.0
    assert m["min_interagent_distance_m"] >= cfg.report.safety_distance_m
    assert m["final_distance_error_max_m"] < 1.0


def test_a_formation_that_arrives_out_of_shape_is_not_completed(tmp_path: Path) -> None:
    """``completed`` means arrived in shape: a vehicle kept 40 m off its slot all along the path
    ends the mission as ``arrived out of formation`` with the error, not completed. The error
    is the shape's: the formation's centre moves 40/7 m with that vehicle, which is then
    40 (6/7) m from its slot."""
    cfg = _cfg(tmp_path, SCENARIO.format(positions=V7, tracking="false", seed=1))
    design = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    mission = Mission(cfg, design)
    q = np.array(V7) + [10.0, 0.0]
    psi = np.zeros(7)
    mission.phase = "assemble"  # as if the rendezvous were done
    for k in range(100_000):
        t = k * cfg.dt_s
        cmd = mission.step(t, q, psi)
        if cmd.phase == "done":
            break
        if mission.reference is not None:  # every vehicle on its slot of the reference, but one
            x, y, ps = mission.reference.pose(t)
            q = np.array([x, y]) + mission.offsets_m
            q[3] += [0.0, 40.0]
            psi = np.full(7, ps)
    assert mission.phase == "done"
    assert mission.arrival_error_m == pytest.approx(40.0 * 6 / 7, abs=1e-6)
    assert not mission.arrived_in_shape
    assert mission.arrival_tol_m == pytest.approx(0.25 * 42.4264, rel=1e-3)
    assert mission.arrival_text().startswith("arrived out of formation: every vehicle within 34.29 m")
