"""The live bridge over real UDP on loopback against the real gcs-sim subprocess."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from simtools import pool_process

from gcs.errors import InputError, LinkError
from gcs.fleet import Fleet
from gcs.link.ids import GUIDED
from gcs.link.linkset import LinkSet
from gcs.link.transport import make_transport
from gcs.link.vehicle import VehicleLink
from sim.control import PoolControl

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
QGC_PORT = 14550  # QGroundControl's: the bridge must never listen on it


def _gcs(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


@pytest.fixture(scope="module")
def live6(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("live6") / "run"
    # lockstep: the quality below is asserted exactly (same sockets and code, no wall clock)
    res = _gcs("run", "configs/paper-assembly-6.toml", "--sim", "--lockstep", "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout), out


@pytest.mark.xdist_group("live6")  # one worker flies the shared run once
@pytest.mark.deterministic
def test_live_assembly_6_matches_the_model_run(live6) -> None:
    m, _out = live6
    assert m["converged"] and m["completed"] and m["final_state"] == "done"
    # the same end tolerances as the model's 100-start test
    assert m["final_distance_error_max_m"] < 0.1 and m["final_heading_error_max_deg"] < 1.0
    model = m["model"]
    # stated tolerance: assembly within 25 % of the model run of the same config and start
    assert abs(m["assembly_time_s"] - model["assembly_time_s"]) <= 0.25 * model["assembly_time_s"]
    for key in ("vehicles", "control_rate_hz", "ticks", "late_ticks", "link_loss_max", "tlog"):
        assert key in m
    assert m["vehicles"] == 6  # real time: late ticks are said in the run (degraded), measured in bench/
    print(
        f"live 6: assembly {m['assembly_time_s']:.1f} s (model {model['assembly_time_s']:.1f} s), final "
        f"errors {m['final_distance_error_max_m']:.4f} m / {m['final_heading_error_max_deg']:.3f} deg, "
        f"{m['ticks']} ticks, {m['late_ticks']} late, tick cost {m['tick_cost_ms']}"
    )


@pytest.mark.xdist_group("live6")  # one worker flies the shared run once
@pytest.mark.deterministic
def test_tlog_parses_with_pymavlink_and_has_both_directions(live6) -> None:
    _, out = live6
    mlog = mavutil.mavlink_connection(str(out / "flight.tlog"))
    sources: dict[int, set[str]] = {}
    n = 0
    try:
        while (msg := mlog.recv_match()) is not None:
            n += 1
            sources.setdefault(msg.get_srcSystem(), set()).add(msg.get_type())
    finally:
        mlog.close()
    assert n > 1000
    assert {"HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"} <= sources[
        255
    ]  # bridge -> vehicles
    for k in range(1, 7):  # vehicles -> bridge
        assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "COMMAND_ACK"} <= sources[k]


@pytest.mark.xdist_group("live6")  # one worker flies the shared run once
@pytest.mark.deterministic
def test_gcs_report_rebuilds_from_the_run_folder_and_the_tlog(live6, tmp_path: Path) -> None:
    m, out = live6
    res = _gcs("report", str(out), "--from-tlog", "--out", str(tmp_path), "--json", timeout=120)
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["assembly_time_s"] == pytest.approx(m["assembly_time_s"])
    # positions re-read from the vehicles' own telemetry agree with what the loop used
    assert r["final_distance_error_max_m"] < 0.2
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def example1_central(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Example 1 started within 1 m and 3 deg of the shape (the paper's start adds 160 s of the
    law's assembly, which `make demo` flies), its whole path, centralised, real time."""
    tmp = tmp_path_factory.mktemp("example1")
    text = (CONFIGS / "paper-example1-16.toml").read_text(encoding="utf-8")
    for a, b in (
        ("spread_m = 10.0", "spread_m = 1.0"),
        ("heading_spread_deg = 30.0", "heading_spread_deg = 3.0"),
    ):
        assert a in text
        text = text.replace(a, b)
    (tmp / "example1-near.toml").write_text(text, encoding="utf-8")
    res = _gcs(
        "run", str(tmp / "example1-near.toml"), "--sim", "--speedup", "8", "--out", str(tmp / "run"), "--json"
    )
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout)


