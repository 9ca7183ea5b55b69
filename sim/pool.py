"""The vehicle pool: N simulated autopilots, one UDP socket each, one event loop for all.

Vehicle ``k`` listens on ``udpin:HOST:(base_port + k)`` (or an ephemeral port when
``base_port`` is 0) and sends telemetry to whoever spoke valid MAVLink to it. A physics tick
runs at ``rate_hz`` of simulated time; ``speedup`` runs simulated time faster than real time;
``lockstep`` advances only on a ``step`` request on the control port.

The control port (UDP, one JSON object per datagram, on loopback) answers ``ping``,
``ports``, ``step``, ``state``, ``stats``, ``kill``, ``restart``, ``faults``, ``traffic``, ``set_params``
and ``shutdown``; see ``docs/sim.md``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import selectors
import socket
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.dynamics import MODELS, Airframes
from sim.endpoint import Endpoint
from sim.faults import FaultChannel, FaultSpec
from sim.fixedrate import FixedRateLoop
from sim.traffic import Intruder
from sim.vehicle import AUTOPILOTS, Mode, Vehicle, VehicleParams

log = logging.getLogger("gcs_sim")

Address = tuple[str, int]
MAX_DATAGRAMS_PER_READ = 256
MAX_CONTROL_REPLY = 60_000


@dataclass(frozen=True)
class VehicleSpec:
    """How to (re)start one vehicle."""

    sysid: int
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    params: VehicleParams = field(default_factory=VehicleParams)
    seed: int = 0


@dataclass(frozen=True)
class PoolConfig:
    host: str = "127.0.0.1"
    base_port: int = 14600  # vehicle k on base_port + k; 0: ephemeral ports
    rate_hz: float = 50.0
    speedup: float = 1.0
    lockstep: bool = False
    control_port: int | None = None  # 0: ephemeral
    mav_type: int = 1
    signing_key: bytes | None = None
    home_lat_deg: float = -35.363261
    home_lon_deg: float = 149.165230
    home_alt_m: float = 584.0
    altitude_m: float = 100.0
    vehicle: str = "unicycle"  # the airframe model (sim.dynamics.MODELS)
    autopilot: str = "velocity"  # the guided interface (sim.vehicle.AUTOPILOTS)
    seed: int = 0  # turbulence
    aircraft: str = "J3Cub"  # vehicle "jsbsim": an aircraft the jsbsim package ships, or a folder
    fdm_hz: float = 120.0  # vehicle "jsbsim": the flight model's rate


class Slot:
    """One vehicle with its endpoint, socket and fault channels; its motion is row ``row`` of
    the pool's airframes."""

    def __init__(self, spec: VehicleSpec, cfg: PoolConfig, airframes: Airframes, row: int) -> None:
        self.spec = spec
        self.cfg = cfg
        self.airframes, self.row = airframes, row
        self.sock: socket.socket | None = None
        self.port = 0
        self.alive = False
        self.restarts = 0
        self.up: FaultChannel | None = None
        self.down: FaultChannel | None = None
        self.boot(0.0)

    def boot(self, t_s: float) -> None:
        sp = self.spec
        params = dataclasses.replace(sp.params)
        c = self.cfg
        self.vehicle = Vehicle(
            sp.sysid,
            params,
            sp.north_m,
            sp.east_m,
            sp.yaw_rad,
            seed=sp.seed,
            autopilot=c.autopilot,
            alt_m=c.altitude_m,
            home_alt_m=c.home_alt_m,
            airframes=self.airframes,
            row=self.row,
        )
        self.vehicle.state.t_s = t_s
        self.endpoint = Endpoint(
            self.vehicle,
            c.mav_type,
            c.signing_key,
            c.home_lat_deg,
            c.home_lon_deg,
            c.home_alt_m,
        )
        self.boot_time_s = t_s

    def summary(self) -> dict[str, Any]:
        st = self.vehicle.state
        ep = self.endpoint
        senders = {
            f"{k[0]}/{k[1]}": {
                "received": t.received,
                "lost": t.lost,
                "duplicates": t.duplicates,
                "reordered": t.reordered,
            }
            for k, t in ep.senders.items()
        }
        return {
            "id": self.spec.sysid,
            "port": self.port,
            "alive": self.alive,
            "restarts": self.restarts,
            "t_s": st.t_s,
            "north_m": st.north_m,
            "east_m": st.east_m,
            "yaw_rad": st.yaw_rad,
            "alt_m": st.alt_m,
            "v_mps": st.v_mps,
            "yaw_rate_radps": st.yaw_rate_radps,
            "bank_rad": st.bank_rad,
            "climb_mps": st.climb_mps,
            "ground_velocity_mps": list(self.vehicle.af.ground_velocity(self.row)),
            "armed": st.armed,
            "mode": Mode(st.mode).name,
            "failsafe": st.failsafe,
            "counters": ep.counters(),
            "peers": len(ep.peers),
            "rx_datagrams": ep.stats.rx_datagrams,
            "rx_frames": ep.stats.rx_frames,
            "tx_frames": ep.stats.tx_frames,
            "senders": senders,
            "faults_up": _channel_stats(self.up),
            "faults_down": _channel_stats(self.down),
        }


