"""MAVLink 2 message signing, verified in the spec's order (MAVLink 2 signing, "Accepting").

pymavlink 2.4.50's ``check_signature`` stores a stream's timestamp *before* it compares the
signature, so one forged frame with a future timestamp makes every later legitimate frame
"old" and locks the real ground station out. Here the signature is checked first and the
stream timestamp moves only for a frame whose signature is valid.
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections import OrderedDict
from pathlib import Path

MAVLINK_IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
EPOCH_2015_S = 1420070400  # 2015-01-01T00:00:00Z
MAX_STREAMS = 64
NEW_STREAM_SLACK = 6_000_000  # one minute in 10 us units


def key_from_passphrase(passphrase: str) -> bytes:
    """32-byte key as MAVProxy's ``signing setup PASSPHRASE`` makes it: SHA-256 of the text."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def key_from_file(path: str | Path) -> bytes:
    """A key file holds 32 raw bytes or 64 hexadecimal characters."""
    data = Path(path).read_bytes()
    if len(data) == 32:
        return data
    text = data.decode("ascii", errors="replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ValueError(
            f"signing key file {str(path)!r}: expected 32 raw bytes or 64 hex digits, got {len(data)} bytes"
        )
    return key


def now_timestamp(wall_s: float | None = None) -> int:
    """Signing timestamp: 10 us units since 2015-01-01 (``wall_s`` defaults to the real clock)."""
    t = time.time() if wall_s is None else wall_s
    return int((t - EPOCH_2015_S) * 100_000)


def sign(frame: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """Append a signature block to an (already flagged) MAVLink 2 frame."""
    block = bytes([link_id]) + struct.pack("<Q", timestamp)[:6]
    h = hashlib.sha256(key + frame + block).digest()[:6]
    return frame + block + h


class Verifier:
    """Checks signed frames: signature first, then a strictly increasing timestamp per stream."""

    def __init__(self, key: bytes) -> None:
        if len(key) != 32:
            raise ValueError(f"signing key: expected 32 bytes, got {len(key)}")
        self.key = key
        self.streams: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        self.timestamp = now_timestamp()

    def check(self, frame: bytes, wall_s: float | None = None) -> str | None:
        """None if ``frame`` is acceptable, else the reason (a counter name)."""
        if not frame or frame[0] != 0xFD:
            return "rejected_mavlink1"
        if len(frame) < 12 or not frame[2] & MAVLINK_IFLAG_SIGNED:
            return "rejected_unsigned"
        if len(frame) < 12 + SIGNATURE_LEN:
            return "rejected_bad_signature"
        expected = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if expected != frame[-6:]:
            return "rejected_bad_signature"
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        self.timestamp = max(self.timestamp, now_timestamp(wall_s))
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return "rejected_replay"
        elif ts + NEW_STREAM_SLACK < self.timestamp:
            return "rejected_replay"
        self.streams[stream] = ts
        self.streams.move_to_end(stream)
        while len(self.streams) > MAX_STREAMS:
            self.streams.popitem(last=False)
        return None