def test_live_example1_16_real_time_flies_and_finishes(example1_central: dict) -> None:
    """Real time on whatever machine runs the suite: coarse health only (it flies, it finishes,
    nothing is lost). Its control quality is asserted exactly in lockstep
    (tests/test_reproducible.py); lateness and its effect are measured in bench/ and said by
    the run itself (``degraded``)."""
    m = example1_central
    keys = ("assembly_time_s", "waypoint_error_max_m", "late_ticks", "degraded_reasons")
    summary = {k: m.get(k) for k in keys}
    assert m["converged"] and m["completed"] and m["final_state"] == "done", summary
    assert m["path_word"] == "RSR" and m["path_length_m"] == pytest.approx(945.4867, abs=1e-3)
    assert m["link_loss_max"] == 0.0 and m["excluded_events"] == 0, summary
    assert m["min_interagent_distance_m"] >= m["safety_distance_m"], summary
    assert isinstance(m["degraded"], bool) and "loop" in m
    print(f"live 16 (real time): {summary}")


@pytest.mark.deterministic
def test_frames_turn_direction_matches_the_paper_convention() -> None:
    """A counter-clockwise (positive) omega must turn the vehicle left, as the supervisor sees it."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from gcs.link.frames import ned_to_planar, yaw_rate_to_omega

    with pool_process("--count", "1", "--lockstep") as (_, ready):
        ctl = PoolControl("127.0.0.1", ready["control"])
        links = LinkSet([VehicleLink(f"udpout:127.0.0.1:{ready['vehicles']['1']}", sysid=1)])
        lk = links.links[0]
        try:
            lk.heartbeat()
            ctl.step(60)
            assert links.wait(lambda: lk.tel.mode is not None, 3.0)
            for msg_id in (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE):
                links.command([lk], mav.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, 20_000), 1.0, 2)
            links.command([lk], mav.MAV_CMD_DO_SET_MODE, (1, GUIDED), 1.0, 2)
            links.command([lk], mav.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0), 1.0, 2)
            ctl.step(1)
            links.wait(lambda: False, 0.2)
            x0, y0, psi0 = (float(v) for v in ned_to_planar(lk.tel.north_m, lk.tel.east_m, lk.tel.yaw_rad))
            truth = ctl.state(1)
            for _ in range(10):  # 2 s, the command refreshed within its time-to-live
                lk.velocity(10.0, 0.05)  # paper frame: counter-clockwise
                links.wait(lambda: False, 0.05)
                ctl.step(10)
            links.wait(lambda: False, 0.3)
            x1, y1, psi1 = (float(v) for v in ned_to_planar(lk.tel.north_m, lk.tel.east_m, lk.tel.yaw_rad))
            omega = float(yaw_rate_to_omega(lk.tel.yaw_rate_radps))
        finally:
            links.close()
            ctl.close()
    # paper x = east, y = north, psi = 90 deg - yaw
    assert (x0, y0) == (pytest.approx(truth["east_m"], abs=1e-3), pytest.approx(truth["north_m"], abs=1e-3))
    assert math.remainder(psi0 - (math.pi / 2 - truth["yaw_rad"]), 2 * math.pi) == pytest.approx(
        0.0, abs=1e-5
    )
    assert omega == pytest.approx(0.05, abs=1e-6)  # the vehicle reports a counter-clockwise turn
    assert math.remainder(psi1 - psi0, 2 * math.pi) == pytest.approx(0.1, abs=0.003)
    d = (x1 - x0, y1 - y0)
    assert math.cos(psi0) * d[1] - math.sin(psi0) * d[0] > 0  # moved to the left of its heading


@pytest.mark.deterministic
def test_link_url_factory_refuses_unknown_schemes() -> None:
    for bad in (
        "serial:/dev/ttyUSB0:57600",
        "udp:127.0.0.1:14600",
        "udpout:127.0.0.1:notaport",
        f"udpin:127.0.0.1:{QGC_PORT}",  # refused by the factory before anything binds
    ):
        with pytest.raises(InputError, match="link url"):
            make_transport(bad)


def test_pause_resume_and_abort(tmp_path: Path) -> None:
    with Fleet.connect(CONFIGS / "paper-assembly-6.toml", sim=True, out_dir=tmp_path, speedup=5.0) as fleet:
        sup = fleet.supervisor
        fleet.arm()
        sup.run(until=lambda s: s.mission_time() > 4.0)
        t_before = sup.mission_time()
        fleet.set_speedup(4.0)  # the operator's new pace: the links and the clock follow
        assert sup.speedup == 4.0 and all(lk.speedup == 4.0 for lk in sup.by_agent)
        assert sup.mission_time() == pytest.approx(t_before, abs=0.5)
        sup.run(until=lambda s: s.mission_time() > 8.0)
        assert sup.pace_changes[0]["to"] == 4.0 and sup.pace_changes[0]["reason"] == "asked by the operator"
        # a pace step the pool does not answer (its process stopped): the run flies on at its
        # pace and says so, and the same step is asked again until the pool answers
        assert fleet.sim is not None
        os.kill(fleet.sim.proc.pid, signal.SIGSTOP)
        try:
            sup.request_speedup(3.0, "a step the pool misses")
        finally:
            os.kill(fleet.sim.proc.pid, signal.SIGCONT)
        assert sup.speedup == 4.0 and "not applied" in sup.degradation.open["pace_request"]
        t_asked = sup.mission_time()
        sup.run(until=lambda s: s.speedup == 3.0 or s.mission_time() > t_asked + 20.0)
        assert sup.speedup == 3.0 and "pace_request" not in sup.degradation.open
        assert sup.pace_changes[-1]["reason"] == "a step the pool misses"
        fleet.pause()
        t_pause = sup.mission_time()
        sup.run(until=lambda s: s.clock() > s._pause_started + 1.0)
        assert all(h.mode == "LOITER" for h in fleet.health().values())
        assert sup.mission_time() == pytest.approx(t_pause, abs=0.3)  # the mission clock stood still
        fleet.resume()
        sup.run(until=lambda s: s.mission_time() > t_pause + 3.0)
        assert all(h.mode == "GUIDED" for h in fleet.health().values())
        assert sup.state == "flying"
        refused = fleet.abort()
        sup.links.wait(lambda: all(h.mode == "RTL" for h in fleet.health().values()), 3.0)
        assert all(h.mode == "RTL" for h in fleet.health().values())
        # fixed wings in flight refuse a plain disarm: each refusal names the vehicle and why
        assert len(refused) == 6 and all("disarm refused" in r and "flying" in r for r in refused)
        assert sup.state == "aborted"


@pytest.mark.deterministic
def test_agent_killed_mid_flight_is_excluded_and_rejoins(tmp_path: Path) -> None:
    with Fleet.connect(CONFIGS / "paper-assembly-6.toml", sim=True, out_dir=tmp_path, lockstep=True) as fleet:
        assert fleet.sim is not None
        ctl = PoolControl("127.0.0.1", fleet.sim.control_port)
        sup = fleet.supervisor
        with pytest.raises(InputError, match="speedup: expected a real-time run, got a lockstep one"):
            fleet.set_speedup(2.0)  # a lockstep run has no pace
        fleet.arm()
        sup.run(until=lambda s: s.mission_time() > 5.0)
        ctl.request("kill", id=3)
        sup.run(until=lambda s: s.mission_time() > 10.0)
        assert any("vehicle 3 excluded" in e for _, e in sup.stats.events)
        _, _, active = sup.observe()
        assert not active[2] and active[[0, 1, 3, 4, 5]].all()  # the others fly on
        ctl.request("restart", id=3)  # reboots disarmed in MANUAL: the bridge re-arms it in GUIDED
        # until a tick saw it rejoin (a fresh snapshot between ticks may show it active first)
        rejoined = lambda s: any("vehicle 3 rejoined" in e for _, e in s.stats.events)  # noqa: E731
        sup.run(until=rejoined, max_time_s=60.0)
        assert rejoined(sup), sup.stats.events
        fleet.fly()
        m = fleet.write_report(compare_model=False, figures_png=False)
        ctl.close()
    assert m["converged"] and m["final_distance_error_max_m"] < 0.1
    assert m["excluded_events"] >= 1 and m["rejoin_events"] >= 1


def test_vehicle_that_denies_arming_is_a_clear_operator_error(tmp_path: Path) -> None:
    with (
        Fleet.connect(
            CONFIGS / "paper-assembly-6.toml", sim=True, out_dir=tmp_path, sim_table={"arm_deny_ids": [2]}
        ) as fleet,
        pytest.raises(LinkError) as exc,
    ):
        fleet.arm()
    msg = str(exc.value)
    assert msg.startswith("arm: expected ACCEPTED from every vehicle, got vehicle 2: DENIED")
    assert "PreArm: SIM_ARM_DENY is set" in msg and "vehicle 1" not in msg


@pytest.mark.deterministic
def test_lossy_duplicated_telemetry_still_converges(tmp_path: Path) -> None:
    with Fleet.connect(CONFIGS / "paper-assembly-6.toml", sim=True, out_dir=tmp_path, lockstep=True) as fleet:
        assert fleet.sim is not None
        with PoolControl("127.0.0.1", fleet.sim.control_port) as ctl:
            for k in range(1, 7):
                ctl.request("faults", id=k, down={"loss": 0.10, "duplicate": 0.05}, seed=k)
        fleet.arm()
        state = fleet.fly()
        m = fleet.write_report(compare_model=False, figures_png=False)
    assert state == "done" and m["converged"]
    assert m["final_distance_error_max_m"] < 0.1
    assert 0.05 < m["link_loss_max"] < 0.2  # duplicates are not counted as loss
    print(f"lossy: assembly {m['assembly_time_s']:.1f} s, link loss max {m['link_loss_max']:.3f}")


def test_status_shows_vehicles_without_commanding_them() -> None:
    with pool_process("--count", "2") as (_, ready):
        urls = [f"udpout:127.0.0.1:{ready['vehicles'][k]}" for k in ("1", "2")]
        res = _gcs("status", *urls, "--duration", "2", "--json", timeout=60)
        with PoolControl("127.0.0.1", ready["control"]) as ctl:
            st = ctl.state(1)
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert [r["id"] for r in rows] == [1, 2] and all(r["mode"] == "MANUAL" for r in rows)
    assert not st["armed"] and st["counters"].get("commands", 0) == 0


def test_forward_copies_all_traffic(tmp_path: Path) -> None:
    watcher = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    watcher.bind(("127.0.0.1", 0))
    watcher.settimeout(0.5)
    port = watcher.getsockname()[1]
    with Fleet.connect(
        CONFIGS / "paper-assembly-6.toml",
        sim=True,
        out_dir=tmp_path,
        speedup=5.0,
        forward=f"udpout:127.0.0.1:{port}",
    ) as fleet:
        fleet.arm()
        fleet.supervisor.run(until=lambda s: s.mission_time() > 2.0)
    p = mavutil.mavlink.MAVLink(None)
    p.robust_parsing = True
    seen: set[int] = set()
    try:
        while True:
            data, _ = watcher.recvfrom(65535)
            seen |= {m.get_srcSystem() for m in p.parse_buffer(data) or [] if hasattr(m, "get_srcSystem")}
    except TimeoutError:
        pass
    watcher.close()
    assert 255 in seen and {1, 2, 3, 4, 5, 6} <= seen


def test_signed_live_run_and_the_bridge_verifier(tmp_path: Path) -> None:
    import dataclasses

    from pymavlink.dialects.v20 import ardupilotmega as mav

    from gcs import config
    from gcs.link import signing

    cfg = config.load(CONFIGS / "paper-assembly-6.toml")
    cfg = dataclasses.replace(
        cfg, live=dataclasses.replace(cfg.live, signing_passphrase="fleet-secret", speedup=5.0)
    )
    with Fleet.connect(cfg, sim=True, out_dir=tmp_path) as fleet:
        fleet.arm()  # every command signed, every ACK verified
        fleet.supervisor.run(until=lambda s: s.mission_time() > 3.0)
        lk = fleet.supervisor.by_agent[0]
        assert lk.counters.get("rejected_bad_signature", 0) == 0 and lk.seq.received > 10
    # the bridge's own verifier: a forgery with a far-future timestamp must not lock out the vehicle
    key = signing.passphrase_key("fleet-secret")
    ver = signing.Verifier(key)

    def frame(k: bytes, ts: int) -> bytes:
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id, m.signing.timestamp = k, True, 0, ts
        return mav.MAVLink_heartbeat_message(1, 3, 0, 0, 0, 3).pack(m)

    now = signing.timestamp_now()
    assert ver.check(frame(b"x" * 32, now + 10**12)) == "rejected_bad_signature"
    assert ver.check(frame(key, now)) is None  # the genuine stream still gets through
    assert ver.check(frame(key, now)) == "rejected_replay"
    unsigned = mav.MAVLink_heartbeat_message(1, 3, 0, 0, 0, 3).pack(mav.MAVLink(None, 1, 1))
    assert ver.check(unsigned) == "rejected_unsigned"


def test_distributed_example1_16_flies_its_path(tmp_path: Path) -> None:
    """16 agent controllers in 4 processes fly Example 1's formation and a path over Zenoh,
    through `gcs run --distributed`, in real time at up to speed-up 4 (slower where this
    machine cannot hold it: `[live] pace`). They start within 1 m and 3 deg of the shape (the
    paper's 10 m start takes 160 s of the law's slow assembly, and its 945 m path another 118 s:
    `make demo` flies both every time), and the path is 200 m straight and a half turn of the
    paper's 90 m radius (483 m), so the suite spends a minute here."""
    text = (CONFIGS / "paper-example1-16.toml").read_text(encoding="utf-8")
    for a, b in (
        ("spread_m = 10.0", "spread_m = 1.0"),
        ("heading_spread_deg = 30.0", "heading_spread_deg = 3.0"),
        ("goal = [380.0, 0.0, 180.0]", "goal = [-200.0, -180.0, 0.0]"),
        ('word = "RSR"', 'word = "LSL"'),
    ):
        assert a in text
        text = text.replace(a, b)
    cfg_path = tmp_path / "example1-near.toml"
    cfg_path.write_text(text, encoding="utf-8")
    res = _gcs(
        "run",
        str(cfg_path),
        "--sim",
        "--speedup",
        "4",
        "--distributed",
        "--agents-per-process",
        "4",
        "--out",
        str(tmp_path / "run"),
        "--json",
        "--no-compare",
    )
    assert res.returncode == 0, res.stderr[-2000:]
    d = json.loads(res.stdout)
    keys = ("assembly_time_s", "waypoint_error_max_m", "min_interagent_distance_m", "late_ticks")
    summary = {k: d[k] for k in keys} | {
        k: d[k]
        for k in (
            "neighbour_age_p99_ms",
            "neighbour_drops",
            "neighbour_lost",
            "excluded_events",
            "rejoin_events",
        )
    }
    assert d["mode"] == "live-distributed" and d["converged"] and d["completed"], summary
    # real time: coarse health only (quality is asserted in lockstep and by the equality of the
    # per-agent commands with the centralised step, tests/test_distributed.py)
    assert d["min_interagent_distance_m"] >= d["safety_distance_m"], summary
    # a loaded 2-core machine may stall a process past the stale window: brief exclusions are
    # allowed, each must end in a rejoin
    assert d["excluded_events"] == d["rejoin_events"] and d["neighbour_drops"] == 0, summary
    assert len(d["neighbours_per_agent"]) == 16
    # coarse: a start within 1 m of the shape assembles in well under a minute on a quiet machine;
    # under load (one core busy) it took 66.5 s, so the bound only catches a
    # formation that does not assemble in twice that (the law's quality is asserted in lockstep)
    assert d["path_word"] == "LSL" and d["assembly_time_s"] < 120.0, summary
    assert d["path_length_m"] == pytest.approx(200.0 + math.pi * 90.0, abs=0.01)
    print(f"distributed (live, speed-up {d['speedup_requested']:g} -> {d['speedup_final']:g}): {summary}")


