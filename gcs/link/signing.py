"""MAVLink 2 signing for the bridge: keys, and incoming verification in the spec's order.

The signature is compared before anything is stored: a frame with a wrong signature (for
example a forgery carrying a far-future timestamp) never moves a stream's timestamp, so it
cannot make the vehicle's later genuine frames look like replays. (pymavlink 2.4.50's
``check_signature`` stores the timestamp first.) Written independently of ``sim/``.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

from gcs.errors import ConfigError

UNIX_TO_2015_S = 1_420_070_400
TICKS_PER_S = 100_000  # signing timestamps count 10 us
STREAM_LIMIT = 64


def passphrase_key(passphrase: str) -> bytes:
    """SHA-256 of the passphrase, as MAVProxy's ``signing setup``."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def file_key(path: str | Path) -> bytes:
    raw = Path(path).read_bytes()
    if len(raw) == 32:
        return raw
    try:
        key = bytes.fromhex(raw.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise ConfigError(
            f"signing key file: expected 32 bytes or 64 hex digits in {str(path)!r}, got {len(raw)} bytes"
        )
    return key


def timestamp_now() -> int:
    return int((time.time() - UNIX_TO_2015_S) * TICKS_PER_S)


class Verifier:
    """Accepts MAVLink 2 frames signed with the key whose timestamp beats the stream's last one."""

    def __init__(self, key: bytes) -> None:
        self.key = key
        self.last: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes) -> str | None:
        if frame[:1] != b"\xfd":
            return "rejected_mavlink1"
        signed = len(frame) > 2 and frame[2] & 0x01
        if not signed:
            return "rejected_unsigned"
        body, tag = frame[:-6], frame[-6:]
        if hashlib.sha256(self.key + body).digest()[:6] != tag:
            return "rejected_bad_signature"
        stream = (frame[-13], frame[5], frame[6])
        stamp = int.from_bytes(frame[-12:-6], "little")
        prev = self.last.get(stream)
        if prev is None:
            if stamp < timestamp_now() - 60 * TICKS_PER_S:
                return "rejected_replay"
        elif stamp <= prev:
            return "rejected_replay"
        if prev is None and len(self.last) >= STREAM_LIMIT:
            self.last.pop(next(iter(self.last)))
        self.last[stream] = stamp
        return None
