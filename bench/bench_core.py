"""Benchmarks of the pure core: Dubins single and batch, the control step, gain design.

Run: ``make bench`` (or ``.venv/bin/python bench/bench_core.py``). Every line gives a median
and, where a baseline exists, the ratio baseline / ours measured in this same process.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import dubins_baseline as B
from bench.common import fmt_s, median_s
from gcs.formation import gains as G
from gcs.formation.law import LawGraph, LawParams, agent_step, formation_step
from gcs.formation.shapes import parallelogram_lattice, square_triangle, triangle_lattice
from gcs.planning import dubins as D


def bench_dubins() -> None:
    """Single queries and batches against a straightforward pure-Python six-word solver
    (bench/dubins_baseline.py), in this process; the targets are 7x and 35x."""
    rng = np.random.default_rng(0)
    n = 100_000
    S = np.column_stack([rng.uniform(-1000, 1000, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    Gq = np.column_stack([rng.uniform(-1000, 1000, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    m = 2000
    pairs = [(tuple(map(float, S[k])), tuple(map(float, Gq[k]))) for k in range(m)]
    for s0, g0 in pairs[:200]:  # the baseline is a solver, not a stand-in: the same lengths
        assert abs(B.shortest(s0, g0, 90.0)[1] - sum(D.shortest_word(s0, g0, 90.0)[1])) < 1e-6
    t_base = median_s(lambda: [B.shortest(s0, g0, 90.0) for s0, g0 in pairs], repeat=7) / m
    t_word = median_s(lambda: [D.shortest_word(s0, g0, 90.0) for s0, g0 in pairs], repeat=7) / m
    t_ours = median_s(lambda: [D.shortest(s0, g0, 90.0) for s0, g0 in pairs], repeat=7) / m
    kind = "compiled, gcs/planning/_dubins_c.c" if D.COMPILED else "Python: the C query is not built"
    print(
        f"dubins single query (6 words; {kind}): lengths {fmt_s(t_word)}, Path object {fmt_s(t_ours)}   "
        f"baseline (pure Python, 6 words) {fmt_s(t_base)}   ratio {t_base / t_word:6.1f}x (target 7x)"
    )
    t_batch = median_s(lambda: D.batch(S, Gq, 90.0), repeat=5) / n
    print(
        f"dubins batch of {n} (6 words)  ours {fmt_s(t_batch)} a query   baseline {fmt_s(t_base)} a query   "
        f"ratio {t_base / t_batch:6.1f}x (target 35x)   ({1.0 / t_batch:,.0f} queries/s)"
    )
    t_pl = median_s(lambda: D.length_pairs(S, Gq, 90.0), repeat=5) / n
    print(
        f"dubins shortest lengths of {n} pairs (length_pairs)  ours {fmt_s(t_pl)} a query   "
        f"ratio {t_base / t_pl:6.1f}x (target 35x)"
    )
    k = 1000  # the rendezvous cost matrix: every start to every goal
    t_mat = median_s(lambda: D.length_matrix(S[:k], Gq[:k], 90.0), repeat=3)
    t_pairs = median_s(lambda: D.batch(np.repeat(S[:k], k, axis=0), np.tile(Gq[:k], (k, 1)), 90.0), repeat=3)
    print(
        f"dubins length matrix {k} x {k}  ours {fmt_s(t_mat)}   "
        f"batch on the {k * k:,} pairs {fmt_s(t_pairs)}   "
        f"ratio {t_pairs / t_mat:6.1f}x   ({k * k / t_mat:,.0f} entries/s)"
    )


def _bench_step(f) -> None:
    d = G.design_closed_form(f, 1.0)
    g = LawGraph.build(f, d)
    params = LawParams(8.0, 3.0, 8.0, 15.0, math.pi / 35)
    rng = np.random.default_rng(1)
    q = f.positions_m + rng.normal(0, 3, f.positions_m.shape)
    psi = rng.uniform(-np.pi, np.pi, f.n)
    p = np.array([1.0, 0.0])
    rows = [g.row(i) for i in range(f.n)]

    def per_agent() -> None:
        for i, (nb, a, b, ds) in enumerate(rows):
            agent_step(psi[i], q[nb] - q[i], a, b, ds, params, p)

    t_vec = median_s(lambda: formation_step(q, psi, g, params, p), repeat=9, number=50)
    t_loop = median_s(per_agent, repeat=5, number=1)
    print(
        f"control step n={f.n:5d} ({len(g.src):5d} directed edges)  vectorised {fmt_s(t_vec)}   "
        f"per-agent loop {fmt_s(t_loop)}   ratio {t_loop / t_vec:6.1f}x"
    )


def bench_law() -> None:
    for f in (
        square_triangle(4, 40.0),
        parallelogram_lattice(10, 10, 20.0),
        parallelogram_lattice(25, 40, 20.0),
    ):
        _bench_step(f)


def bench_gains() -> None:
    for f in (
        triangle_lattice(3, 10.0),
        square_triangle(4, 40.0),
        parallelogram_lattice(10, 10, 10.0),
        parallelogram_lattice(25, 40, 10.0),
        parallelogram_lattice(100, 100, 10.0),
    ):
        t = median_s(lambda f=f: G.design_closed_form(f, 1.0), repeat=3)
        print(f"gains closed-form (design + verify) n={f.n:6d}  {fmt_s(t)}")
    for f in (triangle_lattice(3, 10.0), triangle_lattice(4, 20.0), square_triangle(4, 40.0)):
        t = median_s(lambda f=f: G.design_sdp(f, 1.0, formulation="dense"), repeat=1)
        d = G.design_sdp(f, 1.0, formulation="dense")
        cf = G.design_closed_form(f, 1.0)
        print(
            f"gains sdp (dense   ) n={f.n:4d}  {fmt_s(t)}   rate {d.rate_per_s:.4f}/s  "
            f"(closed form {cf.rate_per_s:.4f}/s, ratio {d.rate_per_s / cf.rate_per_s:.2f}x)"
        )
    # larger formations (sparse against anchored, and the log-log figure): bench/bench_gains.py


if __name__ == "__main__":
    bench_dubins()
    bench_law()
    bench_gains()