def test_a_sped_up_pool_gets_a_command_timeout_no_shorter_than_a_desktop_hiccup(tmp_path: Path) -> None:
    """At speed-up 4 the vehicles' 0.5 s guided-command timeout is 125 ms of real time, less than
    a busy desktop may deschedule a process: the pool is started with at least
    ``min_command_ttl_real_s`` (0.4 s) of real time, the bridge reasons with the same value, and a
    lockstep (or real-speed) pool keeps the configured 0.5 s."""
    from gcs.testing import GroundStation

    with Fleet.connect(CONFIGS / "paper-assembly-6.toml", sim=True, speedup=4.0, out_dir=tmp_path / "a") as f:
        assert f.cfg.live.command_ttl_s == pytest.approx(1.6)
        gs = GroundStation(f.sim.ports[1])
        try:
            gs.heartbeat()
            gs.mav.param_request_read_send(1, 1, b"CMD_TTL", -1)
            assert gs.wait("PARAM_VALUE", param_id="CMD_TTL").param_value == pytest.approx(1.6)
        finally:
            gs.close()
    with Fleet.connect(
        CONFIGS / "paper-assembly-6.toml", sim=True, lockstep=True, out_dir=tmp_path / "b"
    ) as f:
        assert f.cfg.live.command_ttl_s == 0.5


