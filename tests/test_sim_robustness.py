"""Signing, garbage, faults, crashes, kill/restart, the gcs-sim command and MAVProxy."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from simtools import Gcs, arm_guided, pool_process, running_pool

from sim import signing
from sim.control import PoolControl
from sim.pool import VehicleSpec

KEY = signing.key_from_passphrase("formation-test-key")
WRONG = signing.key_from_passphrase("not-the-key")


def _signed_gcs(port: int, key: bytes, link_id: int = 1) -> Gcs:
    g = Gcs(port)
    g.m.setup_signing(key, sign_outgoing=True, link_id=link_id)
    return g


def _raw_frame(msg, key: bytes | None, timestamp: int | None = None, seq: int = 0, v1: bool = False) -> bytes:
    m = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    m.seq = seq
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = 3
        m.signing.timestamp = timestamp if timestamp is not None else signing.now_timestamp()
    return msg.pack(m, force_mavlink1=v1)


def test_signing_accepts_signed_and_rejects_the_rest() -> None:
    with running_pool([VehicleSpec(1)], lockstep=True, signing_key=KEY) as (pool, ctl):
        port = pool.ports[1]
        good = _signed_gcs(port, KEY)
        arm_guided(good, ctl)  # signed commands work (ACKs checked inside)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        arm = mav2.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)  # disarm (denied: flying)
        frames = {
            "rejected_unsigned": _raw_frame(arm, None),
            "rejected_bad_signature": _raw_frame(arm, WRONG),
            "rejected_mavlink1": _raw_frame(arm, None, v1=True),
        }
        for f in frames.values():
            sock.sendto(f, ("127.0.0.1", port))
        replayed = _raw_frame(mav2.MAVLink_command_long_message(1, 1, 176, 0, 1, 12, 0, 0, 0, 0, 0), KEY)
        sock.sendto(replayed, ("127.0.0.1", port))  # valid once: LOITER
        sock.sendto(replayed, ("127.0.0.1", port))  # the same frame again: replay
        ctl.step(1)
        st = ctl.state(1)
        c = st["counters"]
        for name in frames:
            assert c.get(name) == 1, (name, c)
        assert c["rejected_replay"] == 1
        assert st["mode"] == "LOITER" and st["armed"]
        # pymavlink's signed stream keeps working, and the vehicle signs what it sends
        good.command(176, 1, 15)
        ctl.step(1)
        msgs = good.drain()
        assert [(a.command, a.result) for a in msgs if a.get_type() == "COMMAND_ACK"][-1] == (176, 0)
        assert good.m.mav.signing.goodsig_count > 0
        sock.close()
        good.close()


def test_forged_future_timestamp_does_not_lock_out_the_ground_station() -> None:
    with running_pool([VehicleSpec(1)], lockstep=True, signing_key=KEY) as (pool, ctl):
        port = pool.ports[1]
        good = _signed_gcs(port, KEY, link_id=1)
        arm_guided(good, ctl)
        # an attacker copies the legitimate stream's ids (sys 255, comp 190, link 1) with a far-future
        # timestamp; without the key its signature is wrong
        forged = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
        forged.signing.secret_key, forged.signing.sign_outgoing, forged.signing.link_id = WRONG, True, 1
        forged.signing.timestamp = signing.now_timestamp() + 10**12
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.sendto(
            mav2.MAVLink_command_long_message(1, 1, 176, 0, 1, 0, 0, 0, 0, 0, 0).pack(forged),
            ("127.0.0.1", port),
        )
        ctl.step(1)
        good.command(176, 1, 12)  # the real ground station, normal timestamps
        ctl.step(1)
        acks = [a for a in good.drain() if a.get_type() == "COMMAND_ACK"]
        st = ctl.state(1)
        assert st["counters"]["rejected_bad_signature"] == 1
        assert [(a.command, a.result) for a in acks] == [(176, 0)] and st["mode"] == "LOITER"
        sock.close()
        good.close()


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_fuzz_12s_garbage_never_hurts_the_vehicle() -> None:
    """12 s (up to 60,000 datagrams) of random and mutated datagrams, valid commands
    interleaved; all valid ones executed."""
    rng = np.random.default_rng(20261213)
    with pool_process("--count", "1", "--config", "/dev/null") as (proc, ready):
        port = ready["vehicles"]["1"]
        ctl = PoolControl("127.0.0.1", ready["control"])
        gcs = Gcs(port)
        gcs.mav.param_set_send(1, 1, b"CMD_TTL", 3600.0, 9)
        gcs.heartbeat()
        gcs.command(400, 1)
        gcs.command(176, 1, 15)
        gcs.wait("COMMAND_ACK", command=176)
        enc = mav2.MAVLink(None, srcSystem=255, srcComponent=66)  # the fuzzer is a different sender
        templates = [
            mav2.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 8, 1511, 0, 0, 0, 10, 0, 0, 0, 0, 0, 0, 0.01
            ),
            mav2.MAVLink_command_long_message(1, 1, 511, 0, 32, 50_000, 0, 0, 0, 0, 0),
            mav2.MAVLink_param_set_message(1, 1, b"CMD_TTL", 3600.0, 9),
            mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        ]
        fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rss0 = None
        valid = garbage = 0
        t_end = time.monotonic() + 12.0
        k = 0
        while time.monotonic() < t_end and k < 250_000:
            k += 1
            if k % 100 == 0:
                time.sleep(0.02)  # bounded rate (at most 5,000 datagrams/s): the kernel must not drop
                if rss0 is None and time.monotonic() > t_end - 9.0:
                    rss0 = _rss_kb(proc.pid)
            if k % 50 == 0:
                gcs.velocity(10.0 + (k % 7) * 0.5, 0.01)
                valid += 1
                if k % 500 == 0:
                    gcs.heartbeat()
                    gcs.drain(quiet_s=0.0, limit_s=0.01)
                continue
            kind = rng.integers(0, 4)
            if kind == 0:  # pure noise
                data = rng.bytes(int(rng.integers(1, 300)))
            else:
                frame = bytearray(templates[int(rng.integers(0, len(templates)))].pack(enc))
                enc.seq = (enc.seq + 1) % 256
                if kind == 1:  # flip bytes (bad CRC, wrong lengths, unknown ids)
                    for _ in range(int(rng.integers(1, 4))):
                        frame[int(rng.integers(0, len(frame)))] = int(rng.integers(0, 256))
                elif kind == 2:  # truncate or pad
                    frame = frame[: int(rng.integers(1, len(frame)))] + (
                        rng.bytes(3) if rng.random() < 0.3 else b""
                    )
                else:  # random sysid/msgid with a recomputed-looking header: unknown ids, other targets
                    frame[7:10] = rng.bytes(3)
                data = bytes(frame)
            fuzz.sendto(data, ("127.0.0.1", port))
            garbage += 1
        time.sleep(0.5)
        st = ctl.state(1)
        rss1 = _rss_kb(proc.pid)
        assert proc.poll() is None, "the pool died"
        legit = st["senders"]["255/190"]
        assert legit["lost"] == 0 and legit["received"] >= valid, legit
        # every valid command executed (mutated fuzz frames that stay valid may add a few)
        assert st["counters"]["commands"] >= valid, (st["counters"], valid)
        assert st["mode"] == "GUIDED" and st["armed"]
        assert rss0 is not None and rss1 - rss0 < 8_000, (rss0, rss1)
        assert st["peers"] <= 8 and len(st["senders"]) <= 64
        dropped = sum(st["counters"].get(c, 0) for c in ("bad_crc", "bad_data", "truncated", "unknown_msgid"))
        assert dropped > garbage / 10
        print(
            f"fuzz: {garbage} garbage datagrams, {valid} valid commands all executed, "
            f"RSS {rss0} -> {rss1} kB, counters {st['counters']}"
        )
        fuzz.close()
        gcs.close()
        ctl.close()


def test_faults_loss_and_duplication_are_counted_apart() -> None:
    with running_pool([VehicleSpec(1)], lockstep=True) as (pool, ctl):
        ctl.request("faults", id=1, up={"loss": 0.3, "duplicate": 0.2}, seed=5)
        gcs = Gcs(pool.ports[1])
        gcs.heartbeat()
        for _ in range(400):
            gcs.heartbeat()
            ctl.step(1)
        st = ctl.state(1)
        tr = st["senders"]["255/190"]
        fu = st["faults_up"]
        assert fu["dropped"] > 80 and fu["duplicated"] > 40
        assert tr["duplicates"] > 40
        assert abs(tr["lost"] - fu["dropped"]) <= 2  # duplicates are not loss
        ctl.request("faults", id=1, down={"outages": [[st["t_s"], st["t_s"] + 1.0]]})
        gcs.drain()
        ctl.step(40)  # 0.8 s inside the outage: nothing arrives
        assert not gcs.drain()
        ctl.step(50)  # 1.8 s: the outage is over
        assert gcs.drain()
        gcs.close()


def test_crashed_vehicle_is_rebooted_alone() -> None:
    with running_pool([VehicleSpec(1), VehicleSpec(2, 50.0, 0.0, 0.0)], lockstep=True) as (pool, ctl):
        g1, g2 = Gcs(pool.ports[1]), Gcs(pool.ports[2])
        try:
            arm_guided(g1, ctl)
            g2.heartbeat()
            g2.command(400, 1, target=2)
            g2.command(176, 1, 15, target=2)
            ctl.step(5)
            calls = {"n": 0}
            slot = pool.slots[1]

            def broken(dt_s: float) -> bool:
                calls["n"] += 1
                raise RuntimeError("injected fault in the autopilot's step")

            slot.vehicle.prepare = broken  # the crash the pool must contain
            before = ctl.state(2)["north_m"]
            ctl.step(3)
            s1, s2 = ctl.state(1), ctl.state(2)
            assert calls["n"] == 1 and s1["restarts"] == 1 and not s1["armed"] and s1["north_m"] == 0.0
            assert s2["t_s"] == pytest.approx(s1["t_s"]) and s2["armed"] and s2["north_m"] > before
            g1.heartbeat()
            ctl.step(60)
            assert any(m.get_type() == "HEARTBEAT" for m in g1.drain())
        finally:
            g1.close()
            g2.close()


def test_kill_and_restart_a_vehicle() -> None:
    with running_pool([VehicleSpec(1), VehicleSpec(2)], lockstep=True) as (pool, ctl):
        g = Gcs(pool.ports[2])
        g.heartbeat()
        ctl.step(60)
        assert g.drain()
        ctl.request("kill", id=2)
        ctl.step(60)
        assert not g.drain() and not ctl.state(2)["alive"]
        ctl.request("restart", id=2)
        g.heartbeat()
        ctl.step(60)
        hbs = [m for m in g.drain() if m.get_type() == "HEARTBEAT"]
        assert hbs and ctl.state(2)["alive"] and ctl.state(2)["restarts"] == 1
        g.close()


def test_gcs_sim_cli_ready_line_sigterm_and_bad_arguments() -> None:
    with pool_process("--count", "3", "--rate-hz", "50") as (proc, ready):
        assert set(ready["vehicles"]) == {"1", "2", "3"}
        g = Gcs(ready["vehicles"]["3"])
        g.heartbeat()
        hb = g.wait("HEARTBEAT")
        assert hb.get_srcSystem() == 3
        g.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    for args, msg in (
        (["--count", "0"], "--count: expected 1..250"),
        (["--count", "2", "--base-port", "14549"], "14550"),
        (["--count", "2", "--rate-hz", "-5"], "rate_hz"),
        (["--count", "2", "--sign-key-file", "/nonexistent"], "--sign-key-file"),
    ):
        out = subprocess.run(
            [sys.executable, "-m", "sim.cli", *args], capture_output=True, text=True, timeout=30
        )
        assert out.returncode == 2 and "Traceback" not in out.stderr and msg in out.stderr, out.stderr


def test_initial_states_and_config(tmp_path: Path) -> None:
    init = tmp_path / "init.json"
    init.write_text(
        json.dumps([{"north_m": 10, "east_m": -5, "yaw_deg": 90}, {"north_m": 0, "east_m": 0, "yaw_deg": 0}])
    )
    cfg = tmp_path / "sim.toml"
    cfg.write_text(
        "[limits]\nv_min_mps = 3.0\nv_max_mps = 5.0\nomega_max_radps = 0.5\n[sim]\narm_deny_ids = [2]\n"
    )
    with (
        pool_process("--count", "2", "--initial", str(init), "--config", str(cfg), "--lockstep") as (
            _,
            ready,
        ),
        PoolControl("127.0.0.1", ready["control"]) as ctl,
    ):
        st = ctl.state(1)
        assert (st["north_m"], st["east_m"]) == (10.0, -5.0)
        g = Gcs(ready["vehicles"]["2"])
        g.heartbeat()
        g.command(400, 1, target=2)
        ctl.step(1)
        ack = g.wait("COMMAND_ACK", command=400)
        assert ack.result == 2  # DENIED: pre-arm check
        g.close()
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim]\nwarp_drive = 1\n")
    out = subprocess.run(
        [sys.executable, "-m", "sim.cli", "--count", "1", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2 and "sim.warp_drive: expected one of" in out.stderr


def test_workers_split_the_fleet_over_processes() -> None:
    """Two worker processes on ports the OS picks; each worker's ready line says its vehicles'."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.cli", "--count", "4", "--workers", "2", "--base-port", "0"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        lines = [json.loads(proc.stdout.readline()) for _ in range(2)]
        ports = {int(k): int(p) for ln in lines for k, p in ln["vehicles"].items()}
        assert sorted(ports) == [1, 2, 3, 4] and len(set(ports.values())) == 4
        assert len({ln["pid"] for ln in lines}) == 2
        for k in (1, 4):
            g = Gcs(ports[k])
            g.heartbeat()
            assert g.wait("HEARTBEAT").get_srcSystem() == k
            g.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(15)
        assert proc.stdout is not None
        proc.stdout.close()
        assert code == 0


