"""CPU a put and a received sample on the bus, two ways each, in one process.

Run: ``.venv/bin/python bench/bench_bus_cpu.py [--rounds 3]``. Two Zenoh peer sessions on
loopback, this process and a child, with the send queue as every session has it
(:func:`gcs.bus.endpoints.tune_transport`); 68-byte payloads, a state sample's size.

- **put**: 25 publishers put one sample each in a burst, every 20 ms (an agent process of 25
  agents), express (as :class:`gcs.bus.zenoh.StatePublisher` does) against non-express, which
  Zenoh packs into one batch a burst. CPU is this process's, all its threads (Zenoh's send
  thread too), less the same loop without puts.
- **receive**: the child publishes 250 keys at 20 Hz in bursts of 25 every 5 ms (a fleet's
  states, as the supervisor follows them); this process takes them through a callback on
  Zenoh's thread (as :class:`gcs.bus.zenoh.NeighbourTable` does) against a FIFO it drains every
  50 ms itself. CPU a sample, all threads.

The ratios say what a change of either kind would save; docs/results.md has what it did
to the agents when tried.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from gcs.bus.endpoints import bound_endpoints  # noqa: E402
from gcs.bus.zenoh import BusConfig, open_session  # noqa: E402

PAYLOAD = bytes(68)
CHILD = r"""
import sys, time
from gcs.bus.zenoh import BusConfig, open_session
role, ep, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
s = open_session(BusConfig(connect=(ep,)))
end = time.monotonic() + seconds
if role == "sub":
    sub = s.declare_subscriber("bench/put/**", lambda smp: None)
    while time.monotonic() < end:
        time.sleep(0.1)
else:
    pubs = [s.declare_publisher(f"bench/rx/{i}", express=True) for i in range(250)]
    payload = bytes(68)
    time.sleep(1.0)
    while time.monotonic() < end:
        for g in range(10):
            for p in pubs[25 * g : 25 * (g + 1)]:
                p.put(payload)
            time.sleep(0.005)
s.close()
"""


def child(role: str, endpoint: str, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CHILD, role, endpoint, str(seconds)], cwd=ROOT)


def put_cost_us(pubs: list[Any], bursts: int = 80) -> float:
    """CPU a put (us): bursts of one put a publisher every 20 ms, less the loop without puts."""

    def loop(put: bool) -> float:
        c0 = time.process_time()
        for _ in range(bursts):
            if put:
                for p in pubs:
                    p.put(PAYLOAD)
            time.sleep(0.02)
        return time.process_time() - c0

    return 1e6 * (loop(True) - loop(False)) / (bursts * len(pubs))


def receive_cost_us(s: Any, fifo: bool, seconds: float = 5.0) -> tuple[float, int]:
    """CPU a received sample (us) and the samples taken, with a callback or a drained FIFO."""
    got = [0]

    def take(sample: Any) -> None:
        sample.payload.to_bytes()
        str(sample.key_expr)
        got[0] += 1

    handler: Any = zenoh.handlers.FifoChannel(8192) if fifo else take
    sub = s.declare_subscriber("bench/rx/*", handler)
    time.sleep(1.0)  # routes settle
    if fifo:  # what queued meanwhile was received before the clock starts: not counted
        while sub.try_recv() is not None:
            pass
    n0, c0, t0 = got[0], time.process_time(), time.monotonic()
    while time.monotonic() - t0 < seconds:
        if fifo:
            while (sample := sub.try_recv()) is not None:
                take(sample)
        time.sleep(0.05)
    c1, n = time.process_time(), got[0] - n0
    sub.undeclare()
    return 1e6 * (c1 - c0) / max(n, 1), n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    s = open_session(BusConfig(listen=("tcp/127.0.0.1:0",)))  # every session's send queue
    ep = next(e for e in bound_endpoints(s) if e.startswith("tcp/"))
    try:
        sub = child("sub", ep, 6.0 + 8.0 * args.rounds)
        time.sleep(2.0)
        express = [s.declare_publisher(f"bench/put/e{i}", express=True) for i in range(25)]
        batched = [s.declare_publisher(f"bench/put/b{i}") for i in range(25)]
        for _ in range(args.rounds):
            e, b = put_cost_us(express), put_cost_us(batched)
            print(
                f"put, burst of 25: express {e:6.1f} us CPU a put   batched {b:6.1f} us   ratio {e / b:4.1f}x"
            )
        sub.wait()
        pub = child("pub", ep, 3.0 + 12.5 * args.rounds)
        time.sleep(2.0)
        for _ in range(args.rounds):
            (cb, n_cb), (ff, n_ff) = receive_cost_us(s, False), receive_cost_us(s, True)
            print(
                f"receive, 5,000 samples/s: callback {cb:6.1f} us CPU a sample ({n_cb} taken)   "
                f"FIFO drained every 50 ms {ff:6.1f} us ({n_ff} taken)   ratio {cb / ff:4.1f}x"
            )
        pub.wait()
    finally:
        s.close()


if __name__ == "__main__":
    main()
