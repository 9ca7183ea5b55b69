"""Distributed mode: agents' own law over Zenoh equals the centralised step; agent processes
flying live survive kills, stops and restarts; the supervisor's mission versions drive them."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from simtools import wait_for

from gcs import config, model
from gcs.bus.endpoints import bound_endpoints
from gcs.bus.mission import MissionMessage, decode_mission, gain_rows, offsets_dict
from gcs.bus.zenoh import AgentState, BusConfig, NeighbourTable, StatePublisher, open_session
from gcs.distributed.law import AgentLaw, LawTerms, MissionClock, law_commands, predicted_position
from gcs.errors import GcsError, InputError
from gcs.fleet import Fleet
from gcs.formation.gains import design
from gcs.formation.shapes import slot_shift_m
from gcs.link.estimators import VehicleClock
from gcs.mission import PATH, Mission
from gcs.planning.reference import Reference
from gcs.predict import MAX_PREDICT_S

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="module")
def example1_on_path():
    """Example 1 flown in the model until shortly after the switch to the path, and the mission
    message the supervisor would publish then."""
    cfg = config.load(CONFIGS / "paper-example1-16.toml")
    cfg = dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, enabled=True))
    d = design(cfg.formation, "sdp", 1.0)
    m = Mission(cfg, d)
    q, psi = model.initial_states(cfg)
    t = 0.0
    while m.phase != PATH or t < m.assembly_time_s + 30.0:
        cmd = m.step(t, q, psi)
        q, psi = model.unicycle_step(q, psi, cmd.v_mps, cmd.omega_radps, cfg.dt_s)
        t += cfg.dt_s
    msg = MissionMessage(
        4,
        "f",
        "path",
        cfg.law,
        tuple(m.p0),
        gain_rows(m.graph),
        m.reference.path,
        m.reference.t0_s,
        offsets_dict(m.offsets_m),
        True,
        cfg.tracking.lookahead_m,
        t,
        time.time(),
        1.0,
    )
    return cfg, d, m, msg, q, psi, t


def _commands_over_zenoh(msg, laws, q, psi, t, absent):
    """Every present agent's command from its own session, table and law; one session per agent."""
    bus = BusConfig(fleet=f"eq{os.getpid()}{len(absent)}", listen=("tcp/127.0.0.1:0",), lease_ms=1000)
    hub = open_session(bus)
    hub_ep = bound_endpoints(hub)
    sessions, pubs, tables = [], [], {}
    try:
        for k, row in msg.rows.items():
            s = open_session(bus, listen=["tcp/127.0.0.1:0"], connect=hub_ep)
            sessions.append(s)
            tables[k] = NeighbourTable(s, bus, k, row.neighbours)
            if k not in absent:
                pubs.append((k, StatePublisher(s, bus, k)))
        want = {k: sorted(set(r.neighbours) - set(absent)) for k, r in msg.rows.items()}

        def all_there() -> bool:
            for k, pb in pubs:
                pb.publish(
                    float(q[k - 1, 0]),
                    float(q[k - 1, 1]),
                    float(psi[k - 1]),
                    8.0,
                    t_mission_s=t,
                )
            return all(sorted(tables[k].present()) == want[k] for k in msg.rows)

        assert wait_for(all_there, 10.0, 0.02)
        out = {}
        # where the formation is (an absent neighbour's slot), as a process finds it from its
        # fleet table: every present vehicle against its slot
        here = [k for k in msg.rows if k not in absent]
        slots = np.array([msg.offsets_m[k] for k in here]) if msg.offsets_m else np.zeros((0, 2))
        sx, sy = slot_shift_m(slots, q[np.array(here) - 1], np.ones(len(here), dtype=bool))
        for k, _ in pubs:
            # every sample refers to the moment its publisher took it: carried 0 s forward
            nb = {j: predicted_position(s, s.t_send_s, 1.0) for j, s in tables[k].present().items()}
            own = (float(q[k - 1, 0]), float(q[k - 1, 1]), float(psi[k - 1]))
            c = laws[k].command(msg, t, *own, nb, (float(sx), float(sy)))
            assert c is not None and sorted(c.used) == want[k]
            out[k] = c
        return out
    finally:
        for x in list(tables.values()) + [p for _, p in pubs]:
            x.close()
        for s in [*sessions, hub]:
            s.close()


