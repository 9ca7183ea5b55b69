"""Seeded encounters in lockstep on fixed-wing ArduPlane-like vehicles (the
``arduplane-heading`` profile, states through the filter), each flown centralised and by
distributed agents (gcs.distributed.lockstep): does any vehicle come within the safety
distance of another or of an intruder, and does the formation still complete?

Each seed draws, none tuned: a fleet of 6-25 (lattice, V, echelon, line or circle, 30-40 m
spacing) from a chaotic start with any headings (at least 104 m apart: ``START_REACTION_S``),
assembled by rendezvous, then a straight
path; a loop delay of 0-300 ms split at random between telemetry and commands; GPS-grade
position noise of 0-1.5 m (yaw noise 1 deg per metre; the filter is told it, at least 0.5 m).
Seeds ``3k + 1`` lose one vehicle (its radio cut both ways) at a random time in the first
90 s; seeds ``3k + 2`` get an intruder reported by ``ADSB_VEHICLE``, 400 m out and flying at
20 m/s through where the fleet is, at a random time in the first 90 s. Separation is read
every tick from the pool's true states (the lost vehicle included); a loss is any pair, or
vehicle and intruder, closer than the safety distance.

    .venv/bin/python bench/encounter_sweep.py [--seeds 0:1000] [--modes centralised,distributed]
        [--jobs 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from the root

from bench.common import fitted_law

SAFETY_M = 10.0
INTRUDER_MPS = 20.0
INTRUDER_OUT_M = 400.0
EVENT_BY_S = 90.0
# a start from which no command keeps two vehicles apart is not an encounter: a fixed wing
# answers its first command only after the bridge connects and arms (about a second in
# lockstep) and rolls into its turn (RLL2SRV_TCONST 0.5 s), so two vehicles head-on at v_max
# close 2 v_max START_REACTION_S before either turns; starts are that much farther apart than
# the 40 m the planner's escape check asks for
START_REACTION_S = 2.0
KINDS = ("none", "lost", "intruder")


def draw(seed: int) -> dict[str, Any]:
    """The encounter of ``seed``: the scenario table, the radio faults and the event."""
    rng = np.random.default_rng(seed)
    kind = KINDS[seed % 3]
    shape = str(rng.choice(["lattice", "v", "echelon", "line", "circle"]))
    n = int(rng.integers(6, 26))
    spacing = float(rng.uniform(30.0, 40.0))
    form: dict[str, Any] = {"shape": shape}
    if shape == "lattice":
        rows = int(rng.integers(2, 6))
        cols = max(2, round(n / rows))
        n = rows * cols
        form.update(rows=rows, cols=cols, spacing_m=spacing)
    elif shape == "circle":
        form.update(agents=n, radius_m=spacing * n / (2 * math.pi) * 1.2)
    else:
        form.update(agents=n, spacing_m=spacing)
    heading = float(rng.uniform(0.0, 360.0))
    form["heading_deg"] = heading
    spread = 150.0 + 12.0 * n
    total_s, share = float(rng.uniform(0.0, 0.3)), float(rng.uniform(0.0, 1.0))
    noise_m = float(rng.uniform(0.0, 1.5))
    h = math.radians(heading)
    start = [spread + 200.0, 0.0]
    goal = [start[0] + 800.0 * math.cos(h), start[1] + 800.0 * math.sin(h)]
    data = {
        "name": f"encounter-{seed}",
        "formation": form,
        "limits": {"v_min_mps": 10.0, "v_max_mps": 16.0, "omega_max_radps": 0.25},
        "law": {"c_mps": 13.0},
        "initial": {
            "mode": "chaotic",
            "centre_m": [0.0, 0.0],
            "spread_m": spread,
            "heading_spread_deg": 180.0,
            "seed": seed,
            "min_spacing_m": 40.0 + 2.0 * 16.0 * START_REACTION_S,
        },
        "assembly": {"distance_tol_m": 1.0, "heading_tol_deg": 3.0, "timeout_s": 500.0},
        "path": {"start": [*start, heading], "goal": [*goal, heading], "radius_m": 150.0},
        "run": {"max_time_s": 900.0},
        "report": {"safety_distance_m": SAFETY_M},
        "filter": {"pos_sigma_m": max(0.5, noise_m)},  # told the GPS grade, as a user would
        "sim": {
            "vehicle": "fixed-wing",
            "autopilot": "arduplane",
            "pos_noise_m": noise_m,
            "yaw_noise_rad": math.radians(noise_m),
        },
    }
    # the law gcs check suggests for these fixed wings and this delay: the paper's gains (m 3,
    # blocks up to 1 /s, L 1 m) make them weave, and the distributed agents never settle
    data = fitted_law(data, total_s)
    faults: dict[str, dict[str, Any]] = {}
    if total_s * share > 0.0:
        faults["down"] = {"latency_s": total_s * share}
    if total_s * (1.0 - share) > 0.0:
        faults["up"] = {"latency_s": total_s * (1.0 - share)}
    event: dict[str, Any] = {"kind": kind, "at_s": float(rng.uniform(5.0, EVENT_BY_S))}
    if kind == "lost":
        event["vehicle"] = int(rng.integers(1, n + 1))
    elif kind == "intruder":
        event["bearing_rad"] = float(rng.uniform(0.0, 2 * math.pi))
    return {
        "seed": seed,
        "n": n,
        "shape": shape,
        "delay_ms": round(1e3 * total_s),
        "noise_m": round(noise_m, 2),
        "data": data,
        "faults": faults,
        "event": event,
    }


def fly(seed: int, mode: str = "centralised") -> dict[str, Any]:
    """One encounter in lockstep, in ``mode``; its row (closest approaches from the true states)."""
    import tomli_w

    from gcs.errors import GcsError
    from gcs.fleet import Fleet
    from sim.control import PoolControl

    enc = draw(seed)
    ev = enc["event"]
    row = {k: enc[k] for k in ("seed", "n", "shape", "delay_ms", "noise_m")} | {
        "event": ev["kind"],
        "mode": mode,
    }
    enc["data"]["bus"] = {"fleet": f"encounter-{seed}-{mode}"}
    if mode == "distributed":
        enc["data"]["filter"]["agents"] = True  # each agent flies its filtered state
    closest = {"pair_m": math.inf, "intruder_m": math.inf}
    intruder: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(tomli_w.dumps(enc["data"]))
        try:
            with Fleet.connect(
                path,
                sim=True,
                lockstep=True,
                distributed=mode == "distributed",
                out_dir=Path(tmp) / "run",
                link_faults=enc["faults"] or None,
            ) as fleet:
                sup, sim = fleet.supervisor, fleet.sim
                assert sim is not None
                fired = [ev["kind"] == "none"]

                def tick(s: object) -> None:
                    st = sim.true_states()
                    q = np.column_stack([st.north_m, st.east_m])
                    d = np.linalg.norm(q[:, None] - q[None], axis=-1)
                    np.fill_diagonal(d, math.inf)
                    closest["pair_m"] = min(closest["pair_m"], float(d.min()))
                    t = float(st.t_s[0])
                    if intruder:
                        run_m = INTRUDER_MPS * (t - intruder["t0"])
                        n_m = intruder["n"] + run_m * math.cos(intruder["course"])
                        e_m = intruder["e"] + run_m * math.sin(intruder["course"])
                        gap = float(np.hypot(st.north_m - n_m, st.east_m - e_m).min())
                        closest["intruder_m"] = min(closest["intruder_m"], gap)
                    if not fired[0] and sup.mission_time() >= ev["at_s"]:
                        fired[0] = True
                        with PoolControl("127.0.0.1", sim.control_port) as ctl:
                            if ev["kind"] == "lost":
                                cut = {"outages": [[0.0, 1e9]]}
                                ctl.request("faults", id=ev["vehicle"], up=cut, down=cut)
                            else:  # aimed at where the fleet's centre is now, from 400 m out
                                cn, ce = float(st.north_m.mean()), float(st.east_m.mean())
                                b = ev["bearing_rad"]
                                n0, e0 = cn + INTRUDER_OUT_M * math.cos(b), ce + INTRUDER_OUT_M * math.sin(b)
                                course = math.atan2(ce - e0, cn - n0)
                                spec = {
                                    "icao": 0xC0FFEE,
                                    "north_m": n0,
                                    "east_m": e0,
                                    "course_deg": math.degrees(course) % 360.0,
                                    "speed_mps": INTRUDER_MPS,
                                    "callsign": "ENCOUNTR",
                                }
                                ctl.request("traffic", id=1, intruders=[spec])
                                intruder.update(n=n0, e=e0, course=course, t0=t)

                fleet.arm()
                final = sup.run(on_tick=tick)
                m = fleet.write_report(compare_model=False, figures_png=False)
        except GcsError as exc:  # said in the row: a run the bridge refused is not a pass
            return row | {"error": str(exc), "loss": None, "completed": False}
    worst = min(closest["pair_m"], closest["intruder_m"])
    return row | {
        "final": final,
        "completed": bool(m["completed"]),
        "closest_pair_m": round(closest["pair_m"], 2),
        "closest_intruder_m": None if not intruder else round(closest["intruder_m"], 2),
        "loss": worst < SAFETY_M,
        "interventions": sum(m["safety_interventions"].values()),
        "arrival_error_m": m["arrival_error_m"],
        "why": m["phase_unreachable"] or (None if m["completed"] else (m["events"] or [{}])[-1].get("event")),
    }


def summary(rows: list[dict[str, Any]]) -> str:
    """The table of docs/results.md: per mode and event kind, encounters, losses, completion,
    closest."""
    out = [
        "| mode | event | encounters | losses of the safety distance | completed | closest (min / median) |"
    ]
    out.append("|---|---|---|---|---|---|")
    for mode, kind in [(m, k) for m in sorted({r["mode"] for r in rows}) for k in (*KINDS, "all")]:
        rs = [r for r in rows if r["mode"] == mode and kind in ("all", r["event"])]
        if not rs:
            continue
        flown = [r for r in rs if r.get("loss") is not None]
        lows = [min(r["closest_pair_m"], r["closest_intruder_m"] or math.inf) for r in flown]
        losses = sum(bool(r.get("loss")) for r in rs)
        errors = sum("error" in r for r in rs)
        done = sum(r["completed"] for r in rs)
        spread = "-" if not lows else f"{min(lows):.2f} / {float(np.median(lows)):.2f} m"
        extra = f" ({errors} refused)" if errors else ""
        share = f"{done}/{len(rs)} ({100 * done / len(rs):.0f} %)"
        out.append(f"| {mode} | {kind} | {len(rs)}{extra} | {losses} | {share} | {spread} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0:1000", help="a range A:B of seeds (B excluded)")
    ap.add_argument("--modes", default="centralised,distributed", help="each seed flown in these modes")
    ap.add_argument("--jobs", type=int, default=2, help="runs side by side")
    ap.add_argument("--json", type=Path, help="append each row to this file (JSON lines)")
    a = ap.parse_args()
    lo, hi = (int(x) for x in a.seeds.split(":"))
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        todo = [(s, m) for s in range(lo, hi) for m in a.modes.split(",")]
        for row in ex.map(fly, [t[0] for t in todo], [t[1] for t in todo]):
            rows.append(row)
            print(json.dumps(row), flush=True)
            if a.json is not None:
                with a.json.open("a") as f:
                    f.write(json.dumps(row) + "\n")
    print(summary(rows))


if __name__ == "__main__":
    main()
