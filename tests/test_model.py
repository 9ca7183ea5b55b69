"""Model runs reproduce the paper's scenarios (Sec. 5) with ideal unicycle kinematics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs import model, report
from gcs.config import InitialConfig

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core


def _seed_metrics(cfg, d, seed: int) -> dict:
    return report.metrics(model.run(cfg, d, seed=seed))


def test_six_agents_assemble_from_100_chaotic_starts(designs) -> None:
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial

    cfg, d = designs("paper-assembly-6")
    worst_t, worst_e, worst_h, min_pair = 0.0, 0.0, 0.0, math.inf
    with ProcessPoolExecutor(2) as pool:  # independent, exact runs: one per core
        runs = list(pool.map(partial(_seed_metrics, cfg, d), range(100), chunksize=10))
    for seed, m in enumerate(runs):
        assert m["converged"], f"seed {seed}: no convergence within {cfg.assembly.timeout_s} s"
        assert m["final_distance_error_max_m"] < 0.1
        assert m["final_heading_error_max_deg"] < 1.0
        worst_t = max(worst_t, m["assembly_time_s"])
        worst_e = max(worst_e, m["final_distance_error_max_m"])
        worst_h = max(worst_h, m["final_heading_error_max_deg"])
        min_pair = min(min_pair, m["min_interagent_distance_m"])
    print(
        f"6-agent chaotic assembly, 100 seeds: worst time {worst_t:.1f} s, worst distance error "
        f"{worst_e:.3f} m, worst heading error {worst_h:.3f} deg, closest pass {min_pair:.2f} m"
    )


def test_runs_are_deterministic_for_a_seed(designs) -> None:
    cfg, d = designs("paper-assembly-6")
    a, b = model.run(cfg, d, seed=7), model.run(cfg, d, seed=7)
    np.testing.assert_array_equal(a.data["q_m"], b.data["q_m"])
    c = model.run(cfg, d, seed=8)
    assert a.data["q_m"].shape != c.data["q_m"].shape or not np.array_equal(a.data["q_m"], c.data["q_m"])


PAPER_MAX = {"paper-example1-16": 2.98, "paper-example2-16": 4.21}


@pytest.mark.parametrize("name", list(PAPER_MAX))
def test_examples_reproduce_waypoint_tables(designs, name: str, tmp_path) -> None:
    cfg, d = designs(name)
    r = model.run(cfg, d)
    m = report.write(r, tmp_path)
    assert m["converged"] and m["completed"]
    assert m["path_word"] == cfg.path.word
    assert m["path_length_m"] == pytest.approx({"RSR": 945.4867, "LSR": 1163.5421}[cfg.path.word], abs=1e-3)
    wp = m["waypoint_errors_m"]
    paper = cfg.report.paper_waypoint_errors_m
    assert set(map(int, wp)) == set(paper)
    for agent, errs in wp.items():
        assert len(errs) == len(paper[int(agent)]) == cfg.path.waypoints - 1
    # the paper's law alone: no worse than the paper's table
    assert m["waypoint_error_max_m"] <= PAPER_MAX[name]
    assert m["min_interagent_distance_m"] >= cfg.report.safety_distance_m
    # with the path-tracking guidance: below the paper's, and below the law alone
    tracked = dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, enabled=True))
    mt = report.metrics(model.run(tracked, d))
    assert mt["waypoint_error_max_m"] < m["waypoint_error_max_m"]
    assert mt["waypoint_error_max_m"] < PAPER_MAX[name]
    print(
        f"{name}: waypoint error max {m['waypoint_error_max_m']:.2f} m (law only), "
        f"{mt['waypoint_error_max_m']:.2f} m (tracking), paper {PAPER_MAX[name]:.2f} m"
    )
    for png in ("trajectories.png", "errors.png", "commands.png"):
        assert (tmp_path / png).stat().st_size > 10_000


def test_obstacle_run_replans_and_every_agent_clears_both_circles(designs) -> None:
    cfg, d = designs("paper-obstacles-10")
    r = model.run(cfg, d)
    m = report.metrics(r)
    assert m["converged"] and m["completed"]
    # the paper's RSL passes 24 m from circle 1, less than the formation radius (34.6 m): re-planned
    assert m["plan_method"] in ("via-point", "enlarged-radius")
    assert m["min_obstacle_clearance_m"] > 0.0
    q = r.data["q_m"]
    for ob in cfg.obstacles:
        assert np.min(np.linalg.norm(q - [ob.x_m, ob.y_m], axis=2)) > ob.radius_m
    assert m["min_interagent_distance_m"] >= cfg.report.safety_distance_m
    print(
        f"obstacles: {m['plan_method']} {m['path_word']} {m['path_length_m']:.1f} m, "
        f"clearance {m['min_obstacle_clearance_m']:.2f} m, "
        f"closest agents {m['min_interagent_distance_m']:.2f} m"
    )


def test_near_nominal_start_is_quick(designs) -> None:
    cfg, d = designs("paper-obstacles-10")
    ini = InitialConfig("near-nominal", (420.0, 200.0), 0.5, 2.0, 3)
    r = model.run(cfg, d, initial=ini)
    assert r.assembly_time_s is not None and r.assembly_time_s < 30.0


def test_waypoint_distance_survives_gaps_in_a_track() -> None:
    """An agent absent for a while (NaN rows) keeps its waypoint errors from the rest of its track."""
    from gcs.report import point_to_polyline_m

    line = np.array([[0.0, 0.0], [1.0, 0.0], [np.nan, np.nan], [3.0, 0.0], [4.0, 0.0]])
    got = point_to_polyline_m(np.array([[2.0, 1.0], [0.5, 0.5], [3.5, -2.0]]), line)
    assert got == pytest.approx([2**0.5, 0.5, 2.0])  # the gap (1..3) is not a segment
    assert point_to_polyline_m(
        np.array([[2.0, 1.0]]), np.array([[np.nan, np.nan], [2.0, 0.0]])
    ) == pytest.approx([1.0])
    assert np.isnan(point_to_polyline_m(np.array([[0.0, 0.0]]), np.full((3, 2), np.nan)))[0]


@pytest.mark.parametrize(
    ("name", "seed", "repel"),
    [("sweeps/lattice-chaotic", 2, None), ("paper-example1-16", 0, True)],
)
def test_a_mission_without_commands_keeps_the_phases_and_the_reference(
    name: str, seed: int, repel: bool | None
) -> None:
    """The distributed supervisor's mission (``commands = False``: its agents compute their
    own) passes the same phases and reference as the mission that commands the fleet, fed the
    same states, on a flight where the separation term acts; every command is NaN."""
    import tomllib
    from pathlib import Path

    from gcs import config
    from gcs.formation.gains import design
    from gcs.mission import DONE, Mission

    doc = tomllib.loads((Path(__file__).resolve().parent.parent / "configs" / f"{name}.toml").read_text())
    doc.setdefault("initial", {})["seed"] = seed
    if repel is not None:
        doc.setdefault("assembly", {})["repel"] = repel
    cfg = config.parse(doc, name)
    d = design(cfg.formation, "closed-form", 1.0)
    flying, watching = Mission(cfg, d), Mission(cfg, d)
    watching.commands = False
    q, psi = model.initial_states(cfg)
    phases = []
    for k in range(math.ceil(cfg.max_time_s / cfg.dt_s)):
        t = k * cfg.dt_s
        cmd, seen = flying.step(t, q, psi), watching.step(t, q, psi)
        assert seen.phase == cmd.phase, f"{name} t = {t:.2f} s"
        assert (seen.ref_pose is None) == (cmd.ref_pose is None)
        if cmd.ref_pose is not None:
            assert np.array_equal(seen.ref_pose, cmd.ref_pose)
        assert np.array_equal(seen.p, cmd.p)
        assert np.isnan(seen.v_mps).all() and np.isnan(seen.omega_radps).all()
        if not phases or phases[-1] != cmd.phase:
            phases.append(cmd.phase)
        if cmd.phase == DONE:
            break
        q, psi = model.unicycle_step(q, psi, cmd.v_mps, cmd.omega_radps, cfg.dt_s)
    assert len(phases) == 3 and phases[-1] == DONE, phases  # rendezvous or path on the way
    assert flying.repel_ticks > 0, "the flight should make the separation term act"
    assert watching.repel_ticks == 0
    assert watching.assembly_time_s == flying.assembly_time_s is not None