def test_agents_commands_from_zenoh_states_equal_the_centralised_step(example1_on_path) -> None:
    """Each agent runs the real per-agent code (its gain row from the decoded mission message, its
    own guidance along the path, neighbours from its Zenoh table) on the same recorded states."""
    cfg, _d, m, msg, q, psi, t = example1_on_path
    msg = decode_mission(msg.encode())
    assert isinstance(msg, MissionMessage)
    for absent in ((), (6,)):
        # the centralised step for the same states and time, from the same path progress
        central = copy.deepcopy(m)
        laws = {k: AgentLaw(k) for k in msg.rows}
        for k, law in laws.items():
            law._follower.resume(msg.path, central._follower.s_m[k - 1 : k])
        active = np.ones(cfg.formation.n, dtype=bool)
        for k in absent:
            active[k - 1] = False
        cmd = central.step(t, np.where(active[:, None], q, 0.0), np.where(active, psi, 0.0), active)
        got = _commands_over_zenoh(msg, laws, q, psi, t, absent)
        assert len(got) == cfg.formation.n - len(absent)
        worst = max(
            max(abs(c.v_mps - cmd.v_mps[k - 1]), abs(c.omega_radps - cmd.omega_radps[k - 1]))
            for k, c in got.items()
        )
        assert worst <= 1e-9, worst


def test_agents_ticked_together_compute_what_each_computes_alone(example1_on_path) -> None:
    """``gcs agent`` ticks its agents together: one reference evaluation carries all their
    neighbours, one vectorised law step gives all their commands. Both must be bit for bit what
    each agent computes alone, with neighbours missing and with two sets of law parameters (a
    process whose agents hold different mission versions)."""
    _cfg, _d, m, msg, q, psi, t = example1_on_path
    msg = decode_mission(msg.encode())
    assert isinstance(msg, MissionMessage)
    other = dataclasses.replace(msg, law=dataclasses.replace(msg.law, c_mps=9.0, omega_max_radps=0.2))
    rng = np.random.default_rng(5)
    q = q + rng.normal(0.0, 3.0, q.shape)
    alone, together = {}, {}
    for k in msg.rows:
        mk = other if k % 3 == 0 else msg
        laws = [AgentLaw(k), AgentLaw(k)]
        for law in laws:
            law._follower.resume(msg.path, m._follower.s_m[k - 1 : k])
        nb = {j: (float(q[j - 1, 0]), float(q[j - 1, 1])) for j in msg.rows[k].neighbours if j != 7}
        pose = (float(q[k - 1, 0]), float(q[k - 1, 1]), float(psi[k - 1]))
        alone[k] = laws[0].command(mk, t, *pose, nb)
        together[k] = laws[1].terms(mk, t, *pose, nb)
    assert all(isinstance(x, LawTerms) for x in together.values())
    batch = law_commands(list(together.values()))
    assert len(batch) == len(alone)
    for k, got in zip(together, batch, strict=True):
        assert got == alone[k], k  # AgentCommand: v, omega, p and the neighbours used
        assert 7 not in got.used
    # the neighbours of several agents carried in one call, each at its own command time
    times = [(t - 0.3 - 0.01 * k, t + 0.02 * k) for k in range(1, 9)]
    law = AgentLaw(1)
    one = np.concatenate([law.formation_motion_m(msg, [f, f - 0.1], to) for f, to in times])
    many = law.formation_motion_m(
        msg, [x for f, _ in times for x in (f, f - 0.1)], [to for _, to in times for _ in (0, 1)]
    )
    assert np.array_equal(one, many)
    assembling = dataclasses.replace(msg, phase="assemble")
    one = np.concatenate([law.formation_motion_m(assembling, [f], to) for f, to in times])
    many = law.formation_motion_m(assembling, [f for f, _ in times], [to for _, to in times])
    assert np.array_equal(one, many)


