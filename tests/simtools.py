"""Test helpers: an in-process vehicle pool on loopback and a pymavlink ground station."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from typing import Any

from pymavlink import mavutil

from sim.control import PoolControl
from sim.pool import Pool, PoolConfig, VehicleSpec


@contextmanager
def running_pool(specs: list[VehicleSpec], **cfg: Any):
    """A pool serving in a background thread on ephemeral loopback ports; always torn down."""
    cfg.setdefault("base_port", 0)
    cfg.setdefault("control_port", 0)
    pool = Pool(PoolConfig(**cfg), specs)
    pool.open()
    th = threading.Thread(target=pool.serve, daemon=True)
    th.start()
    ctl = PoolControl("127.0.0.1", pool.control_port)
    try:
        yield pool, ctl
    finally:
        pool.stop()
        th.join(5)
        pool.close()
        ctl.close()


@contextmanager
def pool_process(*args: str, timeout_s: float = 20.0):
    """``gcs-sim`` as a real subprocess; yields (process, ready-line dict)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.cli", "--base-port", "0", "--control-port", "0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"gcs-sim did not start: {proc.stderr.read()}")
        yield proc, json.loads(line)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


class Gcs:
    """A pymavlink ground station (system 255) talking to one vehicle port."""

    def __init__(self, port: int, source_system: int = 255) -> None:
        self.m = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=source_system, source_component=190
        )
        self.mav = self.m.mav

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def drain(self, quiet_s: float = 0.15, limit_s: float = 5.0) -> list[Any]:
        """Every message that arrives until the link is quiet for ``quiet_s``."""
        out: list[Any] = []
        t_end = time.monotonic() + limit_s
        last = time.monotonic()
        while time.monotonic() < t_end:
            m = self.m.recv_msg()
            if m is None:
                if time.monotonic() - last > quiet_s:
                    break
                time.sleep(0.005)
                continue
            last = time.monotonic()
            if m.get_type() != "BAD_DATA":
                out.append(m)
        return out

    def wait(self, mtype: str, timeout_s: float = 3.0, **match: Any) -> Any:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            m = self.m.recv_match(type=mtype, blocking=True, timeout=0.1)
            if m is not None and all(getattr(m, k) == v for k, v in match.items()):
                return m
        raise AssertionError(f"no {mtype} {match} within {timeout_s} s")

    def command(self, cmd: int, *params: float, target: int = 1) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target, 1, cmd, 0, *p)

    def velocity(
        self,
        v_mps: float,
        yaw_rate_radps: float,
        frame: int = 8,
        mask: int = 1511,
        target: int = 1,
        vy: float = 0.0,
        vz: float = 0.0,
    ) -> None:
        self.mav.set_position_target_local_ned_send(
            0, target, 1, frame, mask, 0, 0, 0, v_mps, vy, vz, 0, 0, 0, 0, yaw_rate_radps
        )

    def close(self) -> None:
        self.m.close()


def arm_guided(gcs: Gcs, ctl: PoolControl) -> None:
    """Heartbeat, arm, GUIDED; checks both ACKs."""
    gcs.heartbeat()
    gcs.command(400, 1)
    gcs.command(176, 1, 15)
    ctl.step(1)
    acks = [m for m in gcs.drain() if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(400, 0), (176, 0)], acks


def free_port() -> int:
    """A free loopback TCP port (for Zenoh endpoints)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def wait_for(cond: Any, timeout_s: float = 5.0, step_s: float = 0.005) -> bool:
    """Poll ``cond()`` until true or the timeout; returns its last value."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(step_s)
    return bool(cond())
