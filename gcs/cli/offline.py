"""Commands that need no vehicle: ``gcs plan``, ``gcs gains``, ``gcs check``, ``gcs model``."""

from __future__ import annotations

import argparse
import math
import time
from datetime import UTC, datetime
from pathlib import Path as FsPath
from typing import Any

from rich.console import Console
from rich.table import Table

from gcs.cli.common import design_for, spinner, triple
from gcs.runfolder import REPORT, RunFolder


def cmd_plan(args: argparse.Namespace, out: Console, err: Console) -> int:
    from gcs.planning.obstacles import Obstacle, plan
    from gcs.planning.polygons import PolygonObstacle

    sx, sy, spsi = triple(args.start, "--start", 3)
    gx, gy, gpsi = triple(args.goal, "--goal", 3)
    obstacles = []
    for k, text in enumerate(args.obstacle or []):
        ox, oy, orad = triple(text, f"--obstacle[{k + 1}]", 3)
        obstacles.append(Obstacle(ox, oy, orad))
    for k, text in enumerate(args.polygon or []):
        pts = [triple(p, f"--polygon[{k + 1}] vertex {j + 1}", 2) for j, p in enumerate(text.split(";"))]
        obstacles.append(PolygonObstacle(tuple((x, y) for x, y in pts)))
    t0 = time.perf_counter()
    result = plan(
        (sx, sy, math.radians(spsi)),
        (gx, gy, math.radians(gpsi)),
        args.radius,
        obstacles,
        inflate_m=args.inflate,
        word=args.word,
    )
    plan_time = time.perf_counter() - t0
    cands = []
    for c in result.candidates:
        feasible = c.candidate.feasible
        cands.append(
            {
                "word": c.candidate.word,
                "feasible": feasible,
                "length": c.candidate.length_m if feasible else None,
                "segments": list(c.candidate.path.segment_lengths_m) if c.candidate.path else None,
                "collides": bool(c.collides) if feasible else None,
                "clearance_m": (c.clearance_m if math.isfinite(c.clearance_m) else None)
                if feasible
                else None,
            }
        )
    chosen = result.path
    obj: dict[str, Any] = {
        "candidates": cands,
        "chosen": chosen.word,
        "length": chosen.length_m,
        "segments": [
            {"kind": s.kind, "length": s.length_m, "radius": s.radius_m if s.kind != "S" else None}
            for s in chosen.segments
        ],
        "method": result.method,
        "clearance_m": result.clearance_m if math.isfinite(result.clearance_m) else None,
        "plan_time_s": plan_time,
    }
    if args.json:
        from gcs.report import to_json

        print(to_json(obj))
        return 0
    table = Table(
        title=f"Dubins candidates, R = {args.radius:g} m"
        + (f", obstacles +{args.inflate:g} m" if obstacles else "")
    )
    for col in ("word", "length (m)", "segments (m)", "collides", "clearance (m)"):
        table.add_column(col, justify="right" if col != "word" else "left")
    for c in cands:
        if not c["feasible"]:
            table.add_row(c["word"], "infeasible", "", "", "")
            continue
        clr = c["clearance_m"]
        table.add_row(
            c["word"],
            f"{c['length']:.4f}",
            " + ".join(f"{x:.2f}" for x in c["segments"]),
            "yes" if c["collides"] else "no",
            "" if clr is None else f"{clr:.2f}",
        )
    out.print(table)
    out.print(
        f"chosen: [bold]{chosen.word}[/bold] ({result.method}), length {chosen.length_m:.4f} m, "
        f"planned in {plan_time * 1e3:.3f} ms"
    )
    return 0


def cmd_check(args: argparse.Namespace, out: Console, err: Console) -> int:
    """Exit 0 when the scenario can be flown as configured, 1 with one line per problem."""
    from gcs import config
    from gcs.preflight import preflight

    cfg = config.load(args.config)
    d = design_for(
        cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation, True, err
    )
    findings = preflight(cfg, d)
    problems = [f for f in findings if not f.ok]
    if args.json:
        from gcs.report import to_json

        print(
            to_json({"scenario": cfg.name, "ok": not problems, "findings": [f.as_dict() for f in findings]})
        )
    else:
        table = Table(title=f"Pre-flight check of {cfg.name}")
        for col in ("check", "value", "held to", "ok"):
            table.add_column(col, justify="right" if col == "value" else "left")
        for f in findings:
            val = "-" if f.value is None else f"{f.value:.4g}"
            table.add_row(f.key, val, f.limit, "yes" if f.ok else "[bold red]NO[/bold red]")
        out.print(table)
        for f in problems:
            print(f"gcs: check: {f.problem}")
    return 1 if problems else 0


