"""Rendezvous planning time: lattices of 100 and 1,000 vehicles from chaotic starts at
the sweep's density (``bench/rendezvous_sweep.py``: 100 vehicles in +-10 spacings), planned
without separation (assignment + paths + the every-pair closest-approach check) and with it
(re-planning, stages). Median of ``--repeats`` seeds; the issue asks for < 0.2 s at 100 and
< 3 s at 1,000. Wall-clock figures of this machine, printed with a baseline measured in the
same process (one batch Dubins query of n x n starts and goals) so other machines compare.

    .venv/bin/python bench/rendezvous_plan_time.py [--sizes 100,1000] [--repeats 3] [--full-up-to 100]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from gcs.formation.shapes import parallelogram_lattice
from gcs.model import _spaced_poses
from gcs.planning.dubins import batch
from gcs.planning.rendezvous import SEPARATION_MARGIN, TURN_HEADROOM, plan_rendezvous

SPACING_M, SAFETY_M = 30.0, 10.0
V_MIN, V_MAX, W_MAX, C = 10.0, 18.0, 0.15, 12.0
SHAPES = {100: (10, 10), 250: (10, 25), 1000: (25, 40)}


def starts(n: int, seed: int) -> np.ndarray:
    half = 10.0 * SPACING_M * math.sqrt(n / 100.0)  # the 100-vehicle sweep's density
    r = V_MAX / (TURN_HEADROOM * W_MAX)
    return _spaced_poses(
        np.random.default_rng(seed),
        n,
        half,
        2 * SAFETY_M,
        (-math.pi, math.pi),
        r,
        SAFETY_M * (1 + SEPARATION_MARGIN),
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="100,1000")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--full-up-to", type=int, default=100, help="plan with separation up to this size")
    args = ap.parse_args()
    for n in (int(x) for x in args.sizes.split(",")):
        f = parallelogram_lattice(*SHAPES[n], SPACING_M)
        base, free, full, seps = [], [], [], []
        for seed in range(args.repeats):
            s = starts(n, seed)
            tic = time.perf_counter()
            batch(np.repeat(s, n, axis=0), np.tile(s, (n, 1)), 100.0)
            base.append(time.perf_counter() - tic)
            tic = time.perf_counter()
            plan_rendezvous(s, f.positions_m, 0.0, V_MIN, V_MAX, W_MAX, C, stretches=(1.0,))
            free.append(time.perf_counter() - tic)
            if n <= args.full_up_to:
                tic = time.perf_counter()
                p = plan_rendezvous(s, f.positions_m, 0.0, V_MIN, V_MAX, W_MAX, C, safety_m=SAFETY_M)
                full.append(time.perf_counter() - tic)
                seps.append(p.min_separation_m)
        med = statistics.median
        line = (
            f"n={n}: baseline (one n x n batch Dubins) {med(base):.3f} s; "
            f"assignment + paths + check {med(free):.3f} s ({med(free) / med(base):.1f}x baseline)"
        )
        if full:
            line += f"; with separation {med(full):.3f} s (max {max(full):.3f}), closest {min(seps):.2f} m"
        print(line, flush=True)


if __name__ == "__main__":
    main()
