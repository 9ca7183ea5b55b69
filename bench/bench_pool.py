"""Vehicle pool benchmarks: real-time capacity and per-message cost.

Run: ``.venv/bin/python bench/bench_pool.py`` (part of ``make bench``).

* capacity: ``gcs-sim`` with N vehicles at 50 Hz physics, default telemetry rates, every
  vehicle streaming to a ground-station socket that heartbeats all of them; after 10 s the
  pool reports ticks, late ticks and its worst lag behind real time.
* per-message cost: the endpoint handling one guided command and producing one telemetry
  message, against a raw loopback UDP send + receive of a datagram of the same size, in
  this process.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mav2

from bench.common import fmt_s, median_s
from sim.control import PoolControl
from sim.endpoint import Endpoint
from sim.vehicle import Vehicle

RATE_HZ = 50.0


def capacity(count: int, seconds: float = 10.0, workers: int = 1, base_port: int = 0) -> dict:
    args = [sys.executable, "-m", "sim.cli", "--count", str(count), "--rate-hz", str(RATE_HZ)]
    if workers > 1:
        args += ["--workers", str(workers), "--base-port", str(base_port)]
    else:
        args += ["--base-port", "0", "--control-port", "0"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    try:
        readies = [json.loads(proc.stdout.readline()) for _ in range(workers)]
        ports = [int(p) for r in readies for p in r["vehicles"].values()]
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        gcs.setblocking(False)
        enc = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
        hb = mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
        received = 0
        t0 = time.monotonic()
        next_hb = t0
        while time.monotonic() - t0 < seconds:
            if time.monotonic() >= next_hb:
                for p in ports:
                    gcs.sendto(hb.pack(enc), ("127.0.0.1", p))
                    enc.seq = (enc.seq + 1) % 256
                next_hb += 1.0
            try:
                while True:
                    gcs.recvfrom(2048)
                    received += 1
            except BlockingIOError:
                time.sleep(0.002)
        stats = []
        if workers == 1:
            with PoolControl("127.0.0.1", readies[0]["control"], timeout_s=10) as ctl:
                s = ctl.request("stats")
                stats.append(s)
        elapsed = time.monotonic() - t0
        gcs.close()
    finally:
        proc.terminate()
        proc.wait(20)
    out = {"vehicles": count, "workers": workers, "telemetry_msgs_per_s": received / elapsed}
    if stats:
        s = stats[0]
        out.update(
            ticks=s["ticks"],
            expected_ticks=int(elapsed * RATE_HZ),
            late_ticks=s["late_ticks"],
            max_behind_ms=1e3 * s["max_behind_s"],
        )
    return out


def per_message() -> None:
    v = Vehicle(1)
    v.arm(True)
    v.set_mode(15)
    v.params.cmd_ttl_s = 1e9
    ep = Endpoint(v)
    gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = mav2.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 8, 1511, 0, 0, 0, 10.0, 0, 0, 0, 0, 0, 0, 0.02
    ).pack(gcs)
    addr = ("127.0.0.1", 9)
    ep.receive(frame, addr)
    t_cmd = median_s(lambda: ep.receive(frame, addr), repeat=7, number=5000)

    def telemetry() -> None:
        ep._send_message(mav2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        ep.out.frames.clear()

    t_tel = median_s(telemetry, repeat=7, number=5000)
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    dst = b.getsockname()

    def raw() -> None:
        a.sendto(frame, dst)
        b.recvfrom(2048)

    t_raw = median_s(raw, repeat=7, number=5000)
    a.close()
    b.close()
    print(
        f"per message: guided command in (parse + handle) {fmt_s(t_cmd)}, "
        f"telemetry out (pack) {fmt_s(t_tel)}, "
        f"raw loopback UDP send+recv {fmt_s(t_raw)}: ratios {t_cmd / t_raw:.2f}x and {t_tel / t_raw:.2f}x"
    )


def step_cost(
    count: int = 250, steps: int = 200, vehicle: str = "unicycle", autopilot: str = "velocity"
) -> dict:
    """The pool's own cost per vehicle and physics step, in this process: ``count`` vehicles in
    a lockstep pool on loopback, each streaming position and attitude at 50 Hz and sent one
    guided command a step (a velocity set-point, or for ``arduplane`` a
    ``GUIDED_CHANGE_HEADING``, which is acknowledged); the reading of the commands and the step
    (physics, telemetry, sends) are timed apart. A baseline is this function run with the
    unicycle and the velocity autopilot, or from another checkout."""
    from sim.pool import Pool, PoolConfig, VehicleSpec
    from sim.vehicle import VehicleParams

    params = VehicleParams(v_min_mps=20.0, v_max_mps=28.0, cruise_mps=24.0) if vehicle == "jsbsim" else None
    specs = [
        VehicleSpec(k, 30.0 * k, 0.0, 0.0, params or VehicleParams(), seed=k) for k in range(1, count + 1)
    ]
    pool = Pool(
        PoolConfig(base_port=0, control_port=0, lockstep=True, vehicle=vehicle, autopilot=autopilot), specs
    )
    pool.open()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
    gcs.setblocking(False)
    enc = mav2.MAVLink(None, srcSystem=255, srcComponent=190)

    def to_all(make) -> None:
        for k, port in pool.ports.items():
            gcs.sendto(make(k).pack(enc), ("127.0.0.1", port))
            enc.seq = (enc.seq + 1) % 256

    def drain() -> None:
        try:
            while True:
                gcs.recvfrom(65535)
        except BlockingIOError:
            pass

    try:
        to_all(lambda k: mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        to_all(lambda k: mav2.MAVLink_command_long_message(k, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        to_all(lambda k: mav2.MAVLink_set_mode_message(k, 1, 15))
        for msg_id in (mav2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav2.MAVLINK_MSG_ID_ATTITUDE):
            to_all(
                lambda k, m=msg_id: mav2.MAVLink_command_long_message(k, 1, 511, 0, m, 20000, 0, 0, 0, 0, 0)
            )
        pool.drain_all()
        drain()
        if autopilot == "arduplane":
            cmd = [
                mav2.MAVLink_command_int_message(k, 1, 6, 43002, 0, 0, 0, 30.0 + k % 90, 5.0, 0, 0, 0, 0)
                for k in range(count + 1)
            ]
        else:
            cmd = [
                mav2.MAVLink_set_position_target_local_ned_message(
                    0, k, 1, 8, 1511, 0, 0, 0, 12, 0, 0, 0, 0, 0, 0, 0.01
                )
                for k in range(count + 1)
            ]
        read_s = step_s = 0.0
        for n in range(steps + 20):
            to_all(lambda k: cmd[k])
            t0 = time.perf_counter()
            pool.drain_all()
            t1 = time.perf_counter()
            pool.tick()
            t2 = time.perf_counter()
            drain()
            if n >= 20:  # warmed up
                read_s += t1 - t0
                step_s += t2 - t1
    finally:
        pool.close()
        gcs.close()
    per = steps * count
    return {"read_us": 1e6 * read_s / per, "step_us": 1e6 * step_s / per}


if __name__ == "__main__":
    per_message()
    base = step_cost()
    print(
        f"pool step cost, 250 vehicles in lockstep: reading a guided command {base['read_us']:.1f} us, "
        f"a physics step with telemetry {base['step_us']:.1f} us, per vehicle (unicycle, velocity)"
    )
    rows = (
        ("fixed-wing", "velocity", 250),
        ("fixed-wing", "arduplane", 250),
        ("unicycle", "arduplane", 250),
        ("jsbsim", "arduplane", 50),  # one J3Cub flight model per vehicle at 120 Hz
    )
    for vehicle, autopilot, n in rows:
        c = step_cost(count=n, vehicle=vehicle, autopilot=autopilot)
        print(
            f"pool step cost, {vehicle} + {autopilot}: command {c['read_us']:.1f} us "
            f"({c['read_us'] / base['read_us']:.2f}x the unicycle's), step {c['step_us']:.1f} us "
            f"({c['step_us'] / base['step_us']:.2f}x), per vehicle, {n} vehicles"
        )
    for n in (16, 64, 128, 250):
        r = capacity(n)
        held = r["ticks"] >= 0.99 * r["expected_ticks"] and r["late_ticks"] <= 0.01 * r["ticks"]
        print(
            f"pool capacity: {n:3d} vehicles x {RATE_HZ:.0f} Hz: "
            f"ticks {r['ticks']}/{r['expected_ticks']}, late "
            f"{r['late_ticks']} ({100 * r['late_ticks'] / max(r['ticks'], 1):.2f} %), worst lag "
            f"{r['max_behind_ms']:.1f} ms, telemetry {r['telemetry_msgs_per_s']:,.0f} msg/s -> "
            f"{'held in real time' if held else 'FELL BEHIND'}"
        )
    r = capacity(250, workers=2, base_port=24000)
    print(
        f"pool capacity: 250 vehicles x {RATE_HZ:.0f} Hz over 2 workers: telemetry "
        f"{r['telemetry_msgs_per_s']:,.0f} msg/s (expected about {250 * 18:,})"
    )