@pytest.mark.deterministic
def test_a_fleet_above_250_flies_over_two_pools_in_lockstep(tmp_path: Path) -> None:
    """260 vehicles: two pools (250 + 10), system ids 1..250 then 1..10 again, each vehicle
    told apart by its own link. Every vehicle of both pools is armed and commanded, the law
    closes the gaps of a near-shape start, each pool's traffic lands in its own tlog, and the
    run rebuilt from the tlogs puts every agent where the run had it (a mix-up of the two
    pools' system ids would move agents 1-10 onto 251-260)."""
    from gcs.runfolder import RunFolder, agents_in

    text = (CONFIGS / "sweeps" / "lattice-chaotic.toml").read_text(encoding="utf-8")
    for a, b in (
        ('name = "lattice-chaotic"', 'name = "lattice-260"'),
        ("rows = 2\ncols = 3", "rows = 13\ncols = 20"),
        ("[limits]", '[gains]\nmethod = "closed-form"\n\n[limits]'),
        ('mode = "chaotic"', 'mode = "near-nominal"'),
        ("spread_m = 300.0\nseed = 0", "spread_m = 2.0\nheading_spread_deg = 5.0\nseed = 4"),
        ("timeout_s = 900.0", 'method = "law"\ntimeout_s = 60.0'),
    ):
        assert a in text
        text = text.replace(a, b)
    cfg = tmp_path / "lattice-260.toml"
    cfg.write_text(text, encoding="utf-8")
    out = tmp_path / "run"
    with Fleet.connect(cfg, sim=True, lockstep=True, out_dir=out) as fleet:
        assert fleet.sim is not None and [len(p.agents) for p in fleet.sim.pools] == [250, 10]
        with pytest.raises(InputError, match="expected a fleet in one pool, got 2"):
            _ = fleet.sim.control_port
        sup = fleet.supervisor
        assert [lk.sysid for lk in sup.by_agent[248:252]] == [249, 250, 1, 2]
        fleet.arm()
        q0, psi0, _ = sup.observe()
        sup.run(max_time_s=sup.mission_time() + 3.0)
        q1, psi1, active = sup.observe()
        assert active.all(), np.flatnonzero(~active) + 1
        ctl = PoolControl("127.0.0.1", fleet.sim.pools[1].control_port)
        try:
            last = ctl.request("state", id=10)  # agent 260
        finally:
            ctl.close()
        assert last["mode"] == "GUIDED" and last["armed"] and last["counters"]["commands"] >= 50
        # agent 260's own vehicle, not pool 1's system id 10 (agent 10)
        assert (last["east_m"], last["north_m"]) == pytest.approx(tuple(q1[259]), abs=2.0)
        assert np.linalg.norm(q1[259] - q1[9]) > 100.0
        d0, _ = sup.mission.errors(q0, psi0, sup.mission.p0, active)
        d1, _ = sup.mission.errors(q1, psi1, sup.mission.p0, active)
        m = fleet.write_report(compare_model=False, figures_png=False)
    assert m["vehicles"] == 260 and m["late_ticks"] == 0 and not m["degraded"], m["degraded_reasons"]
    assert m["min_interagent_distance_m"] >= m["safety_distance_m"]
    assert (out / "flight.tlog").stat().st_size > 0 and (out / "flight-2.tlog").stat().st_size > 0
    assert agents_in(out / "flight-2.tlog", 260) == range(251, 261)
    assert RunFolder(out).tlogs() == [out / "flight.tlog", out / "flight-2.tlog"]
    res = _gcs("report", str(out), "--from-tlog", "--out", str(tmp_path / "rebuilt"), "--json")
    assert res.returncode == 0, res.stderr[-2000:]
    run, rebuilt = np.load(out / "run.npz"), np.load(tmp_path / "rebuilt" / "run.npz")
    last_tick = np.flatnonzero(np.isfinite(rebuilt["q_m"][:, 259, 0]))[-1]
    assert np.allclose(rebuilt["q_m"][last_tick], run["q_m"][last_tick], atol=2.0)
    assert d1 < d0, (d0, d1)  # the law acts on both pools' vehicles