def test_mavproxy_reports_mode_position_and_parameters(tmp_path: Path) -> None:
    """Drives the real mavproxy.py: --master, commands typed on its console (`status`, `param
    show`, `wp list`), output read back."""
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    if not mavproxy.exists():
        pytest.fail("mavproxy.py is not installed (it is a dev dependency)")
    with pool_process("--count", "1") as (_, ready):
        port = ready["vehicles"]["1"]
        proc = subprocess.Popen(
            [
                sys.executable,
                str(mavproxy),
                f"--master=udpout:127.0.0.1:{port}",
                f"--state-basedir={tmp_path}",
                "--default-modules=param,mode,arm,cmdlong,wp",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=tmp_path,
        )
        assert proc.stdin is not None
        try:
            time.sleep(5.0)  # connect, download parameters
            proc.stdin.write("status GLOBAL_POSITION_INT\nparam show SIM_V_MIN\nwp list\n")
            proc.stdin.flush()
            time.sleep(2.0)
            proc.stdin.write("exit\n")
            proc.stdin.flush()
            out, _ = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert "Detected vehicle 1:1" in out
    assert "Mode MANUAL" in out
    assert "GLOBAL_POSITION_INT {" in out and "lat : -3536" in out
    assert "SIM_V_MIN        8.0" in out
    assert "Requesting 0 waypoints" in out  # `wp list`: MISSION_COUNT 0, an empty mission
