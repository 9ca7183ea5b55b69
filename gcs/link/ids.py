"""Fleet addressing and the protocol's numbers the bridge uses: system ids per link group,
ArduPilot mode numbers and names, command result names."""

from __future__ import annotations

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_FRAME_BODY_NED = 8
TYPE_MASK_VELOCITY_YAW_RATE = 1511
GUIDED, LOITER, RTL = 15, 12, 11
FORCE_DISARM = 21196
# ArduPlane's GUIDED slews (ardupilotmega MAV_CMD_GUIDED_CHANGE_*)
CHANGE_SPEED, CHANGE_ALTITUDE, CHANGE_HEADING = 43000, 43001, 43002
RESULT_ACCEPTED, RESULT_IN_PROGRESS = 0, 5
RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


MODE_NAMES = {
    0: "MANUAL",
    1: "CIRCLE",
    2: "STABILIZE",
    5: "FBWA",
    10: "AUTO",
    11: "RTL",
    12: "LOITER",
    15: "GUIDED",
}
