"""The Python API for operator scripts, and what ``gcs run`` is built on.

```python
from gcs.fleet import Fleet

with Fleet.connect("configs/paper-example1-16.toml", sim=True) as fleet:
    fleet.arm()
    fleet.assemble(timeout_s=300)
    fleet.fly()
    print(fleet.health())
# leaving the block always sends every vehicle a LOITER, closes the links, stops the pool
```
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from gcs import config as config_mod
from gcs import model, report
from gcs.config import ScenarioConfig
from gcs.errors import GcsError, InputError, LinkError, ProcessError, WaitTimeoutError
from gcs.formation.cache import cached_design
from gcs.formation.gains import GainDesign
from gcs.link import signing
from gcs.link.frames import planar_to_ned
from gcs.link.ids import POOL_MAX_VEHICLES, vehicle_sysid
from gcs.link.linkset import LinkSet
from gcs.link.tlog import TlogWriter, close_all
from gcs.link.transport import UdpHubs
from gcs.link.vehicle import VehicleLink
from gcs.live.loop import SupervisorLoop, VirtualClock
from gcs.live.procs import die_with_parent
from gcs.live.supervisor import Supervisor
from gcs.mission import ASSEMBLE, DONE, RENDEZVOUS
from gcs.planning.dubins import Path
from gcs.planning.reference import Reference

log = logging.getLogger("gcs.fleet")

LOCKSTEP_PHYSICS_HZ = 50.0  # at least this physics rate, a whole number of steps per control period


def lockstep_physics_hz(rate_hz: float) -> float:
    """The pool's physics rate for a lockstep run: a whole multiple of the control rate, at
    least :data:`LOCKSTEP_PHYSICS_HZ` (20 Hz control -> 60 Hz physics, 3 steps a tick)."""
    return rate_hz * max(1, math.ceil(LOCKSTEP_PHYSICS_HZ / rate_hz - 1e-9))


MAX_AGENTS_PER_PROCESS = 25  # the default's cap: a process ticks its agents back to back


def default_agents_per_process(n: int, cores: int | None = None) -> int:
    """Agents per ``gcs agent`` process so the fleet runs in as many processes as there are
    cores (more processes than that only waste context switches on a shared machine), at most
    :data:`MAX_AGENTS_PER_PROCESS`: a process ticks its agents one after the other, and 250
    agents at 20 Hz in two processes of 125 were 90 % late where ten of 25 were 3-5 % late
    (``bench/bench_distributed.py``, docs/results.md, "Session 16")."""
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    c = cores or 1
    return max(1, min(math.ceil(n / c), MAX_AGENTS_PER_PROCESS))


class PoolClient:
    """Requests to a ``gcs-sim`` control port (JSON over loopback UDP), each answered or a
    :class:`LinkError` after ``timeout_s``."""

    def __init__(self, control_port: int, timeout_s: float = 10.0) -> None:
        self.timeout_s = timeout_s
        self.addr = ("127.0.0.1", control_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(timeout_s)
        self._rid = 0

    def request(self, req: dict[str, Any]) -> dict[str, Any]:
        return self.answer(req, self.ask(req))

    def ask(self, req: dict[str, Any]) -> int:
        """Send ``req``; returns its request id for :meth:`answer`."""
        self._rid += 1
        self.sock.sendto(json.dumps({**req, "rid": self._rid}).encode(), self.addr)
        return self._rid

    def answer(self, req: dict[str, Any], rid: int) -> dict[str, Any]:
        """The pool's answer to request ``rid`` (``req`` names it in errors)."""
        t_end = time.monotonic() + self.timeout_s
        while True:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                data = b""
            if not data or time.monotonic() > t_end:
                raise LinkError(
                    f"pool control: expected the pool's answer to {req.get('cmd')!r} within "
                    f"{self.timeout_s:g} s, got none"
                )
            reply = json.loads(data)
            if reply.get("rid") == rid:
                if not reply.get("ok"):
                    why = reply.get("error")
                    raise LinkError(f"pool control: the pool refused {req.get('cmd')!r}: {why}")
                return reply

    def close(self) -> None:
        self.sock.close()


