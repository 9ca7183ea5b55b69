"""Neighbour exchange over Zenoh on loopback: publish -> neighbour's callback latency, throughput.

Run: ``.venv/bin/python bench/bench_bus.py``. Agents run in worker processes (1, 16 or 25
agents each, sharing a session and :class:`LocalStates` as ``gcs agent`` runs them; at 250
also each with its own session), as a distributed fleet would; every agent
publishes its state at 20 Hz and subscribes to its neighbours in a triangular lattice. The
sessions are clients of one Zenoh router (eclipse-zenoh in router mode, in this process): a
peer mesh of 250 sessions would need 62,000 TCP connections. Latency is the receiver's wall
clock minus the send time carried in the sample; the baseline is a raw loopback UDP datagram
of the same size as a state sample (68 bytes), timed here.
"""

from __future__ import annotations

import json
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.bus.endpoints import bound_endpoints, enable_readback, tune_transport  # noqa: E402
from gcs.bus.zenoh import STATE_FORMAT, LocalStates, NeighbourTable, StatePublisher, open_session  # noqa: E402
from gcs.config.bus import BusConfig  # noqa: E402
from gcs.formation.shapes import parallelogram_lattice  # noqa: E402

WORKER = r"""
import json, sys, time
from gcs.bus.zenoh import BusConfig, LocalStates, NeighbourTable, StatePublisher, open_session
fleet, router_ep, seconds, rate = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
agents = json.loads(sys.argv[5])  # {id: [neighbour ids]}
total, shared = int(sys.argv[6]), sys.argv[7] == "shared"
bus = BusConfig(fleet=fleet, mode="client", connect=(router_ep,), publish_hz=rate)
sessions, pubs, tables = [], [], []
local = LocalStates() if shared else None  # as gcs agent: one session, states to each other
for k, nb in agents.items():
    if not sessions or not shared:
        sessions.append(open_session(bus))
    s = sessions[-1]
    pubs.append(StatePublisher(s, bus, int(k), local=local))
    tables.append(NeighbourTable(s, bus, int(k), nb, local=local))
print("ready", flush=True)
start = float(sys.stdin.readline())
while time.time() < start:
    time.sleep(0.001)
for t in tables:
    t.stats.ages_s.clear()
    t.stats.received = 0
k = 0
offsets = [int(a) / total for a in agents]  # each agent publishes at its own phase of the period
while time.time() - start < seconds:
    for p, off in zip(pubs, offsets):
        time.sleep(max(0.0, start + (k + off) / rate - time.time()))
        p.publish(0.0, float(k), 0.0, 9.0)
    k += 1
    time.sleep(max(0.0, start + k / rate - time.time()))
time.sleep(0.5)
ages = [a for t in tables for a in t.stats.ages_s]
print(json.dumps({"ages": ages, "received": sum(t.stats.received for t in tables), "sent": k,
                  "subscriptions": sum(len(t.ids) for t in tables)}), flush=True)
for x in tables + pubs:
    x.close()
for s in sessions:
    s.close()
"""