def _channel_stats(ch: FaultChannel | None) -> dict[str, int] | None:
    if ch is None:
        return None
    return {
        "dropped": ch.dropped,
        "duplicated": ch.duplicated,
        "reordered": ch.reordered,
        "queued": len(ch.queue),
    }


class Pool:
    """All vehicles and their sockets; :meth:`serve` runs the event loop until stopped."""

    def __init__(self, cfg: PoolConfig, specs: list[VehicleSpec]) -> None:
        ids = [s.sysid for s in specs]
        if len(set(ids)) != len(ids) or not all(1 <= k <= 250 for k in ids):
            raise ValueError(f"vehicle ids: expected distinct system ids in 1..250, got {ids[:10]}")
        if not (math.isfinite(cfg.rate_hz) and 0 < cfg.rate_hz <= 2000):
            raise ValueError(f"rate_hz: expected a physics rate in (0, 2000] Hz, got {cfg.rate_hz!r}")
        if not (math.isfinite(cfg.speedup) and 0 < cfg.speedup <= 1000):
            raise ValueError(f"speedup: expected a factor in (0, 1000], got {cfg.speedup!r}")
        if cfg.vehicle not in MODELS:
            raise ValueError(f"vehicle: expected one of {', '.join(MODELS)}, got {cfg.vehicle!r}")
        if cfg.autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot: expected one of {', '.join(AUTOPILOTS)}, got {cfg.autopilot!r}")
        self.cfg = cfg
        self.dt_s = 1.0 / cfg.rate_hz
        if cfg.vehicle == "jsbsim":
            from sim.jsbsim_model import JSBSimAirframes

            home = (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
            self.airframes: Airframes = JSBSimAirframes(len(specs), cfg.aircraft, cfg.seed, cfg.fdm_hz, home)
        else:
            self.airframes = Airframes(len(specs), cfg.vehicle, seed=cfg.seed)
        self.slots: dict[int, Slot] = {
            s.sysid: Slot(s, cfg, self.airframes, row) for row, s in enumerate(specs)
        }
        self._flying = np.zeros(len(specs), dtype=bool)
        self.sel = selectors.DefaultSelector()
        self.control: socket.socket | None = None
        self.control_port = 0
        self.t_s = 0.0
        self.ticks = 0
        self.send_errors = 0
        self.sent_to: dict[Address, int] | None = None  # during a lockstep step: datagrams per peer
        self.speedup = cfg.speedup  # changed at run time by ``set_speedup`` (a pace governor)
        self.loop = FixedRateLoop(self.dt_s / cfg.speedup, on_overload=self._overload)
        self._stop = threading.Event()
        self._by_fd: dict[int, Slot] = {}

    # ------------------------------------------------------------------ sockets

    def _bind(self, slot: Slot) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        port = slot.port or (0 if self.cfg.base_port == 0 else self.cfg.base_port + slot.spec.sysid)
        s.bind((self.cfg.host, port))
        s.setblocking(False)
        slot.sock, slot.port, slot.alive = s, s.getsockname()[1], True
        self.sel.register(s, selectors.EVENT_READ, slot)

    def _unbind(self, slot: Slot) -> None:
        if slot.sock is not None:
            self.sel.unregister(slot.sock)
            slot.sock.close()
        slot.sock, slot.alive = None, False

    def open(self) -> None:
        """Bind every vehicle's socket (and the control socket)."""
        for slot in self.slots.values():
            self._bind(slot)
        if self.cfg.control_port is not None:
            c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            c.bind((self.cfg.host, self.cfg.control_port))
            c.setblocking(False)
            self.control, self.control_port = c, c.getsockname()[1]
            self.sel.register(c, selectors.EVENT_READ, None)

    def close(self) -> None:
        for slot in self.slots.values():
            self._unbind(slot)
        if self.control is not None:
            self.sel.unregister(self.control)
            self.control.close()
            self.control = None
        self.sel.close()

    @property
    def ports(self) -> dict[int, int]:
        return {k: s.port for k, s in self.slots.items()}

    def stop(self) -> None:
        self._stop.set()

    @property
    def late_ticks(self) -> int:
        """Physics ticks that started more than one period late (real-time mode)."""
        return self.loop.stats.late_ticks

    @property
    def max_behind_s(self) -> float:
        return self.loop.stats.max_late_s

    # ------------------------------------------------------------------ data path

    def _send(self, slot: Slot, out: list[tuple[bytes, Address]]) -> None:
        if slot.down is not None:
            for data, addr in out:
                slot.down.push(self.t_s, data, addr)
            out = slot.down.pop_ready(self.t_s)
        if slot.sock is None:
            return
        for data, addr in out:
            try:
                slot.sock.sendto(data, addr)
            except OSError:  # peer gone, buffer full: counted, the vehicle carries on
                self.send_errors += 1
                continue
            if self.sent_to is not None:
                self.sent_to[addr] = self.sent_to.get(addr, 0) + 1

    def _guard(self, slot: Slot, what: str, fn: Any, *args: Any) -> Any:
        """Run one vehicle's code; a crash is logged and that vehicle alone is rebooted."""
        try:
            return fn(*args)
        except Exception:
            log.exception("vehicle %d crashed in %s; rebooting it", slot.spec.sysid, what)
            slot.restarts += 1
            slot.boot(self.t_s)
            return []

    def _deliver(self, slot: Slot, data: bytes, addr: Address) -> None:
        if slot.up is not None:
            slot.up.push(self.t_s, data, addr)
            return
        self._send(slot, self._guard(slot, "receive", slot.endpoint.receive, data, addr))

    def _read_one(self, slot: Slot) -> bool:
        """One datagram of ``slot``'s socket, delivered; False when none waited."""
        sock = slot.sock
        if sock is None:
            return False
        try:
            data, addr = sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            self.send_errors += 1
            return False
        self._deliver(slot, data, addr)
        return True

    def _read_ready(self, timeout_s: float, control: bool = True) -> None:
        """Read what waits, in rounds: a round reads one datagram of each vehicle socket the
        selector says is ready (and the control socket, with ``control``); rounds follow until
        no vehicle socket is ready, at most ``MAX_DATAGRAMS_PER_READ``. So each socket is read
        to the end in order, without the read that finds it empty (a failed system call and an
        exception a vehicle a tick, where a round costs one ``select``)."""
        events = self.sel.select(timeout_s)
        for _ in range(MAX_DATAGRAMS_PER_READ):
            got = False
            for key, _ in events:
                if key.data is None:
                    if control:
                        self._control()
                elif self._read_one(key.data):
                    got = True
            if not got:
                return
            events = self.sel.select(0.0)

    def drain_all(self) -> None:
        """Read every vehicle's waiting datagrams (the control socket is left alone)."""
        self._read_ready(0.0, control=False)

    def tick(self) -> None:
        """One physics step of every live vehicle (their autopilots set targets, one airframe
        step moves them all), then each one's due telemetry."""
        self.t_s += self.dt_s
        self.ticks += 1
        dt, flying = self.dt_s, self._flying
        flying[:] = False
        live = [slot for slot in self.slots.values() if slot.alive]
        for slot in live:
            if slot.up is not None:
                for data, addr in slot.up.pop_ready(self.t_s):
                    self._send(slot, self._guard(slot, "receive", slot.endpoint.receive, data, addr))
        stepped = [(slot, slot.vehicle) for slot in live]  # a vehicle rebooted now starts at t_s
        for slot, vehicle in stepped:
            flying[slot.row] = bool(self._guard(slot, "step", vehicle.prepare, dt))
        self.airframes.step(dt, flying)
        for slot, vehicle in stepped:
            if slot.vehicle is vehicle:
                vehicle.advance(dt)
            self._send(slot, self._guard(slot, "tick", slot.endpoint.tick))

    # ------------------------------------------------------------------ control

    def _control(self) -> None:
        assert self.control is not None
        for _ in range(64):
            try:
                data, addr = self.control.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            try:
                req = json.loads(data)
                if not isinstance(req, dict):
                    raise ValueError("expected a JSON object")
                reply = self.handle_control(req)
            except (ValueError, KeyError, TypeError) as exc:
                reply = {"ok": False, "error": str(exc)}
            if isinstance(req, dict) and "rid" in req:
                reply["rid"] = req["rid"]
            body = json.dumps(reply).encode()
            if len(body) > MAX_CONTROL_REPLY:
                reply = {
                    "ok": False,
                    "rid": reply.get("rid"),
                    "error": f"reply of {len(body)} bytes exceeds one datagram; ask for fewer vehicles",
                }
                body = json.dumps(reply).encode()
            try:
                self.control.sendto(body, addr)
            except OSError as exc:  # the asker went away: the pool carries on
                log.warning("control reply to %s failed: %s", addr, exc)

    def _slot(self, req: dict[str, Any]) -> Slot:
        k = req.get("id")
        if k not in self.slots:
            raise KeyError(f"id: expected one of the pool's vehicle ids, got {k!r}")
        return self.slots[k]

    def handle_control(self, req: dict[str, Any]) -> dict[str, Any]:
        cmd = req.get("cmd")
        if cmd == "ping":
            return {"ok": True, "t_s": self.t_s}
        if cmd == "ports":
            return {"ok": True, "vehicles": {str(k): p for k, p in self.ports.items()}}
        if cmd == "step":
            n = req.get("n", 1)
            if not isinstance(n, int) or not 0 <= n <= 1_000_000:
                raise ValueError(f"n: expected a tick count in 0..1000000, got {n!r}")
            self.sent_to = {}
            try:
                self.drain_all()
                for _ in range(n):
                    self.tick()
                sent = [[a[0], a[1], c] for a, c in self.sent_to.items()]
            finally:
                self.sent_to = None
            # "sent": what each peer will find in its socket, so a lockstep driver reads it all
            return {"ok": True, "t_s": self.t_s, "ticks": self.ticks, "sent": sent}
        if cmd == "set_speedup":
            x = req.get("speedup")
            number = isinstance(x, int | float) and not isinstance(x, bool)
            if not number or not (math.isfinite(x) and 0 < x <= 1000):
                raise ValueError(f"speedup: expected a factor in (0, 1000], got {x!r}")
            if self.cfg.lockstep:
                raise ValueError("speedup: a lockstep pool runs at its stepper's pace, it has no speed-up")
            self.speedup = float(x)
            self.loop.set_period(self.dt_s / self.speedup, fresh_window=True)
            log.info("speed-up now %g", self.speedup)
            return {"ok": True, "t_s": self.t_s, "speedup": self.speedup}
        if cmd == "state":
            return {"ok": True, **self._slot(req).summary()}
        if cmd == "stats":
            ids = req.get("ids", [])
            totals: dict[str, int] = {}
            for slot in self.slots.values():
                for k, n in slot.endpoint.counters().items():
                    totals[k] = totals.get(k, 0) + n
            return {
                "ok": True,
                "t_s": self.t_s,
                "ticks": self.ticks,
                "speedup": self.speedup,
                "late_ticks": self.late_ticks,
                "max_behind_s": self.max_behind_s,
                "send_errors": self.send_errors,
                "alive": sum(s.alive for s in self.slots.values()),
                "counters": totals,
                "vehicles": [self._slot({"id": k}).summary() for k in ids],
            }
        if cmd == "kill":
            slot = self._slot(req)
            self._unbind(slot)
            return {"ok": True, "id": slot.spec.sysid}
        if cmd == "restart":
            slot = self._slot(req)
            if slot.alive:
                self._unbind(slot)
            slot.restarts += 1
            slot.boot(self.t_s)
            self._bind(slot)
            return {"ok": True, "id": slot.spec.sysid, "port": slot.port}
        if cmd == "faults":
            slot = self._slot(req)
            seed = int(req.get("seed", slot.spec.sysid))
            up, down = req.get("up"), req.get("down")
            slot.up = FaultChannel(FaultSpec.from_dict(up, "up"), seed) if up else None
            slot.down = FaultChannel(FaultSpec.from_dict(down, "down"), seed + 1000) if down else None
            return {"ok": True}
        if cmd == "traffic":
            slot = self._slot(req)
            raw = req.get("intruders", [])
            if not isinstance(raw, list):
                raise ValueError(f"intruders: expected a list of aircraft, got {raw!r}")
            slot.endpoint.set_traffic(
                [Intruder.from_dict(d, self.t_s, f"intruders[{i}]") for i, d in enumerate(raw)]
            )
            return {"ok": True, "id": slot.spec.sysid, "intruders": len(raw)}
        if cmd == "set_params":
            slot = self._slot(req)
            for name, value in dict(req.get("params", {})).items():
                why = slot.vehicle.set_param(name, float(value))
                if why is not None:
                    raise ValueError(why)
            return {"ok": True}
        if cmd == "shutdown":
            self.stop()
            return {"ok": True}
        raise ValueError(
            "cmd: expected ping, ports, step, set_speedup, state, stats, kill, restart, faults, "
            f"traffic, set_params or shutdown, got {cmd!r}"
        )

    # ------------------------------------------------------------------ loop

    def _overload(self, on: bool, st: Any) -> None:
        if on:
            log.warning(
                "pool overloaded: %.1f %% of the recent physics ticks late (period %.1f ms real)",
                100 * self.loop.recent_late_fraction(),
                1e3 * self.loop.period_s,
            )
        else:
            log.info("pool keeps its rate again")

    def _wait(self, timeout_s: float) -> None:
        self._read_ready(timeout_s)

    def serve_once(self) -> None:
        """One turn of the event loop: a lockstep pool waits for its sockets; a real-time one
        waits for its next tick (reading its sockets meanwhile) or, due, reads what came in
        and ticks. A pool running behind its pace still reads before every tick: waiting only
        when ahead, a loaded pool went up to a second (its resync) without reading its
        vehicles' commands or its control port (measured: ``set_speedup`` unanswered in 2 s
        under one busy core, which ended the bridge's run)."""
        if self.cfg.lockstep:
            self._wait(0.1)
            return
        loop = self.loop
        if loop.due(wait=self._wait, max_wait_s=0.1):
            self._wait(0.0)
            with loop.tick():
                self.tick()

    def serve(self) -> None:
        """Run until :meth:`stop` (or a ``shutdown`` request). Sockets must be open."""
        while not self._stop.is_set():
            self.serve_once()
