"""One vehicle's mission storage, as the MAVLink mission protocol defines it: a plan (type 0),
a fence (1) and rally points (2), each uploaded (``MISSION_COUNT``, then the vehicle asks for
every item with ``MISSION_REQUEST_INT`` and ends with ``MISSION_ACK``), downloaded
(``MISSION_REQUEST_LIST``, ``MISSION_COUNT``, the ground station asks for each item) and
cleared (``MISSION_CLEAR_ALL``, or a count of 0).

A fence is checked before it replaces the stored one, as ArduPilot's polygon-fence loader
checks it: only the fence commands, every vertex of a polygon carrying the polygon's vertex
count (at least 3) in param1 and the polygon's vertices in sequence, a circle's radius
positive, and a global frame. A refused upload answers ``MISSION_ACK`` with the reason and
keeps what was stored. The stored fence is not enforced: the pool's vehicles keep flying
their commands (the ground station plans round it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

PLAN, FENCE, RALLY = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)
TYPES = (PLAN, FENCE, RALLY)
MAX_ITEMS = 512  # per type: more is MAV_MISSION_NO_SPACE
POLYGONS = (
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
)
CIRCLES = (mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
FENCE_COMMANDS = (mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT, *POLYGONS, *CIRCLES)
GLOBAL_FRAMES = (
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)


@dataclass(frozen=True)
class Item:
    """One stored item: the fields of ``MISSION_ITEM_INT`` that are the item's own."""

    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


def check_fence(items: list[Item]) -> int:
    """``MAV_MISSION_ACCEPTED``, or the result that refuses this fence."""
    k = 0
    while k < len(items):
        it = items[k]
        if it.command not in FENCE_COMMANDS:
            return mavlink.MAV_MISSION_UNSUPPORTED
        if it.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if it.command in CIRCLES and not it.param1 > 0.0:
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if it.command in POLYGONS:
            n = int(it.param1)
            if n != it.param1 or n < 3 or k + n > len(items):
                return mavlink.MAV_MISSION_INVALID_PARAM1
            group = items[k : k + n]
            if any(g.command != it.command or g.param1 != it.param1 for g in group):
                return mavlink.MAV_MISSION_INVALID_PARAM1
            k += n
            continue
        k += 1
    return mavlink.MAV_MISSION_ACCEPTED


@dataclass
class _Upload:
    mission_type: int
    count: int
    peer: tuple[int, int]  # the uploader's system and component
    items: list[Item] = field(default_factory=list)


class MissionStore:
    """The stored items of each type, and the upload in progress. ``send`` is the vehicle's
    ``pymavlink`` sender (its ``*_send`` methods); ``count`` tallies what was handled."""

    def __init__(self, send: Any, count: Any) -> None:
        self.send = send
        self.count = count
        self.items: dict[int, list[Item]] = {t: [] for t in TYPES}
        self.upload: _Upload | None = None

    def handle(self, m: mavlink.MAVLink_message) -> bool:
        """Answer a mission-protocol message addressed to this vehicle; False if ``m`` is not one."""
        mid = m.get_msgId()
        peer = (m.get_srcSystem(), m.get_srcComponent())
        mtype = int(getattr(m, "mission_type", 0))
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            if mtype not in TYPES:
                self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            else:
                self.send.mission_count_send(*peer, len(self.items[mtype]), mtype)
            self.count("mission_list_requests")
        elif mid in (mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST):
            self._item(peer, int(m.seq), mtype)
            self.count("mission_item_requests")
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_COUNT:
            self._count(peer, int(m.count), mtype)
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT:
            self._take(peer, m, mtype)
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            kinds = TYPES if mtype == mavlink.MAV_MISSION_TYPE_ALL else (mtype,)
            if not all(k in TYPES for k in kinds):
                self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            else:
                for k in kinds:
                    self.items[k] = []
                self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)
            self.count("mission_clears")
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_ACK:
            self.count("mission_acks")  # the end of the ground station's download
        else:
            return False
        return True

    def _ack(self, peer: tuple[int, int], result: int, mtype: int) -> None:
        self.send.mission_ack_send(*peer, result, mtype)

    def _item(self, peer: tuple[int, int], seq: int, mtype: int) -> None:
        items = self.items.get(mtype)
        if items is None or not 0 <= seq < len(items):
            self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[seq]
        self.send.mission_item_int_send(
            *peer, seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mtype,
        )  # fmt: skip

    def _count(self, peer: tuple[int, int], count: int, mtype: int) -> None:
        if mtype not in TYPES:
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if count > MAX_ITEMS:
            self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        if count == 0:  # an empty upload clears
            self.items[mtype] = []
            self.upload = None
            self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        self.upload = _Upload(mtype, count, peer)  # a new count restarts a stalled upload
        self.send.mission_request_int_send(*peer, 0, mtype)
        self.count("mission_uploads")

    def _take(self, peer: tuple[int, int], m: mavlink.MAVLink_message, mtype: int) -> None:
        up = self.upload
        if up is None or peer != up.peer or mtype != up.mission_type:
            self._ack(peer, mavlink.MAV_MISSION_DENIED, mtype)  # no upload of this kind from it
            return
        seq = int(m.seq)
        if seq != len(up.items):  # a repeat or a skip: ask again for the one expected
            self.send.mission_request_int_send(*peer, len(up.items), mtype)
            return
        fields = (m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3, m.param4)
        up.items.append(Item(*fields, m.x, m.y, m.z))
        if len(up.items) < up.count:
            self.send.mission_request_int_send(*peer, len(up.items), mtype)
            return
        result = check_fence(up.items) if mtype == FENCE else mavlink.MAV_MISSION_ACCEPTED
        if result == mavlink.MAV_MISSION_ACCEPTED:
            self.items[mtype] = up.items
        self.upload = None
        self._ack(peer, result, mtype)
