"""The pool's ArduPlane autopilot over real UDP, driven by pymavlink as a companion computer
would drive stock ArduPlane. Each rule is stated as ArduPlane's source states it
(ArduPlane/GCS_MAVLink_Plane.cpp ``handle_command_int_guided_slew_commands``,
``handle_set_attitude_target``, ``handle_set_position_target_local_ned``;
ArduPlane/mode_guided.cpp ``update``, ``handle_change_airspeed``; ArduPlane/navigation.cpp
``calc_airspeed_errors``; ArduPlane/Parameters.cpp ``GUIDED_TIMEOUT``)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from simtools import Gcs, arm_guided, pool_process, running_pool

from gcs.testing import GroundStation
from sim.control import PoolControl
from sim.pool import VehicleSpec
from sim.vehicle import VehicleParams

pytestmark = pytest.mark.deterministic

ACCEPTED, DENIED, FAILED = 0, 2, 4
SPEED, ALT, HEADING = 43000, 43001, 43002
REL_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
G = 9.80665
HZ = 50


class Plane:
    """A pymavlink companion computer on one lockstep vehicle."""

    def __init__(self, gcs: GroundStation, ctl: PoolControl) -> None:
        self.gcs, self.ctl = gcs, ctl

    def cmd_int(
        self, command: int, p1: float = 0, p2: float = 0, p3: float = 0, z: float = 0, frame: int = REL_ALT
    ) -> int:
        self.gcs.mav.command_int_send(1, 1, frame, command, 0, 0, p1, p2, p3, 0, 0, 0, z)
        self.ctl.step(1)
        acks = [m for m in self.gcs.drain() if m.get_type() == "COMMAND_ACK" and m.command == command]
        assert len(acks) == 1, acks
        return acks[0].result

    def fly(self, seconds: float, heartbeat: bool = True) -> dict:
        for _ in range(max(1, round(seconds))):
            if heartbeat:
                self.gcs.heartbeat()
            self.ctl.step(HZ)
        self.gcs.drain(quiet_s=0.05)
        return self.ctl.state(1)

    def param_set(self, name: str, value: float) -> float:
        self.gcs.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        self.ctl.step(1)
        vals = [m for m in self.gcs.drain() if m.get_type() == "PARAM_VALUE" and m.param_id == name]
        assert vals, name
        return vals[-1].param_value

    def set_mode(self, mode: int) -> None:
        self.gcs.command(176, 1, mode)
        self.ctl.step(1)
        self.gcs.drain(quiet_s=0.05)


def _course_deg(st: dict) -> float:
    vn, ve = st["ground_velocity_mps"]
    return math.degrees(math.atan2(ve, vn)) % 360


@pytest.fixture(params=["fixed-wing", "unicycle"])
def plane(request):
    params = VehicleParams(v_min_mps=9.0, v_max_mps=22.0, cruise_mps=15.0, omega_max_radps=1.0)
    spec = VehicleSpec(1, 0.0, 0.0, 0.0, params, seed=1)
    with running_pool([spec], lockstep=True, vehicle=request.param, autopilot="arduplane") as (pool, ctl):
        gcs = Gcs(pool.ports[1])
        try:
            yield Plane(gcs, ctl), request.param
        finally:
            gcs.close()


def test_result_codes_are_arduplanes(plane) -> None:
    p, _ = plane
    p.gcs.heartbeat()
    p.gcs.command(400, 1)
    p.ctl.step(1)
    p.gcs.drain()
    # outside GUIDED every slew command FAILS
    assert p.cmd_int(SPEED, 0, 15.0) == FAILED
    assert p.cmd_int(ALT, z=120.0) == FAILED
    assert p.cmd_int(HEADING, 0, 90.0, 5.0) == FAILED
    p.set_mode(15)
    # GUIDED_CHANGE_SPEED: only airspeed; an airspeed outside AIRSPEED_MIN..MAX fails
    assert p.cmd_int(SPEED, 1, 15.0) == DENIED  # SPEED_TYPE_GROUNDSPEED
    assert p.cmd_int(SPEED, 0, 8.9) == FAILED
    assert p.cmd_int(SPEED, 0, 22.1) == FAILED
    assert p.cmd_int(SPEED, 0, 16.0, 2.0) == ACCEPTED
    # GUIDED_CHANGE_ALTITUDE: 0 and -1 denied, a frame with no altitude frame denied
    assert p.cmd_int(ALT, z=0.0) == DENIED
    assert p.cmd_int(ALT, z=-1.0) == DENIED
    assert p.cmd_int(ALT, z=120.0, frame=mavlink.MAV_FRAME_LOCAL_NED) == DENIED
    assert p.cmd_int(ALT, z=120.0, frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT) == ACCEPTED
    assert p.cmd_int(ALT, z=700.0, frame=mavlink.MAV_FRAME_GLOBAL_INT) == ACCEPTED  # AMSL
    # GUIDED_CHANGE_HEADING: [0, 360), types 0 (COG), 1 (heading), 2 (default: clears)
    assert p.cmd_int(HEADING, 0, 360.0, 5.0) == DENIED
    assert p.cmd_int(HEADING, 0, -0.5, 5.0) == DENIED
    assert p.cmd_int(HEADING, 3, 90.0, 5.0) == DENIED
    assert p.cmd_int(HEADING, 1, 90.0, 5.0) == ACCEPTED
    assert p.cmd_int(HEADING, 2, 0.0) == ACCEPTED
    assert p.cmd_int(HEADING, 0, 359.9, 5.0) == ACCEPTED
    # a NaN never reaches a target (ArduPlane's comparisons would let it through: the pool denies)
    assert p.cmd_int(SPEED, 0, math.nan) == DENIED
    counters = p.ctl.state(1)["counters"]
    assert counters["guided_43000_2"] == 2 and counters["guided_43001_2"] == 3


def test_airspeed_reaches_the_target_at_the_commanded_rate(plane) -> None:
    p, _model = plane
    arm_guided(p.gcs, p.ctl)
    st = p.fly(5)
    assert st["v_mps"] == pytest.approx(15.0, abs=0.05)  # AIRSPEED_CRUISE without a target
    assert p.cmd_int(SPEED, 0, 20.0, 1.0) == ACCEPTED  # slews at 1 m/s/s
    st = p.fly(2)
    assert 16.0 < st["v_mps"] < 17.5, st["v_mps"]  # two seconds in: about 17 (airframe lag behind)
    st = p.fly(8)
    assert st["v_mps"] == pytest.approx(20.0, abs=0.05)
    assert p.cmd_int(SPEED, 0, 10.0, 0.0) == ACCEPTED  # 0: as fast as TECS lets the demand fall
    st = p.fly(25)
    assert st["v_mps"] == pytest.approx(10.0, abs=0.05)


def test_tecs_rate_limits_the_speed_demand(plane) -> None:
    """AP_TECS ``_update_speed_demand``: the speed demand rises at most ``0.5 g TECS_CLMB_MAX / V``
    and falls at most ``0.5 g TECS_SINK_MIN / V`` (half the energy rates), so from ``V0`` the
    demand's ``V^2`` moves by ``g CLMB_MAX t`` up and ``g SINK_MIN t`` down."""
    p, _model = plane
    arm_guided(p.gcs, p.ctl)
    st = p.fly(5)
    v0 = st["v_mps"]
    assert v0 == pytest.approx(15.0, abs=0.05)
    assert p.param_set("TECS_CLMB_MAX", 5.0) == 5.0 and p.param_set("TECS_SINK_MIN", 4.0) == 4.0
    assert p.cmd_int(SPEED, 0, 22.0, 0.0) == ACCEPTED  # 0: no slew of its own
    st = p.fly(2)
    assert st["v_mps"] == pytest.approx(math.sqrt(v0**2 + G * 5.0 * 2.0), abs=0.3), st["v_mps"]
    v1 = st["v_mps"]
    assert p.cmd_int(SPEED, 0, 9.0, 0.0) == ACCEPTED
    st = p.fly(2)
    assert st["v_mps"] == pytest.approx(math.sqrt(v1**2 - G * 4.0 * 2.0), abs=0.3), st["v_mps"]


