"""MAVLink 2 codec for what the bridge streams (pure bytes in, messages out; no sockets).

The telemetry a formation flies on (``LOCAL_POSITION_NED``, ``ATTITUDE``, ``GLOBAL_POSITION_INT``,
``VFR_HUD``, ``HEARTBEAT``, ``COMMAND_ACK``, ``SYS_STATUS``, ``STATUSTEXT``) is decoded and the guided command
(``SET_POSITION_TARGET_LOCAL_NED``) encoded through structs compiled once, the CRC in C
(``fastcrc``'s CRC-16/MCRF4XX, which pymavlink itself uses when it is installed). Every other
message, and any frame the fast path does not take, goes to pymavlink's own decoder.

The framing is pymavlink's robust parser's, step for step: a byte that is no start marker
begins a run of bad data up to the next marker; a frame is as long as its header says (plus
the signature when signed) and is consumed whole, good or bad; an unknown incompatibility
flag, a bad CRC or an unknown message id make it bad data. So accept/reject decisions and
decoded values are the same as pymavlink's (``tests/test_codec.py`` checks it on recorded,
fuzzed and mutated frames); the fast path is about 10x cheaper a message (``bench/bench_codec.py``).
"""

from __future__ import annotations

import operator
import struct
from typing import Any

from fastcrc import crc16
from pymavlink.dialects.v20 import ardupilotmega as mavlink

MARKER_V1, MARKER_V2 = 0xFE, 0xFD
SIGNED = 0x01  # the only incompatibility flag MAVLink 2 defines
SIGNATURE_LEN = 13
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def _crc(frame: bytes, end: int, crc_tail: bytes) -> int:
    """MAVLink's CRC of ``frame[1:end]`` followed by the message's CRC extra byte (``crc_tail``)."""
    return crc16.mcrf4xx(frame[1:end] + crc_tail, 0xFFFF)


FAST_IDS = (
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_VFR_HUD,
    mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink.MAVLINK_MSG_ID_STATUSTEXT,
)


class FastMessage(tuple):
    """A message decoded by the fast path: the fields as attributes (the names and values
    pymavlink's message would have) and the accessors the link uses. A tuple of the field
    values (declared order) then msg id, seq, system, component and the frame: made in one
    call, each field a property reading its slot."""

    __slots__ = ()
    fieldnames: tuple[str, ...] = ()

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

    def to_dict(self) -> dict[str, Any]:
        return dict(zip(self.fieldnames, self, strict=False))


class _Spec:
    """One fast message type, compiled from the dialect's definition: payload struct, CRC
    extra, and which wire slot holds each declared field."""

    def __init__(self, msg_id: int) -> None:
        cls = mavlink.mavlink_map[msg_id]
        self.id = msg_id
        self.unpacker = struct.Struct(cls.unpacker.format)
        self.size = self.unpacker.size
        self.crc_extra = cls.crc_extra
        self.fields = tuple(cls.fieldnames)
        self.slots = tuple(cls.orders)  # declared field i is wire slot orders[i]
        self.strings = tuple(i for i, f in enumerate(cls.fieldtypes) if f == "char")
        props: dict[str, Any] = {name: property(operator.itemgetter(k)) for k, name in enumerate(self.fields)}
        props["__slots__"] = ()
        self.record = type(cls.__name__.replace("MAVLink_", "Fast_"), (FastMessage,), props)
        self.record.fieldnames = self.fields
        self.in_order = self.slots == tuple(range(len(self.slots))) and not self.strings
        self.crc_tail = bytes((self.crc_extra,))

    def values(self, frame: bytes, end: int) -> tuple[Any, ...]:
        """The fields of a frame whose payload is ``frame[10:end]``, in declared order (the
        payload's dropped trailing zeros restored, strings decoded as pymavlink does)."""
        payload = frame[10:end]
        if len(payload) < self.size:
            payload += bytes(self.size - len(payload))
        wire = self.unpacker.unpack_from(payload)
        if self.in_order:
            return wire
        v = [wire[slot] for slot in self.slots]
        for k in self.strings:
            v[k] = v[k].rstrip(b"\x00").split(b"\x00", 1)[0].decode("ascii", errors="replace")
        return tuple(v)


_SPECS = {i: _Spec(i) for i in FAST_IDS}


