"""A pytest plugin for SITL-style tests of operator scripts (entry point ``pytest11: gcs``).

Installed with the package, so any project's tests get, with no import:

* ``vehicle_pool`` - a factory: ``vehicle_pool(count=1, lockstep=False, speedup=1.0, *args)``
  starts a real ``gcs-sim`` on free loopback ports and returns a :class:`VehiclePool` (its
  ports, ``url(k)``, ``step(n)`` in lockstep, ``faults(k, ...)``, ``state(k)``: the vehicle's
  true state and counters). Every pool is stopped when the test ends, pass or fail.
* ``fleet`` - a factory: ``fleet(config, lockstep=True, **connect_kw)`` returns a connected
  :class:`gcs.fleet.Fleet` on its own pool, in the test's temporary folder, torn down after.
* helpers: :class:`GroundStation` (a pymavlink ground station on one vehicle port),
  :func:`arm_guided`, :func:`pool_process`, :func:`wait_for`.

``docs/testing.md`` has a worked example. Everything talks over real UDP on 127.0.0.1.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from gcs.errors import GcsError, ProcessError
from sim.procs import parent_watch

if TYPE_CHECKING:  # the stack is imported inside the fixtures: loading the plugin costs nothing
    from gcs.fleet import Fleet


@contextmanager
def pool_process(
    *args: str, timeout_s: float = 20.0
) -> Iterator[tuple[subprocess.Popen[str], dict[str, Any]]]:
    """``gcs-sim`` as a real subprocess on free loopback ports; yields (process, its ready line
    as a dict). Terminated (then killed) on exit."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.cli", "--base-port", "0", "--control-port", "0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=parent_watch(),
    )
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if not line:
            err = proc.stderr.read() if proc.stderr else ""
            raise ProcessError(f"gcs-sim: expected its ready line, got none: {err.strip()[-300:]}")
        yield proc, json.loads(line)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for f in (proc.stdout, proc.stderr):
            if f is not None:
                f.close()


class VehiclePool:
    """A running ``gcs-sim``: where its vehicles listen and what its control port tells."""

    def __init__(self, proc: subprocess.Popen[str], ready: dict[str, Any], lockstep: bool) -> None:
        self.proc = proc
        self.lockstep = lockstep
        self.ports: dict[int, int] = {int(k): int(v) for k, v in ready["vehicles"].items()}
        from gcs.live.pools import PoolClient

        self.control = PoolClient(int(ready["control"]))

    def url(self, sysid: int) -> str:
        """The address a ground station or a :class:`gcs.fleet.Fleet` talks to vehicle ``sysid`` at."""
        return f"udpout:127.0.0.1:{self.ports[sysid]}"

    def step(self, n: int = 1) -> float:
        """Lockstep pools: advance ``n`` physics ticks (telemetry sent); the pool's time after."""
        if not self.lockstep:
            raise GcsError("vehicle_pool.step: expected a lockstep pool (lockstep=True), got a real-time one")
        return float(self.control.request({"cmd": "step", "n": int(n)})["t_s"])

    def state(self, sysid: int) -> dict[str, Any]:
        """Vehicle ``sysid``'s true state (position, yaw, speed, mode, armed) and its counters."""
        return self.control.request({"cmd": "state", "id": sysid})

    def faults(
        self,
        sysid: int,
        up: dict[str, float] | None = None,
        down: dict[str, float] | None = None,
        seed: int = 0,
    ) -> None:
        """Radio faults on vehicle ``sysid``: ``up`` (to the vehicle) and ``down`` (telemetry),
        each with ``loss``, ``duplicate``, ``latency_s``, ``jitter_s`` (see docs/sim.md)."""
        self.control.request({"cmd": "faults", "id": sysid, "up": up or {}, "down": down or {}, "seed": seed})

    def close(self) -> None:
        self.control.close()


class GroundStation:
    """A pymavlink ground station (system 255, component 190) talking to one vehicle port."""

    def __init__(self, port: int, source_system: int = 255) -> None:
        from pymavlink import mavutil

        self._mavutil = mavutil
        self.m = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=source_system, source_component=190
        )
        self.mav = self.m.mav

    def heartbeat(self) -> None:
        mav = self._mavutil.mavlink
        self.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def drain(self, quiet_s: float = 0.15, limit_s: float = 5.0) -> list[Any]:
        """Every message that arrives until the link is quiet for ``quiet_s`` (at most ``limit_s``)."""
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
        """The next ``mtype`` message whose fields equal ``match``; AssertionError after ``timeout_s``."""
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
        """A guided velocity and yaw-rate command (default ``MAV_FRAME_BODY_NED``, NED yaw rate)."""
        self.mav.set_position_target_local_ned_send(
            0, target, 1, frame, mask, 0, 0, 0, v_mps, vy, vz, 0, 0, 0, 0, yaw_rate_radps
        )

    def close(self) -> None:
        self.m.close()


def arm_guided(gs: GroundStation, step: Callable[[int], Any]) -> None:
    """Heartbeat, arm, GUIDED (``step`` advances a lockstep pool); checks both ACKs."""
    gs.heartbeat()
    gs.command(400, 1)
    gs.command(176, 1, 15)
    step(1)
    acks = [m for m in gs.drain() if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(400, 0), (176, 0)], acks


def wait_for(cond: Callable[[], Any], timeout_s: float = 5.0, step_s: float = 0.005) -> bool:
    """Poll ``cond()`` until it is true or ``timeout_s`` passed; its last value."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(step_s)
    return bool(cond())


@pytest.fixture
def vehicle_pool() -> Iterator[Callable[..., VehiclePool]]:
    """Factory of real ``gcs-sim`` pools on free loopback ports, all stopped after the test."""
    with ExitStack() as stack:

        def start(count: int = 1, lockstep: bool = False, speedup: float = 1.0, *args: str) -> VehiclePool:
            flags = ["--count", str(count), "--speedup", repr(float(speedup)), *args]
            if lockstep:
                flags.append("--lockstep")
            proc, ready = stack.enter_context(pool_process(*flags))
            pool = VehiclePool(proc, ready, lockstep)
            stack.callback(pool.close)
            return pool

        yield start


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Callable[..., Fleet]]:
    """Factory of connected fleets (``Fleet.connect(config, sim=True, ...)``) on their own pools,
    lockstep by default, writing into the test's temporary folder; all closed after the test."""
    with ExitStack() as stack:
        made = [0]

        def connect(config: Any, lockstep: bool = True, **kw: Any) -> Fleet:
            made[0] += 1
            kw.setdefault("out_dir", tmp_path / f"fleet-{made[0]}")
            from gcs.fleet import Fleet

            return stack.enter_context(Fleet.connect(config, sim=True, lockstep=lockstep, **kw))

        yield connect
