"""Example 1 in lockstep with one-way telemetry delay and jitter injected by the pool (exact,
machine-independent): where the law holds and where it breaks.

    .venv/bin/python bench/delay_tolerance.py [--config configs/paper-example1-16.toml]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from gcs.fleet import Fleet
from sim.control import PoolControl

CASES = [(0.0, 0.0), (0.1, 0.0), (0.1, 0.04), (0.3, 0.0), (0.3, 0.04), (0.5, 0.04), (1.0, 0.04)]


def fly(config: str, latency_s: float, jitter_s: float) -> dict:
    with (
        tempfile.TemporaryDirectory() as tmp,
        Fleet.connect(config, sim=True, lockstep=True, out_dir=Path(tmp) / "run") as fleet,
    ):
        assert fleet.sim is not None
        if latency_s or jitter_s:
            with PoolControl("127.0.0.1", fleet.sim.control_port) as ctl:
                for k in range(1, fleet.cfg.formation.n + 1):
                    ctl.request("faults", id=k, down={"latency_s": latency_s, "jitter_s": jitter_s}, seed=k)
        fleet.arm()
        final = fleet.fly()
        m = fleet.write_report(compare_model=False)
    return {
        "latency_ms": 1e3 * latency_s,
        "jitter_ms": 1e3 * jitter_s,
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
    args = ap.parse_args()
    for lat, jit in CASES:
        print(json.dumps(fly(args.config, lat, jit)), flush=True)


if __name__ == "__main__":
    main()