def test_one_agents_refused_law_input_leaves_the_others_of_its_batch_their_commands(
    example1_on_path,
) -> None:
    """A non-finite value in one agent's terms: that agent gets no command and the refusal is
    reported; every other agent of the batch gets exactly its own command (one agent's bad input
    never stops its process's other agents). Without a handler the refusal is raised."""
    _cfg, _d, m, msg, q, psi, t = example1_on_path
    msg = decode_mission(msg.encode())
    assert isinstance(msg, MissionMessage)
    terms = []
    for k in msg.rows:
        law = AgentLaw(k)
        law._follower.resume(msg.path, m._follower.s_m[k - 1 : k])
        nb = {j: (float(q[j - 1, 0]), float(q[j - 1, 1])) for j in msg.rows[k].neighbours}
        terms.append(law.terms(msg, t, float(q[k - 1, 0]), float(q[k - 1, 1]), float(psi[k - 1]), nb))
    assert all(isinstance(x, LawTerms) for x in terms)
    good = law_commands(terms)
    bad = list(terms)
    bad[4] = dataclasses.replace(bad[4], rel_m=[(math.nan, 0.0), *bad[4].rel_m[1:]])
    bad[9] = dataclasses.replace(bad[9], psi_rad=math.inf)
    said: list[tuple[int, str]] = []
    got = law_commands(bad, lambda i, exc: said.append((i, str(exc))))
    assert got[4] is None and got[9] is None
    others = [i for i in range(len(terms)) if i not in (4, 9)]
    assert [got[i] for i in others] == [good[i] for i in others] and None not in good
    assert [i for i, _ in said] == [4, 9]
    assert "rel_m: expected finite numbers" in said[0][1] and "psi_rad" in said[1][1]
    with pytest.raises(InputError, match="expected finite numbers"):
        law_commands(bad)


def test_mission_clock_counts_vehicle_time_and_stands_still_on_hold(example1_on_path) -> None:
    _, _, _, msg, _, _, _ = example1_on_path
    c = MissionClock()
    w0 = msg.wall_pub_s + 0.01
    t0 = c.now(msg, w0, 100.0)
    assert t0 == pytest.approx(msg.t_pub_s + 0.01)
    assert c.now(msg, w0 + 50.0, 102.5) == pytest.approx(t0 + 2.5)  # the vehicle's clock, not the wall's
    held = type(msg)(**{**msg.__dict__, "version": msg.version + 1, "phase": "hold", "t_pub_s": t0 + 3.0})
    assert c.now(held, w0 + 60, 110.0) == c.now(held, w0 + 90, 140.0) == pytest.approx(t0 + 3.0)
    assert c.now(msg, w0, 5.0) == pytest.approx(msg.mission_time(w0))  # a reboot: back on the wall clock
    st = AgentState(3, 1, 100.0, 10.0, 0.0, math.pi / 2, 8.0, 2, 1)
    assert predicted_position(st, 100.125, 2.0) == pytest.approx((10.0, 2.0))
    assert predicted_position(st, 110.0, 2.0) == pytest.approx((10.0, 8.0 * MAX_PREDICT_S))  # capped


def test_a_neighbour_carried_by_the_reference_lands_where_a_rigid_formation_puts_it(
    example1_on_path,
) -> None:
    """``[live] neighbour_prediction = "reference"``: a sample taken on the path's first arc,
    across its start and past its end moves by the reference's own displacement; while
    assembling by ``c p0`` per second; never further than ``MAX_PREDICT_S``."""
    _, _, _, msg, _, _, _ = example1_on_path
    law = AgentLaw(1)
    ref = Reference(msg.path, msg.law.c_mps, msg.path_t0_s)
    off = np.array([40.0, -40.0])
    for t_to, age in ((msg.path_t0_s + 20.0, 0.4), (msg.path_t0_s + 0.1, 0.3), (msg.path_t0_s - 2.0, 0.5)):
        t_from = t_to - age
        q_from = ref.position_extended(t_from) + off
        moved = law.formation_motion_m(msg, [t_from], t_to)
        assert moved.shape == (1, 2)
        assert q_from + moved[0] == pytest.approx(ref.position_extended(t_to) + off, abs=1e-9)
    end = msg.path_t0_s + ref.duration_s
    moved = law.formation_motion_m(msg, [end + 1.0], end + 1.5)
    assert np.hypot(*moved[0]) == pytest.approx(0.5 * msg.law.c_mps)  # straight on past the end
    arc = law.formation_motion_m(msg, [msg.path_t0_s + 20.0 - 0.4], msg.path_t0_s + 20.0)[0]
    assert np.hypot(*arc) < 0.4 * msg.law.c_mps  # a chord of the arc, not a straight line
    assembling = dataclasses.replace(msg, phase="assemble")
    far = law.formation_motion_m(assembling, [0.0, 9.5], 10.0)
    assert far == pytest.approx(np.outer([MAX_PREDICT_S, 0.5], np.array(msg.p0) * msg.law.c_mps))


