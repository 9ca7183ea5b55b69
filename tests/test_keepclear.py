"""Distributed agents keep clear of every vehicle near them, neighbour or not, and of a
vehicle whose agent died (real time: real agent processes, Zenoh on loopback, the pool)."""

from __future__ import annotations

import math
import signal
import tomllib
from pathlib import Path

import tomli_w

from gcs.fleet import Fleet
from gcs.mission import PATH

BASE = Path(__file__).resolve().parent.parent / "configs" / "sweeps" / "lattice-chaotic.toml"


def _scenario(tmp_path: Path) -> Path:
    doc = tomllib.loads(BASE.read_text())
    doc["initial"]["spread_m"] = 150.0  # a shorter rendezvous: the test is about the path
    doc["path"] = {"start": [0.0, 0.0, 0.0], "goal": [1200.0, 400.0, 0.0], "radius_m": 150.0}
    doc["live"] = {"speedup": 4.0}
    doc["bus"] = {"fleet": "keepclear", "lease_ms": 1000}
    p = tmp_path / "scenario.toml"
    p.write_text(tomli_w.dumps(doc))
    return p


def test_agents_keep_clear_of_a_vehicle_whose_agent_was_killed_on_the_path(tmp_path: Path) -> None:
    """Agent 3's process SIGKILLed 3 s into the path: its vehicle flies on without commands
    (holds its heading, then loiters at v_min inside the formation). Every other agent keeps
    the safety distance from it, measured in the pool's true states, and the five fly the
    path to the end with its slot kept."""
    with Fleet.connect(
        _scenario(tmp_path), sim=True, distributed=True, agents_per_process=1, out_dir=tmp_path / "run"
    ) as fleet:
        sup, sim = fleet.supervisor, fleet.sim
        assert sim is not None and fleet.agents is not None
        fleet.arm()
        sup.run(until=lambda s: s.mission.phase == PATH, max_time_s=400.0)
        t_kill = sup.mission_time() + 3.0
        sup.run(until=lambda s: s.mission_time() > t_kill)
        fleet.agents.signal(3, signal.SIGKILL)
        closest = [math.inf, math.inf]

        def tick(s: object) -> None:
            now = sim.true_states().closest_m(3)
            closest[:] = [min(closest[0], now[0]), min(closest[1], now[1])]

        state = sup.run(on_tick=tick, max_time_s=sup.mission_time() + 400.0)
        rows = fleet.health()
        m = fleet.write_report(compare_model=False, figures_png=False)
    safety = m["safety_distance_m"]
    interventions = {k: (r.report or {}).get("loop", {}).get("safety_interventions") for k, r in rows.items()}
    print(f"agent killed: {closest[0]:.2f} m from its vehicle, {closest[1]:.2f} m among the others")
    print(f"interventions per agent: {interventions}")
    assert state == "done", m["events"][-3:]
    assert closest[0] >= safety and closest[1] >= safety, closest
    assert sum(v or 0 for k, v in interventions.items() if k != 3) > 0
    assert m["completed"], m["events"][-1]