@pytest.mark.deterministic
def test_a_bridge_behind_its_telemetry_is_said_counted_and_cleared(tmp_path: Path) -> None:
    """The supervisor's account of a receive backlog: shed datagrams and spent budgets on more
    than 1 % of the recent ticks raise ``receive_backlog`` with the counts, ``metrics.json``
    carries them, and a window of clean ticks closes the reason (it stays in the record)."""
    with Fleet.connect(CONFIGS / "paper-assembly-6.toml", sim=True, out_dir=tmp_path, lockstep=True) as fleet:
        sup = fleet.supervisor
        assert sup.links.receive_budget_s is None  # lockstep reads every step whole
        for _ in range(25):
            sup.note_receive_backlog(4, 1, 0.01)
        assert "receive_backlog" in sup.degradation.open
        text = sup.degradation.open["receive_backlog"]
        # said when it turns on (at 20 observations, the window's minimum), with the counts then
        assert "80 older state datagrams dropped unread" in text and "used up 20 times" in text
        for _ in range(400):
            sup.note_receive_backlog(0, 0, 0.01)
        assert "receive_backlog" not in sup.degradation.open
        m = sup.loop_metrics()
    assert m["shed_datagrams"] == 100 and m["receive_budget_spent_polls"] == 25 and m["degraded"]
    assert [r["key"] for r in m["degraded_reasons"]] == ["receive_backlog"]