def test_vehicle_clock_ignores_arrival_jitter() -> None:
    vc = VehicleClock(window_s=5.0)
    rng = np.random.default_rng(3)
    for k in range(200):  # 20 Hz of vehicle time at speed-up 4; arrivals 0.2 ms + up to 10 ms late
        vt = 0.05 * k
        vc.update(vt, 1000.0 + vt / 4.0 + 0.0002 + rng.uniform(0.0, 0.010), 4.0)
    assert vc.local_time(5.0) == pytest.approx(1000.0 + 5.0 / 4.0, abs=0.0005)
    vc.update(0.1, 1100.0, 4.0)  # the vehicle rebooted: start again
    assert vc.vehicle_time(1100.0) == pytest.approx(0.1)


def _scenario(tmp_path: Path, base: str, extra: str) -> Path:
    p = tmp_path / f"{base}-distributed.toml"
    p.write_text((CONFIGS / f"{base}.toml").read_text(encoding="utf-8") + extra, encoding="utf-8")
    return p


def _reports_show_absent(fleet: Fleet, sysid: int, neighbours: list[int]) -> dict[int, float]:
    out = {}
    for k in neighbours:
        a = (fleet.health()[k].report or {}).get("absent_since", {}) if k in fleet.health() else {}
        if str(sysid) in a:
            out[k] = a[str(sysid)]
    return out


