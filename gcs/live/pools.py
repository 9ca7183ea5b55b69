"""The simulated vehicle pools a run starts and drives: ``gcs-sim`` launched as subprocesses on
free loopback ports (:class:`SimProcess`, :class:`SimPools`), their control port
(:class:`PoolClient`) and the lockstep stepper that advances them (:class:`PoolStepper`)."""

from __future__ import annotations

import json
import logging
import math
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import tomli_w
from numpy.typing import NDArray

from gcs import model
from gcs.addressing import POOL_MAX_VEHICLES, vehicle_sysid
from gcs.config import ScenarioConfig
from gcs.errors import InputError, LinkError, ProcessError
from gcs.link.frames import planar_to_ned
from gcs.live.loop import VirtualClock
from gcs.runfolder import RunFolder
from sim.procs import parent_watch

log = logging.getLogger("gcs.fleet")
log = logging.getLogger("gcs.live.pools")

LOCKSTEP_PHYSICS_HZ = 50.0  # at least this physics rate, a whole number of steps per control period


def lockstep_physics_hz(rate_hz: float) -> float:
    """The pool's physics rate for a lockstep run: a whole multiple of the control rate, at
    least :data:`LOCKSTEP_PHYSICS_HZ` (20 Hz control -> 60 Hz physics, 3 steps a tick)."""
    return rate_hz * max(1, math.ceil(LOCKSTEP_PHYSICS_HZ / rate_hz - 1e-9))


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


TRUTH_BATCH = 40  # vehicles per stats request: their summaries fit one datagram


@dataclass(frozen=True)
class TrueStates:
    """The pools' own states of their vehicles (vehicle seconds, NED), one row per agent."""

    t_s: NDArray[np.float64]
    north_m: NDArray[np.float64]
    east_m: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]
    wind_n_mps: NDArray[np.float64]  # ground velocity minus air velocity (gusts included)
    wind_e_mps: NDArray[np.float64]

    def closest_m(self, k: int) -> tuple[float, float]:
        """How close vehicle ``k`` (1-based, agent order) is to any other now, and the closest
        pair among the others (inf: nobody)."""
        q = np.column_stack([self.north_m, self.east_m])
        d = np.linalg.norm(q[:, None] - q[None], axis=-1)
        np.fill_diagonal(d, math.inf)
        rest = np.delete(np.delete(d, k - 1, 0), k - 1, 1)
        return float(d[k - 1].min(initial=math.inf)), float(rest.min(initial=math.inf))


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
        doc: dict[str, Any] = {
            "limits": {
                "v_min_mps": lim.v_min_mps,
                "v_max_mps": lim.v_max_mps,
                "omega_max_radps": lim.omega_max_radps,
            }
        }
        if sim_table:
            doc["sim"] = dict(sim_table)
        limits.write_text(tomli_w.dumps(doc), encoding="utf-8")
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
        self.log_path = log_path if log_path is not None else RunFolder(workdir).pool_log()
        with self.log_path.open("a", encoding="utf-8") as err:
            self.proc = subprocess.Popen(
                args, stdout=subprocess.PIPE, stderr=err, text=True, preexec_fn=parent_watch()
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
                log = None if log_dir is None else RunFolder(log_dir).pool_log(i)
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

    def true_states(self) -> TrueStates:
        """Every vehicle's true state now (the pools' control port ``stats``: what the vehicle
        is, not what it sends), in agent order; a lockstep run asks between steps."""
        rows: list[dict[str, Any]] = []
        for p in self.pools:
            ctl = PoolClient(p.control_port)
            try:
                ids = [vehicle_sysid(a) for a in p.agents]
                for k in range(0, len(ids), TRUTH_BATCH):  # a reply is one datagram
                    rows += ctl.request({"cmd": "stats", "ids": ids[k : k + TRUTH_BATCH]})["vehicles"]
            finally:
                ctl.close()
        keys = ("t_s", "north_m", "east_m", "yaw_rad", "v_mps")
        t, north, east, yaw, v = (np.array([r[k] for r in rows], dtype=float) for k in keys)
        gv = np.array([r["ground_velocity_mps"][:2] for r in rows], dtype=float).reshape(-1, 2)
        return TrueStates(t, north, east, yaw, gv[:, 0] - v * np.cos(yaw), gv[:, 1] - v * np.sin(yaw))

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
