"""SDP gain design time against the number of agents same process.

The ``sparse`` formulation (the default above 24 agents) against the ``anchored`` one it replaced
(same LMI, same optimum, over a dense basis of the kernel equations), on parallelogram lattices.
Every design is verified (``GainDesign.verification``); the figure is written to
``docs/img/sdp_design_time.png`` (log-log).

    .venv/bin/python bench/bench_gains.py [--sizes 4x4,5x5,...] [--baseline-max 100] [--plot PATH]
        [--previous]

``--previous`` also times the sparse formulation with its earlier solver settings (Clarabel's
default clique merging, every Newton step refined), in the same process.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from gcs.formation import gains as G
from gcs.formation.shapes import parallelogram_lattice

SIZES = "4x4,5x5,6x6,7x7,8x8,10x10,12x12,10x20"
PLOT = Path(__file__).resolve().parent.parent / "docs" / "img" / "sdp_design_time.png"


# the sparse formulation's earlier solver settings: Clarabel's default clique merging,
# every Newton step refined (the baseline of --previous)
PREVIOUS = {"tol_gap_abs": G.SPARSE_TOL, "tol_gap_rel": G.SPARSE_TOL, "tol_feas": G.SPARSE_TOL}


def timed(f: object, formulation: str, previous: bool = False) -> tuple[float, G.GainDesign]:
    kept = G.SPARSE_SETTINGS, G.SPARSE_FAST
    if previous:
        G.SPARSE_SETTINGS, G.SPARSE_FAST = PREVIOUS, {}
    try:
        t0 = time.perf_counter()
        d = G.design_sdp(f, 1.0, formulation=formulation)  # type: ignore[arg-type]
        return time.perf_counter() - t0, d
    finally:
        G.SPARSE_SETTINGS, G.SPARSE_FAST = kept


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=SIZES, help="lattices ROWSxCOLS, comma-separated")
    ap.add_argument("--baseline-max", type=int, default=100, help="time 'anchored' up to this many agents")
    ap.add_argument("--plot", default=str(PLOT), help="where to write the log-log figure ('' for none)")
    ap.add_argument("--previous", action="store_true", help="also time the earlier sparse solver settings")
    args = ap.parse_args()
    timed(parallelogram_lattice(3, 3, 10.0), "sparse")  # import cvxpy and the solver once
    rows = []
    for spec in args.sizes.split(","):
        r, c = (int(v) for v in spec.split("x"))
        f = parallelogram_lattice(r, c, 10.0)
        t_s, d = timed(f, "sparse")
        line = (
            f"gains sdp n={f.n:4d} ({spec:>5s}) sparse {t_s:7.2f} s  rate {d.rate_per_s:.4f}/s  "
            f"eps {d.certificate_eps:.2e}  ok={d.verification.ok}"
        )
        t_a = None
        if f.n <= args.baseline_max:
            t_a, a = timed(f, "anchored")
            line += (
                f"   anchored {t_a:7.2f} s  rate {a.rate_per_s:.4f}/s  eps {a.certificate_eps:.2e}  "
                f"ratio {t_a / t_s:.1f}x"
            )
        if args.previous:
            t_p, p = timed(f, "sparse", previous=True)
            line += f"   previous settings {t_p:7.2f} s  eps {p.certificate_eps:.2e}  ratio {t_p / t_s:.2f}x"
        print(line, flush=True)
        rows.append((f.n, t_s, t_a))
    plot = Path(args.plot) if args.plot else None  # Path("") would be the current folder
    if plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        ax.loglog([n for n, _, _ in rows], [t for _, t, _ in rows], "o-", label="sparse (default above 24)")
        base = [(n, t) for n, _, t in rows if t is not None]
        if base:
            ax.loglog([n for n, _ in base], [t for _, t in base], "s--", label="anchored (dense basis)")
        for target_s, n_target in ((5.0, 100), (30.0, 200)):
            ax.axhline(target_s, color="grey", lw=0.8, ls=":")
            label = f"target: {n_target} agents <= {target_s:g} s"
            ax.annotate(label, (rows[0][0], target_s * 1.08), fontsize=8)
        ticks = [n for n, _, _ in rows]
        ax.set_xticks(ticks, [str(n) for n in ticks])
        ax.minorticks_off()
        ax.set_xlabel("agents (parallelogram lattice)")
        ax.set_ylabel("design + verification time (s)")
        ax.set_title("SDP gain design (cvxpy + CLARABEL), this machine")
        ax.grid(True, which="both", lw=0.3)
        ax.legend()
        plot.parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(plot, dpi=120)
        print(f"wrote {plot}")


if __name__ == "__main__":
    main()
