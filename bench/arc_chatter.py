"""How much the turn-rate commands chatter on Example 1's first arc, from run folders
(docs/results.md): per run, the mean commanded turn rate on the arc, the share of
samples at the turn-rate limit, the std of each vehicle's turn rate about its own mean, and the
mean heading error against the path reference.

    .venv/bin/python bench/arc_chatter.py RUN_DIR [RUN_DIR ...]

A run folder is what `gcs run ... --out RUN_DIR` writes; the first arc is the first 1-34 s of
the path phase.
"""

from __future__ import annotations

import sys

import numpy as np

from gcs import report
from gcs.phases import PATH, PHASES

ARC_S = (1.0, 34.0)  # the first 90 m arc at 8 m/s: 283 m, about 35 s


def arc_figures(run_dir: str) -> dict[str, float]:
    r = report.load_run(run_dir)
    d = r.data
    on = np.flatnonzero(d["phase"] == PHASES.index(PATH))
    t = d["t_s"][on] - d["t_s"][on][0]
    w, psi, ref = d["omega_radps"][on], d["psi_rad"][on], d["ref"][on]
    arc = (t > ARC_S[0]) & (t < ARC_S[1])
    w_max = r.cfg.law.omega_max_radps
    herr = np.degrees(np.angle(np.exp(1j * (psi - ref[:, 2][:, None]))))
    return {
        "mean_omega_radps": float(np.nanmean(w[arc])),
        "at_limit": float(np.nanmean(np.abs(w[arc]) >= 0.999 * w_max)),
        "omega_std_radps": float(np.nanstd(w[arc] - np.nanmean(w[arc], axis=0))),
        "heading_error_deg": float(np.nanmean(herr[arc])),
    }


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for run_dir in sys.argv[1:]:
        f = arc_figures(run_dir)
        print(run_dir, " ".join(f"{k} {v:.5f}" for k, v in f.items()))


if __name__ == "__main__":
    main()
