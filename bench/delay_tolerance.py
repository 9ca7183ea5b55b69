"""Example 1 in lockstep with delay and jitter injected by the pool on the vehicles' radios
(exact, machine-independent): where the law holds, with and without the loop-delay
compensation (``[live] delay_compensation``), and where it breaks.

    .venv/bin/python bench/delay_tolerance.py [--config configs/paper-example1-16.toml] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path

from gcs import config as config_mod
from gcs.fleet import Fleet

# (telemetry delay s, its jitter s, command delay s)
CASES = [
    (0.0, 0.0, 0.0),
    (0.1, 0.0, 0.0),
    (0.1, 0.04, 0.0),
    (0.3, 0.0, 0.0),
    (0.3, 0.04, 0.0),
    (0.1, 0.04, 0.1),
    (0.3, 0.04, 0.3),
    (0.5, 0.04, 0.0),
    (0.5, 0.04, 0.5),
    (1.0, 0.04, 0.0),
]
QUICK = [(0.0, 0.0, 0.0), (0.1, 0.04, 0.0), (0.3, 0.04, 0.0)]


def fly(config: str, down_s: float, jitter_s: float, up_s: float, compensate: bool = True) -> dict:
    cfg = config_mod.load(config)
    cfg = dataclasses.replace(cfg, live=dataclasses.replace(cfg.live, delay_compensation=compensate))
    faults = {}
    if down_s or jitter_s:
        faults["down"] = {"latency_s": down_s, "jitter_s": jitter_s}
    if up_s:
        faults["up"] = {"latency_s": up_s}
    with (
        tempfile.TemporaryDirectory() as tmp,
        Fleet.connect(
            cfg, sim=True, lockstep=True, out_dir=Path(tmp) / "run", link_faults=faults or None
        ) as fleet,
    ):
        fleet.arm()
        final = fleet.fly()
        m = fleet.write_report(compare_model=False)
        delay = fleet.supervisor.loop_delay_s()
    return {
        "telemetry_delay_ms": 1e3 * down_s,
        "jitter_ms": 1e3 * jitter_s,
        "command_delay_ms": 1e3 * up_s,
        "compensation": compensate,
        "measured_loop_delay_ms": round(1e3 * delay, 1),
        "final_state": final,
        "assembly_time_s": m["assembly_time_s"],
        "waypoint_error_max_m": m["waypoint_error_max_m"],
        "min_interagent_distance_m": m["min_interagent_distance_m"],
        "max_state_age_ms": m["max_state_age_ms"],
        "degraded": [r["key"] for r in m["degraded_reasons"]],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/paper-example1-16.toml")
    ap.add_argument("--quick", action="store_true", help="three cases, compensation on and off")
    args = ap.parse_args()
    for case in QUICK if args.quick else CASES:
        for comp in (True, False):
            print(json.dumps(fly(args.config, *case, compensate=comp)), flush=True)


if __name__ == "__main__":
    main()
