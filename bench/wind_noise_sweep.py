"""The paper's Example 1 in real flight conditions, flown centralised in lockstep: wind of 0, 2.5
and 5 m/s from 8 directions and position noise of 0, 0.5 and 1.5 m, with the bank and speed
lags, path tracking on, over 3 seeds of the near-nominal start per cell. One row per cell:
how many runs completed, the spread of waypoint error, closest pair and the state filter's
error against the pool's true states; where a run did not complete, why.

    .venv/bin/python bench/wind_noise_sweep.py [--jobs 2] [--vehicle unicycle|fixed-wing] [--quick]

``fixed-wing``: the pool's bank-to-turn airframes behind ArduPlane's GUIDED interface (the
bridge picks the ``arduplane-heading`` profile).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from the root

from bench.common import fly_lockstep

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "paper-example1-16.toml"
DIRECTIONS_DEG = (0, 45, 90, 135, 180, 225, 270, 315)
SEEDS = (1, 2, 3)
LAGS = {"lag_omega_s": 0.5, "lag_v_s": 1.0}


def cells(quick: bool) -> list[tuple[str, dict[str, Any]]]:
    """(label, [sim] table) per cell: the winds at 0.5 m of noise, then the noise levels in
    2.5 m/s from the north-east."""
    yaw = math.radians(0.5)
    out: list[tuple[str, dict[str, Any]]] = [
        ("still air, noise 0.5 m", {"pos_noise_m": 0.5, "yaw_noise_rad": yaw})
    ]
    for speed in (2.5, 5.0):
        for d in (45,) if quick else DIRECTIONS_DEG:
            sim = {
                "wind_speed_mps": speed,
                "wind_from_deg": float(d),
                "pos_noise_m": 0.5,
                "yaw_noise_rad": yaw,
            }
            out.append((f"wind {speed:g} m/s from {d} deg, noise 0.5 m", sim))
    for noise in (0.0, 1.5):
        sim = {
            "wind_speed_mps": 2.5,
            "wind_from_deg": 45.0,
            "pos_noise_m": noise,
            "yaw_noise_rad": yaw * noise / 0.5,
        }
        out.append((f"wind 2.5 m/s from 45 deg, noise {noise:g} m", sim))
    return out


def fly(label: str, sim: dict[str, Any], seed: int, vehicle: str) -> dict[str, Any]:
    data = copy.deepcopy(tomllib.loads(CONFIG.read_text()))
    data["law"]["path_tracking"] = True
    data["initial"]["seed"] = seed
    data["sim"] = {**sim, **LAGS}
    if vehicle == "fixed-wing":
        data["sim"].update({"vehicle": "fixed-wing", "autopilot": "arduplane"})
        for k in LAGS:  # the airframe's own roll and speed dynamics stand for the lags
            data["sim"].pop(k)
    final, m = fly_lockstep(data)
    err = m["state_filter"]["error_against_truth"] or {}
    return {
        "cell": label,
        "seed": seed,
        "final_state": final,
        "completed": m["completed"],
        "waypoint_error_max_m": m["waypoint_error_max_m"],
        "min_interagent_distance_m": round(m["min_interagent_distance_m"], 2),
        "filtered_p95_m": err.get("filtered_p95_m"),
        "raw_p95_m": err.get("raw_p95_m"),
        "why": m["phase_unreachable"],
    }


def _spread(xs: list[float | None]) -> str:
    v = [x for x in xs if x is not None]
    return "-" if not v else (f"{min(v):.2f}" if len(v) == 1 else f"{min(v):.2f}-{max(v):.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--vehicle", choices=("unicycle", "fixed-wing"), default="unicycle")
    ap.add_argument("--quick", action="store_true", help="one direction per wind speed")
    args = ap.parse_args()
    todo = [(label, sim, s) for label, sim in cells(args.quick) for s in SEEDS]
    with ProcessPoolExecutor(args.jobs) as ex:
        rows = list(
            ex.map(
                fly,
                [t[0] for t in todo],
                [t[1] for t in todo],
                [t[2] for t in todo],
                [args.vehicle] * len(todo),
            )
        )
    print(f"{args.vehicle} vehicles, seeds {SEEDS}:")
    print("| cell | completed | waypoint m | closest m | filter p95 m | raw p95 m | not completed: why |")
    print("|---|---|---|---|---|---|---|")
    for label, _ in cells(args.quick):
        rs = [r for r in rows if r["cell"] == label]
        why = "; ".join(sorted({r["why"] or r["final_state"] for r in rs if not r["completed"]}))
        print(
            f"| {label} | {sum(r['completed'] for r in rs)}/{len(rs)} "
            f"| {_spread([r['waypoint_error_max_m'] for r in rs])} "
            f"| {_spread([r['min_interagent_distance_m'] for r in rs])} "
            f"| {_spread([r['filtered_p95_m'] for r in rs])} "
            f"| {_spread([r['raw_p95_m'] for r in rs])} | {why} |"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
