"""Distributed loop capacity: agent processes, the supervisor and the pool together, real time.

Run: ``.venv/bin/python bench/bench_distributed.py [--cases 10x25/25] [--runs N] [--no-baseline]
[--sockets per-vehicle]`` (part of ``make bench``). For each fleet
size it flies formation control for 15 s of real time (speed-up 1, control and publishing at
20 Hz) with ``gcs agent`` processes (several agents per process sharing one Zenoh session, peer
mode on loopback), then reads every agent's health report: late ticks, tick
cost, neighbour-data age. The baseline is the centralised loop for the same fleet, run in
this process just before: the ratio is distributed late-tick share against centralised.
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_live import measure as centralised

from gcs.fleet import Fleet

SCENARIO = """name = "bench-distributed-{n}"
[formation]
shape = "lattice"
rows = {rows}
cols = {cols}
spacing_m = 30.0
[gains]
method = "closed-form"
gain_max_per_s = 1.0
[limits]
v_min_mps = 8.0
v_max_mps = 15.0
omega_max_radps = 0.08975979010256552
[law]
c_mps = 10.0
m = 8.0
[initial]
mode = "near-nominal"
spread_m = 20.0
heading_spread_deg = 30.0
seed = 3
[assembly]
method = "law"  # the formation law from the first tick: what the agents' capacity is about
timeout_s = 3600.0
[run]
max_time_s = 3600.0
[live]
rate_hz = 20.0
speedup = 1.0
connect_timeout_s = 60.0
sockets = "{sockets}"
[bus]
fleet = "bench{n}"
publish_hz = 20.0
"""


def distributed(
    rows: int, cols: int, per_process: int, seconds: float = 15.0, sockets: str = "shared"
) -> dict:
    """``sockets``: ``[live] sockets`` of the agents' links ("shared" or "per-vehicle")."""
    n = rows * cols
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(SCENARIO.format(n=n, rows=rows, cols=cols, sockets=sockets))
        with Fleet.connect(
            path, sim=True, out_dir=Path(tmp) / "run", distributed=True, agents_per_process=per_process
        ) as fleet:
            fleet.arm()
            sup = fleet.supervisor
            t0 = time.monotonic()
            sup.run(until=lambda s: time.monotonic() - t0 > seconds)
            time.sleep(1.2)  # one more health report from every agent
            reps = fleet.health()
            nm = sup.neighbour_metrics()
    loops = [r.report["loop"] for r in reps.values()]
    ticks = sum(lp["ticks"] for lp in loops)
    procs: dict[int, list[dict]] = {}
    for lp in loops:
        procs.setdefault(lp["pid"], []).append(lp)
    # a process's CPU (all its threads) per agent tick, from one report (its agents tick together)
    cpu_ms = [
        1e3 * lp["process_cpu_s"] / (len(g) * lp["ticks"])
        for g in procs.values()
        for lp in [max(g, key=lambda lp: lp["process_cpu_s"])]
    ]
    late = sum(lp["late_ticks"] for lp in loops)
    return {
        "n": n,
        "per_process": per_process,
        "agents_reporting": len(reps),
        "ticks": ticks,
        "late_pct": 100.0 * late / max(ticks, 1),
        "tick_cost_ms": statistics.median(lp["tick_cost_ms"] for lp in loops),
        "process_cpu_ms_per_agent_tick": statistics.median(cpu_ms),
        "age_p99_ms": nm["neighbour_age_p99_ms"],
        "age_p50_ms": statistics.median(
            r["age_p50_ms"] for r in nm["neighbours_per_agent"].values() if r["age_p50_ms"] is not None
        ),
        "lost": nm["neighbour_lost"],
        "supervisor_late_pct": 100.0 * sup.stats.late_ticks / max(sup.stats.ticks, 1),
    }


def _report(r: dict, base: dict | None) -> str:
    verdict = "holds" if r["late_pct"] < 1.0 and r["agents_reporting"] == r["n"] else "does not hold"
    text = (
        f"distributed {r['n']:3d} agents ({r['per_process']} per process) at 20 Hz: {r['ticks']} ticks, "
        f"{r['late_pct']:.2f} % late -> {verdict}; agent tick {r['tick_cost_ms']:.3f} ms (median), "
        f"process CPU {r['process_cpu_ms_per_agent_tick']:.3f} ms an agent tick (median process); "
        f"neighbour age p50 {r['age_p50_ms']:.2f} ms, worst agent's p99 {r['age_p99_ms']:.2f} ms, "
        f"{r['lost']} lost; {r['agents_reporting']} agents reporting; supervisor "
        f"{r['supervisor_late_pct']:.2f} % late."
    )
    if base is not None:
        ratio = (r["late_pct"] + 0.01) / (base["late_pct"] + 0.01)
        text += (
            f" Baseline centralised: {base['late_pct']:.2f} % late (late-share ratio "
            f"distributed/centralised {ratio:.1f})"
        )
    return text


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--cases",
        default="4x4/4,7x7/7,8x8/16,10x10/25,10x25/25",
        help="ROWSxCOLS/AGENTS_PER_PROCESS, comma-separated",
    )
    ap.add_argument("--runs", type=int, default=1, help="runs of each case")
    ap.add_argument("--sockets", choices=("shared", "per-vehicle"), default="shared", help="[live] sockets")
    ap.add_argument("--no-baseline", action="store_true", help="skip the centralised baseline run")
    args = ap.parse_args()
    for case in args.cases.split(","):
        shape, per = case.split("/")
        rows, cols = (int(x) for x in shape.split("x"))
        base = None if args.no_baseline else centralised(rows, cols, 20.0)
        for _ in range(args.runs):
            r = distributed(rows, cols, int(per), sockets=args.sockets)
            print(_report(r, base), flush=True)
            print(json.dumps(r), flush=True)
