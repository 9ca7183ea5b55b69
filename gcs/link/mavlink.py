"""MAVLink 2 sessions from the bridge (system id 255) to vehicles: one :class:`VehicleLink` per
vehicle (telemetry, clocks, health, commands and their acks), :class:`LinkSet` for the fleet.
Bytes go through :mod:`gcs.link.transport` and :mod:`gcs.link.codec`.

pymavlink's ``ardupilotmega`` v2.0 dialect is imported directly, so the protocol version never
depends on the ``MAVLINK20`` environment variable and signing state cannot be dropped by
mavutil picking the v1.0 dialect. :class:`LinkSet` polls every link's transport with one
selector.
"""

from __future__ import annotations

import logging
import math
import selectors
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.config.links import parse_url
from gcs.errors import InputError, LinkError, expected
from gcs.link import codec, signing
from gcs.link.frames import body_command
from gcs.link.tlog import TlogWriter, close_all
from gcs.link.transport import SharedUdp, Transport, UdpHub, UdpHubs, make_transport

log = logging.getLogger("gcs.link")

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_FRAME_BODY_NED = 8
TYPE_MASK_VELOCITY_YAW_RATE = 1511
GUIDED, LOITER, RTL = 15, 12, 11
FORCE_DISARM = 21196
RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


# ----------------------------------------------------------------------------- state


class SeqWindow:
    """Sequence-number loss for one sender in a 128-wide window (duplicates, reordering: not loss)."""

    _FULL = (1 << 128) - 1

    def __init__(self) -> None:
        self.top: int | None = None
        self.start = 0
        self.window = 0  # bit k set: position ``top - k`` was received (k < 128)
        self.received = 0
        self.duplicates = 0

    def add(self, seq: int) -> None:
        if self.top is None:
            self.top = self.start = seq
            self.window = 1
            self.received = 1
            return
        step = (seq - self.top) % 256
        if step and step < 128:
            self.top += step
            self.window = ((self.window << step) | 1) & self._FULL
            self.received += 1
            return
        back = (256 - step) % 256
        bit = 1 << back
        if back >= 128 or self.window & bit:  # seen, or too old to tell
            self.duplicates += 1
            return
        self.window |= bit
        self.received += 1

    @property
    def lost(self) -> int:
        return 0 if self.top is None else max(0, self.top - self.start + 1 - self.received)

    @property
    def loss(self) -> float:
        n = self.received + self.lost
        return self.lost / n if n else 0.0


class VehicleClock:
    """A vehicle's clock mapped onto a local clock without arrival jitter.

    The offset is the smallest ``arrival wall time - vehicle time / speedup`` seen over the
    last ``window_s`` (the sample that waited least), so a late poll or a busy process does not
    move where the vehicle *was*; the window is short so that a simulator lagging its speed-up
    (its clock drifting against the wall) is followed. Stamping states by their arrival instead put several
    centimetres of independent noise (jitter x speed-up x speed) into the neighbours' relative
    positions, which the law differences: Example 1's distributed formation chattered (20 m
    waypoint error). The centralised supervisor keeps arrival times (one process reads every
    vehicle, so most of the delay is common; the stamps did not help it in a loaded test run).
    """

    def __init__(self, window_s: float = 1.0) -> None:
        self.window_s = window_s
        self._q: deque[tuple[float, float]] = deque()
        self._last_vehicle_s = -math.inf
        self.offset_s: float | None = None  # local minus vehicle time (None: no sample yet)
        self.speedup = 1.0  # vehicle seconds per local second of the samples
        self.resets = 0

    def update(self, vehicle_s: float, arrival_wall_s: float, speedup: float) -> None:
        if vehicle_s < self._last_vehicle_s or speedup != self.speedup:  # a reboot, a new speed-up
            self._q.clear()
            self.resets += 1
        self._last_vehicle_s, self.speedup = vehicle_s, speedup
        off = arrival_wall_s - vehicle_s / speedup
        while self._q and self._q[-1][1] >= off:
            self._q.pop()
        self._q.append((arrival_wall_s, off))
        while self._q[0][0] < arrival_wall_s - self.window_s:
            self._q.popleft()
        self.offset_s = self._q[0][1]

    def local_time(self, vehicle_s: float) -> float:
        assert self.offset_s is not None
        return self.offset_s + vehicle_s / self.speedup

    def vehicle_time(self, local_s: float) -> float:
        assert self.offset_s is not None
        return (local_s - self.offset_s) * self.speedup


