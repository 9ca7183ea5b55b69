"""The JSBSim J3Cub formation (``configs/jsbsim-j3cub-6.toml``) flown in lockstep on variants it
was not tuned on: other chaotic starts, wind directions and speeds, the attitude profile, a
larger formation. One row per run: assembly time, shape error along the path, waypoint error,
closest pair.

    .venv/bin/python bench/j3cub_sweep.py [--jobs 2] [--quick]
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from the root

from bench.common import fly_lockstep

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "jsbsim-j3cub-6.toml"


def variants(quick: bool) -> list[tuple[str, dict[str, dict[str, Any]]]]:
    """(label, table overrides) per run."""
    out: list[tuple[str, dict[str, dict[str, Any]]]] = [
        (f"seed {s}", {"initial": {"seed": s}}) for s in ((1, 2) if quick else (1, 2, 3, 4, 5))
    ]
    if quick:
        return out
    out += [(f"wind 2 m/s from {d} deg", {"sim": {"wind_from_deg": float(d)}}) for d in (0, 90, 180, 270)]
    out += [
        ("wind 4 m/s from 45 deg", {"sim": {"wind_speed_mps": 4.0}}),
        ("still air", {"sim": {"wind_speed_mps": 0.0}}),
        ("arduplane-attitude", {"live": {"command": "arduplane-attitude"}}),
        ("10 agents (rows = 4)", {"formation": {"rows": 4}}),
    ]
    return out


def _r(x: float | None, nd: int) -> float | None:
    return None if x is None else round(x, nd)


def fly(label: str, overrides: dict[str, dict[str, Any]]) -> dict[str, Any]:
    data = tomllib.loads(CONFIG.read_text())
    data = copy.deepcopy(data)
    for table, kv in overrides.items():
        data.setdefault(table, {}).update(kv)
    final, m = fly_lockstep(data)
    return {
        "case": label,
        "final_state": final,
        "assembly_time_s": _r(m["assembly_time_s"], 1),
        "distance_error_path_max_m": _r(m["distance_error_path_max_m"], 2),
        "waypoint_error_max_m": _r(m["waypoint_error_max_m"], 2),
        "min_interagent_distance_m": round(m["min_interagent_distance_m"], 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="two seeds only")
    args = ap.parse_args()
    cases = variants(args.quick)
    with ProcessPoolExecutor(args.jobs) as ex:
        rows = list(ex.map(fly, [c[0] for c in cases], [c[1] for c in cases]))
    print("| case | final state | assembly s | shape on path m | waypoint m | closest m |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['case']} | {r['final_state']} | {r['assembly_time_s']} | {r['distance_error_path_max_m']} "
            f"| {r['waypoint_error_max_m']} | {r['min_interagent_distance_m']} |"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