def test_agent_processes_survive_kill_stop_and_restart(tmp_path: Path) -> None:
    # assembly tolerance out of reach: the formation keeps flying while the faults are injected
    cfg_path = _scenario(
        tmp_path,
        "paper-assembly-6",
        '\n[bus]\nlease_ms = 1000\nfleet = "faults"\n',
    )
    text = cfg_path.read_text().replace("distance_tol_m = 0.1", "distance_tol_m = 0.0001")
    cfg_path.write_text(text)
    with Fleet.connect(
        cfg_path, sim=True, out_dir=tmp_path / "run", speedup=2.0, distributed=True, agents_per_process=1
    ) as fleet:
        sup = fleet.supervisor
        rows = sup.rows
        fleet.arm()
        sup.run(until=lambda s: s.mission_time() > 6.0)
        assert sup._active.all()
        # --- SIGKILL agent 3: its neighbours see its token go and fly on (how fast is printed)
        nb3 = [k for k, r in rows.items() if 3 in r.neighbours]
        t_kill = time.time()
        fleet.agents.signal(3, signal.SIGKILL)
        seen: dict[int, float] = {}
        sup.run(
            until=lambda s: len(seen.update(_reports_show_absent(fleet, 3, nb3)) or seen) == len(nb3),
            max_time_s=sup.mission_time() + 10.0,
        )
        assert len(seen) == len(nb3), seen
        lag_ms = {k: 1e3 * (t - t_kill) for k, t in seen.items()}
        assert all(v >= 0 for v in lag_ms.values()), lag_ms  # gone after the kill, not before
        print(f"SIGKILL of agent 3 -> its token gone for its neighbours after {lag_ms} ms")
        cmds = {k: fleet.health()[k].report["loop"]["commands"] for k in nb3}
        sup.run(max_time_s=sup.mission_time() + 3.0)
        assert all(fleet.health()[k].report["loop"]["commands"] > cmds[k] for k in nb3)  # they fly on
        assert any("agent 3 excluded" in e for _, e in sup.stats.events)
        _, _, active = sup.observe()
        assert not active[2] and active[[0, 1, 3, 4, 5]].all()
        # --- restart it: it fetches the mission, re-arms its vehicle and rejoins
        fleet.agents.restart(3, fleet.out_dir)
        # until a tick saw it rejoin (a fresh snapshot between ticks may show it active first)
        rejoined = lambda s: any("agent 3 rejoined" in e for _, e in s.stats.events)  # noqa: E731
        sup.run(until=rejoined, max_time_s=sup.mission_time() + 30.0)
        assert rejoined(sup) and sup._active.all(), sup.stats.events
        # --- SIGSTOP agent 5: excluded for its stale samples while its token still lives (the
        # stale window is a fraction of the lease), then the lease runs out for its neighbours
        fleet.agents.signal(5, signal.SIGSTOP)
        excluded: list[bool] = []  # at exclusion: was its liveliness token still alive?

        def watch(s) -> None:
            if not excluded and not s.observe()[2][4]:
                with s.table.lock:
                    excluded.append(5 in s.table.alive)

        sup.run(until=lambda s: bool(excluded), on_tick=watch, max_time_s=sup.mission_time() + 10.0)
        assert excluded == [True], "agent 5 was excluded by its lease, not by its stale samples"
        nb5 = [k for k, r in rows.items() if 5 in r.neighbours]
        gone: dict[int, float] = {}
        sup.run(
            until=lambda s: len(gone.update(_reports_show_absent(fleet, 5, nb5)) or gone) == len(nb5),
            max_time_s=sup.mission_time() + 10.0,
        )
        assert len(gone) == len(nb5)  # the lease ran out: its token is gone for every neighbour
        fleet.agents.signal(5, signal.SIGCONT)
        sup.run(max_time_s=sup.mission_time() + 2.0)
        # no agent ever computed with a stale neighbour (or a NaN: decoding refuses them): each
        # counts the samples it used that were older than its own table's stale window, judged
        # at the same clock reading as the table's filter - a count, not a speed figure
        for k, h in fleet.health().items():
            assert h.report["loop"]["stale_used"] == 0, (k, h.report["loop"])
        m = fleet.write_report(compare_model=False, figures_png=False)
    assert m["mode"] == "live-distributed" and m["excluded_events"] >= 2 and m["rejoin_events"] >= 1
    assert m["neighbour_age_p99_ms"] is not None and "neighbours_per_agent" in m
    assert "Neighbour data over Zenoh" in (tmp_path / "run" / "report.md").read_text()
    # the run rebuilt from the agents' own tlogs matches what the supervisor recorded
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs.cli",
            "report",
            str(tmp_path / "run"),
            "--from-tlog",
            "--out",
            str(tmp_path / "re"),
            "--json",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    a, b = np.load(tmp_path / "run" / "run.npz")["q_m"], np.load(tmp_path / "re" / "run.npz")["q_m"]
    both = np.isfinite(a) & np.isfinite(b)
    assert both.mean() > 0.8 and np.median(np.abs(a[both] - b[both])) < 0.5


