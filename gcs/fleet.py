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
import logging
import math
import os
import shutil
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from gcs import config as config_mod
from gcs import model, report
from gcs.addressing import POOL_MAX_VEHICLES, vehicle_sysid
from gcs.config import ScenarioConfig
from gcs.errors import GcsError, InputError, LinkError, WaitTimeoutError
from gcs.formation.cache import cached_design
from gcs.formation.gains import GainDesign
from gcs.link import signing
from gcs.link.linkset import LinkSet
from gcs.link.tlog import TlogWriter, close_all
from gcs.link.transport import UdpHubs
from gcs.link.vehicle import VehicleLink
from gcs.live.loop import SupervisorLoop
from gcs.live.pools import PoolStepper, SimPools, SimProcess, lockstep_physics_hz
from gcs.live.records import HealthRow
from gcs.live.supervisor import Supervisor
from gcs.mission import ASSEMBLE, RENDEZVOUS
from gcs.planning.dubins import Path
from gcs.planning.reference import Reference
from gcs.runfolder import RunFolder

log = logging.getLogger("gcs.fleet")

MAX_AGENTS_PER_PROCESS = 25  # the default's cap: a process ticks its agents back to back


def default_agents_per_process(n: int, cores: int | None = None) -> int:
    """Agents per ``gcs agent`` process so the fleet runs in as many processes as there are
    cores (more processes than that only waste context switches on a shared machine), at most
    :data:`MAX_AGENTS_PER_PROCESS`: a process ticks its agents one after the other, and 250
    agents at 20 Hz in two processes of 125 were 90 % late where ten of 25 were 3-5 % late
    (``bench/bench_distributed.py``, docs/results.md)."""
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    c = cores or 1
    return max(1, min(math.ceil(n / c), MAX_AGENTS_PER_PROCESS))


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
        *,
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
        if lockstep and (not sim or external_agents):
            raise InputError(
                "lockstep: expected a run on a simulated pool with its agents here (sim=True, no "
                f"external agents), got sim={sim}, external_agents={external_agents}"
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
            sim_table = {"cmd_ttl_s": ttl, **cfg.sim.table(), **(sim_table or {})}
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
        if distributed and lockstep:
            assert proc is not None
            return cls._distributed_lockstep(cfg, d, out, proc, addrs, physics_hz)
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
        folder = RunFolder(out)
        tlog = TlogWriter(folder.flight_tlog())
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
                group_tlog = TlogWriter(folder.flight_tlog(g // POOL_MAX_VEHICLES + 1))
                for lk in vl[g : g + POOL_MAX_VEHICLES]:
                    lk.tlog = group_tlog
            links = LinkSet(vl, tlog=tlog, forward_url=live.forward)
            if lockstep:
                assert proc is not None
                stepper = PoolStepper(proc.control_ports, physics_hz)
            truth = proc.true_states if lockstep and proc is not None else None
            sup = Supervisor(cfg, d, links, speedup=run_speedup, stepper=stepper, truth=truth)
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
        from gcs.distributed.processes import AgentProcesses, supervisor_session, write_resolved
        from gcs.distributed.supervisor import DistributedSupervisor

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
                resolved = RunFolder(out).agents_dir / "resolved.pickle"  # overrides reach the agents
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

    @classmethod
    def _distributed_lockstep(
        cls,
        cfg: ScenarioConfig,
        d: GainDesign,
        out: FsPath,
        proc: SimPools,
        addrs: list[str],
        physics_hz: float,
    ) -> Fleet:
        """Every agent in this process on the pool's clock (:mod:`gcs.distributed.lockstep`)."""
        from gcs.bus.zenoh import open_session
        from gcs.distributed.lockstep import LockstepSupervisor

        if cfg.formation.n > POOL_MAX_VEHICLES:
            proc.stop()
            raise InputError(
                f"distributed: expected at most {POOL_MAX_VEHICLES} agents, got {cfg.formation.n}"
            )
        session = stepper = sup = None
        try:
            stepper = PoolStepper(proc.control_ports, physics_hz)
            session = open_session(cfg.bus, identity="lockstep")
            tlog = RunFolder(out).agent_tlog(1, cfg.formation.n)
            tlog.parent.mkdir(parents=True, exist_ok=True)
            sup = LockstepSupervisor(cfg, d, session, cfg.bus, stepper, addrs, tlog)
            sup.publish("standby")
            fleet = cls(cfg, d, None, sup, out, proc)
            fleet.session, fleet.distributed, fleet.stepper = session, True, stepper
            sup.connect()
        except BaseException:
            if sup is not None:
                sup.close()
            if stepper is not None:
                stepper.close()
            if session is not None:
                session.close()
            proc.stop()
            raise
        return fleet

    # ------------------------------------------------------------------ operator verbs

    def arm(self) -> None:
        """Telemetry rates, GUIDED and arm on every vehicle (a refusal names the vehicle and why).
        A law faster than the vehicles answer (``gcs check``'s ``loop_gain``, with an
        ArduPlane's own ``RLL2SRV_TCONST``) is said as an event."""
        self.supervisor.prepare()
        self.cfg = self.supervisor.mission.cfg  # with the obstacles of the vehicles' fences
        from gcs.preflight import loop_gain

        com = getattr(self.supervisor, "commander", None)
        lim = None if com is None else com.limits
        f = loop_gain(self.cfg, self.design, None if lim is None else lim.roll_tau_s)
        if not f.ok:
            log.warning("law: %s", f.problem)
            self.supervisor.event(f"law: {f.problem}")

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
            m.reference = Reference(path, m.path_speed_mps(), sup.mission_time())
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

    def health(self) -> dict[int, HealthRow]:
        """Per vehicle: its health row, the same in both modes (distributed, ``report`` holds
        the agent's own last health report)."""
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
            completed=m.arrived_in_shape,
            seed=self.cfg.initial.seed,
            arrival_error_m=m.arrival_error_m,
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
            "tlog": str(RunFolder(self.out_dir).flight_tlog()),
        }
        m["phase_unreachable"] = sup.mission.unreachable
        m["safety_interventions"] = sup.safety_interventions()  # ticks the filter changed, per vehicle
        m["assembled_tolerance_m"] = sup.mission.assembled_tol_m
        filt = getattr(sup, "filter", None)
        check = getattr(sup, "truth_check", None)
        m["state_filter"] = {
            "kind": self.cfg.filter.kind,
            "samples": filt.samples if filt is not None else None,
            "airspeeds": filt.airspeeds if filt is not None else None,  # VFR_HUD airspeeds fused
            "restarts": int(filt.f.restarts.sum()) if filt is not None else None,
            "error_against_truth": check.metrics() if check is not None else None,
            # the largest position sigma the phase criteria last judged by (the agents' own
            # filters in distributed mode, from their health reports)
            "pos_sigma_max_m": _nanmax(sup.mission.pos_sigma_m),
        }
        if self.distributed:
            m["mode"] = "live-distributed"
            m["agents_per_process"] = self.agents.per_process if self.agents is not None else None
            m["tlog"] = str(RunFolder(self.out_dir).agents_dir)
            m.update(sup.neighbour_metrics())
        return m

    def write_report(
        self, compare_model: bool = True, figures_png: bool = True, interrupted: str | None = None
    ) -> dict[str, Any]:
        """metrics.json (model keys + live keys + the model run's difference), report.md, figures,
        run.npz, mission.json and a copy of the scenario, in the run folder (each written once).
        ``figures_png=False``: no PNG figures (a script's or a test's run that only reads the
        metrics; ``gcs report RUN_DIR`` draws them later). ``interrupted``: the signal that
        ended the run early (``"SIGINT"``, ``"SIGTERM"``); metrics.json then says
        ``"interrupted": true`` and which."""

        def live(m: dict[str, Any]) -> str:
            m.update(self.live_metrics())
            m["interrupted"] = interrupted is not None
            m["interrupted_by"] = interrupted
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
                "interrupted_by": interrupted,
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
                if self.stepper is None:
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


def _nanmax(a: np.ndarray | None) -> float | None:
    """The largest finite entry of ``a``, rounded (None: none)."""
    if a is None or not np.isfinite(a).any():
        return None
    return round(float(np.nanmax(a)), 4)
