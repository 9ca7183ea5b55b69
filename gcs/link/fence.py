"""A vehicle's fence over the MAVLink mission protocol (``MAV_MISSION_TYPE_FENCE``): the
transfers, and the fence's items as planar obstacles through the link's planar origin.

Download: ``MISSION_REQUEST_LIST``, the vehicle's ``MISSION_COUNT``, a ``MISSION_REQUEST_INT``
for each item in turn, ``MISSION_ACK`` at the end. Upload: ``MISSION_COUNT``, then each item
the vehicle asks for, until its ``MISSION_ACK`` says the result. A message the vehicle does
not answer is sent again (:meth:`Transfer.retry`). Exclusion polygons
(``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION``, every vertex carrying the polygon's vertex
count in param1) and exclusion circles (``..._CIRCLE_EXCLUSION``, param1 the radius) are
obstacles; inclusion areas and the return point are kept out of the planner and counted.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.adsb import EARTH_RADIUS_M
from gcs.planning.obstacles import AnyObstacle, Obstacle
from gcs.planning.polygons import PolygonObstacle


class VehicleLink(Protocol):
    """What a transfer uses of a link (:class:`gcs.link.vehicle.VehicleLink`)."""

    sysid: int | None
    mission_transfer: Any
    tel: Any

    def send(self, msg: mavlink.MAVLink_message) -> None: ...


FENCE = mavlink.MAV_MISSION_TYPE_FENCE
POLYGON_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
MISSION_MESSAGES = frozenset(
    (
        mavlink.MAVLINK_MSG_ID_MISSION_COUNT,
        mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
        mavlink.MAVLINK_MSG_ID_MISSION_ACK,
    )
)


@dataclass(frozen=True)
class FenceItem:
    """One fence item: its command, param1 and position (degrees times 1e7)."""

    command: int
    param1: float
    lat_e7: int
    lon_e7: int


@dataclass
class Transfer:
    """One fence transfer with one vehicle: a download (``items`` None) or an upload."""

    link: VehicleLink
    items: list[FenceItem] | None = None
    received: list[FenceItem] = field(default_factory=list)
    count: int | None = None
    result: int | None = None  # the MAV_MISSION_RESULT once done
    retries: int = 0
    _last: mavlink.MAVLink_message | None = None

    @property
    def done(self) -> bool:
        return self.result is not None

    def start(self) -> None:
        lk = self.link
        lk.mission_transfer = self
        if self.items is None:
            self._send(mavlink.MAVLink_mission_request_list_message(lk.sysid or 0, 1, FENCE))
        else:
            self._send(mavlink.MAVLink_mission_count_message(lk.sysid or 0, 1, len(self.items), FENCE))

    def retry(self) -> None:
        """Send the last message again (the vehicle did not answer it)."""
        if self._last is not None and not self.done:
            self.retries += 1
            self.link.send(self._last)

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        self._last = msg
        self.link.send(msg)

    def _finish(self, result: int) -> None:
        self.result = result
        self.link.mission_transfer = None

    def take(self, m: mavlink.MAVLink_message) -> None:
        """A mission-protocol message from the vehicle."""
        if getattr(m, "mission_type", 0) != FENCE:
            return
        mid, lk = m.get_msgId(), self.link
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_ACK:
            if self.items is not None or m.type != mavlink.MAV_MISSION_ACCEPTED:
                self._finish(int(m.type))  # an upload's end, or a download refused
        elif self.items is None and mid == mavlink.MAVLINK_MSG_ID_MISSION_COUNT:
            self.count, self.received = int(m.count), []
            self._next()
        elif self.items is None and mid == mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT:
            if self.count is not None and m.seq == len(self.received):
                self.received.append(FenceItem(int(m.command), float(m.param1), int(m.x), int(m.y)))
                self._next()
        elif self.items is not None and mid in (
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
        ):
            seq = int(m.seq)
            if 0 <= seq < len(self.items):
                it = self.items[seq]
                head = (lk.sysid or 0, 1, seq, mavlink.MAV_FRAME_GLOBAL_INT, it.command, 0, 1, it.param1)
                body = (0.0, 0.0, 0.0, it.lat_e7, it.lon_e7, 0.0, FENCE)
                self._send(mavlink.MAVLink_mission_item_int_message(*head, *body))

    def _next(self) -> None:
        lk = self.link
        assert self.count is not None
        if len(self.received) < self.count:
            self._send(
                mavlink.MAVLink_mission_request_int_message(lk.sysid or 0, 1, len(self.received), FENCE)
            )
            return
        lk.send(mavlink.MAVLink_mission_ack_message(lk.sysid or 0, 1, mavlink.MAV_MISSION_ACCEPTED, FENCE))
        self._finish(mavlink.MAV_MISSION_ACCEPTED)


def to_planar(lat_e7: int, lon_e7: int, origin: tuple[float, float]) -> tuple[float, float]:
    """``(x_m, y_m)``: east and north of the planar origin ``(lat_deg, lon_deg)``."""
    lat, lon = lat_e7 / 1e7, lon_e7 / 1e7
    east = math.radians(lon - origin[1]) * EARTH_RADIUS_M * math.cos(math.radians(origin[0]))
    return east, math.radians(lat - origin[0]) * EARTH_RADIUS_M


def to_global(x_m: float, y_m: float, origin: tuple[float, float]) -> tuple[int, int]:
    """The inverse of :func:`to_planar`, rounded to the fence's 1e-7 degrees."""
    lat = origin[0] + math.degrees(y_m / EARTH_RADIUS_M)
    lon = origin[1] + math.degrees(x_m / (EARTH_RADIUS_M * math.cos(math.radians(origin[0]))))
    return round(lat * 1e7), round(lon * 1e7)


