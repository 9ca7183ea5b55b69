"""Fleet addressing: which MAVLink network and system id each of the fleet's agents has. A
fleet above 250 spans several networks (a pool, a radio), each with system ids 1..250 and the
ground station at 255; the vehicle is identified by its network and its system id."""

from __future__ import annotations

from gcs.errors import InputError, expected

POOL_MAX_VEHICLES = 250  # vehicles one link group (a pool, a radio) holds: system ids 1..250


def vehicle_sysid(agent: int) -> int:
    """The MAVLink system id agent ``agent`` (1-based) expects on its own link: ``agent`` up
    to 250, then 1..250 again in each further group of 250 (a fleet above 250 spans several
    pools or radios; the vehicle is identified by its link and its system id)."""
    if not (isinstance(agent, int) and agent >= 1):
        raise InputError(expected("agent", "an agent number >= 1", agent))
    return (agent - 1) % POOL_MAX_VEHICLES + 1
