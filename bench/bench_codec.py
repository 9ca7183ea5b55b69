"""The telemetry codec against pymavlink, in this process: cost per message of
decoding the streamed telemetry (what one tick of a fleet receives) and of packing the guided
command, and of reading the datagram of position and attitude a vehicle streams each tick
(pymavlink, the codec's decoder, and ``codec.state_frames``, which makes no messages).
Decisions and values are the same (tests/test_codec.py); this is only speed.

    .venv/bin/python bench/bench_codec.py
"""

from __future__ import annotations

import random
import sys
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import fmt_s, median_s
from gcs.link import codec


def telemetry(n: int) -> list[bytes]:
    """``n`` datagrams as a pool sends them: positions and attitudes, a heartbeat, a status."""
    rng = random.Random(0)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        kind = k % 10
        if kind < 4:
            m = mavlink.MAVLink_local_position_ned_message(
                k, rng.uniform(-500, 500), rng.uniform(-500, 500), -30.0, 12.0, 1.0, 0.0
            )
        elif kind < 8:
            m = mavlink.MAVLink_attitude_message(k, 0.0, 0.0, rng.uniform(-3, 3), 0.0, 0.0, 0.1)
        elif kind == 8:
            m = mavlink.MAVLink_heartbeat_message(1, 3, 217, 15, 4, 3)
        else:
            m = mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12000, -1, 80, 0, 0, 0, 0, 0, 0)
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def state_datagrams(n: int) -> list[bytes]:
    """``n`` datagrams as a pool vehicle streams them at the control rate: a position and an
    attitude measured at one step, in one datagram."""
    rng = random.Random(1)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        pos = mavlink.MAVLink_local_position_ned_message(
            20 * k, rng.uniform(-500, 500), rng.uniform(-500, 500), -30.0, 12.0, 1.0, 0.0
        ).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        att = mavlink.MAVLink_attitude_message(20 * k, 0.1, 0.0, rng.uniform(-3, 3), 0.0, 0.0, 0.1).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        out.append(bytes(pos + att))
    return out


def per_item_s(fn: Callable[[bytes], object], items: list[bytes]) -> float:
    """Median seconds of ``fn`` per item over all of ``items``."""

    def run() -> None:
        for d in items:
            fn(d)

    return median_s(run, repeat=7) / len(items)


def main() -> None:
    data = telemetry(2000)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    dec = codec.Decoder()
    base = per_item_s(parser.parse_buffer, data)
    ours = per_item_s(dec.feed, data)
    print(f"decode telemetry, per message: pymavlink {fmt_s(base)} codec {fmt_s(ours)} {base / ours:4.1f}x")

    streamed = state_datagrams(2000)
    base = per_item_s(parser.parse_buffer, streamed)
    general = per_item_s(dec.feed, streamed)
    ours = per_item_s(codec.state_frames, streamed)
    print(
        f"read a position + attitude datagram: pymavlink {fmt_s(base)} codec {fmt_s(general)} "
        f"({base / general:4.1f}x) state_frames {fmt_s(ours)} ({base / ours:4.1f}x)"
    )

    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    vals = (0.0, 0.0, 0.0, 12.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.1)

    def pack_pymavlink() -> None:
        for _ in range(1000):
            mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 8, 1511, *vals).pack(mav)

    def pack_codec() -> None:
        for _ in range(1000):
            codec.pack_set_position_target_local_ned(mav.seq, 255, 190, 0, 1, 1, 8, 1511, vals)

    base = median_s(pack_pymavlink, repeat=7) / 1000
    ours = median_s(pack_codec, repeat=7) / 1000
    print(f"pack guided command:           pymavlink {fmt_s(base)} codec {fmt_s(ours)} {base / ours:4.1f}x")


if __name__ == "__main__":
    main()