def test_distributed_pause_resume_speedup_abort(tmp_path: Path) -> None:
    """Pause (the clock stands still), resume, a new speed-up from the operator (the pool and
    every agent take it, the mission clock runs on without a jump), abort."""
    from gcs.live.pools import PoolClient

    cfg = config.load(CONFIGS / "paper-assembly-6.toml")
    cfg = dataclasses.replace(cfg, live=dataclasses.replace(cfg.live, pace="fixed"))  # only the operator's
    with Fleet.connect(
        cfg,
        sim=True,
        out_dir=tmp_path,
        speedup=4.0,
        distributed=True,
        agents_per_process=3,
    ) as fleet:
        sup = fleet.supervisor
        fleet.arm()
        sup.run(until=lambda s: s.mission_time() > 6.0)
        fleet.pause()
        t_pause = sup.mission_time()
        assert wait_for(lambda: all(s["mode"] == "LOITER" for s in _fresh_states(fleet).values()), 5.0, 0.05)
        time.sleep(0.5)
        assert sup.mission_time() == pytest.approx(t_pause, abs=0.05)  # the clock stood still
        fleet.resume()
        sup.run(until=lambda s: s.mission_time() > t_pause + 3.0)
        assert all(s["active"] for s in sup.states().values())
        t_before = sup.mission_time()
        fleet.set_speedup(2.0)
        ctl = PoolClient(fleet.sim.control_port)
        try:
            assert ctl.request({"cmd": "stats"})["speedup"] == 2.0
        finally:
            ctl.close()
        assert sup.speedup == 2.0 and sup.loop.period_s == pytest.approx(1.0 / 40.0)
        assert sup.mission_time() == pytest.approx(t_before, abs=0.5)  # no jump
        assert wait_for(lambda: all(h.report["speedup"] == 2.0 for h in fleet.health().values()), 5.0, 0.05)
        sup.run(until=lambda s: s.mission_time() > t_before + 3.0)
        assert all(s["active"] for s in sup.states().values())
        assert [(c["from"], c["to"], c["reason"]) for c in sup.pace_changes] == [
            (4.0, 2.0, "asked by the operator")
        ]
        with pytest.raises(GcsError, match=r"speedup: expected a factor in \(0, 100\], got 0"):
            fleet.set_speedup(0)
        refused = fleet.abort()
        assert sup.state == "aborted"
        assert wait_for(lambda: all(s["mode"] == "RTL" for s in _fresh_states(fleet).values()), 5.0, 0.05)
        # fixed wings in flight refuse a plain disarm: still armed, on their way home
        assert len(refused) == 6 and all("still armed" in r for r in refused)


def _fresh_states(fleet: Fleet) -> dict[int, dict]:
    return {k: h.report["vehicle"] for k, h in fleet.health().items()}


def test_a_vehicle_that_denies_arming_is_named_with_its_reason(tmp_path: Path) -> None:
    with (
        Fleet.connect(
            CONFIGS / "paper-assembly-6.toml",
            sim=True,
            out_dir=tmp_path,
            sim_table={"arm_deny_ids": [2]},
            distributed=True,
            agents_per_process=6,
        ) as fleet,
        pytest.raises(GcsError) as exc,
    ):
        fleet.arm()
    msg = str(exc.value)
    assert msg.startswith("arm: expected every vehicle armed in GUIDED, got agent 2: ")
    assert "armed=False (PreArm: SIM_ARM_DENY is set)" in msg and "agent 1" not in msg


def test_gcs_agent_cli_refuses_bad_arguments() -> None:
    def run(*a: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "gcs.cli", "agent", "configs/paper-assembly-6.toml", *a],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=60,
        )

    r = run("--id", "9")
    assert r.returncode == 2 and "--id: expected distinct agent ids in 1..6, got [9]" in r.stderr
    r = run("--id", "1", "--id", "2", "--vehicle", "udpout:127.0.0.1:9")
    assert r.returncode == 2 and "expected one --vehicle URL per --id, got 1 for 2 ids" in r.stderr
    r = run("--id", "1", "--vehicle", "serial:/dev/ttyS0")
    assert r.returncode == 2 and "serial" in r.stderr
    _ = json  # (the ready line is JSON; exercised by every Fleet test above)


