"""One MAVLink 2 session from the bridge (system id 255) to one vehicle: its transport,
parser, encoder, telemetry, clocks, health, commands and their acks.

pymavlink's ``ardupilotmega`` v2.0 dialect is imported directly, so the protocol version never
depends on the ``MAVLINK20`` environment variable and signing state cannot be dropped by
mavutil picking the v1.0 dialect."""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link import codec, signing
from gcs.link.adsb import EARTH_RADIUS_M, AdsbTable
from gcs.link.estimators import LoopDelay, SeqWindow, VehicleClock, older
from gcs.link.fence import MISSION_MESSAGES, Transfer
from gcs.link.frames import body_command
from gcs.link.ids import (
    FORCE_DISARM,
    GUIDED,
    MAV_AUTOPILOT_INVALID,
    MAV_FRAME_BODY_NED,
    MAV_TYPE_GCS,
    MODE_NAMES,
    TYPE_MASK_VELOCITY_YAW_RATE,
)
from gcs.link.setpoints import CHANGE_HEADING, CHANGE_SPEED, GUIDED_SLEW, SetpointSender
from gcs.link.telemetry import LinkHealth, Telemetry
from gcs.link.tlog import TlogWriter
from gcs.link.transport import UdpHubs, make_transport

WIND_SMOOTH_S = 5.0  # the wind estimate's time constant (vehicle s)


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
        self.setpoints = SetpointSender()  # ArduPlane GUIDED set-points: what was sent, what came back
        self.params: dict[str, float] = {}  # PARAM_VALUEs heard
        self.mission_transfer: Transfer | None = None  # a fence transfer in progress
        self.adsb = AdsbTable()  # the traffic its ADS-B receiver reports (ADSB_VEHICLE)
        self._global_ms = -1  # time_boot_ms of the last GLOBAL_POSITION_INT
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

    def request_params(self, names: tuple[str, ...]) -> None:
        for name in names:
            self.send(mavlink.MAVLink_param_request_read_message(self.sysid or 0, 1, name.encode(), -1))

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

    def plane_setpoints(
        self, airspeed_mps: float | None, course_rad: float | None, accel_mps2: float, roll_rad: float | None
    ) -> None:
        """ArduPlane's GUIDED set-points: ``GUIDED_CHANGE_SPEED`` and ``GUIDED_CHANGE_HEADING``
        (course over ground) when changed beyond their deadbands or due again (ArduPlane keeps
        them: a repeat only covers a lost one), ``SET_ATTITUDE_TARGET`` roll every call; a
        command the vehicle keeps refusing is no longer sent (:class:`SetpointSender`)."""
        now = self.clock()
        sp = self.setpoints
        if airspeed_mps is not None and sp.due(CHANGE_SPEED, airspeed_mps, now):
            self._command_int(CHANGE_SPEED, 0.0, airspeed_mps, 0.0)
        if course_rad is not None:
            deg = math.degrees(course_rad) % 360.0
            if sp.due(CHANGE_HEADING, deg, now):
                self._command_int(CHANGE_HEADING, 0.0, deg, accel_mps2)  # 0: course over ground
        if roll_rad is not None:
            half = roll_rad / 2.0
            q = [math.cos(half), math.sin(half), 0.0, 0.0]
            # ignore the pitch and yaw rates, throttle and the full attitude: ArduPlane takes the
            # roll (its roll-rate bit is clear) and leaves pitch and throttle to TECS
            self.send(
                mavlink.MAVLink_set_attitude_target_message(0, self.sysid or 0, 1, 0b11000110, q, 0, 0, 0, 0)
            )
        self.last_command_s = now

    def _command_int(self, command: int, p1: float, p2: float, p3: float) -> None:
        self.send(
            mavlink.MAVLink_command_int_message(
                self.sysid or 0, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 0,
                p1, p2, p3, 0.0, 0, 0, 0.0,
            )
        )  # fmt: skip
        self.setpoints.sent(command, p2, self.clock())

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
            elif mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:  # time_boot_ms, lat, lon, alt, rel
                self._global(x[0], x[1], x[2], x[4])
            elif mid == mavlink.MAVLINK_MSG_ID_VFR_HUD:  # airspeed, groundspeed, heading, ...
                self._airspeed(x[0])

    def _position(self, boot_ms: int, north_m: float, east_m: float, vn_mps: float, ve_mps: float) -> None:
        """A ``LOCAL_POSITION_NED`` sample, heard at :attr:`last_heard_s`."""
        t = self.tel
        if older(boot_ms, t.boot_ms):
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
            if boot_ms == self._global_ms:  # the global position of this instant came first
                self._origin()
        else:
            self.count("non_finite_telemetry")

    def _global(self, boot_ms: int, lat_e7: int, lon_e7: int, rel_alt_mm: int) -> None:
        """A ``GLOBAL_POSITION_INT``; with the local position of the same instant, the planar
        origin's lat/lon (flat earth about the vehicle)."""
        t = self.tel
        t.lat_deg, t.lon_deg, t.alt_m = lat_e7 / 1e7, lon_e7 / 1e7, rel_alt_mm / 1e3
        self._global_ms = boot_ms
        self._origin()

    def _origin(self) -> None:
        """The planar origin from the global and local positions of one instant (either first)."""
        t = self.tel
        if self._global_ms == t.boot_ms and math.isfinite(t.north_m) and math.isfinite(t.lat_deg):
            t.origin_lat_deg = t.lat_deg - math.degrees(t.north_m / EARTH_RADIUS_M)
            cos = math.cos(math.radians(t.lat_deg))
            t.origin_lon_deg = t.lon_deg - math.degrees(t.east_m / (EARTH_RADIUS_M * max(cos, 1e-6)))

    def _airspeed(self, airspeed_mps: float) -> None:
        """A ``VFR_HUD`` airspeed. Heard in the datagram of a position and an attitude (one
        measurement of the vehicle), it is a sample of the wind, ground velocity minus air
        velocity, smoothed over ``WIND_SMOOTH_S`` vehicle seconds into ``tel.wind_est_*``."""
        t = self.tel
        if not math.isfinite(airspeed_mps):
            return
        t.airspeed_mps = airspeed_mps
        now = self.last_heard_s
        t.t_air_s = now
        if t.t_pos_s != now or t.t_att_s != now:
            return
        wn = t.vn_mps - airspeed_mps * math.cos(t.yaw_rad)
        we = t.ve_mps - airspeed_mps * math.sin(t.yaw_rad)
        if not math.isfinite(t.t_wind_est_s):
            t.wind_est_n_mps, t.wind_est_e_mps = wn, we
        else:
            a = -math.expm1(-max(now - t.t_wind_est_s, 0.0) * self.speedup / WIND_SMOOTH_S)
            t.wind_est_n_mps += a * (wn - t.wind_est_n_mps)
            t.wind_est_e_mps += a * (we - t.wind_est_e_mps)
        t.t_wind_est_s = now

    def _attitude(self, boot_ms: int, yaw_rad: float, yaw_rate_radps: float) -> None:
        """An ``ATTITUDE`` sample, heard at :attr:`last_heard_s`."""
        t = self.tel
        if older(boot_ms, t.att_boot_ms):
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
            self._global(m.time_boot_ms, m.lat, m.lon, m.relative_alt)
        elif mid == mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE:
            self.adsb.take(m, now)
        elif mid == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            self._airspeed(m.airspeed)
        elif mid == mavlink.MAVLINK_MSG_ID_WIND:
            # ArduPilot: the direction the wind comes from, and its horizontal speed
            frm = math.radians(m.direction)
            t.wind_n_mps, t.wind_e_mps = -m.speed * math.cos(frm), -m.speed * math.sin(frm)
            t.t_wind_s = now
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_VALUE:
            self.params[m.param_id] = float(m.param_value)
        elif mid in MISSION_MESSAGES:
            if self.mission_transfer is not None:
                self.mission_transfer.take(m)
        elif mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            t.capabilities = int(m.capabilities)
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
            if m.command in GUIDED_SLEW:
                self.setpoints.acked(m.command, m.result, now)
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
