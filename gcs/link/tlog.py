"""Telemetry logs as MAVProxy and QGroundControl write them: for each frame, 8 bytes of
big-endian microseconds since the Unix epoch, then the raw MAVLink frame. :func:`read` gives
the frames, :func:`read_states` the vehicles' own telemetry in them (what ``gcs report
--from-tlog`` rebuilds a run from)."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.addressing import vehicle_sysid
from gcs.link.frames import ned_to_planar
from gcs.runfolder import agents_in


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


def read_states(
    paths: list[Path], n: int
) -> tuple[dict[int, NDArray[np.float64]], dict[int, NDArray[np.float64]]]:
    """The fleet's own telemetry in a run's tlogs, per agent (1..``n``), in the paper's planar
    frame on each vehicle's clock: positions ``(m, 3)`` rows ``(t_boot_s, x_m, y_m)`` from
    ``LOCAL_POSITION_NED`` and headings ``(m, 2)`` rows ``(t_boot_s, psi_rad)`` from
    ``ATTITUDE``, each sorted by time and the heading unwrapped. Which agent a system id is
    comes from the tlog's name (:func:`gcs.runfolder.agents_in`); only the autopilot's own
    messages (component 1) count. An agent with no sample gets an empty array."""
    pos: dict[int, list[tuple[float, float, float]]] = {k: [] for k in range(1, n + 1)}
    att: dict[int, list[tuple[float, float]]] = {k: [] for k in range(1, n + 1)}
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    for p in paths:
        agent_of = {vehicle_sysid(k): k for k in agents_in(p, n)}
        for _, frame in read(p):
            for m in parser.parse_buffer(frame) or []:
                src = m.get_srcSystem() if hasattr(m, "get_srcSystem") else 0
                k = agent_of.get(src)
                if k is None or m.get_srcComponent() != 1:
                    continue
                if m.get_msgId() == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                    pos[k].append((m.time_boot_ms / 1e3, m.x, m.y))
                elif m.get_msgId() == mavlink.MAVLINK_MSG_ID_ATTITUDE:
                    att[k].append((m.time_boot_ms / 1e3, m.yaw))
    positions, headings = {}, {}
    for k in range(1, n + 1):
        pk = np.array(sorted(pos[k]), dtype=float).reshape(-1, 3)
        ak = np.array(sorted(att[k]), dtype=float).reshape(-1, 2)
        x, y, psi = ned_to_planar(pk[:, 1], pk[:, 2], np.unwrap(ak[:, 1]))
        positions[k] = np.column_stack([pk[:, 0], x, y])
        headings[k] = np.column_stack([ak[:, 0], psi])
    return positions, headings
