"""Fleet addressing and the protocol's numbers the bridge uses: system ids per link group,
ArduPilot mode numbers and names, command result names."""

from __future__ import annotations

from gcs.errors import InputError, expected

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_FRAME_BODY_NED = 8
TYPE_MASK_VELOCITY_YAW_RATE = 1511
GUIDED, LOITER, RTL = 15, 12, 11
FORCE_DISARM = 21196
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


POOL_MAX_VEHICLES = 250  # vehicles one link group (a pool, a radio) holds: system ids 1..250


def vehicle_sysid(agent: int) -> int:
    """The MAVLink system id agent ``agent`` (1-based) expects on its own link: ``agent`` up
    to 250, then 1..250 again in each further group of 250 (a fleet above 250 spans several
    pools or radios; the vehicle is identified by its link and its system id)."""
    if not (isinstance(agent, int) and agent >= 1):
        raise InputError(expected("agent", "an agent number >= 1", agent))
    return (agent - 1) % POOL_MAX_VEHICLES + 1
