"""The vehicle's streamed telemetry framed from the MAVLink 2 spec with precompiled structs.

A vehicle sends ``LOCAL_POSITION_NED`` and ``ATTITUDE`` every physics step to every peer (and
``GLOBAL_POSITION_INT``, ``VFR_HUD`` at their rates);
pymavlink's generic ``*_send`` path costs about 20 us a message, most of it bookkeeping. A
:class:`Framer` packs one message type the way the spec says (payload in wire order, trailing
zero bytes of the payload dropped with at least one kept, the 10-byte header, CRC-16/MCRF4XX
over header, payload and the message's CRC extra) in a few microseconds. Field layout and CRC
extra are read from pymavlink's dialect, so both sides agree on the message definitions;
``tests/test_sim_protocol.py`` checks the bytes against pymavlink's. Signed links keep
pymavlink's path (its signing timestamp and link id state).
"""

from __future__ import annotations

import struct

from fastcrc import crc16
from pymavlink.dialects.v20 import ardupilotmega as mavlink

MARKER_V2 = 0xFD
SIGNED = 0x01  # MAVLink 2's only incompatibility flag
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def one_frame(data: bytes) -> bool:
    """Whether ``data`` is exactly one whole MAVLink 2 frame with known flags (signed or not):
    the usual datagram, which a receiver may decode without a stream parser's buffering."""
    n = len(data)
    return (
        n >= 12
        and data[0] == MARKER_V2
        and not data[2] & ~SIGNED
        and n == data[1] + (25 if data[2] & SIGNED else 12)
    )


class Framer:
    """Unsigned MAVLink 2 frames of one message type from its fields in declared order."""

    def __init__(self, msg_id: int) -> None:
        cls = mavlink.mavlink_map[msg_id]
        self.msg_id = msg_id
        self._payload = struct.Struct(cls.unpacker.format)
        self._wire = tuple(cls.fieldnames.index(name) for name in cls.ordered_fieldnames)
        self._in_order = self._wire == tuple(range(len(self._wire)))
        if any(cls.array_lengths):
            raise ValueError(f"msg_id: expected a message without array fields, got {cls.__name__}")
        self._crc_tail = bytes((cls.crc_extra,))

    def frame(self, seq: int, src_system: int, src_component: int, *fields: float) -> bytes:
        """The frame, byte for byte what pymavlink packs for these fields and sequence number."""
        wire = fields if self._in_order else tuple(fields[k] for k in self._wire)
        payload = self._payload.pack(*wire)
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        body = (
            _HEADER.pack(
                MARKER_V2, n, 0, 0, seq, src_system, src_component, self.msg_id & 0xFFFF, self.msg_id >> 16
            )
            + payload[:n]
        )
        return body + _CRC.pack(crc16.mcrf4xx(body[1:] + self._crc_tail, 0xFFFF))


LOCAL_POSITION_NED = Framer(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
ATTITUDE = Framer(mavlink.MAVLINK_MSG_ID_ATTITUDE)
GLOBAL_POSITION_INT = Framer(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
VFR_HUD = Framer(mavlink.MAVLINK_MSG_ID_VFR_HUD)


class Record(tuple):
    """A message decoded by an :class:`Unframer`: its fields as attributes (pymavlink's names
    and values), then the accessors the endpoint uses, as pymavlink's message has them."""

    __slots__ = ()
    msgname = ""
    fieldnames: tuple[str, ...] = ()

    def get_type(self) -> str:
        return self.msgname

    def to_dict(self) -> dict[str, object]:
        return {"mavpackettype": self.msgname, **dict(zip(self.fieldnames, self, strict=False))}

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's names
        return self[-5]

    def get_seq(self) -> int:
        return self[-4]

    def get_srcSystem(self) -> int:  # noqa: N802
        return self[-3]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self[-2]

    def get_msgbuf(self) -> bytes:
        return self[-1]


class Unframer:
    """One message type's frames back to its fields, for the one frame a datagram usually
    holds: a whole MAVLink 2 frame of this id with a good CRC gives a :class:`Record`, anything
    else None (the caller then hands the datagram to pymavlink's parser, which decides it)."""

    def __init__(self, msg_id: int) -> None:
        cls = mavlink.mavlink_map[msg_id]
        if any(cls.array_lengths):
            raise ValueError(f"msg_id: expected a message without array fields, got {cls.__name__}")
        self.msg_id = msg_id
        self._payload = struct.Struct(cls.unpacker.format)
        self._declared = tuple(cls.ordered_fieldnames.index(name) for name in cls.fieldnames)
        self._crc_tail = bytes((cls.crc_extra,))
        props = {name: property(lambda r, k=k: r[k]) for k, name in enumerate(cls.fieldnames)}
        self.record = type(
            cls.__name__.replace("MAVLink_", "Sim_"),
            (Record,),
            {"__slots__": (), "msgname": cls.msgname, "fieldnames": tuple(cls.fieldnames), **props},
        )

    def unframe(self, frame: bytes) -> Record | None:
        if not one_frame(frame):
            return None
        end = 10 + frame[1]
        if frame[7] | (frame[8] << 8) | (frame[9] << 16) != self.msg_id:
            return None
        if crc16.mcrf4xx(frame[1:end] + self._crc_tail, 0xFFFF) != frame[end] | (frame[end + 1] << 8):
            return None
        payload = frame[10:end]
        size = self._payload.size
        if len(payload) < size:
            payload += bytes(size - len(payload))
        wire = self._payload.unpack_from(payload)
        return self.record(
            (*(wire[k] for k in self._declared), self.msg_id, frame[4], frame[5], frame[6], frame)
        )


SET_POSITION_TARGET_LOCAL_NED = Unframer(mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED)
