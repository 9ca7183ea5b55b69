"""Distributed agents keep clear of every vehicle near them, neighbour or not, and of a
vehicle whose agent was killed: the agents' own code in lockstep (gcs.distributed.lockstep:
the pool's clock, a real Zenoh session, real UDP to the pool), so the numbers are exact."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest
import tomli_w

from gcs.fleet import Fleet
from gcs.formation.safety import Traffic
from gcs.mission import PATH

pytestmark = pytest.mark.deterministic
BASE = Path(__file__).resolve().parent.parent / "configs" / "sweeps" / "lattice-chaotic.toml"


def _scenario(tmp_path: Path) -> Path:
    doc = tomllib.loads(BASE.read_text())
    doc["initial"]["spread_m"] = 150.0  # a shorter rendezvous: the test is about the path
    doc["path"] = {"start": [0.0, 0.0, 0.0], "goal": [1200.0, 400.0, 0.0], "radius_m": 150.0}
    doc["bus"] = {"fleet": "keepclear", "lease_ms": 1000}
    p = tmp_path / "scenario.toml"
    p.write_text(tomli_w.dumps(doc))
    return p


def _kill_and_fly(tmp_path: Path, flown_s: float = 400.0) -> tuple[float, float, dict]:
    """Agent 3 killed 3 s into the path (no more states, health or commands; its token goes):
    its vehicle flies on without commands (holds its heading, then loiters at v_min inside the
    formation). The closest approach, in the pool's true states, of it to any other and among
    the others, and the run's metrics."""
    with Fleet.connect(
        _scenario(tmp_path), sim=True, distributed=True, lockstep=True, out_dir=tmp_path / "run"
    ) as fleet:
        sup, sim = fleet.supervisor, fleet.sim
        assert sim is not None
        fleet.arm()
        sup.run(until=lambda s: s.mission.phase == PATH, max_time_s=400.0)
        t_kill = sup.mission_time() + 3.0
        sup.run(until=lambda s: s.mission_time() > t_kill)
        sup.kill(3)  # type: ignore[attr-defined]
        closest = [math.inf, math.inf]

        def tick(s: object) -> None:
            now = sim.true_states().closest_m(3)
            closest[:] = [min(closest[0], now[0]), min(closest[1], now[1])]

        sup.run(on_tick=tick, max_time_s=sup.mission_time() + flown_s)
        m = fleet.write_report(compare_model=False, figures_png=False)
    return closest[0], closest[1], m


def test_agents_keep_clear_of_a_vehicle_whose_agent_was_killed_on_the_path(tmp_path: Path) -> None:
    """Every other agent keeps the safety distance from it, and the five fly the path to the
    end with its slot kept."""
    lost_to_others, among_others, m = _kill_and_fly(tmp_path)
    print(f"agent killed: {lost_to_others:.2f} m from its vehicle, {among_others:.2f} m among the others")
    print(f"interventions per agent: {m['safety_interventions']}")
    safety = m["safety_distance_m"]
    assert lost_to_others >= safety and among_others >= safety, (lost_to_others, among_others)
    events = [e["event"] for e in m["events"]]
    assert "agent 3's process killed" in events
    assert any("agent 3 excluded from the formation" in e for e in events), events
    assert sum(v for k, v in m["safety_interventions"].items() if k != "3") > 0
    assert m["completed"], events[-1]


def test_without_the_killed_agents_vehicle_as_traffic_an_agent_comes_within_the_safety_distance(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same kill with the quiet vehicle left out of the agents' filter."""
    monkeypatch.setattr("gcs.distributed.keepclear._lost", lambda *a, **k: Traffic.none())
    lost_to_others, _, m = _kill_and_fly(tmp_path, flown_s=60.0)  # the encounter only
    print(f"agent killed, its vehicle not avoided: {lost_to_others:.2f} m from it")
    assert lost_to_others < m["safety_distance_m"]
