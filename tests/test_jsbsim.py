"""JSBSim airframes (sim.jsbsim_model): the J3Cub trims, holds its altitude and airspeed, turns
coordinated, and flies ArduPlane's GUIDED commands over real UDP from ``gcs-sim``."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from simtools import Gcs, arm_guided, pool_process
from test_arduplane import ACCEPTED, DENIED, FAILED, HEADING, SPEED, Plane

from sim.control import PoolControl
from sim.jsbsim_model import ALT_BAND_M, JSBSimAirframes, aircraft_names

pytestmark = pytest.mark.deterministic

G = 9.80665
DT = 0.02


def _cub(v_mps: float = 24.0) -> JSBSimAirframes:
    af = JSBSimAirframes(1, "J3Cub")
    af.reset(0, 0.0, 0.0, 100.0, 0.0)
    af.v_min_mps[:], af.v_max_mps[:] = 18.0, 32.0
    af.bank_limit_rad[:] = math.radians(30.0)
    af.v_mps[:] = af.v_target_mps[:] = v_mps
    af.changed(0)
    af.alt_target_m[:] = 100.0
    return af


def _fly(af: JSBSimAirframes, seconds: float) -> list[tuple[float, float, float, float]]:
    on = np.ones(1, dtype=bool)
    out = []
    for _ in range(round(seconds / DT)):
        af.step(DT, on)
        out.append((af.alt_m[0], af.v_mps[0], af.bank_rad[0], af.yaw_rate_radps[0]))
    return out


def test_the_package_ships_the_aircraft_and_a_wrong_name_is_refused() -> None:
    assert {"J3Cub", "c172p", "pa28"} <= set(aircraft_names())
    with pytest.raises(ValueError, match="aircraft: expected one of the jsbsim package's"):
        JSBSimAirframes(1, "Spitfire-XIX")


def test_the_j3cub_trims_and_holds_altitude_airspeed_and_heading() -> None:
    af = _cub()
    trace = _fly(af, 60.0)
    assert af.trims == 1 and af.trim_failures == 0
    alt = [t[0] for t in trace]
    v = [t[1] for t in trace]
    assert max(abs(a - 100.0) for a in alt) < 1.0
    assert max(abs(x - 24.0) for x in v) < 0.5
    assert abs(math.degrees(af.yaw_rad[0])) < 2.0


def test_a_steady_turn_is_coordinated_and_the_climb_and_speed_follow_their_targets() -> None:
    af = _cub()
    _fly(af, 2.0)
    af.bank_target_rad[:] = math.radians(20.0)
    trace = _fly(af, 20.0)
    _, v, bank, w = trace[-1]
    assert math.degrees(bank) == pytest.approx(20.0, abs=0.5)
    assert w == pytest.approx(G * math.tan(bank) / v, rel=0.03)  # coordinated: g tan(bank) / V
    assert min(t[0] for t in trace) > 97.0  # altitude held in the turn within 3 m
    af.bank_target_rad[:] = 0.0
    af.alt_target_m[:] = 130.0
    af.climb_target_max_mps[:] = 2.0
    trace = _fly(af, 30.0)
    # settles at the target; the energy trade may overshoot inside its altitude band
    assert max(t[0] for t in trace) < 130.0 + ALT_BAND_M and trace[-1][0] == pytest.approx(130.0, abs=1.0)
    climbs = [(b[0] - a[0]) / DT for a, b in itertools.pairwise(trace[:501])]
    assert max(climbs) < 2.0 * 1.35  # the commanded climb rate, with the pitch loop's overshoot
    af.v_target_mps[:] = 28.0
    trace = _fly(af, 30.0)
    assert trace[-1][1] == pytest.approx(28.0, abs=0.3)


def test_wind_carries_the_jsbsim_aircraft() -> None:
    """Ground velocity = air velocity + wind, as JSBSim computes it: the aircraft starts trimmed
    in still air, weathervanes into a crosswind and then tracks its crab."""
    windy = _cub()
    windy.wind_n_mps[:], windy.wind_e_mps[:] = -3.0, 4.0
    windy.changed()
    trace = []
    for _ in range(20):
        _fly(windy, 1.0)
        f = windy.fdms[0]
        air_n = f["velocities/vt-fps"] * 0.3048 * math.cos(f["attitude/psi-rad"])
        air_e = f["velocities/vt-fps"] * 0.3048 * math.sin(f["attitude/psi-rad"])
        trace.append(
            (f["velocities/v-north-fps"] * 0.3048 - air_n, f["velocities/v-east-fps"] * 0.3048 - air_e)
        )
    assert trace[-1] == pytest.approx((-3.0, 4.0), abs=0.25)  # steady: within the slip that is left
    assert windy.ground_velocity(0) == pytest.approx(
        (f["velocities/v-north-fps"] * 0.3048, f["velocities/v-east-fps"] * 0.3048), abs=0.25
    )
    assert abs(f["aero/beta-deg"]) < 1.0  # coordinated again: crabbing, not slipping


def test_gcs_sim_jsbsim_j3cub_answers_and_flies_arduplanes_guided_commands(tmp_path) -> None:
    start = tmp_path / "start.json"
    start.write_text('[{"north_m": 0, "east_m": 0, "yaw_deg": 0}]')
    limits = tmp_path / "cub.toml"
    limits.write_text(
        "[limits]\nv_min_mps = 18.0\nv_max_mps = 32.0\nomega_max_radps = 0.3\n[sim]\ncruise_mps = 24.0\n"
    )
    args = ("--count", "1", "--vehicle", "jsbsim", "--aircraft", "J3Cub", "--autopilot", "arduplane")
    with pool_process(*args, "--initial", str(start), "--config", str(limits), "--lockstep") as (_p, ready):
        ctl = PoolControl("127.0.0.1", ready["control"])
        gcs = Gcs(ready["vehicles"]["1"])
        try:
            p = Plane(gcs, ctl)
            assert p.cmd_int(SPEED, 0, 25.0) == FAILED  # not in GUIDED yet
            arm_guided(gcs, ctl)
            assert p.cmd_int(SPEED, 1, 25.0) == DENIED
            assert p.cmd_int(SPEED, 0, 40.0) == FAILED  # above AIRSPEED_MAX
            assert p.cmd_int(HEADING, 0, 90.0, 3.0) == ACCEPTED
            assert p.cmd_int(SPEED, 0, 27.0, 1.0) == ACCEPTED
            banks, alts = [], []
            for _ in range(25):
                st = p.fly(1)
                banks.append(st["bank_rad"])
                alts.append(st["alt_m"])
            assert max(banks) == pytest.approx(math.atan(3.0 / G), rel=0.15)  # right, inside the limit
            assert max(banks) < math.atan(3.0 / G) * 1.15 and min(banks) > -0.03
            vn, ve = st["ground_velocity_mps"]
            assert math.degrees(math.atan2(ve, vn)) == pytest.approx(90.0, abs=2.0)
            assert st["v_mps"] == pytest.approx(27.0, abs=0.5)
            # the speed change is paid partly in altitude, inside the trade's band; then held
            assert max(abs(a - 100.0) for a in alts) < ALT_BAND_M
            assert abs(p.fly(20)["alt_m"] - 100.0) < 3.0
            for _ in range(100):  # ignored, as ArduPlane ignores it
                gcs.velocity(30.0, 0.3)
                ctl.step(2)
            st = p.fly(1)
            vn, ve = st["ground_velocity_mps"]
            assert math.degrees(math.atan2(ve, vn)) == pytest.approx(90.0, abs=2.0)
        finally:
            gcs.close()
            ctl.close()


def test_the_shipped_j3cub_formation_assembles_and_flies_its_path_in_wind(tmp_path) -> None:
    """``configs/jsbsim-j3cub-6.toml``, lockstep: six J3Cubs through ArduPlane's heading
    interface, from a scattered start in 2 m/s of wind, assemble by rendezvous and fly the
    Dubins path in shape, never closer than the safety distance."""
    from pathlib import Path

    from gcs.fleet import Fleet
    from gcs.link.commanding import wind_of

    cfg = Path(__file__).resolve().parents[1] / "configs" / "jsbsim-j3cub-6.toml"
    with Fleet.connect(cfg, sim=True, lockstep=True, out_dir=tmp_path / "run") as fleet:
        fleet.arm()
        sup = fleet.supervisor
        assert sup.commander.profile == "arduplane-heading"
        t_s = fleet.assemble()
        m = sup.mission
        # the legs were timed for the wind the vehicles report and turn with room to bank
        assert m.wind_mps == pytest.approx(2.0, abs=0.3)
        assert math.hypot(*wind_of(sup.by_agent[0], sup.clock(), sup.speedup)) == pytest.approx(2.0, abs=0.3)
        assert m.rendezvous is not None and m.turn_fraction == 0.75
        assert fleet.fly() == "done"
        got = fleet.write_report(compare_model=False)
    assert t_s < 200.0, got
    assert got["distance_error_path_max_m"] < 1.5, got  # the shape held along the whole path
    assert got["waypoint_error_max_m"] < 6.0, got
    assert got["min_interagent_distance_m"] >= 15.0, got  # the scenario's safety distance