def run(
    rows: int, cols: int, per_process: int, seconds: float = 10.0, rate_hz: float = 20.0, shared: bool = True
) -> dict:
    """``shared``: the agents of a process share one session and :class:`LocalStates`, as
    ``gcs agent`` runs them; else each has a session of its own (as with per-agent credentials)."""
    f = parallelogram_lattice(rows, cols, 20.0)
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    enable_readback(cfg, ["tcp/127.0.0.1:0"])
    tune_transport(cfg)  # as gcs router does
    router = zenoh.open(cfg)
    router_ep = bound_endpoints(router)[0]
    fleet = f"bench{rows}x{cols}"
    ids = list(range(1, f.n + 1))
    chunks = [ids[i : i + per_process] for i in range(0, len(ids), per_process)]
    procs = []
    for ch in chunks:
        agents = {str(k): (f.neighbours(k - 1) + 1).tolist() for k in ch}
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    WORKER,
                    fleet,
                    router_ep,
                    str(seconds),
                    str(rate_hz),
                    json.dumps(agents),
                    str(f.n),
                    "shared" if shared else "own",
                ],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
                cwd=ROOT,
            )
        )
    for p in procs:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    start = time.time() + 2.0
    for p in procs:
        assert p.stdin is not None
        p.stdin.write(f"{start}\n")
        p.stdin.flush()
    results = [json.loads(p.stdout.readline()) for p in procs if p.stdout is not None]
    for p in procs:
        p.wait(30)
    router.close()
    ages = sorted(a for r in results for a in r["ages"])
    received = sum(r["received"] for r in results)
    expected = sum(r["sent"] * r["subscriptions"] for r in results)
    return {
        "n": f.n,
        "processes": len(procs),
        "p50_ms": 1e3 * ages[len(ages) // 2],
        "p99_ms": 1e3 * ages[int(0.99 * len(ages))],
        "msgs_per_s": received / seconds,
        "delivered": received / max(expected, 1),
    }


def burst(tuned: bool, local: bool, bursts: int = 300) -> dict:
    """An agent process's puts: agents 1-8 share a session (as in one ``gcs agent`` process) and
    publish their states back to back, as after a read of their links; each follows six of
    agents 1-16, whose other half is in a peer session on loopback. Time per put (with what it
    delivers in the process) and what arrived. ``tuned``: the send queue ``open_session``
    sets (else Zenoh's default, the baseline); ``local``: the agents' states to each other
    through :class:`LocalStates` (else through Zenoh)."""
    import zenoh

    listen = ["tcp/127.0.0.1:0"]
    bus = BusConfig(fleet=f"burst{int(tuned)}{int(local)}", mode="peer", connect=(), publish_hz=20.0)
    if tuned:
        a = open_session(bus, listen=listen)
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"peer"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
        enable_readback(cfg, listen)
        a = zenoh.open(cfg)
    b = open_session(bus, connect=bound_endpoints(a))
    hub = LocalStates() if local else None

    def follows(k: int) -> list[int]:
        return [j for j in range(1, 17) if j != k][k % 4 : k % 4 + 6]

    pubs = [StatePublisher(a, bus, k, local=hub) for k in range(1, 9)]
    tables = [NeighbourTable(a, bus, k, follows(k), local=hub) for k in range(1, 9)]
    others = [StatePublisher(b, bus, k) for k in range(9, 17)]
    tables += [NeighbourTable(b, bus, k, follows(k)) for k in range(9, 17)]
    time.sleep(1.0)  # discovery
    per_put = []
    for n in range(bursts):
        t = time.perf_counter()
        for p in pubs:
            p.publish(float(n), 0.0, 0.0, 8.0)
        per_put.append((time.perf_counter() - t) / len(pubs))
        for p in others:
            p.publish(float(n), 0.0, 0.0, 8.0)
        time.sleep(0.002)
    time.sleep(0.5)
    got = sum(t.stats.received for t in tables)
    want = bursts * sum(len(t.ids) for t in tables)
    for x in (*tables, *pubs, *others):
        x.close()
    a.close()
    b.close()
    per_put.sort()
    p50, p99 = per_put[len(per_put) // 2], per_put[int(0.99 * len(per_put))]
    return {"p50_s": p50, "p99_s": p99, "delivered": got / want}


def udp_baseline() -> float:
    a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    dst = b.getsockname()
    lat = []
    for _ in range(2000):
        t = time.perf_counter()
        a.sendto(b"x" * STATE_FORMAT.size, dst)
        b.recvfrom(64)
        lat.append(time.perf_counter() - t)
    a.close()
    b.close()
    return statistics.median(lat)


if __name__ == "__main__":
    base = udp_baseline()
    size = STATE_FORMAT.size
    print(f"baseline: raw loopback UDP send -> receive of {size} bytes, median {1e6 * base:.1f} us")
    for _ in range(2):
        runs = [burst(tuned, local) for tuned, local in ((False, False), (True, False), (True, True))]
        t0 = runs[0]["p50_s"]
        print(
            "burst of 8 states from one session (an agent process), a put: "
            + "; ".join(
                f"{name} {1e6 * r['p50_s']:.1f} us (p99 {1e6 * r['p99_s']:.1f}, {100 * r['delivered']:.2f} % "
                f"delivered, {t0 / r['p50_s']:.1f}x)"
                for name, r in zip(
                    ("Zenoh's default send queue (baseline)", "send queue of 16", "and LocalStates"),
                    runs,
                    strict=True,
                )
            )
        )
    for rows, cols, per_process, shared in (
        (4, 4, 1, True),
        (4, 4, 16, True),
        (10, 25, 25, False),
        (10, 25, 25, True),
    ):
        r = run(rows, cols, per_process, shared=shared)
        how = "one session a process" if shared else "a session an agent"
        print(
            f"zenoh neighbour exchange, {r['n']} agents in {r['processes']} processes ({how}) x 20 Hz: "
            "latency median "
            f"{r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms ({r['p50_ms'] / (1e3 * base):.0f}x the UDP "
            f"baseline); {r['msgs_per_s']:,.0f} neighbour samples/s, {100 * r['delivered']:.1f} % delivered"
        )
