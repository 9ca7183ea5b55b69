"""Assembly from anywhere: untuned chaotic-start scenarios (``configs/cases/*.toml`` and
``configs/rendezvous-16-chaotic.toml``) flown in the model with the rendezvous and with the
paper's law alone (docs/results.md). One JSON line per run.

    .venv/bin/python bench/rendezvous_cases.py [--only NAME] [--no-law] [--seeds N]

``--seeds N`` flies each case from the chaotic starts of seeds 0..N-1 instead of its own seed
(Example 1's formation, 10 seeds, each assembled within 150 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from gcs import config, model, report
from gcs.formation.cache import cached_design

CASES = sorted(Path("configs/cases").glob("*.toml"))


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
    ap.add_argument("--seeds", type=int, default=0, help="seeds 0..N-1 instead of the case's own")
    args = ap.parse_args()
    files = [*CASES, Path("configs/rendezvous-16-chaotic.toml")]
    runs = [(p, False) for p in files] + ([] if args.no_law else [(p, True) for p in CASES])
    for p, law in runs:
        if args.only and p.stem != args.only:
            continue
        base = config.load(p)
        if law:  # the paper's law from the start, no separation term
            base = dataclasses.replace(
                base, assembly=dataclasses.replace(base.assembly, method="law", repel=False)
            )
        for seed in range(args.seeds) if args.seeds else [None]:
            cfg = base
            if seed is not None:
                cfg = dataclasses.replace(base, initial=dataclasses.replace(base.initial, seed=seed))
            row = {"case": p.stem, "method": "law" if law else "rendezvous", "seed": cfg.initial.seed}
            print(json.dumps(row | fly(cfg)), flush=True)


if __name__ == "__main__":
    main()
