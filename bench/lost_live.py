"""The 16-vehicle chaotic rendezvous (``configs/rendezvous-16-chaotic.toml``, safety 15 m) live,
in real time, with one vehicle lost during the assembly: distributed, its agent process
SIGKILLed (``--agents-per-process 1``); centralised, its radio cut both ways (the pool's
``faults``). One JSON row per run: the closest approach of the lost vehicle to any other and
among the others (the pool's true states, sampled every ``--sample-ticks`` ticks), whether the
fifteen completed, their arrival error and the late ticks; then min / median / max.

    .venv/bin/python bench/lost_live.py --runs 5 [--mode distributed|centralised]
        [--vehicle 7] [--after-s 5] [--speedup 4] [--fit-delay-ms MS]

``--fit-delay-ms``: fly the law ``gcs check`` suggests for the config's vehicles answering that
much later (``gcs.preflight.loop_fit``): the distributed agents carry their neighbours' states
forward by the formation's reference, so a neighbour's departure from it reaches the law late
by the state's age, which the check's response time does not count.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from the root

from bench.common import fitted_law

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "rendezvous-16-chaotic.toml"


def fitted(path: Path, delay_s: float, out: Path) -> Path:
    """``path`` with the law ``gcs check`` suggests for ``delay_s`` more of response time
    (:func:`bench.common.fitted_law`), written to ``out``."""
    import tomllib

    import tomli_w

    out.write_text(tomli_w.dumps(fitted_law(tomllib.loads(path.read_text()), delay_s)))
    return out


def run(
    mode: str, lost: int, after_s: float, speedup: float, sample_ticks: int, fit_delay_s: float = 0.0
) -> dict[str, Any]:
    """One live run; its row."""
    import numpy as np

    from gcs.fleet import Fleet
    from gcs.mission import ASSEMBLE
    from sim.control import PoolControl

    distributed = mode == "distributed"
    closest = {"lost_m": math.inf, "others_m": math.inf}
    with tempfile.TemporaryDirectory() as tmp:
        kw: dict[str, Any] = {"agents_per_process": 1} if distributed else {}
        cfg_path = fitted(CONFIG, fit_delay_s, Path(tmp) / "fitted.toml") if fit_delay_s > 0 else CONFIG
        with Fleet.connect(
            cfg_path, sim=True, out_dir=Path(tmp) / "run", speedup=speedup, distributed=distributed, **kw
        ) as fleet:
            sup, sim = fleet.supervisor, fleet.sim
            assert sim is not None
            ctl = PoolControl("127.0.0.1", sim.control_port)
            ticks = [0]

            def sample(_s: object) -> None:
                ticks[0] += 1
                if ticks[0] % sample_ticks:
                    return
                d = sim.true_states().closest_m(lost)
                closest["lost_m"] = min(closest["lost_m"], d[0])
                closest["others_m"] = min(closest["others_m"], d[1])

            try:
                fleet.arm()
                sup.run(until=lambda s: s.mission.phase == ASSEMBLE, on_tick=sample)
                t_cut = sup.mission_time() + after_s
                sup.run(until=lambda s: s.mission_time() >= t_cut, on_tick=sample)
                if distributed:
                    assert fleet.agents is not None
                    fleet.agents.signal(lost, signal.SIGKILL)
                else:
                    cut = {"outages": [[0.0, 1e9]]}
                    ctl.request("faults", id=lost, up=cut, down=cut)
                final = sup.run(on_tick=sample)
                m = fleet.write_report(compare_model=False, figures_png=False)
            finally:
                ctl.close()
    return {
        "mode": mode,
        "fit_delay_ms": round(1e3 * fit_delay_s),
        "lost": lost,
        "final": final,
        "completed": bool(m["completed"]),
        "closest_to_lost_m": round(closest["lost_m"], 2),
        "closest_others_m": round(closest["others_m"], 2),
        "arrival_error_m": m["arrival_error_m"],
        "late_ticks": m.get("late_ticks"),
        "interventions": int(np.sum(list(m["safety_interventions"].values()))),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--mode", choices=("distributed", "centralised"), default="distributed")
    ap.add_argument("--vehicle", type=int, default=7, help="the vehicle lost (1-based)")
    ap.add_argument("--after-s", type=float, default=5.0, help="mission seconds into the assembly")
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--sample-ticks", type=int, default=5, help="true states read every this many ticks")
    ap.add_argument("--fit-delay-ms", type=float, default=0.0, help="fly the law fitted for this much delay")
    a = ap.parse_args()
    rows = []
    for _ in range(a.runs):
        row = run(a.mode, a.vehicle, a.after_s, a.speedup, a.sample_ticks, a.fit_delay_ms / 1e3)
        rows.append(row)
        print(json.dumps(row), flush=True)
    for key in ("closest_to_lost_m", "closest_others_m", "arrival_error_m", "late_ticks"):
        xs = [r[key] for r in rows if isinstance(r[key], int | float)]
        if xs:
            print(f"{key}: min {min(xs):g} / median {statistics.median(xs):g} / max {max(xs):g}")
    print(f"completed: {sum(r['completed'] for r in rows)}/{len(rows)}")


if __name__ == "__main__":
    main()