class PoolStepper:
    """Steps lockstep ``gcs-sim`` pools through their control ports, all pools each step (the
    request goes to every pool before any answer is read, so the pools step side by side);
    the run's clock is the pools' simulated time, which they share."""

    def __init__(self, control_ports: int | list[int], physics_hz: float, timeout_s: float = 10.0) -> None:
        ports = [control_ports] if isinstance(control_ports, int) else list(control_ports)
        self.clients = [PoolClient(p, timeout_s) for p in ports]
        self.physics_hz = physics_hz
        t = {float(c.request({"cmd": "ping"})["t_s"]) for c in self.clients}
        if len(t) != 1:
            self.close()
            raise InputError(f"lockstep: expected pools at one simulated time, got {sorted(t)}")
        self.clock = VirtualClock(t.pop())

    def step(self, dt_s: float) -> dict[tuple[str, int], int]:
        n = round(dt_s * self.physics_hz)
        if n < 1 or abs(n - dt_s * self.physics_hz) > 1e-6:
            raise InputError(
                f"lockstep: expected a step that is a whole number of physics ticks "
                f"(1 / {self.physics_hz:g} s), got {dt_s!r} s"
            )
        req = {"cmd": "step", "n": n}
        rids = [c.ask(req) for c in self.clients]
        sent: dict[tuple[str, int], int] = {}
        for c, rid in zip(self.clients, rids, strict=True):
            reply = c.answer(req, rid)
            self.clock.t_s = float(reply["t_s"])
            for h, p, k in reply.get("sent", []):
                sent[(h, int(p))] = sent.get((h, int(p)), 0) + int(k)
        return sent

    def close(self) -> None:
        for c in self.clients:
            c.close()


class SimProcess:
    """``gcs-sim`` as a subprocess on free loopback ports, started with the scenario's limits and
    initial states (the same ones a model run of the config starts from)."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        workdir: FsPath,
        speedup: float,
        extra: tuple[str, ...] = (),
        sim_table: dict[str, Any] | None = None,
        log_path: FsPath | None = None,
        agents: range | None = None,
    ) -> None:
        """``log_path``: where the pool's log goes (default ``workdir/pool.log``); ``agents``:
        the fleet's agents (1-based) this pool flies, default all (at most 250: system ids
        :func:`vehicle_sysid` of each)."""
        n = cfg.formation.n
        self.agents = range(1, n + 1) if agents is None else agents
        a = self.agents
        if not (len(a) <= POOL_MAX_VEHICLES and a.start >= 1 and a.stop <= n + 1):
            raise InputError(f"agents: expected at most {POOL_MAX_VEHICLES} of 1..{n} per pool, got {a}")
        q, psi = model.initial_states(cfg)
        sel = np.arange(self.agents.start - 1, self.agents.stop - 1)
        north, east, yaw = planar_to_ned(q[sel, 0], q[sel, 1], psi[sel])
        init = workdir / f"initial_states-{self.agents.start}.json"
        init.write_text(
            json.dumps(
                [
                    {"north_m": float(n), "east_m": float(e), "yaw_deg": math.degrees(float(y))}
                    for n, e, y in zip(north, east, yaw, strict=True)
                ]
            )
        )
        limits = workdir / f"sim_limits-{self.agents.start}.toml"
        lim = cfg.law
        text = (
            f"[limits]\nv_min_mps = {lim.v_min_mps!r}\nv_max_mps = {lim.v_max_mps!r}\n"
            f"omega_max_radps = {lim.omega_max_radps!r}\n"
        )
        if sim_table:
            text += "[sim]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in sim_table.items())
        limits.write_text(text)
        args = [
            sys.executable,
            "-m",
            "sim.cli",
            "--count",
            str(len(self.agents)),
            "--base-port",
            "0",
            "--control-port",
            "0",
            "--initial",
            str(init),
            "--config",
            str(limits),
            "--speedup",
            repr(speedup),
            *extra,
        ]
        if cfg.live.signing_passphrase:
            args += ["--sign-passphrase", cfg.live.signing_passphrase]
        # the pool's log goes to a file: a pipe nobody reads fills up and stops the pool
        self.log_path = log_path if log_path is not None else workdir / "pool.log"
        with self.log_path.open("a", encoding="utf-8") as err:
            self.proc = subprocess.Popen(
                args, stdout=subprocess.PIPE, stderr=err, text=True, preexec_fn=die_with_parent
            )
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        if not line:
            self.stop()
            err_text = self.log_path.read_text(encoding="utf-8", errors="replace")
            raise ProcessError(f"--sim: the vehicle pool did not start: {err_text.strip()[-300:]}")
        ready = json.loads(line)
        self.ports: dict[int, int] = {int(k): int(v) for k, v in ready["vehicles"].items()}
        self.control_port = int(ready["control"])
        self.speedup = speedup

    def urls(self) -> list[str]:
        """One link URL per vehicle, in the order of the pool's agents."""
        return [f"udpout:127.0.0.1:{self.ports[vehicle_sysid(a)]}" for a in self.agents]

    def set_faults(self, faults: dict[str, dict[str, Any]]) -> None:
        """The same radio faults on every vehicle (see :meth:`Fleet.connect`); a refusal stops
        the pool and names what it refused."""
        bad = sorted(set(faults) - {"up", "down"})
        if bad:
            self.stop()
            raise InputError(f"link_faults.{bad[0]}: expected 'down' (telemetry) or 'up' (commands)")
        ctl = PoolClient(self.control_port)
        try:
            for a in self.agents:  # seeded by agent: the same faults whichever pool flies it
                ctl.request(
                    {
                        "cmd": "faults",
                        "id": vehicle_sysid(a),
                        "seed": a,
                        "up": faults.get("up"),
                        "down": faults.get("down"),
                    }
                )
        except LinkError:
            self.stop()
            raise
        finally:
            ctl.close()

    def set_speedup(self, speedup: float) -> None:
        """The pool's speed-up from now on (its vehicles fly on in their own time)."""
        ctl = PoolClient(self.control_port, timeout_s=1.0)
        try:
            self.speedup = float(ctl.request({"cmd": "set_speedup", "speedup": speedup})["speedup"])
        finally:
            ctl.close()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


