"""Telemetry logs as MAVProxy and QGroundControl write them: for each frame, 8 bytes of
big-endian microseconds since the Unix epoch, then the raw MAVLink frame."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO


class TlogWriter:
    """Append frames (both directions) to a ``.tlog``; buffered, flushed on close."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.frames = 0

    def write(self, frame: bytes, wall_s: float | None = None) -> None:
        self.write_frames([frame], wall_s)

    def write_frames(self, frames: list[bytes], wall_s: float | None = None) -> None:
        """Frames sent or received together, with one time (now, unless ``wall_s``)."""
        stamp = struct.pack(">Q", int((time.time() if wall_s is None else wall_s) * 1e6))
        self._f.write(stamp + stamp.join(frames))
        self.frames += len(frames)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def close_all(writers: Iterable[TlogWriter | None]) -> None:
    """Close each distinct writer once (links of one pool share theirs)."""
    for w in {id(w): w for w in writers if w is not None}.values():
        w.close()


def read(path: str | Path) -> list[tuple[float, bytes]]:
    """``(wall_s, frame)`` pairs of a ``.tlog`` (MAVLink 1 and 2 frames, signed or not)."""
    data = Path(path).read_bytes()
    out = []
    i = 0
    while i + 9 <= len(data):
        (us,) = struct.unpack(">Q", data[i : i + 8])
        j = i + 8
        magic = data[j]
        if magic == 0xFD and j + 3 <= len(data):
            size = 12 + data[j + 1] + (13 if data[j + 2] & 0x01 else 0)
        elif magic == 0xFE and j + 2 <= len(data):
            size = 8 + data[j + 1]
        else:
            break  # not a tlog record: stop rather than guess
        out.append((us / 1e6, data[j : j + size]))
        i = j + size
    return out
