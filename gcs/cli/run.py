"""``gcs run``: fly a scenario live (a pool of ours or real vehicles, centralised or distributed)."""

from __future__ import annotations

import argparse
from typing import Any

from rich.console import Console

from gcs.cli.common import fraction, nonnegative, spinner
from gcs.errors import GcsError
from gcs.runfolder import REPORT, RunFolder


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
    # Ctrl-C or a SIGTERM (systemd, a CI timeout, kill) ends the flight the same way: every
    # vehicle RTL, then the run folder of what flew, marked interrupted; exit 128 + the signal
    got: list[int] = []

    def interrupt(signum: int, _frame: object) -> None:
        if got:
            return  # the folder is being written: a second Ctrl-C must not leave half of it
        got.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    with spinner(err, "starting: gains, vehicle pool, links"):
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
    final = "idle"
    with fleet:
        sup = fleet.supervisor
        if args.sim:
            err.print(f"gcs: simulated fleet: {fleet.cfg.sim.said()}")
        signal.signal(signal.SIGUSR1, lambda *_: sup.pause())
        signal.signal(signal.SIGUSR2, lambda *_: sup.resume())
        # the table is drawn by its own low-priority process from snapshots (gcs/live/console.py):
        # the loop only hands over a few numbers, at most 4 times a second
        console = ConsoleProcess() if interactive else None

        def draw(s: Any) -> None:
            if console is not None:
                console.offer(s.snapshot)

        try:
            try:
                fleet.arm()
                final = fleet.fly(on_tick=draw)
            finally:
                if console is not None:
                    console.close(sup.snapshot())
        except KeyboardInterrupt:
            got[:] = got or [signal.SIGINT]
            err.print(f"gcs: {signal.Signals(got[0]).name}: every vehicle RTL, writing the run folder")
            refused = fleet.abort()
            final = "interrupted"
        except LinkError:
            fleet.hold()
            raise
        interrupted = signal.Signals(got[0]).name if got else None
        if interrupted is not None and not sup.traj.t_s:
            m = None  # nothing flew: no report to write
        else:
            m = fleet.write_report(compare_model=not args.no_compare and not got, interrupted=interrupted)
    for r in refused:
        err.print(f"gcs: {r}")
    if m is None:
        err.print(f"gcs: interrupted before the first control tick; run folder {fleet.out_dir}")
    elif args.json:
        from gcs.report import to_json

        print(to_json(m))
    else:
        print(RunFolder(fleet.out_dir).read_text(REPORT))
        out.print(f"run folder: [bold]{fleet.out_dir}[/bold] (state {final})")
    for r in (m or {}).get("degraded_reasons", []):
        err.print(f"gcs: degraded: {r['reason']}")
    if got:
        return 128 + got[0]
    if m is not None and final == "done" and not m.get("completed"):
        err.print(f"gcs: {m.get('arrival')}: arrival error {m.get('arrival_error_m'):.2f} m")
        return 1
    return 0 if final == "done" else 1


def add(sub: Any) -> None:
    """Register this module's commands on the ``gcs`` subparsers ``sub``."""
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
        help="with --sim: the pool advances only when the supervisor steps it (exact, machine-independent); "
        "with --distributed, every agent runs in this process on the pool's clock",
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
        rehearse.add_argument(f"--{name}", type=nonnegative(name), default=0.0, metavar="MS", help=what)
    rehearse.add_argument(
        "--telemetry-loss",
        type=fraction("telemetry-loss"),
        default=0.0,
        metavar="P",
        help="with --sim: drop ratio",
    )
    ru.add_argument("--json", action="store_true")
    ru.set_defaults(func=cmd_run)
