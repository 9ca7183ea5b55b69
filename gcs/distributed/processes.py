"""The processes of a distributed run the supervisor starts: ``gcs agent`` processes
(:class:`AgentProcesses`), the configuration they are handed (:func:`write_resolved`,
:func:`read_resolved`) and the supervisor's own Zenoh session (:func:`supervisor_session`)."""

from __future__ import annotations

import logging
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path as FsPath
from typing import Any

from gcs.bus.endpoints import bound_endpoints
from gcs.bus.zenoh import (
    BusConfig,
    open_session,
)
from gcs.config import FilterConfig, LiveConfig, ScenarioConfig
from gcs.errors import GcsError, ProcessError, WaitTimeoutError
from gcs.runfolder import RunFolder
from sim.procs import parent_watch

log = logging.getLogger("gcs.distributed.processes")


def write_resolved(path: FsPath, cfg: ScenarioConfig) -> None:
    """What local agents need of the resolved configuration (fleet size, ``[live]``, ``[bus]``,
    ``[filter]``), overrides included, for ``gcs agent --resolved``: a pickle in the run folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    d = {"n": cfg.formation.n, "live": cfg.live, "bus": cfg.bus, "filter": cfg.filter}
    path.write_bytes(pickle.dumps(d))


def read_resolved(path: FsPath) -> tuple[int, LiveConfig, BusConfig, FilterConfig]:
    """The configuration :func:`write_resolved` wrote (a file of this run, from this user)."""
    try:
        d = pickle.loads(path.read_bytes())
        n, live, bus, filt = int(d["n"]), d["live"], d["bus"], d["filter"]
    except (OSError, pickle.UnpicklingError, KeyError, TypeError, ValueError, EOFError) as exc:
        raise GcsError(
            f"--resolved: expected a configuration written by the supervisor, got {path} ({exc})"
        ) from None
    kinds = ((live, LiveConfig), (bus, BusConfig), (filt, FilterConfig))
    if not all(isinstance(x, t) for x, t in kinds):
        raise GcsError(
            f"--resolved: expected [live], [bus] and [filter] configurations in {path}, got something else"
        )
    return n, live, bus, filt


class AgentProcesses:
    """``gcs agent`` processes for a fleet: ``per_process`` agents each, started and stopped together."""

    def __init__(
        self,
        config_path: str,
        urls: list[str],
        bus_args: list[str],
        speedup: float,
        out_dir: FsPath,
        per_process: int = 1,
        extra: tuple[str, ...] = (),
        ready_timeout_s: float = 60.0,
    ) -> None:
        self.procs: dict[tuple[int, ...], subprocess.Popen[str]] = {}
        self.per_process = per_process
        self.args: dict[tuple[int, ...], list[str]] = {}
        ids = list(range(1, len(urls) + 1))
        groups = [tuple(ids[i : i + per_process]) for i in range(0, len(ids), per_process)]
        folder = RunFolder(out_dir)
        folder.agents_dir.mkdir(parents=True, exist_ok=True)
        try:
            for g in groups:
                args = [sys.executable, "-m", "gcs.cli", "agent", config_path]
                for k in g:
                    args += ["--id", str(k), "--vehicle", urls[k - 1]]
                args += ["--speedup", repr(speedup), "--tlog", str(folder.agent_tlog(g[0], g[-1]))]
                args += [*bus_args, *extra]
                self.args[g] = args
                self.procs[g] = self._spawn(args, folder.agent_log(g[0], g[-1]))
            t_end = time.monotonic() + ready_timeout_s
            for g, p in self.procs.items():
                self._ready(g, p, t_end)
        except BaseException:
            self.stop()
            raise

    @staticmethod
    def _spawn(args: list[str], log_path: FsPath) -> subprocess.Popen[str]:
        err = log_path.open("a", encoding="utf-8")
        try:
            return subprocess.Popen(
                args, stdout=subprocess.PIPE, stderr=err, text=True, preexec_fn=parent_watch()
            )
        finally:
            err.close()

    @staticmethod
    def _ready(g: tuple[int, ...], p: subprocess.Popen[str], t_end: float) -> None:
        import selectors

        assert p.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(p.stdout, selectors.EVENT_READ)
            if not sel.select(max(0.0, t_end - time.monotonic())):
                raise WaitTimeoutError(f"--distributed: agents {list(g)} did not report ready in time")
        line = p.stdout.readline()
        if not line.startswith("{"):
            raise ProcessError(
                f"--distributed: agents {list(g)} did not start (see their log in the run folder)"
            )

    def group_of(self, sysid: int) -> tuple[int, ...]:
        return next(g for g in self.procs if sysid in g)

    def signal(self, sysid: int, sig: int) -> None:
        """Send ``sig`` to the process running agent ``sysid`` (fault tests)."""
        os.kill(self.procs[self.group_of(sysid)].pid, sig)

    def restart(self, sysid: int, out_dir: FsPath) -> None:
        """Start the process of agent ``sysid`` again (after it was killed)."""
        g = self.group_of(sysid)
        old = self.procs[g]
        if old.poll() is None:
            old.kill()
        old.wait()
        if old.stdout is not None:
            old.stdout.close()
        self.procs[g] = self._spawn(self.args[g], RunFolder(out_dir).agent_restart_log(g[0], g[-1]))
        self._ready(g, self.procs[g], time.monotonic() + 60.0)

    def stop(self, timeout_s: float = 10.0) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGCONT)
                    p.terminate()
                except ProcessLookupError:
                    log.debug("agent process %d already gone", p.pid)
        t_end = time.monotonic() + timeout_s
        for p in self.procs.values():
            try:
                p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            if p.stdout is not None:
                p.stdout.close()


def supervisor_session(bus: BusConfig) -> tuple[Any, list[str]]:
    """The supervisor's session and the bus arguments its agents need to reach it.

    Peer mode without configured listeners: listen on a loopback port the OS picks and have every
    agent connect to it (the mesh then forms by gossip). Otherwise the configured endpoints."""
    if bus.mode == "peer" and not bus.listen:
        session = open_session(bus, listen=["tcp/127.0.0.1:0"], identity="supervisor")
        eps = bound_endpoints(session)  # the port the OS picked: nothing can take it in between
        return session, [a for c in (*eps, *bus.connect) for a in ("--bus-connect", c)]
    return open_session(bus, identity="supervisor"), []