def test_a_stalled_agent_on_the_path_engages_guidance_for_every_agent(tmp_path: Path) -> None:
    """An agent process stopped on the path leaves its vehicles on their command-timeout
    failsafe; its next health report shows the gap, and the supervisor publishes a mission
    version with path-tracking guidance for the rest of the path (and says the run degraded)."""
    with Fleet.connect(
        CONFIGS / "paper-obstacles-10.toml",
        sim=True,
        out_dir=tmp_path / "run",
        speedup=4.0,
        distributed=True,
        agents_per_process=5,
    ) as fleet:
        sup = fleet.supervisor
        fleet.arm()
        sup.run(until=lambda s: s.phase == PATH, max_time_s=120.0)
        assert sup.phase == PATH and not sup.mission.tracking
        sup.run(until=lambda s: s.mission_time() > s.mission.assembly_time_s + 5.0)
        assert fleet.sim is not None
        t_stop = float(fleet.sim.true_states().t_s[0])
        fleet.agents.signal(1, signal.SIGSTOP)
        # 4 s of vehicle time without commands for agents 1-5, by the pool's clock (real time
        # would not do: on a busy machine the pace governor slows the pool down)
        while float(fleet.sim.true_states().t_s[0]) < t_stop + 4.0:
            time.sleep(0.05)
        fleet.agents.signal(1, signal.SIGCONT)
        sup.run(until=lambda s: s.mission.tracking, max_time_s=sup.mission_time() + 40.0)
        assert sup.mission.tracking and sup.message is not None and sup.message.tracking
        assert any(r["key"] == "command_gap" for r in sup.degradation.summary()["degraded_reasons"])
        assert any("guidance engaged" in e for _, e in sup.stats.events)


def test_an_agent_that_gets_a_path_version_mid_path_guides_from_where_it_is(example1_on_path) -> None:
    """A fresh law (a new mission version, a restarted agent) searches the path's progress from
    the reference's point, so its guidance follows the path where the formation is, not where
    the path starts (a distributed demo once flew back towards the start: 141.9 m)."""
    _, _, m, msg, _, _, t = example1_on_path
    later = t + 60.0  # the reference is ~720 m along the 945 m path
    ref_psi = float(m.reference.pose(later)[2])
    slot = m.reference.pose(later)[:2] + m.offsets_m
    for k in (1, 7, 10, 16):
        p = AgentLaw(k).direction(msg, later, float(slot[k - 1, 0]), float(slot[k - 1, 1]))
        ang = math.degrees(abs(math.atan2(p[1], p[0]) - ref_psi) % (2 * math.pi))
        assert min(ang, 360 - ang) < 10.0, (k, ang)


def _fly_hearing_the_switch_late(cfg, d, switch_lead_s: float, heard_after_s: float) -> float:
    """Example 1 in the model, every vehicle acting on the switch to the path ``heard_after_s``
    late (as distributed agents do: the bus, then their loop delay); the waypoint error max."""
    from gcs.formation.law import formation_step
    from gcs.mission import DONE
    from gcs.planning.reference import waypoints
    from gcs.report import point_to_polyline_m

    m = Mission(cfg, d)
    m.switch_lead_s = switch_lead_s
    q, psi = model.initial_states(cfg)
    t, on_path = 0.0, []
    while m.phase != DONE and t < cfg.max_time_s:
        cmd = m.step(t, q, psi)
        v, w = cmd.v_mps, cmd.omega_radps
        if m.phase == PATH and t < m.assembly_time_s + heard_after_s:
            v, w = formation_step(q, psi, m.graph, cfg.law, m.p0, None, None)  # still assembling
        if m.phase == PATH:
            on_path.append(q.copy())
        q, psi = model.unicycle_step(q, psi, v, w, cfg.dt_s)
        t += cfg.dt_s
    track = np.array(on_path)
    wps = waypoints(m.reference.path, cfg.path.waypoints)[1:, :2]
    return max(
        float(point_to_polyline_m(wps + m.offsets_m[a - 1], track[:, a - 1]).max()) for a in cfg.report.agents
    )


def test_a_path_started_after_the_agents_can_act_is_flown_as_if_heard_at_once() -> None:
    """The distributed supervisor judges assembly at its own tick; its agents act on the switch
    a bus hop and a loop delay later. A path starting at the judgement made every vehicle turn
    onto the first arc that much late (the whole path shifted: 300 ms of telemetry delay cost
    1-2 m of waypoint error); started ``switch_lead_s`` later, where the formation is then, the
    late hearing changes nothing."""
    cfg = config.load(CONFIGS / "paper-example1-16.toml")
    d = design(cfg.formation, "sdp", 1.0)
    at_once = _fly_hearing_the_switch_late(cfg, d, 0.0, 0.0)
    late = _fly_hearing_the_switch_late(cfg, d, 0.0, 0.4)
    led = _fly_hearing_the_switch_late(cfg, d, 0.6, 0.4)
    assert late > at_once + 0.5, (at_once, late)  # the defect, reproduced
    assert abs(led - at_once) < 0.1, (at_once, led)