def fence_items(obstacles: Sequence[AnyObstacle], origin: tuple[float, float]) -> list[FenceItem]:
    """The obstacles as exclusion polygons and circles."""
    out: list[FenceItem] = []
    for ob in obstacles:
        if isinstance(ob, PolygonObstacle):
            n = len(ob.vertices_m)
            out += [
                FenceItem(POLYGON_EXCLUSION, float(n), *to_global(x, y, origin)) for x, y in ob.vertices_m
            ]
        else:
            out.append(FenceItem(CIRCLE_EXCLUSION, ob.radius_m, *to_global(ob.x_m, ob.y_m, origin)))
    return out


def fence_obstacles(items: Sequence[FenceItem], origin: tuple[float, float]) -> tuple[list[AnyObstacle], int]:
    """The exclusion areas of a fence as obstacles, and how many items were not (inclusion
    areas, the return point, a polygon broken off)."""
    out: list[AnyObstacle] = []
    skipped, k = 0, 0
    while k < len(items):
        it = items[k]
        if it.command == CIRCLE_EXCLUSION and it.param1 > 0.0:
            out.append(Obstacle(*to_planar(it.lat_e7, it.lon_e7, origin), it.param1))
            k += 1
            continue
        n = int(it.param1)
        group = items[k : k + n] if it.command == POLYGON_EXCLUSION and n >= 3 else []
        if len(group) == n and all(g.command == POLYGON_EXCLUSION for g in group):
            out.append(PolygonObstacle(tuple(to_planar(g.lat_e7, g.lon_e7, origin) for g in group)))
            k += n
            continue
        skipped += 1
        k += 1
    return out, skipped


def transfer_all(
    links: Sequence[VehicleLink],
    wait: Callable[[Callable[[], bool], float], bool],
    uploads: Sequence[list[FenceItem]] | None = None,
    timeout_s: float = 1.0,
    retries: int = 3,
) -> list[Transfer]:
    """A fence transfer with every link at once (``uploads``: the items to write to each link;
    None reads), each one not done sent again up to ``retries`` times; ``wait`` pumps the links
    (:meth:`gcs.link.linkset.LinkSet.wait`). A transfer not done at the end has ``result`` None."""
    ts = [Transfer(lk, None if uploads is None else list(uploads[k])) for k, lk in enumerate(links)]
    for t in ts:
        t.start()
    for _ in range(retries + 1):
        if wait(lambda: all(t.done for t in ts), timeout_s):
            break
        for t in ts:
            t.retry()
    for t in ts:
        if not t.done:
            t.link.mission_transfer = None
    return ts
