"""Closed-loop capacity: the supervisor and the vehicle pool together, in real time.

Run: ``.venv/bin/python bench/bench_live.py [--cases 10x25@50,...] [--lockstep]`` (part of ``make bench``;
``ROWSxCOLS@HZ`` each). For each fleet size and
control rate it flies formation control for 15 s of real time (speed-up 1) and reports the
share of late ticks and the per-tick cost split (receive, law, send), with the law's cost
against the cost of receiving the telemetry that feeds it, and how far the bridge fell behind
its telemetry (superseded state datagrams shed, polls that spent their receive budget).
``--sockets per-vehicle`` gives each link a socket of its own (``[live] sockets``). ``--lockstep``
measures the bridge's CPU per tick instead, in lockstep (:func:`tick_cost`), with shared sockets
and with a socket per vehicle, alternated ``--repeat`` times, and prints their ratios.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs import config
from gcs.fleet import Fleet


def scenario(rows: int, cols: int, rate_hz: float, sockets: str = "shared") -> config.ScenarioConfig:
    return config.parse(
        {
            "name": f"bench-{rows * cols}",
            "formation": {"shape": "lattice", "rows": rows, "cols": cols, "spacing_m": 30.0},
            "gains": {"method": "closed-form", "gain_max_per_s": 1.0},
            "limits": {"v_min_mps": 8.0, "v_max_mps": 15.0, "omega_max_radps": math.pi / 35},
            "law": {"c_mps": 10.0, "m": 8.0},
            "initial": {"mode": "near-nominal", "spread_m": 20.0, "heading_spread_deg": 30.0, "seed": 3},
            "assembly": {"timeout_s": 3600.0, "method": "law"},  # the loop, not a planner in a worker
            "run": {"max_time_s": 3600.0},
            "live": {"rate_hz": rate_hz, "speedup": 1.0, "connect_timeout_s": 60.0, "sockets": sockets},
        }
    )


def measure(rows: int, cols: int, rate_hz: float, seconds: float = 15.0, sockets: str = "shared") -> dict:
    cfg = scenario(rows, cols, rate_hz, sockets)
    with tempfile.TemporaryDirectory() as tmp, Fleet.connect(cfg, sim=True, out_dir=tmp) as fleet:
        fleet.arm()
        sup = fleet.supervisor
        t0 = time.monotonic()
        sup.run(until=lambda s: time.monotonic() - t0 > seconds)
        st = sup.stats
        n = max(st.ticks, 1)
        return {
            "n": cfg.formation.n,
            "rate_hz": rate_hz,
            "ticks": st.ticks,
            "late": st.late_ticks,
            "late_pct": 100.0 * st.late_ticks / n,
            "max_late_ms": 1e3 * st.max_late_s,
            "receive_ms": 1e3 * st.receive_s / n,
            "law_ms": 1e3 * st.law_s / n,
            "send_ms": 1e3 * st.send_s / n,
            "shed": st.shed_datagrams,  # older state datagrams dropped unread while behind
            "spent_polls": st.budget_spent_polls,  # polls that ran out of receive budget
        }


def tick_cost(rows: int, cols: int, rate_hz: float, ticks: int = 400, sockets: str = "shared") -> dict:
    """The bridge's own cost per control tick, free of the machine's pace: the same closed
    loop in lockstep (the pool steps only when asked), ``ticks`` ticks after 20 to settle; the
    CPU time of this process per tick (reading the telemetry, the law, the sends, the wait for
    the pool's step excluded as it is not CPU). A baseline is this function run from another
    checkout in the same minutes, or with ``sockets="per-vehicle"`` in the same process."""
    cfg = scenario(rows, cols, rate_hz, sockets)
    with tempfile.TemporaryDirectory() as tmp, Fleet.connect(cfg, sim=True, out_dir=tmp, lockstep=True) as f:
        f.arm()
        sup = f.supervisor
        sup.run(until=lambda s: s.stats.ticks >= 20)
        st = sup.stats
        r0, l0, s0, n0 = st.receive_s, st.law_s, st.send_s, st.ticks
        cpu0 = time.process_time()
        sup.run(until=lambda s: s.stats.ticks >= n0 + ticks)
        n = max(st.ticks - n0, 1)
        return {
            "n": cfg.formation.n,
            "rate_hz": rate_hz,
            "cpu_ms": 1e3 * (time.process_time() - cpu0) / n,
            "receive_ms": 1e3 * (st.receive_s - r0) / n,
            "law_ms": 1e3 * (st.law_s - l0) / n,
            "send_ms": 1e3 * (st.send_s - s0) / n,
        }


DEFAULT_CASES = "4x4@20,4x4@100,4x4@200,8x8@20,10x25@20,10x25@40,10x25@50"


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default=DEFAULT_CASES, help="ROWSxCOLS@HZ, comma-separated")
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument(
        "--lockstep",
        action="store_true",
        help="the bridge CPU per tick in lockstep (tick_cost) instead: shared sockets against one a vehicle",
    )
    ap.add_argument("--sockets", choices=("shared", "per-vehicle"), default="shared", help="[live] sockets")
    ap.add_argument("--repeat", type=int, default=2, help="--lockstep: alternated pairs")
    cases = []
    args = ap.parse_args()
    for c in args.cases.split(","):
        shape, hz = c.split("@")
        rows, cols = shape.split("x")
        cases.append((int(rows), int(cols), float(hz)))
    if args.lockstep:
        for rows, cols, rate in cases:
            cpu: dict[str, list[float]] = {"shared": [], "per-vehicle": []}
            for _ in range(args.repeat):
                for sockets in ("per-vehicle", "shared"):  # alternated: the machine's speed drifts
                    r = tick_cost(rows, cols, rate, sockets=sockets)
                    cpu[sockets].append(r["cpu_ms"])
                    print(
                        f"lockstep {r['n']:3d} vehicles at {rate:4.0f} Hz, {sockets:11s} sockets: bridge CPU "
                        f"{r['cpu_ms']:.2f} ms a tick; receive {r['receive_ms']:.2f} ms, law "
                        f"{r['law_ms']:.2f} ms, send {r['send_ms']:.2f} ms",
                        flush=True,
                    )
            ratios = [a / b for a, b in zip(cpu["per-vehicle"], cpu["shared"], strict=True)]
            print(
                f"lockstep {rows * cols:3d} vehicles at {rate:4.0f} Hz: a socket per vehicle costs "
                + ", ".join(f"{x:.2f}x" for x in ratios)
                + " the bridge CPU of shared sockets (alternated pairs)",
                flush=True,
            )
        sys.exit(0)
    for rows, cols, rate in cases:
        r = measure(rows, cols, rate, args.seconds, args.sockets)
        verdict = "holds" if r["late_pct"] < 1.0 else "does not hold"
        print(
            f"closed loop {r['n']:3d} vehicles at {rate:4.0f} Hz ({args.sockets} sockets): "
            f"{r['ticks']} ticks, {r['late']} late "
            f"({r['late_pct']:.2f} %, worst {r['max_late_ms']:.1f} ms) -> {verdict}; per tick: receive "
            f"{r['receive_ms']:.3f} ms, law {r['law_ms']:.3f} ms, send {r['send_ms']:.3f} ms; behind: "
            f"{r['shed']} datagrams shed, budget spent on {r['spent_polls']} polls",
            flush=True,
        )
