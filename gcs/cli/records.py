"""Commands that read what exists: ``gcs status`` (vehicles, without commanding them) and
``gcs report`` (a run folder rebuilt)."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path as FsPath
from typing import Any

from rich.console import Console


def cmd_status(args: argparse.Namespace, out: Console, err: Console) -> int:
    from gcs.link.frames import yaw_rate_to_omega
    from gcs.link.linkset import LinkSet
    from gcs.link.vehicle import VehicleLink

    links = LinkSet([VehicleLink(u) for u in args.urls])
    try:
        t_end = time.monotonic() + args.duration
        links.wait(lambda: all(lk.tel.mode is not None for lk in links.links), min(args.duration, 5.0))
        rows: list[dict[str, Any]] = []
        while True:
            links.wait(lambda: False, 0.5)
            rows = []
            for lk in links.links:
                h = lk.health()
                rows.append(
                    {
                        "id": lk.sysid or "?",
                        "mode": h.mode,
                        "armed": h.armed,
                        "x": lk.tel.east_m,
                        "y": lk.tel.north_m,
                        "speed": math.hypot(lk.tel.vn_mps, lk.tel.ve_mps),
                        "omega": float(yaw_rate_to_omega(lk.tel.yaw_rate_radps)),
                        "loss": h.loss,
                        "age": h.last_heard_age_s,
                        "err": None,
                        "active": h.up,
                    }
                )
            if time.monotonic() >= t_end:
                break
        if args.json:
            print(
                json.dumps(
                    [
                        {
                            k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                            for k, v in r.items()
                        }
                        for r in rows
                    ]
                )
            )
        else:
            from gcs.live.console import vehicle_table

            out.print(vehicle_table(rows, "vehicles (x = east, y = north; not commanded)"))
        return 0 if all(r["mode"] != "?" for r in rows) else 1
    finally:
        links.close()


def cmd_report(args: argparse.Namespace, out: Console, err: Console) -> int:
    from gcs import report
    from gcs.runfolder import REPORT, RunFolder

    result = report.load_run(args.run_dir)
    if args.from_tlog:
        from gcs.link.tlog import read_states

        positions, headings = read_states(RunFolder(FsPath(args.run_dir)).tlogs(), result.cfg.formation.n)
        result = report.from_states(result, positions, headings, report.vehicle_time_at_start_s(args.run_dir))
    dest = FsPath(args.out or args.run_dir)
    extra = report.run_extras(args.run_dir)

    def interrupted(m: dict[str, Any]) -> str:
        m["interrupted"] = extra.get("interrupted_by") is not None
        m["interrupted_by"] = extra.get("interrupted_by")
        return f"\n**Interrupted by {m['interrupted_by']}**\n" if m["interrupted"] else ""

    m = report.write(result, dest, extend=interrupted, mission_extra=extra)
    if args.json:
        print(report.to_json(m))
    else:
        print(RunFolder(dest).read_text(REPORT))
    return 0


def add(sub: Any) -> None:
    """Register this module's commands on the ``gcs`` subparsers ``sub``."""
    st = sub.add_parser("status", help="show vehicles' mode and position without commanding them")
    st.add_argument("urls", nargs="+", metavar="URL")
    st.add_argument("--duration", type=float, default=3.0, help="seconds to listen")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_status)
    rp = sub.add_parser("report", help="rebuild a run's figures and tables from its recorded data")
    rp.add_argument("run_dir")
    rp.add_argument("--from-tlog", action="store_true", help="rebuild the trajectories from flight.tlog")
    rp.add_argument("--out", metavar="DIR", help="write here instead of the run folder")
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(func=cmd_report)