class SimPools:
    """The simulated fleet: one ``gcs-sim`` per 250 vehicles (a pool's system ids are 1..250),
    agent ``k`` in pool ``(k - 1) // 250`` with system id :func:`vehicle_sysid` ``(k)``. Each
    pool writes its own log (``pool.log``, then ``pool-2.log``, ...)."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        workdir: FsPath,
        speedup: float,
        extra: tuple[str, ...] = (),
        sim_table: dict[str, Any] | None = None,
        log_dir: FsPath | None = None,
    ) -> None:
        n = cfg.formation.n
        self.pools: list[SimProcess] = []
        try:
            for i, a in enumerate(range(1, n + 1, POOL_MAX_VEHICLES)):
                agents = range(a, min(n, a + POOL_MAX_VEHICLES - 1) + 1)
                log = None if log_dir is None else log_dir / ("pool.log" if i == 0 else f"pool-{i + 1}.log")
                self.pools.append(SimProcess(cfg, workdir, speedup, extra, sim_table, log, agents))
        except BaseException:
            self.stop()
            raise
        self.speedup = speedup

    def _one(self, what: str) -> SimProcess:
        if len(self.pools) != 1:
            raise InputError(f"{what}: expected a fleet in one pool, got {len(self.pools)} (use .pools)")
        return self.pools[0]

    @property
    def control_port(self) -> int:
        """The pool's control port (a fleet in one pool; else each of :attr:`pools` has its own)."""
        return self._one("control_port").control_port

    @property
    def proc(self) -> subprocess.Popen[str]:
        """The pool's process (a fleet in one pool)."""
        return self._one("proc").proc

    @property
    def ports(self) -> dict[int, int]:
        """The pool's vehicle ports by system id (a fleet in one pool)."""
        return self._one("ports").ports

    @property
    def control_ports(self) -> list[int]:
        return [p.control_port for p in self.pools]

    def pool_of(self, agent: int) -> tuple[SimProcess, int]:
        """The pool flying agent ``agent`` (1-based) and the vehicle's system id in it."""
        return self.pools[(agent - 1) // POOL_MAX_VEHICLES], vehicle_sysid(agent)

    def urls(self) -> list[str]:
        """One link URL per agent, in agent order."""
        return [u for p in self.pools for u in p.urls()]

    def set_faults(self, faults: dict[str, dict[str, Any]]) -> None:
        try:
            for p in self.pools:
                p.set_faults(faults)
        except (InputError, LinkError):
            self.stop()
            raise

    def set_speedup(self, speedup: float) -> None:
        """Every pool's speed-up (asked again as a whole if one does not answer: it is idempotent)."""
        for p in self.pools:
            p.set_speedup(speedup)
        self.speedup = speedup

    def stop(self) -> None:
        for p in self.pools:
            p.stop()


class Fleet:
    """A connected formation: links, supervisor, optional simulated pool, recorded run."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        design: GainDesign,
        links: LinkSet | None,
        supervisor: SupervisorLoop,
        out_dir: FsPath,
        sim: SimPools | None,
    ) -> None:
        """``links`` is None in distributed mode (the agents hold the vehicle links)."""
        self.cfg = cfg
        self.design = design
        self.links = links
        self.supervisor = supervisor
        self.out_dir = out_dir
        self.sim = sim
        if sim is not None and supervisor.stepper is None:  # a real-time pool of ours: its pace is ours
            supervisor.pool_speedup = sim.set_speedup
        self.started_wall = time.time()
        self._closed = False
        self.distributed = False
        self.agents: Any = None  # distributed mode: the agent processes we started (None: external)
        self.session: Any = None  # distributed mode: the supervisor's Zenoh session
        self.stepper: PoolStepper | None = None  # lockstep runs: what advances the pool

    @classmethod
    def connect(
        cls,
        config: str | FsPath | ScenarioConfig,
        sim: bool = False,
        out_dir: str | FsPath | None = None,
        rate_hz: float | None = None,
        speedup: float | None = None,
        urls: list[str] | None = None,
        forward: str | None = None,
        sim_args: tuple[str, ...] = (),
        sim_table: dict[str, Any] | None = None,
        design: GainDesign | None = None,
        distributed: bool = False,
        agents_per_process: int | None = None,
        agent_args: tuple[str, ...] = (),
        external_agents: bool = False,
        lockstep: bool = False,
        link_faults: dict[str, dict[str, Any]] | None = None,
    ) -> Fleet:
        """Design the gains, start the pool (``sim=True``), open one link per agent, wait for
        every heartbeat. The run folder receives the tlog, the recorded data and the report.

        ``distributed``: instead of links, start one ``gcs agent`` per vehicle
        (``agents_per_process`` per process; default ``[live] agents_per_process``, else the
        fleet spread evenly over this machine's cores) and a supervisor that publishes the mission on
        the Zenoh bus and watches the agents' states; ``external_agents``: start none, the
        agents run elsewhere (other hosts, through Zenoh routers) and are waited for.

        ``lockstep`` (with ``sim``): the pool advances only when the supervisor steps it, one
        control period per tick, over the same sockets and code; the run is exact and the same
        on every machine (the clock is the pool's simulated time).

        ``link_faults`` (with ``sim``): the pool's fault injection on every vehicle's radio,
        ``{"down": {...}, "up": {...}}`` with the keys of ``gcs-sim``'s ``faults`` request
        (``latency_s``, ``jitter_s``, ``loss``, ... in vehicle seconds); ``down`` is telemetry,
        ``up`` commands. Seeded per vehicle, so a lockstep run stays exact."""
        if lockstep and (not sim or distributed or external_agents):
            raise InputError(
                "lockstep: expected a centralised run on a simulated pool (sim=True, not distributed), "
                f"got sim={sim}, distributed={distributed or external_agents}"
            )
        cfg = config if isinstance(config, ScenarioConfig) else config_mod.load(config)
        live = cfg.live
        if rate_hz is not None or speedup is not None or forward is not None:
            live = dataclasses.replace(
                live,
                rate_hz=rate_hz or live.rate_hz,
                telemetry_hz=rate_hz or live.telemetry_hz,
                speedup=speedup or live.speedup,
                forward=forward or live.forward,
            )
            cfg = dataclasses.replace(cfg, live=live)
        d = design or cached_design(
            cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation
        )
        out = (
            FsPath(out_dir)
            if out_dir
            else FsPath("runs") / (f"{cfg.name}-live-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}")
        )
        out.mkdir(parents=True, exist_ok=True)
        proc = None
        run_speedup = live.speedup if sim else (speedup if speedup is not None else 1.0)
        physics_hz = lockstep_physics_hz(live.rate_hz)
        if lockstep:
            run_speedup = 1.0
            sim_args = (*sim_args, "--lockstep", "--rate-hz", repr(physics_hz))
        if sim:
            # the pool's guided-command timeout: the config's, but never shorter in real time than
            # a desktop OS may deschedule a process; the bridge and the agents reason with it too
            ttl = max(live.command_ttl_s, live.min_command_ttl_real_s * run_speedup)
            sim_table = {"cmd_ttl_s": ttl, **(sim_table or {})}
            ttl = float(sim_table["cmd_ttl_s"])
            if ttl != live.command_ttl_s:
                live = dataclasses.replace(live, command_ttl_s=ttl)
                cfg = dataclasses.replace(cfg, live=live)
            work = FsPath(tempfile.mkdtemp(prefix="gcs-sim-"))
            try:
                proc = SimPools(cfg, work, run_speedup, sim_args, sim_table, log_dir=out)
                if link_faults:
                    proc.set_faults(link_faults)
            finally:
                shutil.rmtree(work, ignore_errors=True)
            addrs = proc.urls()
        else:
            addrs = list(urls) if urls else [live.vehicle_url(k) for k in range(1, cfg.formation.n + 1)]
        if distributed:
            return cls._distributed(
                cfg,
                d,
                out,
                proc,
                addrs,
                run_speedup,
                agents_per_process,
                rate_hz,
                agent_args,
                external_agents,
            )
        key = signing.passphrase_key(live.signing_passphrase) if live.signing_passphrase else None
        tlog = TlogWriter(out / "flight.tlog")
        links: LinkSet | None = None
        stepper = None
        vl: list[VehicleLink] = []
        try:
            hubs = UdpHubs.for_links(live.sockets)
            vl = [
                VehicleLink(
                    u, sysid=vehicle_sysid(k + 1), source_system=live.sysid, signing_key=key, hubs=hubs
                )
                for k, u in enumerate(addrs)
            ]
            # one tlog per group of 250 (a pool, a radio): its system ids are unique in it
            for g in range(POOL_MAX_VEHICLES, len(vl), POOL_MAX_VEHICLES):
                group_tlog = TlogWriter(out / f"flight-{g // POOL_MAX_VEHICLES + 1}.tlog")
                for lk in vl[g : g + POOL_MAX_VEHICLES]:
                    lk.tlog = group_tlog
            links = LinkSet(vl, tlog=tlog, forward_url=live.forward)
            if lockstep:
                assert proc is not None
                stepper = PoolStepper(proc.control_ports, physics_hz)
            sup = Supervisor(cfg, d, links, speedup=run_speedup, stepper=stepper)
            fleet = cls(cfg, d, links, sup, out, proc)
            fleet.stepper = stepper
            sup.connect()
        except BaseException:
            if stepper is not None:
                stepper.close()
            if links is not None:
                links.close()
            else:
                for lk in vl:
                    lk.close()
                close_all([tlog, *(lk.tlog for lk in vl)])
            if proc is not None:
                proc.stop()
            raise
        return fleet

    @classmethod
    def _distributed(
        cls,
        cfg: ScenarioConfig,
        d: GainDesign,
        out: FsPath,
        proc: SimPools | None,
        addrs: list[str],
        run_speedup: float,
        per_process: int | None,
        rate_hz: float | None,
        agent_args: tuple[str, ...],
        external: bool = False,
    ) -> Fleet:
        from gcs.distributed.supervisor import (
            AgentProcesses,
            DistributedSupervisor,
            supervisor_session,
            write_resolved,
        )

        if cfg.formation.n > POOL_MAX_VEHICLES:
            if proc is not None:
                proc.stop()
            raise InputError(
                f"distributed: expected at most {POOL_MAX_VEHICLES} agents (a state sample on the bus "
                f"carries the agent id in one byte), got {cfg.formation.n}; fly it centralised"
            )
        if per_process is None:
            per_process = cfg.live.agents_per_process or default_agents_per_process(cfg.formation.n)
        if not isinstance(per_process, int) or not 1 <= per_process <= cfg.formation.n:
            if proc is not None:
                proc.stop()
            raise InputError(
                f"agents_per_process: expected an integer in [1, {cfg.formation.n}], got {per_process!r}"
            )
        session = agents = sup = None
        try:
            session, bus_args = supervisor_session(cfg.bus)
            sup = DistributedSupervisor(cfg, d, session, cfg.bus, speedup=run_speedup)
            sup.publish("standby")
            extra = (*(("--rate-hz", repr(rate_hz)) if rate_hz else ()), *agent_args)
            if not external:
                resolved = out / "agents" / "resolved.pickle"  # overrides reach the agents
                write_resolved(resolved, cfg)
                extra = ("--resolved", str(resolved), *extra)
                agents = AgentProcesses(
                    cfg.source or "-", addrs, bus_args, run_speedup, out, per_process, extra
                )
            fleet = cls(cfg, d, None, sup, out, proc)
            fleet.agents, fleet.session, fleet.distributed = agents, session, True
            sup.connect()
        except BaseException:
            if agents is not None:
                agents.stop()
            if sup is not None:
                sup.close()
            if session is not None:
                session.close()
            if proc is not None:
                proc.stop()
            raise
        return fleet

    # ------------------------------------------------------------------ operator verbs

    def arm(self) -> None:
        """Telemetry rates, GUIDED and arm on every vehicle (a refusal names the vehicle and why)."""
        self.supervisor.prepare()

    def assemble(self, timeout_s: float | None = None, **kw: Any) -> float:
        """Fly the rendezvous (if configured) and formation control until the formation is
        within tolerance; returns the mission time."""
        sup = self.supervisor
        limit = self.cfg.assembly.timeout_s if timeout_s is None else timeout_s
        sup.run(until=lambda s: s.phase not in (RENDEZVOUS, ASSEMBLE), max_time_s=limit, **kw)
        if sup.phase in (RENDEZVOUS, ASSEMBLE):
            raise WaitTimeoutError(
                f"assemble: expected the formation within tolerance in {limit:g} s, got errors "
                f"{self._errors()} after {sup.mission_time():.1f} s"
            )
        return sup.mission_time()

    def _errors(self) -> str:
        q, psi, active = self.supervisor.observe()
        d, h = self.supervisor.mission.errors(
            np.nan_to_num(q), np.nan_to_num(psi), self.supervisor.mission.p0, active
        )
        return f"distance {d:.2f} m, heading {math.degrees(h):.2f} deg"

    def fly(self, path: Path | None = None, **kw: Any) -> str:
        """Fly the planned path to the end (or ``path``, a :class:`~gcs.planning.dubins.Path`, from now)."""
        sup = self.supervisor
        if path is not None:
            m = sup.mission
            if m.offsets_m is None:
                raise GcsError("fly: expected an assembled formation before a path is given, got none yet")
            m.reference = Reference(path, self.cfg.law.c_mps, sup.mission_time())
            m.phase = "path"
            sup.publish_path()
        return sup.run(**kw)

    def set_speedup(self, speedup: float) -> None:
        """Fly the simulated pool at ``speedup`` from now on (``--sim`` in real time); the
        agents follow through a new mission version. ``[live] pace = "adaptive"`` does this by
        itself when the loops run late."""
        self.supervisor.set_speedup(speedup)

    def pause(self) -> None:
        self.supervisor.pause()

    def resume(self) -> None:
        self.supervisor.resume()

    def abort(self) -> list[str]:
        return self.supervisor.abort()

    def hold(self) -> None:
        self.supervisor.hold()

    def states(self) -> dict[int, dict[str, Any]]:
        """Each vehicle's planar state, mode and whether it flies the formation."""
        return self.supervisor.states()

    def health(self) -> dict[int, Any]:
        """Per vehicle: its link health (centralised) or its agent's last health report (distributed)."""
        return self.supervisor.health()

    # ------------------------------------------------------------------ results

    def result(self) -> model.RunResult:
        sup = self.supervisor
        m = sup.mission
        if not sup.traj.t_s:
            raise GcsError("report: expected at least one control tick, got none")
        return model.RunResult(
            cfg=self.cfg,
            design=self.design,
            data=sup.traj.arrays() | model.mission_arrays(m),
            assembly_time_s=m.assembly_time_s,
            path=m.reference.path if m.reference else None,
            offsets_m=m.offsets_m,
            plan_method=m.plan.method if m.plan else None,
            plan_time_s=m.plan_time_s,
            anchor_offset_m=m.anchor_offset_m,
            completed=m.phase == DONE,
            seed=self.cfg.initial.seed,
        )

    def live_metrics(self) -> dict[str, Any]:
        sup = self.supervisor
        st = sup.stats
        losses = sup.link_losses()
        m = {
            "mode": "live",
            "vehicles": self.cfg.formation.n,
            "control_rate_hz": self.cfg.live.rate_hz,
            "speedup": sup.speedup,
            "ticks": st.ticks,
            "late_ticks": st.late_ticks,
            "late_tick_fraction": st.late_ticks / max(st.ticks, 1),
            "max_late_ms": 1e3 * st.max_late_s,
            "tick_cost_ms": {
                "receive": 1e3 * st.receive_s / max(st.ticks, 1),
                "law": 1e3 * st.law_s / max(st.ticks, 1),
                "send": 1e3 * st.send_s / max(st.ticks, 1),
            },
            "link_loss_max": max(losses) if losses else 0.0,
            "link_loss_per_vehicle": {str(k + 1): v for k, v in enumerate(losses)},
            "excluded_events": st.downs,
            "rejoin_events": st.rejoins,
            "final_state": sup.state,
            **sup.loop_metrics(),
            "events": [{"t_s": t, "event": e} for t, e in st.events],
            "tlog": str(self.out_dir / "flight.tlog"),
        }
        if self.distributed:
            m["mode"] = "live-distributed"
            m["agents_per_process"] = self.agents.per_process if self.agents is not None else None
            m["tlog"] = str(self.out_dir / "agents")
            m.update(sup.neighbour_metrics())
        return m

    def write_report(self, compare_model: bool = True, figures_png: bool = True) -> dict[str, Any]:
        """metrics.json (model keys + live keys + the model run's difference), report.md, figures,
        run.npz, mission.json and a copy of the scenario, in the run folder (each written once).
        ``figures_png=False``: no PNG figures (a script's or a test's run that only reads the
        metrics; ``gcs report RUN_DIR`` draws them later)."""

        def live(m: dict[str, Any]) -> str:
            m.update(self.live_metrics())
            if compare_model:
                mr = report.metrics(model.run(self.cfg, self.design))
                keys = (
                    "assembly_time_s",
                    "final_distance_error_max_m",
                    "final_heading_error_max_deg",
                    "waypoint_error_max_m",
                    "min_interagent_distance_m",
                    "min_obstacle_clearance_m",
                    "path_length_m",
                )
                m["model"] = {k: mr.get(k) for k in keys}
                m["live_minus_model"] = {
                    k: (m[k] - mr[k])
                    if isinstance(m.get(k), float) and isinstance(mr.get(k), float)
                    else None
                    for k in keys
                }
            return report.live_markdown(m)

        return report.write(
            self.result(),
            self.out_dir,
            extend=live,
            mission_extra={
                "vehicle_time_at_start_s": self.supervisor.vehicle_t0_s,
                "speedup": self.supervisor.speedup,
            },
            figures_png=figures_png,
        )

    def close(self) -> None:
        """Loiter every vehicle (a clean stop's last command), close links and the tlog, stop the pool."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.supervisor.state in ("idle", "flying", "paused", "done"):
                self.supervisor.hold()
        except (OSError, GcsError) as exc:
            log.warning("final LOITER not sent: %s", exc)
        finally:
            if self.links is not None:
                self.links.close()
            if self.stepper is not None:
                self.stepper.close()
            if self.distributed:
                time.sleep(0.2)  # the hold reaches every agent before they stop
                if self.agents is not None:
                    self.agents.stop()
                self.supervisor.close()
                self.session.close()
            if self.sim is not None:
                self.sim.stop()

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["Fleet", "LinkError", "SimPools", "SimProcess"]
