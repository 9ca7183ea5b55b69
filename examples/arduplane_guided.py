"""Drive one simulated ArduPlane with plain pymavlink, as a companion computer drives a real one.

    gcs-sim --count 1 --vehicle fixed-wing --autopilot arduplane &
    .venv/bin/python examples/arduplane_guided.py            # vehicle 1 on udp 127.0.0.1:14601

It prints the answer to each GUIDED command (ACCEPTED, DENIED, FAILED), the airspeed reaching a
``GUIDED_CHANGE_SPEED`` target, a course change flown banked within its acceleration limit, and
the velocity + yaw-rate stream ignored. About 70 s of real time.
"""

from __future__ import annotations

import argparse
import math
import time

from pymavlink import mavutil

RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
REL = mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=14601, help="the vehicle's UDP port (gcs-sim: 14600 + id)")
    port = ap.parse_args().port
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    last = {"hb": 0.0}
    state: dict[str, object] = {}

    def pump(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if time.monotonic() - last["hb"] > 1.0:
                m.mav.heartbeat_send(6, 8, 0, 0, 0)  # a ground station: MAV_TYPE_GCS
                last["hb"] = time.monotonic()
            msg = m.recv_match(blocking=True, timeout=0.05)
            if msg is not None:
                state[msg.get_type()] = msg

    def command(cmd: int, p1: float = 0, p2: float = 0, p3: float = 0, z: float = 0, frame: int = REL) -> str:
        state.pop("COMMAND_ACK", None)
        m.mav.command_int_send(1, 1, frame, cmd, 0, 0, p1, p2, p3, 0, 0, 0, z)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            pump(0.05)
            ack = state.get("COMMAND_ACK")
            if ack is not None and ack.command == cmd:
                return RESULTS.get(ack.result, str(ack.result))
        return "no answer"

    pump(1.0)
    print("outside GUIDED, GUIDED_CHANGE_SPEED 15 m/s:", command(43000, 0, 15.0))
    m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
    m.mav.command_long_send(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)  # GUIDED
    pump(1.0)
    print("speed type ground speed:", command(43000, 1, 15.0))
    print("airspeed 40 m/s, above AIRSPEED_MAX:", command(43000, 0, 40.0))
    print("altitude 0:", command(43001, z=0.0))
    print("altitude in MAV_FRAME_LOCAL_NED:", command(43001, z=150.0, frame=1))
    print("heading 360:", command(43002, 0, 360.0, 3.0))
    print("heading type 5:", command(43002, 5, 90.0, 3.0))
    print("airspeed 18 m/s at 1 m/s/s:", command(43000, 0, 18.0, 1.0))
    pump(10.0)
    print(f"  10 s later: airspeed {state['VFR_HUD'].airspeed:.1f} m/s")
    print("course over ground 90 deg, 3 m/s/s:", command(43002, 0, 90.0, 3.0))
    rolls = []
    for _ in range(20):
        pump(1.0)
        rolls.append(math.degrees(state["ATTITUDE"].roll))
    limit = math.degrees(math.atan(3.0 / 9.80665))
    print(f"  roll during the turn up to {max(rolls):.1f} deg (limit {limit:.1f}: right turn, positive)")
    hud = state["VFR_HUD"]
    print(f"  heading {hud.heading} deg, ground speed {hud.groundspeed:.1f} m/s")
    print("a 20 Hz body velocity + yaw-rate stream for 10 s (ArduPlane ignores it):")
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        m.mav.set_position_target_local_ned_send(0, 1, 1, 8, 1511, 0, 0, 0, 10.0, 0, 0, 0, 0, 0, 0, 0.5)
        pump(0.05)
    hud = state["VFR_HUD"]
    print(f"  heading {hud.heading} deg, airspeed {hud.airspeed:.1f} m/s: unchanged")
    m.close()


if __name__ == "__main__":
    main()