class LoopDelay:
    """How long after a command is sent the vehicle acts on it, on the clock states are stamped in.

    Each ``TIMESYNC`` answer carries the vehicle's clock when it read the request (``tc1``, the
    clock of ``time_boot_ms``). ``tc1 / speedup - sent`` is the uplink delay minus the
    clock offset; adding the link's current :class:`VehicleClock` offset (which holds the
    least downlink delay seen) gives the lead that carries a state stamped by that same
    mapping to the instant a command sent now takes effect. Offset and lead then move
    together, so ``stamp + lead`` is the vehicle's own time of measurement and of action
    whatever the split between the two directions (which round trips cannot tell apart). The
    least of the last ``window`` answers is kept.
    """

    def __init__(self, window: int = 4) -> None:
        self._raw: deque[float] = deque(maxlen=window)
        self.least_s = math.nan  # the least kept answer (NaN: none)

    def add(self, tc1_s: float, sent_local_s: float, speedup: float) -> None:
        """One answer: the vehicle's time in it (vehicle seconds) and when we asked (local)."""
        r = tc1_s / speedup - sent_local_s
        if math.isfinite(r):
            self._raw.append(r)
            self.least_s = min(self._raw)

    def delay_s(self, offset_s: float | None) -> float | None:
        """Local seconds from a state's stamp to when a command sent now acts, for the clock
        mapping's current ``offset_s``; None before the first answer."""
        if not self._raw or offset_s is None:
            return None
        return max(0.0, self.least_s + offset_s)

    def clear(self) -> None:
        self._raw.clear()
        self.least_s = math.nan


@dataclass
class Telemetry:
    """The latest of each message that matters, with the local receive time (``clock`` seconds)."""

    north_m: float = math.nan
    east_m: float = math.nan
    vn_mps: float = math.nan
    ve_mps: float = math.nan
    yaw_rad: float = math.nan
    yaw_rate_radps: float = math.nan
    t_pos_s: float = -math.inf  # when the position arrived (local clock)
    t_att_s: float = -math.inf
    t_pos_meas_s: float = -math.inf  # when the vehicle measured it, on the local clock (VehicleClock)
    t_att_meas_s: float = -math.inf
    boot_ms: int = 0  # time_boot_ms of the position sample
    att_boot_ms: int = 0  # time_boot_ms of the attitude sample
    mode: int | None = None
    armed: bool = False
    mav_type: int | None = None
    autopilot: int | None = None
    t_heartbeat_s: float = -math.inf
    lat_deg: float = math.nan
    lon_deg: float = math.nan

    @property
    def valid(self) -> bool:
        return math.isfinite(self.north_m) and math.isfinite(self.yaw_rad)


@dataclass(frozen=True)
class FleetTelemetry:
    """Every link's latest telemetry as arrays (one row a link, in the order given), read in
    one pass: what a control tick needs of hundreds of vehicles without a call a vehicle.
    Stamps are mapped as :meth:`VehicleLink.stamps` maps them; NaN where a link has none."""

    north_m: NDArray[np.float64]
    east_m: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]
    vn_mps: NDArray[np.float64]
    ve_mps: NDArray[np.float64]
    yaw_rate_radps: NDArray[np.float64]
    t_pos_s: NDArray[np.float64]  # when the position arrived (local clock)
    t_pos_meas_s: NDArray[np.float64]  # when the vehicle measured it (the clock mapping as it is now)
    t_att_meas_s: NDArray[np.float64]
    last_heard_s: NDArray[np.float64]
    down_after_s: NDArray[np.float64]
    offset_s: NDArray[np.float64]  # the clock mapping's offset (NaN: none yet)
    clock_speedup: NDArray[np.float64]
    loop_least_s: NDArray[np.float64]  # the least TIMESYNC answer kept (NaN: none)
    armed: NDArray[np.bool_]
    guided: NDArray[np.bool_]

    @classmethod
    def of(cls, links: list[VehicleLink]) -> FleetTelemetry:
        rows = [
            (
                t.north_m, t.east_m, t.yaw_rad, t.vn_mps, t.ve_mps, t.yaw_rate_radps, t.t_pos_s,
                t.t_pos_meas_s, t.t_att_meas_s, t.boot_ms, t.att_boot_ms, lk.last_heard_s,
                lk.down_after_s, math.nan if c.offset_s is None else c.offset_s, c.speedup,
                lk.loop_delay.least_s, t.armed, t.mode == GUIDED,
            )
            for lk in links
            for t, c in ((lk.tel, lk.vclock),)
        ]  # fmt: skip
        (north, east, yaw, vn, ve, yaw_rate, t_pos, pos_raw, att_raw, boot_ms, att_boot_ms, heard, down,
         off, sp, least, armed, guided) = np.array(rows, dtype=float).reshape(-1, 18).T  # fmt: skip
        mapped = np.isfinite(off) & np.isfinite(pos_raw)
        with np.errstate(invalid="ignore"):
            pos = np.where(mapped, off + (boot_ms / 1e3) / sp, pos_raw)
            att = np.where(mapped & np.isfinite(att_raw), off + (att_boot_ms / 1e3) / sp, att_raw)
        return cls(
            north, east, yaw, vn, ve, yaw_rate, t_pos, pos, att, heard, down, off, sp, least,
            armed != 0.0, guided != 0.0,
        )  # fmt: skip

    @property
    def valid(self) -> NDArray[np.bool_]:
        """A position and an attitude heard (as :attr:`Telemetry.valid`)."""
        return np.isfinite(self.north_m) & np.isfinite(self.yaw_rad)

    def up(self, now: float) -> NDArray[np.bool_]:
        """Heard within each link's ``down_after_s`` (as :meth:`VehicleLink.is_up`)."""
        return now - self.last_heard_s <= self.down_after_s


