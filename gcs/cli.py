"""The operator console: ``gcs plan``, ``gcs gains``, ``gcs model``.

Every deliberate error (bad config, bad argument, failed design, no safe path) is one line on
stderr, ``gcs: error: <field>: expected ..., got ...``, and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path as FsPath
from typing import Any

from rich.console import Console
from rich.table import Table

from gcs.errors import GcsError, InputError

EXIT_USAGE = 2


def _triple(text: str, field: str, count: int) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        names = {3: "X,Y,PSI_DEG or X,Y,R"}.get(count, f"{count} numbers")
        raise InputError(f"{field}: expected {count} finite comma-separated numbers ({names}), got {text!r}")
    return values


def _status(console: Console, message: str):
    return console.status(message, spinner="dots")


def cmd_plan(args: argparse.Namespace, out: Console) -> int:
    from gcs.planning.obstacles import Obstacle, plan

    sx, sy, spsi = _triple(args.start, "--start", 3)
    gx, gy, gpsi = _triple(args.goal, "--goal", 3)
    obstacles = []
    for k, text in enumerate(args.obstacle or []):
        ox, oy, orad = _triple(text, f"--obstacle[{k + 1}]", 3)
        obstacles.append(Obstacle(ox, oy, orad))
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


def _design(
    formation: Any, method: str, gain_max: float, formulation: str, use_cache: bool, err: Console
) -> Any:
    from gcs.formation.cache import cached_design
    from gcs.formation.gains import design

    with _status(err, f"designing gains ({method}, {formation.n} agents)") as status:

        def say(msg: str) -> None:
            status.update(f"gains ({method}, {formation.n} agents): {msg}")

        if use_cache:
            return cached_design(formation, method, gain_max, formulation, on_status=say)
        return design(formation, method, gain_max, formulation, say)


def cmd_check(args: argparse.Namespace, out: Console, err: Console) -> int:
    """Exit 0 when the scenario can be flown as configured, 1 with one line per problem."""
    from gcs import config
    from gcs.preflight import preflight

    cfg = config.load(args.config)
    d = _design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation, True, err)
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
    d = _design(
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
    d = _design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation, True, err)
    out_dir = (
        FsPath(args.out)
        if args.out
        else FsPath("runs") / (f"{cfg.name}-model-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}")
    )
    with _status(err, f"flying {cfg.name} (model, {cfg.formation.n} agents)"):
        result = model.run(cfg, d, seed=args.seed)
        m = report.write(result, out_dir)
    if args.json:
        print(report.to_json(m))
        return 0
    print((out_dir / "report.md").read_text(encoding="utf-8"))
    out.print(f"report written to [bold]{out_dir}[/bold]")
    return 0 if m["converged"] else 1


def _nonnegative(flag: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v >= 0.0):
            raise argparse.ArgumentTypeError(f"--{flag}: expected a number >= 0, got {text!r}")
        return v

    return parse


def _fraction(flag: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        v = _nonnegative(flag)(text)
        if v > 1.0:
            raise argparse.ArgumentTypeError(f"--{flag}: expected a fraction in [0, 1], got {text!r}")
        return v

    return parse


def rehearsal_faults(args: argparse.Namespace) -> dict[str, dict[str, float]] | None:
    """``--telemetry-*`` / ``--command-*`` as the pool's ``down`` / ``up`` fault specs."""
    faults: dict[str, dict[str, float]] = {}
    for d, pre in (("down", "telemetry"), ("up", "command")):
        spec = {
            "latency_s": getattr(args, f"{pre}_delay_ms") / 1e3,
            "jitter_s": getattr(args, f"{pre}_jitter_ms") / 1e3,
            "loss": getattr(args, f"{pre}_loss", 0.0),
        }
        if any(spec.values()):
            faults[d] = {k: v for k, v in spec.items() if v}
    return faults or None