def test_an_in_memory_override_reaches_the_distributed_agents(tmp_path: Path) -> None:
    """A script's override of the loaded file (here the signing passphrase, set in memory only)
    must reach the agent processes: the pool then takes only commands signed with it, so the
    agents arm their vehicles only if they have it (they do not re-read the TOML)."""
    from sim.control import PoolControl

    cfg = config.load(CONFIGS / "paper-assembly-6.toml")
    assert cfg.live.signing_passphrase is None  # the file has none
    cfg = dataclasses.replace(
        cfg, live=dataclasses.replace(cfg.live, signing_passphrase="only-in-memory", speedup=4.0)
    )
    with Fleet.connect(cfg, sim=True, distributed=True, out_dir=tmp_path, agents_per_process=3) as fleet:
        fleet.arm()  # raises naming the vehicles unless every one is armed in GUIDED
        fleet.supervisor.run(until=lambda s: s.mission_time() > 2.0)
        with PoolControl("127.0.0.1", fleet.sim.control_port) as ctl:
            counters = [ctl.state(k)["counters"] for k in range(1, 7)]
    assert all(
        c.get("rejected_unsigned", 0) == 0 and c.get("rejected_bad_signature", 0) == 0 for c in counters
    ), counters
    assert all(c.get("commands", 0) > 0 for c in counters), counters


NOISY_SIX = """
name = "noisy-6"
[formation]
shape = "triangle"
rows = 3
spacing_m = 30.0
[limits]
v_min_mps = 10.0
v_max_mps = 16.0
omega_max_radps = 0.25
[law]
c_mps = 13.0
[initial]
mode = "chaotic"
spread_m = 150.0
seed = 4
min_spacing_m = 40.0
[assembly]
distance_tol_m = 0.5
heading_tol_deg = 3.0
timeout_s = 300.0
[run]
max_time_s = 400.0
[report]
safety_distance_m = 10.0
[live]
speedup = 4.0
[sim]
pos_noise_m = 0.5
yaw_noise_rad = 0.008726646259971648
[filter]
agents = true
"""


def test_distributed_agents_fly_their_filtered_state_through_gps_noise(tmp_path: Path) -> None:
    """Each agent process filters its own vehicles' noisy telemetry (one batched filter per
    process), says the estimate's sigma in its health, and the supervisor judges the assembly
    with that uncertainty: 0.5 m of noise on every sample against a 0.5 m tolerance, which the
    raw samples never show (the centralised case is tests/test_noise.py)."""
    cfg = tmp_path / "noisy.toml"
    cfg.write_text(NOISY_SIX)
    with Fleet.connect(
        cfg, sim=True, distributed=True, agents_per_process=3, out_dir=tmp_path / "run"
    ) as fleet:
        fleet.arm()
        t_s = fleet.assemble(timeout_s=300.0)
        m = fleet.write_report(compare_model=False, figures_png=False)
        rows = fleet.health()
    sigmas = [(r.report or {}).get("filter") or {} for r in rows.values()]
    pos = [s.get("pos_sigma_m", math.nan) for s in sigmas]
    assert len(pos) == 6 and all(0.0 < p < 0.5 for p in pos), pos  # below the samples' own noise
    assert all(0.0 < s["heading_sigma_deg"] < 0.5 for s in sigmas), sigmas
    assert t_s < 300.0 and m["completed"] is not False, m["events"]
    assert 0.0 < m["state_filter"]["pos_sigma_max_m"] < 0.5
    assert m["min_interagent_distance_m"] >= 10.0
    print(
        f"distributed, 0.5 m noise: assembly {t_s:.1f} s, sigma {max(pos):.3f} m, "
        f"tolerance {m['assembled_tolerance_m']}"
    )