POOL_MAX_VEHICLES = 250  # vehicles one link group (a pool, a radio) holds: system ids 1..250


def vehicle_sysid(agent: int) -> int:
    """The MAVLink system id agent ``agent`` (1-based) expects on its own link: ``agent`` up
    to 250, then 1..250 again in each further group of 250 (a fleet above 250 spans several
    pools or radios; the vehicle is identified by its link and its system id)."""
    if not (isinstance(agent, int) and agent >= 1):
        raise InputError(expected("agent", "an agent number >= 1", agent))
    return (agent - 1) % POOL_MAX_VEHICLES + 1


REBOOT_BACKSTEP_MS = 2000  # a sample older than the newest by more than this: the vehicle rebooted


def _older(boot_ms: int, newest_ms: int) -> bool:
    """A telemetry sample measured no later than the newest one already taken (reordered or
    duplicated on the way), unless the step back is large enough to be a reboot."""
    return newest_ms - REBOOT_BACKSTEP_MS < boot_ms <= newest_ms and newest_ms > 0


@dataclass(frozen=True)
class LinkHealth:
    sysid: int
    up: bool
    last_heard_age_s: float
    telemetry_hz: float
    loss: float
    command_age_s: float
    mode: str
    armed: bool


MODE_NAMES = {
    0: "MANUAL",
    1: "CIRCLE",
    2: "STABILIZE",
    5: "FBWA",
    10: "AUTO",
    11: "RTL",
    12: "LOITER",
    15: "GUIDED",
}


@dataclass
class _Pending:
    command: int
    params: tuple[float, ...]
    sent_s: float
    attempts: int
    result: int | None = None
    texts_at_ack: int = 0  # STATUSTEXTs received before the ACK (a refusal's reason comes after)


