"""Command profiles (gcs.profiles, gcs.link.commanding): the pure conversions, and each profile
flying a 6-agent assembly on fixed-wing ArduPlane-like vehicles in lockstep, in wind."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from gcs.fleet import Fleet
from gcs.profiles import (
    G_MPS2,
    GUIDED_P_RAD_PER_RAD,
    PlaneLimits,
    airspeed_for,
    arduplane_setpoints,
    ground_speed_range,
    lookahead_s,
)
from gcs.runfolder import RunFolder
from sim.arduplane import GuidedPlane, Pose
from sim.arduplane import PlaneLimits as SimLimits

pytestmark = pytest.mark.deterministic

LIM = PlaneLimits(9.0, 22.0, math.radians(45.0))


def test_the_airspeed_that_flies_a_ground_speed_in_wind() -> None:
    # 12 m/s over the ground due east with 3 m/s of wind from the north (blowing south)
    a = airspeed_for(np.array([12.0]), np.array([math.pi / 2]), np.array([-3.0]), np.array([0.0]))
    assert a[0] == pytest.approx(math.hypot(12.0, 3.0))
    # a tailwind takes airspeed off, a headwind adds it
    assert airspeed_for(np.array([12.0]), np.array([0.0]), np.array([4.0]), np.array([0.0]))[0] == 8.0
    assert airspeed_for(np.array([12.0]), np.array([math.pi]), np.array([4.0]), np.array([0.0]))[0] == 16.0


def test_the_reachable_ground_speeds_on_each_course() -> None:
    course = np.array([0.0, math.pi, math.pi / 2])
    lo, hi = ground_speed_range(course, np.full(3, 5.0), np.zeros(3), 9.0, 22.0)
    assert lo[0] == pytest.approx(14.0) and hi[0] == pytest.approx(27.0)  # downwind
    assert lo[1] == pytest.approx(4.0) and hi[1] == pytest.approx(17.0)  # upwind
    assert lo[2] == pytest.approx(math.sqrt(81 - 25)) and hi[2] == pytest.approx(math.sqrt(484 - 25))
    # a crosswind stronger than the fastest airspeed: the course cannot be held
    lo, hi = ground_speed_range(np.array([0.0]), np.zeros(1), np.array([30.0]), 9.0, 22.0)
    assert np.isnan(lo[0]) and np.isnan(hi[0])


def test_the_heading_look_ahead_makes_arduplanes_bank_the_coordinated_one() -> None:
    """The pool's ArduPlane heading loop (GUIDED_P 50 deg per rad) on a course the look-ahead
    aims: its bank is atan(V * rate / g) to first order."""
    v, rate = 15.0, 0.08
    sp = arduplane_setpoints(
        np.array([v]), np.array([rate]), np.array([0.0]), np.zeros(1), np.zeros(1), LIM, 0.3
    )
    assert sp.course_rad[0] == pytest.approx(rate * lookahead_s(np.array([v]))[0])
    plane = GuidedPlane(584.0)
    pose = Pose(0.0, 0.0, 100.0, 0.0, v, v, 0.0)
    plane.clear(pose)
    lim = SimLimits(9.0, 22.0, 15.0, math.radians(45.0), 3.0, 60.0)
    ok, _ = plane.change_heading(True, 0.0, math.degrees(sp.course_rad[0]), float(sp.accel_limit_mps2[0]))
    assert ok == 0
    _, bank, _, _ = plane.targets(0.0, 0.02, "GUIDED", pose, (0.0, 0.0), lim)
    assert bank == pytest.approx(math.atan(v * rate / G_MPS2), rel=0.02)
    assert pytest.approx(math.radians(50.0)) == GUIDED_P_RAD_PER_RAD
    # the attitude profile's roll is that bank, inside ROLL_LIMIT_DEG
    assert sp.roll_rad[0] == pytest.approx(math.atan(v * rate / G_MPS2))
    big = arduplane_setpoints(np.array([v]), np.array([5.0]), np.zeros(1), np.zeros(1), np.zeros(1), LIM, 0.3)
    assert big.roll_rad[0] == pytest.approx(LIM.roll_limit_rad)


def _scenario(tmp_path: Path, profile: str, wind: str = "") -> Path:
    text = f"""