def cmd_run(args: argparse.Namespace, out: Console, err: Console) -> int:
    import dataclasses
    import signal

    from gcs import config as config_mod
    from gcs.errors import LinkError
    from gcs.fleet import Fleet
    from gcs.live.console import ConsoleProcess

    interactive = out.is_terminal and not args.json
    faults = rehearsal_faults(args)
    if faults and not args.sim:
        raise GcsError(
            "--telemetry-*/--command-*: expected --sim (they are the simulated pool's radio faults)"
        )
    config: Any = args.config
    if args.bus_delay_ms or args.bus_jitter_ms:
        if not (args.distributed or args.external_agents):
            raise GcsError(
                "--bus-delay-ms/--bus-jitter-ms: expected --distributed (neighbour data rides the bus)"
            )
        config = config_mod.load(args.config)
        bus = dataclasses.replace(
            config.bus, inject_delay_ms=args.bus_delay_ms, inject_jitter_ms=args.bus_jitter_ms
        )
        config = dataclasses.replace(config, bus=bus)
    with _status(err, "starting: gains, vehicle pool, links"):
        fleet = Fleet.connect(
            config,
            sim=args.sim,
            out_dir=args.out,
            rate_hz=args.rate_hz,
            speedup=args.speedup,
            forward=args.forward,
            distributed=args.distributed or args.external_agents,
            agents_per_process=args.agents_per_process,
            external_agents=args.external_agents,
            lockstep=args.lockstep,
            link_faults=faults,
        )
    refused: list[str] = []
    with fleet:
        sup = fleet.supervisor
        # a SIGTERM (systemd, a CI timeout, kill) ends the flight as Ctrl-C does: RTL, report
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        signal.signal(signal.SIGUSR1, lambda *_: sup.pause())
        signal.signal(signal.SIGUSR2, lambda *_: sup.resume())
        # the table is drawn by its own low-priority process from snapshots (gcs/live/console.py):
        # the loop only hands over a few numbers, at most 4 times a second
        console = ConsoleProcess() if interactive else None

        def draw(s: Any) -> None:
            if console is not None:
                console.offer(s.snapshot)

        try:
            fleet.arm()
            try:
                final = fleet.fly(on_tick=draw)
            finally:
                if console is not None:
                    console.close(sup.snapshot())
        except KeyboardInterrupt:
            refused = fleet.abort()
            final = "aborted"
        except LinkError:
            fleet.hold()
            raise
        m = fleet.write_report(compare_model=not args.no_compare)
    for r in refused:
        err.print(f"gcs: {r}")
    if args.json:
        from gcs.report import to_json

        print(to_json(m))
    else:
        print((fleet.out_dir / "report.md").read_text(encoding="utf-8"))
        out.print(f"run folder: [bold]{fleet.out_dir}[/bold] (state {final})")
    for r in m.get("degraded_reasons", []):
        err.print(f"gcs: degraded: {r['reason']}")
    return 0 if final == "done" else 1


def cmd_agent(args: argparse.Namespace) -> int:
    """One or more agents' controllers in this process, until SIGTERM / SIGINT."""
    import dataclasses
    import json
    import os
    import threading

    from gcs import config as config_mod
    from gcs.distributed.main import run_agents
    from gcs.link import signing
    from gcs.live.procs import stop_on_signals

    if args.resolved:  # started by a supervisor: its configuration, overrides and all
        from gcs.distributed.supervisor import read_resolved

        n, live, bus = read_resolved(FsPath(args.resolved))
    else:
        cfg = config_mod.load(args.config)
        n, live, bus = cfg.formation.n, cfg.live, cfg.bus
    ids: list[int] = args.id
    bad = [k for k in ids if not 1 <= k <= n]
    if bad or len(set(ids)) != len(ids):
        raise GcsError(f"--id: expected distinct agent ids in 1..{n}, got {ids}")
    if args.rate_hz is not None:
        live = dataclasses.replace(live, rate_hz=args.rate_hz, telemetry_hz=args.rate_hz)
    urls = args.vehicle or [live.vehicle_url(k) for k in ids]
    if args.bus_connect:
        bus = dataclasses.replace(bus, connect=tuple(args.bus_connect))
    if bus.mode == "peer" and not bus.listen:
        bus = dataclasses.replace(bus, listen=("tcp/127.0.0.1:0",))
    stop = threading.Event()
    stop_on_signals(stop.set)
    key = signing.passphrase_key(live.signing_passphrase) if live.signing_passphrase else None

    def ready(agents: list[Any]) -> None:
        print(json.dumps({"agents": [a.sysid for a in agents], "pid": os.getpid()}), flush=True)

    final = run_agents(
        live,
        bus,
        ids,
        urls,
        speedup=args.speedup,
        tlog_path=FsPath(args.tlog) if args.tlog else None,
        stop=stop,
        on_ready=ready,
        signing_key=key,
    )
    print(json.dumps({"final": final}), flush=True)
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """A Zenoh router (eclipse-zenoh, router mode) for the fleet, with its auth, TLS and ACL."""
    import json
    import threading

    from gcs import config as config_mod
    from gcs.bus.endpoints import bound_endpoints, ephemeral
    from gcs.bus.security import open_router
    from gcs.live.procs import stop_on_signals

    cfg = config_mod.load(args.config)
    stop = threading.Event()
    stop_on_signals(stop.set)
    r = cfg.bus.router
    session = open_router(r, cfg.bus.fleet, cfg.formation.n, cfg.bus.lease_ms, args.listen)
    try:
        listen = args.listen or list(r.listen)
        if ephemeral(listen):
            listen = bound_endpoints(session)  # the ports the OS picked, for the clients to use
        print(
            json.dumps(
                {
                    "router": str(session.info.zid()),
                    "listen": listen,
                    "fleet": cfg.bus.fleet,
                    "auth": r.users_file is not None,
                    "mtls": r.mtls,
                    "acl": r.acl,
                }
            ),
            flush=True,
        )
        stop.wait()
    finally:
        session.close()
    return 0