class Decoder:
    """Datagrams (or a stream's chunks) to messages: :class:`FastMessage` records,
    pymavlink messages, and ``MAVLink_bad_data`` / ``MAVLink_unknown`` for what pymavlink
    would reject the same way."""

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self._rest = b""

    @property
    def pending(self) -> int:
        """Bytes of an incomplete frame kept for the next chunk of a stream."""
        return len(self._rest)

    def reset(self) -> None:
        self._rest = b""

    def feed(self, data: bytes, stream: bool = False) -> tuple[list[Any], bool]:
        """The messages in ``data``; with ``stream`` an incomplete last frame waits for the next
        chunk, otherwise it is dropped. Returns ``(messages, truncated)``."""
        buf = self._rest + data if stream and self._rest else bytes(data)
        n = len(buf)
        if n >= 12 and buf[0] == MARKER_V2 and n == buf[1] + (25 if buf[2] & SIGNED else 12):
            self._rest = b""  # the usual datagram: exactly one MAVLink 2 frame
            return [self._frame(buf, MARKER_V2, buf[2])], False
        out: list[Any] = []
        i = 0
        while i < n:
            magic = buf[i]
            if magic != MARKER_V2 and magic != MARKER_V1:
                j = i + 1
                while j < n and buf[j] != MARKER_V2 and buf[j] != MARKER_V1:
                    j += 1
                out.append(mavlink.MAVLink_bad_data(bytearray(buf[i:j]), "Bad prefix"))
                i = j
                continue
            if n - i < 3:
                break
            header_len = 10 if magic == MARKER_V2 else 6
            incompat = buf[i + 2]
            size = buf[i + 1] + header_len + 2
            if magic == MARKER_V2 and incompat & SIGNED:
                size += SIGNATURE_LEN
            if n - i < size:
                break
            frame = buf[i : i + size]
            i += size
            out.append(self._frame(frame, magic, incompat))
        rest = buf[i:]
        self._rest = rest if stream else b""
        return out, bool(rest) and not stream

    def _frame(self, frame: bytes, magic: int, incompat: int) -> Any:
        if magic == MARKER_V2 and incompat & ~SIGNED:
            return mavlink.MAVLink_bad_data(
                bytearray(frame), f"invalid incompat_flags 0x{incompat:x} 0x{magic:x} {len(frame)}"
            )
        if magic == MARKER_V2:
            spec = _SPECS.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
            if spec is not None:
                return self._fast(spec, frame, incompat)
        try:
            return self._mav.decode(bytearray(frame))
        except mavlink.MAVError as reason:
            return mavlink.MAVLink_bad_data(bytearray(frame), reason.message)

    def _fast(self, spec: _Spec, frame: bytes, incompat: int) -> Any:
        end = len(frame) - (2 + SIGNATURE_LEN if incompat & SIGNED else 2)
        got = frame[end] | (frame[end + 1] << 8)
        if _crc(frame, end, spec.crc_tail) != got:
            return mavlink.MAVLink_bad_data(
                bytearray(frame), f"invalid MAVLink CRC in msgID {spec.id} 0x{got:04x}"
            )
        return spec.record(spec.values(frame, end) + (spec.id, frame[4], frame[5], frame[6], frame))


STREAMED_STATE_IDS = frozenset(
    (
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_VFR_HUD,
    )
)
StateFrame = tuple[int, int, int, int, bytes, tuple[Any, ...]]  # id, seq, system, component, frame, values


def state_frames(datagram: bytes) -> list[StateFrame] | None:
    """``(msg_id, seq, system, component, frame, values)`` of each frame when ``datagram`` is
    nothing but whole unsigned MAVLink 2 frames of streamed state (``LOCAL_POSITION_NED``,
    ``ATTITUDE``, ``GLOBAL_POSITION_INT``, ``VFR_HUD``) with good CRCs, else None.
    ``values`` are the message's fields in declared order, as :class:`Decoder` gives them.

    The datagram a vehicle streams at the control rate, read without making messages: what
    a receiver takes straight into its telemetry, and what one behind on its telemetry may
    drop unread when a newer datagram of the same vehicle is waiting (a newer state
    supersedes it). Anything else (a signed, corrupted, truncated or other frame) is None
    and goes to :class:`Decoder`, whose decisions for these frames are the same."""
    n = len(datagram)
    i = 0
    out = []
    while i < n:
        if n - i < 12 or datagram[i] != MARKER_V2 or datagram[i + 2]:
            return None
        size = datagram[i + 1] + 12
        spec = _STATE_SPECS.get(datagram[i + 7] | (datagram[i + 8] << 8) | (datagram[i + 9] << 16))
        if n - i < size or spec is None:
            return None
        frame = datagram[i : i + size]
        end = size - 2
        if _crc(frame, end, spec.crc_tail) != frame[end] | (frame[end + 1] << 8):
            return None
        out.append((spec.id, frame[4], frame[5], frame[6], frame, spec.values(frame, end)))
        i += size
    return out or None


_STATE_SPECS = {i: _SPECS[i] for i in STREAMED_STATE_IDS}


# ----------------------------------------------------------------------------- encoding

_SPTLN = mavlink.mavlink_map[mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED]
_SPTLN_CRC_TAIL = bytes((_SPTLN.crc_extra,))
_SPTLN_PAYLOAD = struct.Struct(_SPTLN.unpacker.format)  # wire order: time, x..yaw_rate, mask, target, frame


def pack_set_position_target_local_ned(
    seq: int,
    src_system: int,
    src_component: int,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    coordinate_frame: int,
    type_mask: int,
    values: tuple[float, ...],
) -> bytes:
    """An unsigned ``SET_POSITION_TARGET_LOCAL_NED`` frame, byte for byte what pymavlink packs
    (trailing zeros of the payload stripped, at least one byte kept). ``values`` are the eleven
    floats ``x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate``."""
    payload = _SPTLN_PAYLOAD.pack(
        time_boot_ms, *values, type_mask, target_system, target_component, coordinate_frame
    )
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    head = _HEADER_V2.pack(
        MARKER_V2, plen, 0, 0, seq, src_system, src_component, _SPTLN.id & 0xFFFF, _SPTLN.id >> 16
    )
    body = head + payload[:plen]
    return body + _CRC.pack(_crc(body, len(body), _SPTLN_CRC_TAIL))
