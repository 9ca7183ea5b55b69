"""Distributed agents' own loop: Example 1 over real UDP and Zenoh for 60 s of vehicle time at
speed-up 4, then every agent's tick count, late ticks, commands and tick cost (docs/results.md).

    .venv/bin/python bench/agent_cost.py [--agents-per-process N]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from gcs.fleet import Fleet


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents-per-process", type=int)
    ap.add_argument("--seconds", type=float, default=60.0, help="vehicle seconds after arming")
    args = ap.parse_args()
    kw = {} if args.agents_per_process is None else {"agents_per_process": args.agents_per_process}
    with (
        tempfile.TemporaryDirectory() as tmp,
        Fleet.connect(
            "configs/paper-example1-16.toml", sim=True, distributed=True, out_dir=Path(tmp), speedup=4.0, **kw
        ) as fleet,
    ):
        sup = fleet.supervisor
        fleet.arm()
        sup.run(max_time_s=sup.mission_time() + args.seconds)
        loops = [h.report["loop"] for _, h in sorted(fleet.health().items())]
    cost = [lp["tick_cost_ms"] for lp in loops]
    # the whole agent process's CPU (its agents' ticks, the publishes between them, Zenoh's
    # threads) per agent tick: what a process of n agents needs is n x rate x speed-up x this
    procs: dict[int, list[dict]] = {}
    for lp in loops:
        procs.setdefault(lp["pid"], []).append(lp)
    # each agent reports at its own phase of the second, so the process's CPU and its ticks are
    # taken from one report: the agents of a process tick together, as many ticks each
    last = [max(g, key=lambda lp: lp["process_cpu_s"]) for g in procs.values()]
    cpu_per_tick = [
        1e3 * lp["process_cpu_s"] / (len(g) * lp["ticks"]) for lp, g in zip(last, procs.values(), strict=True)
    ]
    print(
        json.dumps(
            {
                "agents": len(loops),
                "ticks_min": min(lp["ticks"] for lp in loops),
                "late_ticks_max": max(lp["late_ticks"] for lp in loops),
                "commands_min": min(lp["commands"] for lp in loops),
                "tick_cost_ms_median": round(float(np.median(cost)), 3),
                "process_cpu_ms_per_agent_tick": [round(c, 3) for c in cpu_per_tick],
                "speedup_final": sup.speedup,
                "max_command_gap_s": max(lp["max_command_gap_s"] for lp in loops),
            }
        )
    )


if __name__ == "__main__":
    main()