def cmd_certs(args: argparse.Namespace, out: Console) -> int:
    from gcs import config as config_mod
    from gcs.bus.pki import fleet_pki

    cfg = config_mod.load(args.config)
    paths = fleet_pki(FsPath(args.out_dir), cfg.formation.n, args.host or ["127.0.0.1", "localhost"])
    out.print(
        f"wrote {len(paths)} certificates (and keys) to [bold]{args.out_dir}[/bold]: CA, router, supervisor, "
        f"agent-1..agent-{cfg.formation.n}"
    )
    return 0


def cmd_status(args: argparse.Namespace, out: Console) -> int:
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


def cmd_report(args: argparse.Namespace, out: Console) -> int:
    from gcs import report

    result = report.load_run(args.run_dir)
    if args.from_tlog:
        run = FsPath(args.run_dir)
        tlogs = (
            [run / "flight.tlog", *sorted(g for g in run.glob("flight-*.tlog") if g.stem[7:].isdigit())]
            if (run / "flight.tlog").is_file()
            else sorted((run / "agents").glob("*.tlog"))
        )
        if not tlogs:
            raise GcsError(
                f"--from-tlog: expected {run / 'flight.tlog'} (centralised) or {run / 'agents'}/*.tlog "
                "(distributed), got neither"
            )
        result = report.from_tlog(result, tlogs)
    dest = FsPath(args.out or args.run_dir)
    m = report.write(result, dest)
    if args.json:
        print(report.to_json(m))
    else:
        print((dest / "report.md").read_text(encoding="utf-8"))
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gcs", description="Formation-flight ground station (Liu, Xie, Ji 2024)."
    )
    sub = p.add_subparsers(dest="command", required=True)

    pl = sub.add_parser("plan", help="plan a Dubins path for a point, around circular obstacles")
    pl.add_argument(
        "--start", required=True, metavar="X,Y,PSI_DEG", help="start pose (use --start=-1,2,3 for negatives)"
    )
    pl.add_argument("--goal", required=True, metavar="X,Y,PSI_DEG")
    pl.add_argument("--radius", required=True, type=float, metavar="R", help="minimum turning radius (m)")
    pl.add_argument("--obstacle", action="append", metavar="X,Y,R", help="circular obstacle (repeatable)")
    pl.add_argument("--inflate", type=float, default=0.0, metavar="M", help="grow every obstacle by M metres")
    pl.add_argument(
        "--word", choices=("LSL", "LSR", "RSR", "RSL", "RLR", "LRL"), help="force one Dubins word"
    )
    pl.add_argument("--json", action="store_true", help="print one JSON object")

    ga = sub.add_parser("gains", help="design and verify the formation gains of a config")
    ga.add_argument("config")
    ga.add_argument("--method", choices=("sdp", "closed-form"))
    ga.add_argument("--no-cache", action="store_true", help="design again even if a cached design exists")
    ga.add_argument("--json", action="store_true")

    ck = sub.add_parser("check", help="pre-flight check: can the scenario be flown as configured? (exit 0/1)")
    ck.add_argument("config")
    ck.add_argument("--json", action="store_true")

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

    ru = sub.add_parser(
        "run", help="fly a scenario live over MAVLink (with --sim: against a started vehicle pool)"
    )
    ru.add_argument("config")
    ru.add_argument(
        "--sim", action="store_true", help="start gcs-sim on free loopback ports and stop it at the end"
    )
    ru.add_argument("--out", metavar="DIR", help="run folder (default runs/<name>-live-<time>)")
    ru.add_argument("--rate-hz", type=float, help="control loop rate (vehicle time)")
    ru.add_argument("--speedup", type=float, help="with --sim: simulated seconds per real second")
    ru.add_argument("--forward", metavar="udpout:HOST:PORT", help="copy all traffic to a ground station")
    ru.add_argument("--no-compare", action="store_true", help="skip the model run the report compares with")
    ru.add_argument(
        "--distributed",
        action="store_true",
        help="one controller per agent (gcs agent processes, Zenoh); the supervisor publishes the mission",
    )
    ru.add_argument(
        "--agents-per-process",
        type=int,
        default=None,
        metavar="N",
        help="with --distributed: agents per process, sharing one Zenoh session unless [bus.security] "
        "names each agent (default: [live] agents_per_process, else the fleet spread over this "
        "machine's cores, at most 25 a process)",
    )
    ru.add_argument(
        "--lockstep",
        action="store_true",
        help="with --sim: the pool advances only when the supervisor steps it (exact, machine-independent)",
    )
    ru.add_argument(
        "--external-agents",
        action="store_true",
        help="distributed, with the agents started elsewhere (gcs agent on other hosts): wait for them",
    )
    rehearse = ru.add_argument_group(
        "radio rehearsal", "fault injection, in vehicle milliseconds (seeded per vehicle and agent)"
    )
    for name, what in (
        ("telemetry-delay-ms", "with --sim: delay on every vehicle's telemetry (the pool's faults)"),
        ("telemetry-jitter-ms", "with --sim: +- uniform jitter on that delay"),
        ("command-delay-ms", "with --sim: delay on every command to the vehicles"),
        ("command-jitter-ms", "with --sim: +- uniform jitter on that delay"),
        ("bus-delay-ms", "with --distributed: delay on every neighbour state an agent receives"),
        ("bus-jitter-ms", "with --distributed: +- uniform jitter on that delay"),
    ):
        rehearse.add_argument(f"--{name}", type=_nonnegative(name), default=0.0, metavar="MS", help=what)
    rehearse.add_argument(
        "--telemetry-loss",
        type=_fraction("telemetry-loss"),
        default=0.0,
        metavar="P",
        help="with --sim: drop ratio",
    )
    ru.add_argument("--json", action="store_true")

    ag = sub.add_parser(
        "agent", help="run agent controllers (distributed mode): own vehicle + Zenoh neighbours"
    )
    ag.add_argument("config")
    ag.add_argument(
        "--id", type=int, action="append", required=True, metavar="K", help="agent id (repeatable)"
    )
    ag.add_argument(
        "--vehicle",
        action="append",
        metavar="URL",
        help="the agent's vehicle, one per --id (default: live.urls or udpout:host:base_port+K)",
    )
    ag.add_argument(
        "--speedup", type=float, default=1.0, help="vehicle seconds per real second (sim speed-up)"
    )
    ag.add_argument("--rate-hz", type=float, help="control loop rate (vehicle time)")
    ag.add_argument(
        "--bus-connect", action="append", metavar="ENDPOINT", help="Zenoh peer or router to connect to"
    )
    ag.add_argument("--tlog", metavar="FILE", help="write this process's MAVLink traffic here")
    ag.add_argument("--resolved", metavar="FILE", help=argparse.SUPPRESS)  # the launcher's resolved config

    rt = sub.add_parser("router", help="run a Zenoh router for the fleet ([bus.router]: auth, TLS, ACL)")
    rt.add_argument("config")
    rt.add_argument("--listen", action="append", metavar="ENDPOINT", help="override [bus.router] listen")

    ce = sub.add_parser("certs", help="make a CA and certificates for the router, supervisor and agents")
    ce.add_argument("config")
    ce.add_argument("out_dir")
    ce.add_argument(
        "--host", action="append", metavar="NAME_OR_IP", help="router address for its certificate"
    )

    st = sub.add_parser("status", help="show vehicles' mode and position without commanding them")
    st.add_argument("urls", nargs="+", metavar="URL")
    st.add_argument("--duration", type=float, default=3.0, help="seconds to listen")
    st.add_argument("--json", action="store_true")

    rp = sub.add_parser("report", help="rebuild a run's figures and tables from its recorded data")
    rp.add_argument("run_dir")
    rp.add_argument("--from-tlog", action="store_true", help="rebuild the trajectories from flight.tlog")
    rp.add_argument("--out", metavar="DIR", help="write here instead of the run folder")
    rp.add_argument("--json", action="store_true")
    return p


VALUE_OPTIONS = ("--start", "--goal", "--obstacle")  # take comma lists that may start with '-'


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--start -100,50,90`` as ``--start=-100,50,90``: argparse takes a value starting with
    '-' (other than a plain negative number) for an option and refuses it."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in VALUE_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-") and "," in argv[i + 1]:
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    out = Console()
    err = Console(stderr=True)
    try:
        if args.command == "plan":
            return cmd_plan(args, out)
        if args.command == "gains":
            return cmd_gains(args, out, err)
        if args.command == "model":
            return cmd_model(args, out, err)
        if args.command == "check":
            return cmd_check(args, out, err)
        if args.command == "run":
            return cmd_run(args, out, err)
        if args.command == "status":
            return cmd_status(args, out)
        if args.command == "agent":
            return cmd_agent(args)
        if args.command == "router":
            return cmd_router(args)
        if args.command == "certs":
            return cmd_certs(args, out)
        if args.command == "report":
            return cmd_report(args, out)
    except GcsError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("gcs: interrupted", file=sys.stderr)
        return 130
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
