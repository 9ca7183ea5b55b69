"""Reproducible flights: lockstep live runs are exact and identical on any machine; a controller
stall (the cause of the drifting runs) is reproduced deterministically, said, and recovered."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.fleet import Fleet, default_agents_per_process
from gcs.live.pools import lockstep_physics_hz
from gcs.mission import PATH, Mission
from gcs.predict import MAX_PREDICT_S, carry
from sim.fixedrate import FixedRateLoop

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core

KEYS = ("assembly_time_s", "waypoint_error_max_m", "final_distance_error_max_m", "min_interagent_distance_m")


def _fly(cfg, out, on_tick=None) -> tuple[dict, Fleet]:
    with Fleet.connect(cfg, sim=True, lockstep=True, out_dir=out) as fleet:
        fleet.arm()
        final = fleet.fly(on_tick=on_tick)
        m = fleet.write_report(compare_model=False, figures_png=False)
    assert final == "done", m.get("events")
    written = {p.name for p in fleet.out_dir.iterdir()}
    assert {"metrics.json", "report.md", "run.npz", "mission.json"} <= written  # no figures asked
    assert not any(name.endswith(".png") for name in written), written
    return m, fleet


@pytest.fixture(scope="module")
def example1_lockstep(tmp_path_factory: pytest.TempPathFactory, load_cfg, designs) -> dict:
    m, _ = _fly("configs/paper-example1-16.toml", tmp_path_factory.mktemp("ls") / "run")
    return m


def test_lockstep_example1_flies_like_the_model_and_within_the_paper(
    example1_lockstep, load_cfg, designs
) -> None:
    """Over the real pool and sockets, stepped by the bridge: exact numbers, no wall clock."""
    from gcs import model, report

    m = example1_lockstep
    ref = report.metrics(model.run(*designs("paper-example1-16")))
    summary = {k: (m[k], ref[k]) for k in KEYS}
    assert m["lockstep"] and m["late_ticks"] == 0 and not m["degraded"], (summary, m["degraded_reasons"])
    assert m["path_word"] == "RSR" and m["completed"]
    # measured 1.658 m (model 1.728 m, paper 2.98 m)
    assert m["waypoint_error_max_m"] <= 2.98, summary
    assert abs(m["waypoint_error_max_m"] - ref["waypoint_error_max_m"]) < 0.5, summary
    # the vehicles fly a while during arming before the mission clock starts: assembly 159.4 s
    assert abs(m["assembly_time_s"] - ref["assembly_time_s"]) <= 0.3 * ref["assembly_time_s"], summary
    assert m["min_interagent_distance_m"] >= m["safety_distance_m"], summary
    assert m["max_command_gap_s"] == pytest.approx(0.05, abs=1e-6)


def test_lockstep_runs_are_identical(tmp_path, load_cfg) -> None:
    """Two runs, one over shared sockets (the default) and one with a socket per vehicle
    (``[live] sockets``): the same numbers, bit for bit."""
    import dataclasses

    cfg = load_cfg("paper-assembly-6")
    a, fa = _fly(cfg, tmp_path / "a")
    per_vehicle = dataclasses.replace(cfg, live=dataclasses.replace(cfg.live, sockets="per-vehicle"))
    b, fb = _fly(per_vehicle, tmp_path / "b")
    assert len({id(lk.transport.sock) for lk in fa.links.links}) == 1  # one socket for the six
    assert len({id(lk.transport.sock) for lk in fb.links.links}) == 6
    for k in (*KEYS, "ticks"):
        assert a[k] == b[k], (k, a[k], b[k])
    ra, rb = np.load(tmp_path / "a" / "run.npz"), np.load(tmp_path / "b" / "run.npz")
    assert np.array_equal(ra["q_m"], rb["q_m"], equal_nan=True)
    assert a["final_distance_error_max_m"] < 0.1


def _near(path: str):
    """The config with its vehicles started within 1 m and 3 deg of the shape: the law's slow
    assembly (160 s of Example 1's 280) is not what a path test is about."""
    import dataclasses

    from gcs import config

    cfg = config.load(path)
    near = dataclasses.replace(cfg.initial, spread_m=1.0, heading_spread_deg=3.0)
    return dataclasses.replace(cfg, initial=near)


def _stall_every(period_s: float, stall_s: float, first_after_s: float = 5.0):
    """A controller that stops commanding for ``stall_s`` of vehicle time on the path (what a
    busy machine does to a loop: the vehicles go past their command timeout)."""
    st = {"next": None, "count": 0}

    def hook(sup) -> None:
        if sup.phase != PATH:
            return
        t = sup.mission_time()
        if st["next"] is None:
            st["next"] = t + first_after_s
        if t >= st["next"]:
            st["next"] = t + period_s
            st["count"] += 1
            for _ in range(round(stall_s * sup.cfg.live.rate_hz)):
                sup.stepper.step(1.0 / sup.cfg.live.rate_hz)
                sup.links.poll(0.01)

    return hook, st


def test_a_short_failsafe_blip_is_said_but_does_not_switch_to_guidance(tmp_path) -> None:
    """A 0.75 s stall: the vehicles fly their command-timeout failsafe for about 0.25 s, which
    moves nobody far. It is degraded (`command_gap`), but path-tracking guidance stays off
    with `[live] guidance_after_failsafe_s` = 0.4 s (the default 0 engages on any gap)."""
    import dataclasses

    from gcs import config

    cfg = config.load("configs/paper-obstacles-10.toml")
    cfg = dataclasses.replace(cfg, live=dataclasses.replace(cfg.live, guidance_after_failsafe_s=0.4))
    hook, st = _stall_every(1000.0, 0.75, first_after_s=3.0)
    m, fleet = _fly(cfg, tmp_path / "run", hook)
    assert st["count"] == 1
    assert any(r["key"] == "command_gap" for r in m["degraded_reasons"]), m["degraded_reasons"]
    assert 0.5 < m["max_command_gap_s"] < 1.0, m["max_command_gap_s"]
    assert fleet.supervisor.mission.guidance_engaged_s is None


def test_a_controller_stall_pushes_the_formation_off_its_path_and_is_said_and_recovered(tmp_path) -> None:
    """The drifting demo runs, pinned: during a stall longer than the vehicles' 0.5 s command
    timeout they fly straight at cruise (11.5 m/s > c = 8 m/s); on an arc that throws the whole
    formation outward while its shape holds, and the paper's law (direction only) never brings
    it back. Measured with the supervisor's recovery off: waypoint error 14.2 m after twelve
    1 s stalls. With it (guidance engaged after the first gap), three stalls 40 s apart:
    7.3 m and 5.0 m at the waypoints just after a stall, 0.07-0.74 m at the others; and the run
    says it was degraded and why. Started near the shape (so the suite does not fly the 160 s
    assembly): 6.87 m and 4.85 m, at most 0.55 m elsewhere."""
    hook, st = _stall_every(40.0, 1.0)
    m, fleet = _fly(_near("configs/paper-example1-16.toml"), tmp_path / "run", hook)
    assert st["count"] >= 3
    assert m["degraded"] and any(r["key"] == "command_gap" for r in m["degraded_reasons"]), m
    assert m["max_command_gap_s"] > 1.0
    assert fleet.supervisor.mission.guidance_engaged_s is not None
    wp = np.array(list(m["waypoint_errors_m"].values()))  # agents x waypoints 2..6
    # each stall's damage is real where it happens (waypoints 2 and 5, 5-7 m) but no longer
    # accumulates: between stalls and at the path's end the formation is back within the paper
    assert wp[:, 0].max() > 3.0, wp
    assert wp[:, 1:3].max() <= 2.98 and wp[:, -1].max() <= 2.98, wp


def test_mission_retimes_a_formation_pushed_ahead(designs) -> None:
    cfg, design = designs("paper-example1-16")
    mis = Mission(cfg, design)
    q = cfg.formation.positions_m + np.array([500.0, 0.0])
    psi = np.full(cfg.formation.n, math.pi)
    mis._switch(10.0, q, None)
    assert mis.phase == PATH
    ref = mis.reference
    assert ref is not None
    x, y, h = ref.pose(20.0)
    ahead = np.array([math.cos(h), math.sin(h)]) * 3.0
    q2 = q - q.mean(axis=0) + np.array([x, y]) + ahead
    mis.step(20.0, q2, psi)
    assert mis.retimes == 1 and mis.along_track_m(20.0, q2) == pytest.approx(0.0, abs=0.05)
    mis.step(20.0, q2, psi)
    assert mis.retimes == 1  # within the limit now: no second re-time


def test_fixed_rate_loop_counts_late_ticks_and_says_overload() -> None:
    t = [0.0]
    said: list[bool] = []
    loop = FixedRateLoop(0.01, clock=lambda: t[0], window=50, on_overload=lambda on, _st: said.append(on))
    waits = []
    for k in range(200):
        while not loop.due(wait=lambda dt: (waits.append(dt), t.__setitem__(0, t[0] + dt))):
            pass
        t[0] += 0.025 if 100 <= k < 110 else 0.001  # ten slow ticks in the middle
    st = loop.finish()
    # a virtual clock, so the count is exact: the ten slow ticks fall 150 ms behind and the
    # ticks that catch up are late too
    assert st.ticks == 200 and st.late_ticks == 25, st
    assert said[:1] == [True] and False in said and st.overload_episodes == 1
    assert st.max_late_s == pytest.approx(0.15, abs=0.011)
    with pytest.raises(ValueError, match="period_s"):
        FixedRateLoop(float("nan"))


def test_prediction_is_the_exact_arc_and_bounded() -> None:
    x, y, psi = carry(0.0, 0.0, 0.0, 10.0, 0.1, 0.5)
    r = 10.0 / 0.1
    assert float(x) == pytest.approx(r * math.sin(0.05))
    assert float(y) == pytest.approx(r * (1 - math.cos(0.05)))
    assert float(psi) == pytest.approx(0.05)
    x, _, _ = carry(0.0, 0.0, 0.0, 10.0, 0.0, 5.0)
    assert float(x) == pytest.approx(10.0 * MAX_PREDICT_S)


def test_defaults_follow_the_machine() -> None:
    assert default_agents_per_process(16, cores=2) == 8 and default_agents_per_process(16, cores=32) == 1
    assert default_agents_per_process(250, cores=2) == 25 and default_agents_per_process(60, cores=2) == 25
    assert lockstep_physics_hz(20.0) == 60.0 and lockstep_physics_hz(50.0) == 50.0


def test_guidance_engaged_late_on_the_path_follows_it_from_where_the_formation_is(tmp_path) -> None:
    """Guidance engaged 64 s into the path must search the path's progress from the reference's
    point, not from the start (it once pulled the formation back towards the start: 141.9 m in
    a distributed demo run). Measured: every waypoint within 1.45 m after one 1 s stall (from
    the paper's start; 1.25 m started near the shape, as here)."""
    hook, st = _stall_every(1000.0, 1.0, first_after_s=64.0)
    m, fleet = _fly(_near("configs/paper-example1-16.toml"), tmp_path / "run", hook)
    assert st["count"] == 1 and fleet.supervisor.mission.guidance_engaged_s is not None
    wp = np.array(list(m["waypoint_errors_m"].values()))
    assert wp.max() <= 2.98, wp
