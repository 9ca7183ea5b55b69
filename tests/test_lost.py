"""A vehicle that stops cooperating is kept clear of, and the formation flies on without it;
so is an aircraft its ADS-B receivers report. Lockstep, in both modes (centralised, and
distributed agents on the pool's clock: gcs.distributed.lockstep), real UDP to the pool and a
real Zenoh session."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from gcs.fleet import Fleet
from gcs.formation.safety import Traffic
from gcs.mission import PATH
from sim.control import PoolControl

pytestmark = pytest.mark.deterministic
MODES = ["centralised", "distributed"]
# what the filter keeps clear of besides the fleet, per mode: the lost vehicles, the ADS-B traffic
LOST = {"centralised": "gcs.live.traffic.lost_vehicles", "distributed": "gcs.distributed.keepclear._lost"}
ADSB = {
    "centralised": "gcs.live.traffic.adsb_traffic",
    "distributed": "gcs.distributed.keepclear.adsb_traffic",
}

AHEAD_M = 300.0
BASE = Path(__file__).resolve().parent.parent / "configs" / "sweeps" / "lattice-chaotic.toml"


def _scenario(tmp_path: Path, seed: int, mode: str) -> Path:
    doc = tomllib.loads(BASE.read_text())
    doc["initial"]["seed"] = seed
    doc["bus"] = {"fleet": f"lost-{mode}-{seed}"}
    doc["path"] = {"start": [0.0, 0.0, 0.0], "goal": [1200.0, 360.0, 0.0], "radius_m": 150.0}
    p = tmp_path / "scenario.toml"
    p.write_text(tomli_w.dumps(doc))
    return p


def _connect(tmp_path: Path, seed: int, mode: str) -> Fleet:
    return Fleet.connect(
        _scenario(tmp_path, seed, mode),
        sim=True,
        lockstep=True,
        distributed=mode == "distributed",
        out_dir=tmp_path / "run",
    )


def _into_the_path(fleet: Fleet, after_s: float = 3.0) -> None:
    """Arm and fly until ``after_s`` of mission time into the path."""
    sup = fleet.supervisor
    fleet.arm()
    sup.run(until=lambda s: s.mission.phase == PATH)
    t = sup.mission_time() + after_s
    sup.run(until=lambda s: s.mission_time() > t)


def _cut_and_fly(
    tmp_path: Path, seed: int, lost: int, mode: str, flown_s: float = 400.0
) -> tuple[float, float, dict]:
    """Vehicle ``lost``'s radio cut both ways 3 s into the path (its autopilot holds its
    heading, then loiters at v_min, right inside the formation); the closest approach, in the
    pool's true states, of it to any other and among the others, and the run's metrics."""
    with _connect(tmp_path, seed, mode) as fleet:
        sup, sim = fleet.supervisor, fleet.sim
        assert sim is not None
        _into_the_path(fleet)
        with PoolControl("127.0.0.1", sim.control_port) as ctl:
            ctl.request("faults", id=lost, up={"outages": [[0.0, 1e9]]}, down={"outages": [[0.0, 1e9]]})
        closest = [math.inf, math.inf]

        def tick(s: object) -> None:
            now = sim.true_states().closest_m(lost)
            closest[:] = [min(closest[0], now[0]), min(closest[1], now[1])]

        sup.run(on_tick=tick, max_time_s=sup.mission_time() + flown_s)
        m = fleet.write_report(compare_model=False, figures_png=False)
    return closest[0], closest[1], m


@pytest.mark.parametrize("mode", MODES)
def test_a_vehicle_cut_off_on_the_path_is_kept_clear_of_and_the_others_complete(
    tmp_path: Path, mode: str
) -> None:
    lost_to_others, among_others, m = _cut_and_fly(tmp_path, 0, 3, mode)
    print(
        f"lost: {lost_to_others:.2f} m from it, {among_others:.2f} m among the others, "
        f"arrival {m['arrival_error_m']:.3f} m"
    )
    safety = m["safety_distance_m"]
    assert lost_to_others >= safety and among_others >= safety, (lost_to_others, among_others)
    events = [e["event"] for e in m["events"]]
    said = {
        "centralised": "vehicle 3 excluded from the formation (link DOWN); the others keep clear",
        "distributed": "agent 3 excluded from the formation (no fresh active state)",
    }[mode]
    assert any(said in e for e in events), events
    assert m["completed"], events[-1]  # the five fly the path with the gap kept
    print(f"waypoint error {m['waypoint_error_max_m']} m, left out {m['waypoint_error_left_out']}")
    assert len(m["waypoint_error_left_out"]) == 1  # the lost vehicle's slot: it never reached them
    assert m["waypoint_error_max_m"] < 1.0  # 0.027 m centralised, 0.042 m distributed
    assert m["arrival_error_m"] < 2.0
    assert sum(m["safety_interventions"].values()) > 0 and m["safety_interventions"]["3"] == 0


@pytest.mark.parametrize("mode", MODES)
def test_without_the_lost_vehicle_as_traffic_a_neighbour_comes_within_the_safety_distance(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    """The same cut, the lost vehicle kept out of the filter (as before)."""
    monkeypatch.setattr(LOST[mode], lambda *a, **k: Traffic.none())
    lost_to_others, _, m = _cut_and_fly(tmp_path, 0, 3, mode, flown_s=60.0)  # the encounter only
    print(f"lost, not avoided: {lost_to_others:.2f} m from it")
    assert lost_to_others < m["safety_distance_m"]


def _intruder_pass(tmp_path: Path, mode: str, to_the_end: bool = True) -> tuple[float, dict]:
    """3 s into the path, vehicle 1's ADS-B receiver reports an aircraft 300 m ahead of
    vehicle 4 flying straight at it at 20 m/s (the pool's ``traffic`` fault); the closest any
    vehicle comes to it, in the pool's true states, and the run's metrics."""
    with _connect(tmp_path, 0, mode) as fleet:
        sup, sim = fleet.supervisor, fleet.sim
        assert sim is not None
        _into_the_path(fleet)
        ts = sim.true_states()
        yaw = float(ts.yaw_rad[3])
        n0, e0 = float(ts.north_m[3]) + AHEAD_M * math.cos(yaw), float(ts.east_m[3]) + AHEAD_M * math.sin(yaw)
        course = math.degrees(yaw) + 180.0
        spec = {
            "icao": 0xA1B2C3,
            "north_m": n0,
            "east_m": e0,
            "course_deg": course % 360.0,
            "speed_mps": 20.0,
        }
        with PoolControl("127.0.0.1", sim.control_port) as ctl:
            ctl.request("traffic", id=1, intruders=[{**spec, "callsign": "INTRUDE"}])
            t0 = float(ctl.request("ping")["t_s"])
        closest = [math.inf]

        def tick(s: object) -> None:
            st = sim.true_states()
            d = 20.0 * (float(st.t_s[0]) - t0)  # where the intruder is: straight on from its start
            n, e = n0 + d * math.cos(math.radians(course)), e0 + d * math.sin(math.radians(course))
            closest[0] = min(closest[0], float(np.hypot(st.north_m - n, st.east_m - e).min()))

        sup.run(on_tick=tick, max_time_s=sup.mission_time() + 60.0)
        if to_the_end:
            sup.run()
        m = fleet.write_report(compare_model=False, figures_png=False)
    return closest[0], m


@pytest.mark.parametrize("mode", MODES)
def test_an_intruder_reported_by_adsb_is_kept_clear_of(tmp_path: Path, mode: str) -> None:
    closest, m = _intruder_pass(tmp_path, mode)
    print(
        f"intruder: closest {closest:.2f} m, arrival {m['arrival_error_m']:.3f} m, "
        f"interventions {m['safety_interventions']}"
    )
    assert closest >= m["safety_distance_m"], closest
    events = [e["event"] for e in m["events"]]
    assert any("traffic ICAO A1B2C3 INTRUDE reported (ADSB_VEHICLE): kept clear of" in e for e in events)
    assert m["completed"], events[-1]
    assert m["min_interagent_distance_m"] >= m["safety_distance_m"]


@pytest.mark.parametrize("mode", MODES)
def test_without_the_adsb_traffic_the_intruder_flies_through_the_formation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    monkeypatch.setattr(ADSB[mode], lambda *a, **k: None)
    closest, m = _intruder_pass(tmp_path, mode, to_the_end=False)
    print(f"intruder not avoided: closest {closest:.2f} m")
    assert closest < m["safety_distance_m"]
