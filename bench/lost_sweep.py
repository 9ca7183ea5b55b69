"""A vehicle lost during the assembly, centralised in lockstep: the 16-vehicle chaotic
rendezvous (``configs/rendezvous-16-chaotic.toml``, safety 15 m) with one vehicle's radio cut
both ways some seconds after the assembly begins, for several vehicles and times (none
tuned). One row per run: the closest approach of the lost vehicle to any other and among the
others (the pool's true states, every tick), whether the fifteen completed, their arrival
error, and the safety filter's interventions.

    .venv/bin/python bench/lost_sweep.py [--jobs 2] [--quick]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from the root

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "rendezvous-16-chaotic.toml"


def run(case: tuple[int, float]) -> str:
    """One lockstep run: vehicle ``lost`` cut ``after_s`` into the assembly; its table row."""

    from gcs.fleet import Fleet
    from gcs.mission import ASSEMBLE
    from sim.control import PoolControl

    lost, after_s = case
    with (
        tempfile.TemporaryDirectory() as tmp,
        Fleet.connect(CONFIG, sim=True, lockstep=True, out_dir=Path(tmp)) as fleet,
    ):
        sup, sim = fleet.supervisor, fleet.sim
        assert sim is not None
        fleet.arm()
        sup.run(until=lambda s: s.mission.phase == ASSEMBLE)
        t_cut = sup.mission_time() + after_s
        sup.run(until=lambda s: s.mission_time() > t_cut)
        with PoolControl("127.0.0.1", sim.control_port) as ctl:
            ctl.request("faults", id=lost, up={"outages": [[0.0, 1e9]]}, down={"outages": [[0.0, 1e9]]})
        best = [math.inf, math.inf]

        def tick(s: object) -> None:
            now = sim.true_states().closest_m(lost)
            best[:] = [min(best[0], now[0]), min(best[1], now[1])]

        sup.run(on_tick=tick)
        m = fleet.write_report(compare_model=False, figures_png=False)
    done = "yes" if m["completed"] else "no"
    return (
        f"| {lost} | {after_s:g} s | {best[0]:.2f} m | {best[1]:.2f} m | {done} | "
        f"{m['arrival_error_m']:.2f} m | {sum(m['safety_interventions'].values())} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=1, help="runs side by side")
    ap.add_argument("--quick", action="store_true", help="three runs instead of fifteen")
    a = ap.parse_args()
    cases = [(k, t) for k in (1, 3, 7, 10, 16) for t in (1.0, 5.0, 10.0)]
    if a.quick:
        cases = [(7, 5.0), (3, 1.0), (16, 10.0)]
    print("| lost | cut after | lost to others | among the others | completed | arrival | interventions |")
    print("|---|---|---|---|---|---|---|")
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        for row in ex.map(run, cases):
            print(row, flush=True)


if __name__ == "__main__":
    main()
