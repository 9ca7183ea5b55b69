"""Assembly from anywhere: untuned chaotic-start scenarios flown in the model with the
rendezvous and with the paper's law alone (docs/results.md). One JSON line per run.

    .venv/bin/python bench/rendezvous_cases.py [--only NAME] [--no-law]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from gcs import config, model, report
from gcs.formation.cache import cached_design

EXAMPLE1 = {
    "formation": 'shape = "square-triangle"\nrows = 4\nspacing_m = 40.0\nheading_deg = 180.0',
    "limits": "v_min_mps = 8.0\nv_max_mps = 15.0\nomega_max_radps = 0.08975979010256552",
    "law": "c_mps = 8.0\nm = 10.0",
    "initial": 'mode = "chaotic"\ncentre_m = [600.0, 0.0]\nspread_m = 200.0\nseed = 3',
    "assembly": "timeout_s = 600.0",
    "run": "dt_s = 0.05\nmax_time_s = 700.0",
    "report": "safety_distance_m = 15.0",
}
CASES = {
    "example1-16-chaotic": EXAMPLE1,
    "triangle-10-chaotic": EXAMPLE1
    | {
        "formation": 'shape = "triangle"\nrows = 4\nspacing_m = 30.0\nheading_deg = 0.0',
        "limits": "v_min_mps = 12.0\nv_max_mps = 22.0\nomega_max_radps = 0.25",
        "law": "c_mps = 15.0\nm = 8.0",
        "initial": 'mode = "chaotic"\ncentre_m = [0.0, 0.0]\nspread_m = 200.0\nseed = 1',
        "report": "safety_distance_m = 10.0",
    },
    "lattice-25-obstacle": EXAMPLE1
    | {
        "formation": 'shape = "lattice"\nrows = 5\ncols = 5\nspacing_m = 30.0\nheading_deg = 0.0',
        "limits": "v_min_mps = 10.0\nv_max_mps = 18.0\nomega_max_radps = 0.15",
        "law": "c_mps = 12.0\nm = 8.0",
        "initial": 'mode = "chaotic"\ncentre_m = [0.0, 0.0]\nspread_m = 150.0\nseed = 2',
        "assembly": "timeout_s = 900.0",
        "path": 'start = [300.0, 0.0, 0.0]\ngoal = [1200.0, 300.0, 0.0]\nradius_m = 100.0\nwaypoints = 6\n'
        'anchor = "replan"\nmargin_m = 5.0',
        "obstacles": "centre_m = [800.0, 150.0]\nradius_m = 60.0",
        "run": "dt_s = 0.05\nmax_time_s = 1200.0",
        "report": "safety_distance_m = 10.0",
    },
}


def text_of(case: dict[str, str], law: bool) -> str:
    body = dict(case)
    if law:
        body["assembly"] = body["assembly"] + '\nmethod = "law"\nrepel = false'
    parts = []
    for k, v in body.items():
        parts.append(f"\n[[{k}]]\n{v}\n" if k == "obstacles" else f"\n[{k}]\n{v}\n")
    return 'name = "case"\n' + "".join(parts)


def fly(cfg: config.ScenarioConfig) -> dict:
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    tic = time.perf_counter()
    res = model.run(cfg, d)
    m = report.metrics(res)
    keys = (
        "converged",
        "assembly_time_s",
        "final_distance_error_max_m",
        "waypoint_error_max_m",
        "min_interagent_distance_m",
        "min_interagent_distance_by_phase_m",
        "safety_distance_m",
    )
    return {k: m.get(k) for k in keys} | {"wall_s": round(time.perf_counter() - tic, 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only")
    ap.add_argument("--no-law", action="store_true", help="skip the paper's law runs")
    args = ap.parse_args()
    runs = [(name, False) for name in CASES] + ([] if args.no_law else [(name, True) for name in CASES])
    runs.append(("rendezvous-16-chaotic", False))
    with tempfile.TemporaryDirectory() as tmp:
        for name, law in runs:
            if args.only and name != args.only:
                continue
            if name in CASES:
                p = Path(tmp) / f"{name}.toml"
                p.write_text(text_of(CASES[name], law))
            else:
                p = Path("configs") / f"{name}.toml"
            row = {"case": name, "method": "law" if law else "rendezvous", **fly(config.load(p))}
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