def cmd_gains(args: argparse.Namespace, out: Console, err: Console) -> int:
    from gcs import config

    cfg = config.load(args.config)
    method = args.method or cfg.gains.method
    d = design_for(
        cfg.formation, method, cfg.gains.gain_max_per_s, cfg.gains.formulation, not args.no_cache, err
    )
    v = d.verification
    obj = {
        "method": d.method,
        "formulation": d.formulation,
        "eps": d.rate_per_s,
        "rate_per_s": d.rate_per_s,
        "time_constant_s": 1.0 / d.rate_per_s if d.rate_per_s > 0 else None,
        "certificate_eps": d.certificate_eps if math.isfinite(d.certificate_eps) else None,
        "kernel_residual_max": v.kernel_residual_max,
        "symmetric": v.symmetric,
        "asymmetry": v.asymmetry,
        "max_real_nonzero_eig": v.max_real_nonzero_eig,
        "kernel_dim": v.kernel_dim,
        "gain_max_per_s": d.gain_max,
        "n_agents": cfg.formation.n,
        "n_edges": len(cfg.formation.edges),
        "solver_status": d.solver_status,
        "design_time_s": d.design_time_s,
        "from_cache": d.from_cache,
    }
    if args.json:
        from gcs.report import to_json

        print(to_json(obj))
        return 0
    table = Table(
        title=f"Gain design for {cfg.name} ({cfg.formation.n} agents, {len(cfg.formation.edges)} edges)"
    )
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for k, val in obj.items():
        table.add_row(k, f"{val:.6g}" if isinstance(val, float) else str(val))
    out.print(table)
    return 0


def cmd_model(args: argparse.Namespace, out: Console, err: Console) -> int:
    import dataclasses

    from gcs import config, model, report

    cfg = config.load(args.config)
    if args.tracking is not None:
        cfg = dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, enabled=args.tracking))
    d = design_for(
        cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation, True, err
    )
    out_dir = (
        FsPath(args.out)
        if args.out
        else FsPath("runs") / (f"{cfg.name}-model-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}")
    )
    with spinner(err, f"flying {cfg.name} (model, {cfg.formation.n} agents)"):
        result = model.run(cfg, d, seed=args.seed)
        m = report.write(result, out_dir)
    if args.json:
        print(report.to_json(m))
        return 0
    print(RunFolder(out_dir).read_text(REPORT))
    out.print(f"report written to [bold]{out_dir}[/bold]")
    return 0 if m["converged"] else 1


def add(sub: Any) -> None:
    """Register this module's commands on the ``gcs`` subparsers ``sub``."""
    pl = sub.add_parser("plan", help="plan a Dubins path for a point, around circles and polygons")
    pl.add_argument(
        "--start", required=True, metavar="X,Y,PSI_DEG", help="start pose (use --start=-1,2,3 for negatives)"
    )
    pl.add_argument("--goal", required=True, metavar="X,Y,PSI_DEG")
    pl.add_argument("--radius", required=True, type=float, metavar="R", help="minimum turning radius (m)")
    pl.add_argument("--obstacle", action="append", metavar="X,Y,R", help="circular obstacle (repeatable)")
    pl.add_argument(
        "--polygon",
        action="append",
        metavar="X,Y;X,Y;...",
        help="polygon obstacle, convex or not (repeatable)",
    )
    pl.add_argument("--inflate", type=float, default=0.0, metavar="M", help="grow every obstacle by M metres")
    pl.add_argument(
        "--word", choices=("LSL", "LSR", "RSR", "RSL", "RLR", "LRL"), help="force one Dubins word"
    )
    pl.add_argument("--json", action="store_true", help="print one JSON object")
    pl.set_defaults(func=cmd_plan)
    ga = sub.add_parser("gains", help="design and verify the formation gains of a config")
    ga.add_argument("config")
    ga.add_argument("--method", choices=("sdp", "closed-form"))
    ga.add_argument("--no-cache", action="store_true", help="design again even if a cached design exists")
    ga.add_argument("--json", action="store_true")
    ga.set_defaults(func=cmd_gains)
    ck = sub.add_parser("check", help="pre-flight check: can the scenario be flown as configured? (exit 0/1)")
    ck.add_argument("config")
    ck.add_argument("--json", action="store_true")
    ck.set_defaults(func=cmd_check)
    mo = sub.add_parser("model", help="fly a scenario with ideal unicycle kinematics and write its report")
    mo.add_argument("config")
    mo.add_argument("--out", metavar="DIR", help="run folder (default runs/<name>-model-<time>)")
    mo.add_argument("--seed", type=int, help="seed for the initial states (default: the config's)")
    mo.add_argument(
        "--tracking",
        dest="tracking",
        action="store_true",
        default=None,
        help="enable the path-tracking guidance (beyond the paper)",
    )
    mo.add_argument("--no-tracking", dest="tracking", action="store_false", help="the paper's law only")
    mo.add_argument("--json", action="store_true")
    mo.set_defaults(func=cmd_model)