def test_a_course_change_is_flown_banked_inside_the_acceleration_limit(plane) -> None:
    p, _model = plane
    arm_guided(p.gcs, p.ctl)
    accel = 2.0  # m/s/s: bank limited to atan(2 / g) = 11.5 deg
    assert p.cmd_int(HEADING, 0, 90.0, accel) == ACCEPTED
    banks = []
    for _ in range(40):
        st = p.fly(1)
        banks.append(st["bank_rad"])
    limit = math.atan(accel / G)
    assert max(banks) == pytest.approx(limit, rel=0.02)  # right turn: positive roll, at the limit
    assert min(banks) > -0.01
    assert _course_deg(st) == pytest.approx(90.0, abs=1.0)
    # the turn rate in the steady part is the coordinated turn's g tan(bank) / V
    p.cmd_int(HEADING, 0, 300.0, accel)  # 150 degrees to the left
    p.fly(3)
    y0 = p.ctl.state(1)["yaw_rad"]
    st = p.fly(2)
    rate = math.remainder(st["yaw_rad"] - y0, 2 * math.pi) / 2.0
    assert rate < 0 and rate == pytest.approx(G * math.tan(st["bank_rad"]) / st["v_mps"], rel=0.03)


def test_roll_limit_and_guided_timeout_are_parameters(plane) -> None:
    p, _model = plane
    arm_guided(p.gcs, p.ctl)
    assert p.param_set("ROLL_LIMIT_DEG", 20.0) == 20.0
    assert p.param_set("AIRSPEED_MAX", 3.0) == 22.0  # below AIRSPEED_MIN: refused, value kept
    assert p.param_set("GUIDED_TIMEOUT", 2.0) == 2.0
    p.cmd_int(HEADING, 0, 180.0, 50.0)  # a limit above ROLL_LIMIT_DEG: the roll limit holds
    st = p.fly(5)
    assert st["bank_rad"] == pytest.approx(math.radians(20.0), rel=0.02)
    # SET_ATTITUDE_TARGET: roll for GUIDED_TIMEOUT seconds after the last message
    roll = math.radians(-10.0)
    quat = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
    p.cmd_int(HEADING, 2, 0.0)  # clear the heading target: loiter after the roll override
    for _ in range(5):
        p.gcs.mav.set_attitude_target_send(0, 1, 1, 0b01000111, quat, 0, 0, 0, 0.0)  # attitude only
        st = p.fly(1)
    assert st["bank_rad"] == pytest.approx(roll, rel=0.02)
    held = 0
    for _ in range(30):  # in tenths of a second after the last message
        p.ctl.step(HZ // 10)
        if abs(p.ctl.state(1)["bank_rad"] - roll) > 0.01:
            break
        held += 1
    assert 9 <= held <= 11, held  # released GUIDED_TIMEOUT (2 s) after the last message (1 s + 1 s)
    assert p.ctl.state(1)["counters"]["attitude_accepted"] == 5


def test_the_velocity_and_yaw_rate_stream_is_ignored(plane) -> None:
    p, model = plane
    arm_guided(p.gcs, p.ctl)
    assert p.cmd_int(HEADING, 0, 0.0, 5.0) == ACCEPTED  # hold north
    before = p.fly(2)
    for _ in range(200):  # 10 s of a 20 Hz body-velocity + yaw-rate stream: fast, turning hard
        p.gcs.velocity(21.0, 0.3)
        p.ctl.step(HZ // 20)
    st = p.fly(1)
    assert _course_deg(st) == pytest.approx(0.0, abs=0.5) or _course_deg(st) > 359.5
    assert st["v_mps"] == pytest.approx(before["v_mps"], abs=0.05)
    assert st["counters"]["position_target_ignored_frame"] >= 200
    # LOCAL_OFFSET_NED: only z, an altitude change (z down)
    p.gcs.mav.set_position_target_local_ned_send(
        0, 1, 1, 7, 0b110111111000, 0, 0, -30.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    p.ctl.step(1)
    texts = [m.text for m in p.gcs.drain() if m.get_type() == "STATUSTEXT"]
    assert "Change alt to 130.0" in texts
    if model == "fixed-wing":
        st = p.fly(40)
        assert st["alt_m"] == pytest.approx(130.0, abs=1.0)


def test_targets_are_held_without_new_commands_and_gcs_loss_is_the_configured_action(plane) -> None:
    p, _model = plane
    arm_guided(p.gcs, p.ctl)
    p.cmd_int(HEADING, 0, 45.0, 5.0)
    p.cmd_int(SPEED, 0, 18.0)
    st = p.fly(60)  # a minute without any command: ArduPlane keeps its guided targets
    assert st["mode"] == "GUIDED" and st["failsafe"] == ""
    assert _course_deg(st) == pytest.approx(45.0, abs=1.0)
    assert st["v_mps"] == pytest.approx(18.0, abs=0.05)
    # FS_GCS_ENABL 1: no heartbeat for FS_LONG_TIMEOUT seconds -> RTL
    assert p.param_set("FS_GCS_ENABL", 1.0) == 1.0
    assert p.param_set("FS_LONG_TIMEOUT", 5.0) == 5.0
    st = p.fly(3, heartbeat=False)  # 4 s since the last heartbeat
    assert st["mode"] == "GUIDED"
    st = p.fly(3, heartbeat=False)
    assert st["mode"] == "RTL" and st["failsafe"] == "gcs"


def test_telemetry_is_arduplanes(plane) -> None:
    p, _model = plane
    p.ctl.request("set_params", id=1, params={"SIM_WIND_N": -2.0, "SIM_WIND_E": -2.0})  # from the NE
    arm_guided(p.gcs, p.ctl)
    p.cmd_int(HEADING, 0, 90.0, 5.0)
    p.fly(30)
    p.gcs.heartbeat()
    p.ctl.step(HZ)
    msgs = p.gcs.drain()
    wind = [m for m in msgs if m.get_type() == "WIND"][-1]
    assert wind.direction == pytest.approx(45.0, abs=0.01) and wind.speed == pytest.approx(math.hypot(2, 2))
    hud = [m for m in msgs if m.get_type() == "VFR_HUD"][-1]
    assert hud.airspeed == pytest.approx(15.0, abs=0.05)
    # course over ground held at 90: the plane crabs into the wind, 15 cos(psi) = 2 north
    assert hud.groundspeed == pytest.approx(15.0 * math.sqrt(1 - (2 / 15) ** 2) - 2.0, abs=0.2)
    assert hud.alt == pytest.approx(584.0 + 100.0, abs=0.5)  # AMSL, as ArduPilot reports it
    gpi = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert gpi.relative_alt == pytest.approx(100_000, abs=500)
    assert abs(gpi.vx) < 30  # cm/s: no drift off the eastward course
    ver = p.ctl.state(1)
    att = [m for m in msgs if m.get_type() == "ATTITUDE"][-1]
    assert att.roll == pytest.approx(ver["bank_rad"], abs=0.02)


def test_gcs_sim_flies_fixed_wing_arduplane_from_the_command_line(tmp_path) -> None:
    start = tmp_path / "start.json"
    start.write_text('[{"north_m": 0, "east_m": 0, "yaw_deg": 0}]')
    args = ("--count", "1", "--vehicle", "fixed-wing", "--autopilot", "arduplane", "--initial", str(start))
    with pool_process(*args, "--lockstep") as (_proc, ready):
        ctl = PoolControl("127.0.0.1", ready["control"])
        gcs = Gcs(ready["vehicles"]["1"])
        try:
            p = Plane(gcs, ctl)
            gcs.mav.param_request_read_send(1, 1, b"AIRSPEED_MIN", -1)
            ctl.step(1)
            vals = {m.param_id: m.param_value for m in gcs.drain() if m.get_type() == "PARAM_VALUE"}
            assert "AIRSPEED_MIN" in vals
            arm_guided(gcs, ctl)
            assert p.cmd_int(HEADING, 0, 170.0, 4.0) == ACCEPTED  # a right turn
            banks = [p.fly(1)["bank_rad"] for _ in range(30)]
            assert max(banks) == pytest.approx(math.atan(4.0 / G), rel=0.03)
        finally:
            gcs.close()
            ctl.close()
