"""The distributed side's commands: ``gcs agent`` (one process of agents), ``gcs router``
(a Zenoh router) and ``gcs certs`` (the fleet's certificates)."""

from __future__ import annotations

import argparse
from pathlib import Path as FsPath
from typing import Any

from rich.console import Console

from gcs.errors import GcsError


def cmd_agent(args: argparse.Namespace, out: Console, err: Console) -> int:
    """One or more agents' controllers in this process, until SIGTERM / SIGINT."""
    import dataclasses
    import json
    import os
    import threading

    from gcs import config as config_mod
    from gcs.distributed.main import run_agents
    from gcs.link import signing
    from sim.procs import stop_on_signals

    if args.resolved:  # started by a supervisor: its configuration, overrides and all
        from gcs.distributed.processes import read_resolved

        n, live, bus, filt = read_resolved(FsPath(args.resolved))
    else:
        cfg = config_mod.load(args.config)
        n, live, bus, filt = cfg.formation.n, cfg.live, cfg.bus, cfg.filter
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
        filt=filt,
    )
    print(json.dumps({"final": final}), flush=True)
    return 0


def cmd_router(args: argparse.Namespace, out: Console, err: Console) -> int:
    """A Zenoh router (eclipse-zenoh, router mode) for the fleet, with its auth, TLS and ACL."""
    import json
    import threading

    from gcs import config as config_mod
    from gcs.bus.endpoints import bound_endpoints, ephemeral
    from gcs.bus.security import open_router
    from sim.procs import stop_on_signals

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


def cmd_certs(args: argparse.Namespace, out: Console, err: Console) -> int:
    from gcs import config as config_mod
    from gcs.bus.pki import fleet_pki

    cfg = config_mod.load(args.config)
    paths = fleet_pki(FsPath(args.out_dir), cfg.formation.n, args.host or ["127.0.0.1", "localhost"])
    out.print(
        f"wrote {len(paths)} certificates (and keys) to [bold]{args.out_dir}[/bold]: CA, router, supervisor, "
        f"agent-1..agent-{cfg.formation.n}"
    )
    return 0


def add(sub: Any) -> None:
    """Register this module's commands on the ``gcs`` subparsers ``sub``."""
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
    ag.set_defaults(func=cmd_agent)
    rt = sub.add_parser("router", help="run a Zenoh router for the fleet ([bus.router]: auth, TLS, ACL)")
    rt.add_argument("config")
    rt.add_argument("--listen", action="append", metavar="ENDPOINT", help="override [bus.router] listen")
    rt.set_defaults(func=cmd_router)
    ce = sub.add_parser("certs", help="make a CA and certificates for the router, supervisor and agents")
    ce.add_argument("config")
    ce.add_argument("out_dir")
    ce.add_argument(
        "--host", action="append", metavar="NAME_OR_IP", help="router address for its certificate"
    )
    ce.set_defaults(func=cmd_certs)