class VehicleLink:
    """One vehicle: its transport, parser, encoder, telemetry, health and pending commands."""

    def __init__(
        self,
        url: str,
        sysid: int | None = None,
        source_system: int = 255,
        source_component: int = 190,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = time.monotonic,
        down_after_s: float = 0.3,
        hubs: UdpHubs | None = None,
    ) -> None:
        """``hubs``: a ``udpout`` link shares a socket with the other links of these hubs
        (:class:`gcs.link.transport.UdpHubs`), else it has its own."""
        self.url = url
        self.transport = make_transport(url, hubs)
        self.sysid = sysid  # expected system id (None: take the first heartbeat's)
        self.clock = clock
        self.down_after_s = down_after_s
        self.enc = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.decoder = codec.Decoder()
        self.verifier: signing.Verifier | None = None
        if signing_key is not None:
            self.verifier = signing.Verifier(signing_key)
            self.enc.signing.secret_key = signing_key
            self.enc.signing.link_id = 1
            self.enc.signing.timestamp = signing.timestamp_now()
            self.enc.signing.sign_outgoing = True
        self.transport.count = self.count
        self.tel = Telemetry()
        self._speedup = 1.0  # vehicle seconds per local second (the sim pool's speed-up)
        self._paced_since = -math.inf  # local time the present speed-up was set
        self.vclock = VehicleClock()
        self.seq = SeqWindow()
        self.pending: dict[int, _Pending] = {}
        self.texts: deque[str] = deque(maxlen=20)
        self.texts_received = 0
        self.counters: dict[str, int] = {}
        self.last_heard_s = -math.inf
        self.last_command_s = -math.inf
        self._pos_times: deque[float] = deque(maxlen=64)
        self.loop_delay = LoopDelay()
        self._vclock_resets = 0
        self.last_rtt_s: float | None = None  # the last TIMESYNC round trip (local seconds)
        self._timesync_sent: dict[int, float] = {}  # ts1 (ns) -> local send time
        self.tlog: TlogWriter | None = None
        self.forward: Callable[[bytes], None] | None = None

    @staticmethod
    def _new_parser() -> mavlink.MAVLink:
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        return p

    def count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    # ------------------------------------------------------------------ sending

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self._send_frame(msg.pack(self.enc))

    def _send_frame(self, frame: bytes) -> None:
        """Send a frame packed with the encoder's sequence number, then advance it."""
        self.enc.seq = (self.enc.seq + 1) % 256
        if not self.transport.send(frame):
            self.count("send_failed")
        if self.tlog is not None:
            self.tlog.write(frame)
        if self.forward is not None:
            self.forward(frame)

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def command_long(self, command: int, *params: float) -> None:
        """Send a ``COMMAND_LONG`` and track it until its ``COMMAND_ACK`` (see :meth:`LinkSet.command`)."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        prev = self.pending.get(command)
        attempts = prev.attempts + 1 if prev is not None and prev.result is None else 1
        self.pending[command] = _Pending(command, p, self.clock(), attempts)
        self.send(mavlink.MAVLink_command_long_message(self.sysid or 0, 1, command, attempts - 1, *p))

    def set_mode(self, mode: int) -> None:
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def arm(self, arm: bool = True, force: bool = False) -> None:
        self.command_long(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, FORCE_DISARM if force else 0.0
        )

    def stamps(self) -> tuple[float, float]:
        """When the vehicle measured its last position and attitude, on the local clock by the
        clock mapping as it is now (so stamps and :attr:`loop_delay_s` always share one
        offset; a stamp kept from arrival would be off by every later offset change)."""
        t = self.tel
        if self.vclock.offset_s is None or not math.isfinite(t.t_pos_meas_s):
            return t.t_pos_meas_s, t.t_att_meas_s
        att = self.vclock.local_time(t.att_boot_ms / 1e3) if math.isfinite(t.t_att_meas_s) else t.t_att_meas_s
        return self.vclock.local_time(t.boot_ms / 1e3), att

    @property
    def loop_delay_s(self) -> float | None:
        """Local seconds from a telemetry stamp to when a command sent now takes effect (see
        :class:`LoopDelay`); None before the first ``TIMESYNC`` answer."""
        return self.loop_delay.delay_s(self.vclock.offset_s)

    def timesync(self) -> None:
        """Ask for the vehicle's clock (``TIMESYNC`` with ``tc1 = 0``); its answer feeds
        :attr:`loop_delay`."""
        now = self.clock()
        ts1 = max(1, int(now * 1e9))
        while ts1 in self._timesync_sent:
            ts1 += 1
        self._timesync_sent[ts1] = now
        while len(self._timesync_sent) > 16:  # unanswered requests (a lossy link) are forgotten
            del self._timesync_sent[next(iter(self._timesync_sent))]
        self.send(mavlink.MAVLink_timesync_message(0, ts1))

    def set_message_interval(self, msg_id: int, hz: float) -> None:
        self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz if hz > 0 else -1)

    def rejoin(self, telemetry_hz: float) -> None:
        """Ask again for what flying the formation needs: the telemetry streams (a rebooted
        autopilot forgot their rates), GUIDED, armed (each only if missing)."""
        for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
            self.set_message_interval(msg_id, telemetry_hz)
        if self.tel.mode != GUIDED:
            self.set_mode(GUIDED)
        if not self.tel.armed:
            self.arm(True)

    def velocity(self, v_mps: float, omega_radps: float) -> None:
        """Forward speed and counter-clockwise turn rate (paper frame) as a BODY_NED guided command."""
        vx, vy, yaw_rate = body_command(v_mps, omega_radps)
        target = self.sysid or 0
        if self.enc.signing.sign_outgoing:  # pymavlink signs (its timestamp and link id state)
            self.send(
                mavlink.MAVLink_set_position_target_local_ned_message(
                    0, target, 1, MAV_FRAME_BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE,
                    0.0, 0.0, 0.0, vx, vy, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rate,
                )
            )  # fmt: skip
        else:  # the precompiled struct: byte for byte the same frame (tests/test_codec.py)
            self._send_frame(
                codec.pack_set_position_target_local_ned(
                    self.enc.seq, self.enc.srcSystem, self.enc.srcComponent, 0, target, 1,
                    MAV_FRAME_BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE,
                    (0.0, 0.0, 0.0, vx, vy, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rate),
                )
            )  # fmt: skip
        self.last_command_s = self.clock()

    # ------------------------------------------------------------------ receiving

    def shed_superseded(
        self, batch: list[tuple[bytes, float]]
    ) -> list[tuple[bytes, float, list[codec.StateFrame] | None]]:
        """``batch`` (oldest first) without each datagram of nothing but streamed state whose
        every message a newer datagram of the batch carries too; what is dropped is counted
        (``shed_datagrams``, and its frames' sequence numbers, so it is not taken for loss).
        A signed link sheds nothing: only a verified signature says a newer frame is the
        vehicle's, and a forged one must not make the bridge drop a real state. Each kept
        datagram comes with its frames where it is this vehicle's streamed state (for
        :meth:`receive`, which then does not read it again), else None."""
        if self.verifier is not None:
            return [(d, age, None) for d, age in batch]
        newer: set[int] = set()
        drop = [False] * len(batch)
        parsed: list[list[codec.StateFrame] | None] = [None] * len(batch)
        for k in range(len(batch) - 1, -1, -1):
            frames = codec.state_frames(batch[k][0])
            if frames is None or not self._own(frames):
                continue  # parsed as usual (another system's frames are no evidence either)
            parsed[k] = frames
            ids = {f[0] for f in frames}
            if ids <= newer:
                drop[k] = True
                self.count("shed_datagrams")
                for f in frames:  # arrived, not used: not loss
                    self.seq.add(f[1])
            newer |= ids
        return [(d, age, f) for (d, age), f, x in zip(batch, parsed, drop, strict=True) if not x]

    def receive(
        self, datagram: bytes, age_s: float = 0.0, frames: list[codec.StateFrame] | None = None
    ) -> None:
        """Handle one datagram that arrived ``age_s`` real seconds ago (its kernel stamp; taken
        only while the link's clock is the real monotonic clock). ``frames``: the datagram
        already read as this vehicle's streamed state (:meth:`shed_superseded`)."""
        arrival = self.clock()
        if age_s and self.clock is time.monotonic:
            arrival -= age_s
        if frames is None and self.verifier is None and not self.transport.stream:
            frames = codec.state_frames(datagram)
            if frames is not None and not self._own(frames):
                frames = None
        if frames is not None:
            self._take_state(frames, arrival)
            return
        msgs, truncated = self.decoder.feed(datagram, stream=self.transport.stream)
        if truncated:
            self.count("truncated")
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown):
                self.count("bad_data")
                continue
            frame = bytes(m.get_msgbuf())
            if self.verifier is not None:
                reason = self.verifier.check(frame)
                if reason is not None:
                    self.count(reason)
                    continue
            src = m.get_srcSystem()
            if m.get_srcComponent() != 1:
                continue  # only the autopilot component
            if self.sysid is None and m.get_msgId() == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                self.sysid = src
            if src != self.sysid:
                self.count("other_system")
                continue
            if self.tlog is not None:
                self.tlog.write(frame)
            if self.forward is not None:
                self.forward(frame)
            self.seq.add(m.get_seq())
            self.last_heard_s = arrival
            self._handle(m)

    def _own(self, frames: list[codec.StateFrame]) -> bool:
        """Every frame of :func:`codec.state_frames` is this vehicle's autopilot's."""
        sysid = self.sysid
        return all(f[2] == sysid and f[3] == 1 for f in frames)

    def _take_state(self, frames: list[codec.StateFrame], arrival: float) -> None:
        """A datagram of this vehicle's streamed state (:func:`codec.state_frames`): logged,
        forwarded, counted and taken as :meth:`receive` takes the same frames through
        :class:`codec.Decoder`, without making messages."""
        if self.tlog is not None:
            self.tlog.write_frames([f[4] for f in frames])
        for mid, seq, _src, _comp, frame, x in frames:
            if self.forward is not None:
                self.forward(frame)
            self.seq.add(seq)
            self.last_heard_s = arrival
            if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:  # time_boot_ms, x, y, z, vx, vy, vz
                self._position(x[0], x[1], x[2], x[4], x[5])
            elif mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:  # time_boot_ms, roll, pitch, yaw, rates
                self._attitude(x[0], x[3], x[6])
            elif mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:  # time_boot_ms, lat, lon, ...
                self.tel.lat_deg, self.tel.lon_deg = x[1] / 1e7, x[2] / 1e7
            # VFR_HUD: heard, nothing the formation uses (as in _handle)

    def _position(self, boot_ms: int, north_m: float, east_m: float, vn_mps: float, ve_mps: float) -> None:
        """A ``LOCAL_POSITION_NED`` sample, heard at :attr:`last_heard_s`."""
        t = self.tel
        if _older(boot_ms, t.boot_ms):
            self.count("out_of_order_telemetry")  # a jittery link delivered it after a newer one
        elif all(map(math.isfinite, (north_m, east_m, vn_mps, ve_mps))):
            now = self.last_heard_s
            t.north_m, t.east_m, t.vn_mps, t.ve_mps = north_m, east_m, vn_mps, ve_mps
            t.t_pos_s, t.boot_ms = now, boot_ms
            self.vclock.update(boot_ms / 1e3, now, self.speedup)
            if self.vclock.resets != self._vclock_resets:  # a reboot: the old answers mean nothing
                self._vclock_resets = self.vclock.resets
                self.loop_delay.clear()
            t.t_pos_meas_s = self.vclock.local_time(boot_ms / 1e3)
            self._pos_times.append(now)
        else:
            self.count("non_finite_telemetry")

    def _attitude(self, boot_ms: int, yaw_rad: float, yaw_rate_radps: float) -> None:
        """An ``ATTITUDE`` sample, heard at :attr:`last_heard_s`."""
        t = self.tel
        if _older(boot_ms, t.att_boot_ms):
            self.count("out_of_order_telemetry")
        elif math.isfinite(yaw_rad) and math.isfinite(yaw_rate_radps):
            now = self.last_heard_s
            t.yaw_rad, t.yaw_rate_radps, t.t_att_s = yaw_rad, yaw_rate_radps, now
            t.att_boot_ms = boot_ms
            clock = self.vclock
            t.t_att_meas_s = clock.local_time(boot_ms / 1e3) if clock.offset_s is not None else now
        else:
            self.count("non_finite_telemetry")

    def _handle(self, m: mavlink.MAVLink_message) -> None:
        now = self.last_heard_s
        t = self.tel
        mid = m.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self._position(m.time_boot_ms, m.x, m.y, m.vx, m.vy)
        elif mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            self._attitude(m.time_boot_ms, m.yaw, m.yawspeed)
        elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            t.mode, t.mav_type, t.autopilot = m.custom_mode, m.type, m.autopilot
            t.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            t.t_heartbeat_s = now
        elif mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            t.lat_deg, t.lon_deg = m.lat / 1e7, m.lon / 1e7
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
            p = self.pending.get(m.command)
            if p is not None and p.result is None:
                p.result, p.texts_at_ack = m.result, self.texts_received
        elif mid == mavlink.MAVLINK_MSG_ID_STATUSTEXT:
            self.texts.append(m.text)
            self.texts_received += 1
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC and m.tc1 > 0:
            sent = self._timesync_sent.pop(m.ts1, None)
            if sent is None:
                self.count("timesync_unmatched")  # not ours, or answered twice
            elif sent >= self._paced_since:  # asked and answered at one pace: tc1 / speedup holds
                self.last_rtt_s = now - sent
                self.loop_delay.add(m.tc1 / 1e9, sent, self.speedup)

    @property
    def speedup(self) -> float:
        return self._speedup

    @speedup.setter
    def speedup(self, speedup: float) -> None:
        """A new pace: the loop delay measured at the old one (``tc1 / speedup``) is dropped."""
        if speedup != self._speedup:
            self._speedup = speedup
            self._paced_since = self.clock()
            self.loop_delay.clear()

    # ------------------------------------------------------------------ health

    def telemetry_hz(self) -> float:
        ts = self._pos_times
        if len(ts) < 2 or self.clock() - ts[-1] > 1.0:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0]) if ts[-1] > ts[0] else 0.0

    def is_up(self, now: float | None = None) -> bool:
        now = self.clock() if now is None else now
        return now - self.last_heard_s <= self.down_after_s

    def health(self, now: float | None = None) -> LinkHealth:
        now = self.clock() if now is None else now
        mode = MODE_NAMES.get(self.tel.mode, str(self.tel.mode)) if self.tel.mode is not None else "?"
        return LinkHealth(
            self.sysid or 0,
            self.is_up(now),
            now - self.last_heard_s,
            self.telemetry_hz(),
            self.seq.loss,
            now - self.last_command_s,
            mode,
            self.tel.armed,
        )

    @property
    def name(self) -> str:
        """How errors name this vehicle: its system id, or its URL before its first heartbeat."""
        return str(self.sysid) if self.sysid is not None else self.url

    def close(self) -> None:
        self.transport.close()


