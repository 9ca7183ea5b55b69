"""Assembly from anywhere, swept: lattices of 6 to 100 vehicles from chaotic starts
(a box of +-10 spacings, any headings), flown in the model with the rendezvous, many seeds each.
Every run must be assembled within its planned time + 60 s with every pair at least the safety
distance apart throughout. One JSON line per run, then a table (docs/results.md).

    .venv/bin/python bench/rendezvous_sweep.py [--sizes 6,16,25,50,100] [--seeds 100] [--jobs 2]

No config of these was tuned: one set of limits (10-18 m/s, 0.15 rad/s, c = 12 m/s), 30 m
spacing, 10 m safety distance (``configs/sweeps/lattice-chaotic.toml``; ``tests/test_avoid.py``
flies the same file).
"""

from __future__ import annotations

import argparse
import json
import math
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from gcs import config, model, report
from gcs.formation.cache import cached_design

SHAPES = {6: (2, 3), 16: (4, 4), 25: (5, 5), 50: (5, 10), 100: (10, 10)}
SPACING_M = 30.0
GRACE_S = 60.0  # assembled within the planned T + this
BASE = Path(__file__).resolve().parent.parent / "configs" / "sweeps" / "lattice-chaotic.toml"


def scenario(n: int, seed: int) -> config.ScenarioConfig:
    """The sweep's scenario (``configs/sweeps/lattice-chaotic.toml``) at ``n`` vehicles, ``seed``."""
    rows, cols = SHAPES[n]
    doc = tomllib.loads(BASE.read_text())
    doc["name"] = f"sweep-{n}-{seed}"
    doc["formation"].update(rows=rows, cols=cols, spacing_m=SPACING_M)
    doc["initial"].update(spread_m=10 * SPACING_M, seed=seed)
    return config.parse(doc, doc["name"])


def fly(job: tuple[int, int]) -> dict:
    n, seed = job
    cfg = scenario(n, seed)
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    tic = time.perf_counter()
    m = report.metrics(model.run(cfg, d))
    rv = m["rendezvous"] or {}
    planned = (rv.get("start_s") or 0.0) + (rv.get("planned_t_s") or math.nan)
    assembled = m["assembly_time_s"]
    return {
        "n": n,
        "seed": seed,
        "assembled_s": assembled,
        "planned_t_s": planned,
        "in_time": assembled is not None and assembled <= planned + GRACE_S,
        "closest_m": m["min_interagent_distance_m"],
        "closest_by_phase_m": m["min_interagent_distance_by_phase_m"],
        "planned_closest_m": rv.get("planned_closest_m"),
        "stage_stretch": rv.get("stage_stretch"),
        "plan_time_s": rv.get("plan_time_s"),
        "safety_m": m["safety_distance_m"],
        "ok": assembled is not None
        and assembled <= planned + GRACE_S
        and m["min_interagent_distance_m"] >= m["safety_distance_m"],
        "wall_s": round(time.perf_counter() - tic, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="6,16,25,50,100")
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--seeds-100", type=int, default=20, help="seeds at 100 vehicles")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds from this one on (to extend a sweep)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    jobs = [
        (n, args.first_seed + s) for n in sizes for s in range(args.seeds_100 if n >= 100 else args.seeds)
    ]
    rows: dict[int, list[dict]] = {n: [] for n in sizes}
    with ProcessPoolExecutor(args.jobs) as pool:
        for row in pool.map(fly, jobs):
            rows[row["n"]].append(row)
            print(json.dumps(row), flush=True)
    head = (
        "vehicles",
        "seeds",
        "ok",
        "assembled - planned T, max",
        "closest, min",
        "planned closest, min",
        "stage used",
        "plan time median / max",
    )
    print("\n| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for n in sizes:
        r = rows[n]
        late = [x["assembled_s"] - x["planned_t_s"] for x in r if x["assembled_s"] is not None]
        staged = sum(1 for x in r if (x["stage_stretch"] or 1.0) > 1.0)
        pt = sorted(x["plan_time_s"] or 0.0 for x in r)
        print(
            f"| {n} | {len(r)} | {sum(x['ok'] for x in r)} | {max(late) if late else math.nan:.1f} s | "
            f"{min(x['closest_m'] for x in r):.2f} m | "
            f"{min(x['planned_closest_m'] or math.inf for x in r):.2f} m | "
            f"{staged} | {pt[len(pt) // 2]:.2f} / {pt[-1]:.2f} s |"
        )


if __name__ == "__main__":
    main()