name = "fw-assembly-6"
[formation]
shape = "triangle"
rows = 3
spacing_m = 30.0
[limits]
v_min_mps = 10.0
v_max_mps = 16.0
omega_max_radps = 0.25
[law]
c_mps = 13.0
[initial]
mode = "chaotic"
spread_m = 150.0
seed = 2
min_spacing_m = 40.0
[assembly]
distance_tol_m = 1.0
heading_tol_deg = 3.0
timeout_s = 400.0
[run]
max_time_s = 500.0
[report]
safety_distance_m = 10.0
[live]
command = "{profile}"
[sim]
vehicle = "fixed-wing"
autopilot = "arduplane"
{wind}
"""
    p = tmp_path / f"{profile}.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("profile", ["auto", "arduplane-heading", "arduplane-attitude"])
def test_each_profile_assembles_six_fixed_wing_arduplanes_in_wind(tmp_path: Path, profile: str) -> None:
    cfg = _scenario(tmp_path, profile, "wind_speed_mps = 2.0\nwind_from_deg = 45.0")
    with Fleet.connect(cfg, sim=True, lockstep=True, out_dir=tmp_path / "run") as fleet:
        fleet.arm()
        sup = fleet.supervisor
        want = "arduplane-heading" if profile == "auto" else profile
        assert sup.commander.profile == want, sup.profile_note
        t_s = fleet.assemble(timeout_s=400.0)
        m = fleet.write_report(compare_model=False)
        refused = {k: n for lk in sup.by_agent for k, n in lk.setpoints.acks.items() if "ACCEPTED" not in k}
    assert t_s < 400.0, m
    assert m["final_distance_error_max_m"] < 1.0
    assert m["min_interagent_distance_m"] >= 10.0
    assert not refused, refused
    # the paper's law (m 3, L 1) on aircraft that roll in 0.5 s: said at start, with the remedy
    said = [e["event"] for e in m["events"] if e["event"].startswith("law: ")]
    assert said and "in about 0.525 s" in said[0] and "turn_length_m = " in said[0], m["events"][:5]
    steady = _steady_turns(RunFolder(tmp_path / "run").flight_tlog())
    assert len(steady) > 50
    worst = max(abs(w - G_MPS2 * math.tan(roll) / v) / abs(w) for roll, w, v in steady)
    assert worst < 1e-4, worst  # the recorded flight: turn rate = g tan(bank) / V (float32) in steady turns


def _steady_turns(tlog: Path) -> list[tuple[float, float, float]]:
    """(roll, yaw rate, airspeed) of each vehicle's recorded ATTITUDE in a steady turn: banked
    more than 3 degrees, its roll unchanged since the vehicle's last sample, and paired with the
    VFR_HUD of the same step (the pool sends the two in one datagram, so the VFR_HUD comes
    next in the log; a VFR_HUD of an earlier step would miss the airspeed's change since)."""
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    try:
        return _steady_of(log)
    finally:
        log.close()


def _steady_of(log: mavutil.mavfile) -> list[tuple[float, float, float]]:
    last_att: dict[int, tuple[float, float]] = {}
    pending: dict[int, tuple[float, float] | None] = {}  # an ATTITUDE waiting for its VFR_HUD
    air: dict[int, float] = {}
    out = []
    while (m := log.recv_match(type=["ATTITUDE", "VFR_HUD"])) is not None:
        k = m.get_srcSystem()
        if m.get_type() == "VFR_HUD":
            att, prev_air = pending.pop(k, None), air.get(k)
            air[k] = m.airspeed
            if att is not None and prev_air is not None and abs(m.airspeed - prev_air) < 0.02:
                out.append((att[0], att[1], m.airspeed))
            continue
        prev_att = last_att.get(k)
        last_att[k] = (m.roll, m.yawspeed)
        steady = prev_att is not None and abs(m.roll - prev_att[0]) < math.radians(0.05)
        pending[k] = (m.roll, m.yawspeed) if steady and abs(m.roll) >= math.radians(3.0) else None
    return out


def test_distributed_agents_fly_arduplanes_with_their_profile(tmp_path: Path) -> None:
    """Each agent resolves its own vehicle's profile (auto: ArduPlane from AUTOPILOT_VERSION),
    reads its limits, and flies the assembly through ArduPlane's GUIDED interface (real time)."""
    cfg = _scenario(tmp_path, "auto", "wind_speed_mps = 2.0\nwind_from_deg = 45.0")
    cfg.write_text(cfg.read_text().replace('command = "auto"', 'command = "auto"\nspeedup = 4.0'))
    with Fleet.connect(
        cfg, sim=True, distributed=True, agents_per_process=3, out_dir=tmp_path / "run"
    ) as fleet:
        fleet.arm()
        t_s = fleet.assemble(timeout_s=400.0)
        m = fleet.write_report(compare_model=False)
        rows = fleet.health()
    profiles = {(r.report or {}).get("loop", {}).get("command_profile") for r in rows.values()}
    assert profiles == {"arduplane-heading"}, profiles
    # each agent says its vehicle's wind (ArduPlane's WIND): the supervisor plans with it
    winds = [(r.report or {}).get("wind") or {} for r in rows.values()]
    assert all(math.hypot(w["n_mps"], w["e_mps"]) == pytest.approx(2.0, abs=0.3) for w in winds), winds
    # the plan waited for those reports (PlanInputs): the legs are timed for the wind
    events = [e["event"] for e in m["events"]]
    assert any("legs timed for a 2.0 m/s wind" in e for e in events), events
    assert t_s < 400.0 and m["final_distance_error_max_m"] < 1.0, m
    assert m["min_interagent_distance_m"] >= 10.0