# ----------------------------------------------------------------------------- many links


def _some_vehicles(names: list[str], of: int, shown: int = 8) -> str:
    """``vehicle 3`` / ``vehicles 3, 5`` / ``40 of 1000 vehicles (1, 2, ... and 32 more)``: an
    error about a large fleet stays readable."""
    if len(names) == 1:
        return f"vehicle {names[0]}"
    if len(names) <= shown:
        return "vehicles " + ", ".join(names)
    return f"{len(names)} of {of} vehicles ({', '.join(names[:shown])} and {len(names) - shown} more)"


@dataclass
class LinkSet:
    """All vehicle links with one selector; optional tlog and traffic forward."""

    links: list[VehicleLink]
    tlog: TlogWriter | None = None
    forward_url: str | None = None
    clock: Callable[[], float] = time.monotonic
    sel: selectors.BaseSelector = field(default_factory=selectors.DefaultSelector)
    heartbeat_s: float = 1.0  # ground-station heartbeat period (real seconds)
    rx_busy_s: float = 0.0  # time spent reading and parsing (not waiting)
    pump: Callable[[], object] | None = None  # lockstep: advance the pool one period (and read it)
    receive_budget_s: float | None = None  # real seconds of reading per poll (None: no limit)

    def __post_init__(self) -> None:
        self._deferred: set[VehicleLink | UdpHub] = set()  # sockets the last poll left unread
        self._carried: list[VehicleLink] = []  # shared-socket links read but left unhandled
        self.behind = False  # the last poll left ready sockets unread
        self.budget_spent_polls = self.shed_datagrams = 0
        self._fwd: Transport | None = None
        self._fwd_parser = VehicleLink._new_parser()
        if self.forward_url is not None:
            scheme, _host, _port = parse_url(self.forward_url)
            if scheme != "udpout":
                raise InputError(expected("forward", "udpout:HOST:PORT", self.forward_url))
            self._fwd = make_transport(self.forward_url)
            self.sel.register(self._fwd.sock, selectors.EVENT_READ, None)
        self.hubs: list[UdpHub] = []  # the shared sockets among the links' transports
        self._by_transport = {lk.transport: lk for lk in self.links}
        for link in self.links:
            if link.tlog is None:  # a link may bring its own (a fleet over several pools: one per pool)
                link.tlog = self.tlog
            if self._fwd is not None:
                link.forward = self._fwd.send
            t = link.transport
            if isinstance(t, SharedUdp):
                if t.hub not in self.hubs:
                    self.hubs.append(t.hub)
                    self.sel.register(t.hub.sock, selectors.EVENT_READ, t.hub)
            else:
                self.sel.register(t.sock, selectors.EVENT_READ, link)
        self._sockets: list[Transport | UdpHub] = [
            *self.hubs,
            *(lk.transport for lk in self.links if not isinstance(lk.transport, SharedUdp)),
        ]

    @property
    def kernel_drops(self) -> int:
        """Datagrams the kernel dropped on the links' sockets (their buffers were full)."""
        return sum(x.kernel_drops for x in self._sockets)

    @property
    def foreign_datagrams(self) -> int:
        """Datagrams the shared sockets received from no link's vehicle (a link's own socket
        counts them in the link's counters, ``foreign_datagram``)."""
        return sum(h.foreign_datagrams for h in self.hubs)

    def poll(self, timeout_s: float) -> int:
        """Read the ready sockets; returns the number of datagrams handled.

        With a :attr:`receive_budget_s` the reading stops once the budget is spent: the
        sockets not read yet go first at the next poll (so none starves), and until a poll
        gets through them all the set is *behind*. Behind, an older datagram of nothing but
        streamed state (``LOCAL_POSITION_NED`` / ``ATTITUDE``) is dropped unread when a newer
        one of the same messages from the same vehicle is waiting: the newest state is what the
        law needs, and a backlog then shrinks instead of growing. Commands' answers, heartbeats
        and text are always read. Both are counted (:attr:`shed_datagrams`,
        :attr:`budget_spent_polls`) and the supervisor says them."""
        n = 0
        # datagrams the last poll read and left in inboxes are here already: do not wait for more
        events = self.sel.select(0.0 if self._carried else max(0.0, timeout_s))
        t0 = time.perf_counter()
        budget = self.receive_budget_s
        deadline = math.inf if budget is None else t0 + budget
        first = self._deferred  # last poll's unread sockets go first
        if first:
            events.sort(key=lambda e: e[0].data not in first)
        deferred: set[VehicleLink | UdpHub] = set()
        carried: list[VehicleLink] = []  # their datagrams wait in their inboxes
        shed = self.behind
        done = 0  # links handled: one at least a poll, so the reading always progresses

        def handle(lk: VehicleLink) -> int:
            nonlocal done
            if done and time.perf_counter() > deadline:
                carried.append(lk)
                return 0
            done += 1
            return self._handle(lk, shed)

        for lk in self._carried:  # what the last poll read and left first
            n += handle(lk)
        for key, _ in events:
            src = key.data
            if src is None:
                n += self._from_forward()
            elif deferred or (done and time.perf_counter() > deadline):
                deferred.add(src)
            elif isinstance(src, UdpHub):
                waiting = set(carried)
                for t in src.read(deadline):
                    lk = self._by_transport[t]
                    if lk not in waiting:  # a carried link's older datagrams go first next poll
                        n += handle(lk)
            else:  # a socket of its own (read now: the deadline was checked above)
                done += 1
                n += self._handle(src, shed)
        self._carried = carried
        self._deferred = deferred
        if deferred or carried:
            self.budget_spent_polls += 1
        self.behind = bool(deferred or carried)
        self.rx_busy_s += time.perf_counter() - t0
        return n

    def _handle(self, link: VehicleLink, shed: bool) -> int:
        """Read one link's waiting datagrams (behind: without the superseded ones)."""
        batch = link.transport.recv()
        if shed and len(batch) > 1:
            kept = link.shed_superseded(batch)
            self.shed_datagrams += len(batch) - len(kept)
            for d, age, frames in kept:
                link.receive(d, age, frames)
            return len(kept)
        for d, age in batch:
            link.receive(d, age)
        return len(batch)

    def _from_forward(self) -> int:
        """Frames from the forward peer (a ground station watching) go to the vehicle they target."""
        assert self._fwd is not None
        targets = [(lk.sysid, lk) for lk in self.links if lk.sysid is not None]  # ids repeat across pools
        n = 0
        for d, _ in self._fwd.recv():
            for m in self._fwd_parser.parse_buffer(d) or []:
                if isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown):
                    continue
                ts = getattr(m, "target_system", 0)
                for sysid, link in targets:
                    if ts in (0, sysid):
                        link.transport.send(bytes(m.get_msgbuf()))
                n += 1
            self._fwd_parser = VehicleLink._new_parser()
        return n

    def wait(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Pump the links until ``done()`` or the timeout; heartbeats keep flowing meanwhile."""
        heartbeat_s = self.heartbeat_s
        t_end = self.clock() + timeout_s
        next_hb = self.clock()
        while True:
            if done():
                return True
            now = self.clock()
            if now >= t_end:
                return False
            if now >= next_hb:
                for lk in self.links:
                    lk.heartbeat()
                next_hb = now + heartbeat_s
            if self.pump is not None:
                self.pump()
            else:
                self.poll(min(0.02, t_end - now))

    def command(
        self,
        links: list[VehicleLink],
        command: int,
        params: tuple[float, ...],
        timeout_s: float = 1.0,
        retries: int = 3,
        what: str = "",
    ) -> None:
        """Send one ``COMMAND_LONG`` to each link and wait for every ``COMMAND_ACK``, retrying a
        silent vehicle up to ``retries`` times (silent: no answer ``timeout_s`` after the last
        answer of any link). Raises :class:`LinkError` naming each vehicle that
        answered other than ACCEPTED (with its last STATUSTEXT) or never answered."""
        label = what or f"command {command}"
        for lk in links:
            lk.command_long(command, *params)
        for attempt in range(retries + 1):
            self._await_answers(links, command, timeout_s)
            silent = [lk for lk in links if lk.pending[command].result is None]
            if not silent or attempt == retries:
                break
            for lk in silent:
                lk.command_long(command, *params)
        problems: dict[str, list[str]] = {}  # what went wrong -> the vehicles it went wrong for
        reasons = self.refusal_reasons(links, command, timeout_s)
        ids = Counter(lk.sysid for lk in links)
        for lk in links:
            r = lk.pending[command].result
            # system ids repeat across pools (vehicle_sysid): then the link's URL says which
            name = lk.name if ids[lk.sysid] < 2 else f"{lk.sysid} at {lk.url}"
            if r is None:
                problems.setdefault(f"no COMMAND_ACK after {retries + 1} tries", []).append(name)
            elif r != mavlink.MAV_RESULT_ACCEPTED:
                why = f" ({reasons[lk.url]})" if reasons.get(lk.url) else ""
                problems.setdefault(f"{RESULT_NAMES.get(r, r)}{why}", []).append(name)
        if problems:
            raise LinkError(
                f"{label}: expected ACCEPTED from every vehicle, got "
                + "; ".join(
                    _some_vehicles(names, len(links)) + f": {what}" for what, names in problems.items()
                )
            )

    def _await_answers(self, links: list[VehicleLink], command: int, timeout_s: float) -> None:
        """Until every link answered ``command``, or ``timeout_s`` passed with no new answer: a
        large fleet on a busy machine answers in a queue, and a vehicle is silent only once the
        answers stopped coming (bounded: each extension needs one more answer)."""

        def answered() -> int:
            return sum(lk.pending[command].result is not None for lk in links)

        got = answered()
        while got < len(links):
            before = got
            self.wait(lambda before=before: answered() > before, timeout_s)
            got = answered()
            if got == before:
                return

    def refusal_reasons(
        self, links: list[VehicleLink], command: int, timeout_s: float = 0.5
    ) -> dict[str, str | None]:
        """For each link (by its URL) whose last ``command`` was refused: the STATUSTEXT the
        vehicle sent with the refusal (it follows the ``COMMAND_ACK``; waited for at most
        ``timeout_s``), else its last STATUSTEXT, else None."""
        refused = [
            lk
            for lk in links
            if (p := lk.pending.get(command)) is not None
            and p.result is not None
            and p.result != mavlink.MAV_RESULT_ACCEPTED
        ]
        self.wait(
            lambda: all(lk.texts_received > lk.pending[command].texts_at_ack for lk in refused), timeout_s
        )
        return {lk.url: (lk.texts[-1] if lk.texts else None) for lk in refused}

    def close(self) -> None:
        for hub in self.hubs:
            self.sel.unregister(hub.sock)
        for lk in self.links:
            if not isinstance(lk.transport, SharedUdp):
                try:
                    self.sel.unregister(lk.transport.sock)
                except (KeyError, ValueError):
                    log.debug("link %s was not registered", lk.url)
            lk.close()
        if self._fwd is not None:
            self.sel.unregister(self._fwd.sock)
            self._fwd.close()
        self.sel.close()
        close_all([self.tlog, *(lk.tlog for lk in self.links)])
