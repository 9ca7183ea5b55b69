"""One vehicle's MAVLink 2 endpoint: bytes in, bytes out, no sockets.

The pool hands every received datagram to :meth:`Endpoint.receive` and calls
:meth:`Endpoint.tick` on each physics tick; both return ``(frame, address)`` pairs to send.
Implemented from the MAVLink spec with pymavlink's ``ardupilotmega`` v2.0 dialect imported
directly (so no ``MAVLINK20`` environment variable is involved and no signing state is lost).

Robustness: each datagram is parsed on its own (UDP never splits a frame), so garbage or a
truncated frame cannot poison the next datagram, buffers never grow, and a sender becomes a
peer only after a frame with a valid CRC (and, with signing on, a valid signature).
"""

from __future__ import annotations

import logging
import math
import time
from collections import OrderedDict
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim import signing, wire
from sim.linkstats import LinkStats, SeqTracker
from sim.missions import MissionStore
from sim.traffic import ADSB_RATE_HZ, Intruder, latlon, send_adsb
from sim.vehicle import Mode, Telemetry, Vehicle

log = logging.getLogger("gcs_sim")

Address = tuple[str, int]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_FIXED_WING = 1
MAV_TYPE_GCS = 6
MAX_PEERS = 8
MAX_SENDERS = 64
PEER_EXPIRY_S = 30.0
STATUSTEXT_MIN_INTERVAL_S = 1.0
FORCE_DISARM_MAGIC = 21196

# default telemetry periods (s), ArduPilot-like stream rates
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 4.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}
STREAMABLE = frozenset(DEFAULT_RATES_HZ) | {
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION,
}
ON_REQUEST_ONLY = frozenset({mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_HOME_POSITION})
WIND_RATE_HZ = 2.0  # ardupilotmega WIND, streamed by an ArduPlane autopilot (its EXTRA3 group)
GUIDED_SLEW_COMMANDS = (
    mavlink.MAV_CMD_GUIDED_CHANGE_SPEED,
    mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    mavlink.MAV_CMD_GUIDED_CHANGE_HEADING,
)
# REQUEST_DATA_STREAM stream ids -> messages (ArduPilot's grouping)
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (mavlink.MAVLINK_MSG_ID_SYS_STATUS,),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (mavlink.MAVLINK_MSG_ID_WIND,),
}
MAX_DATAGRAM_BYTES = 1400  # frames packed per datagram: below an Ethernet MTU's UDP payload
UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})


MISSION_MESSAGES = frozenset(
    (
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
        mavlink.MAVLINK_MSG_ID_MISSION_COUNT,
        mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
        mavlink.MAVLINK_MSG_ID_MISSION_ACK,
    )
)


class _Collector:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


class Endpoint:
    """MAVLink 2 protocol for one :class:`~sim.vehicle.Vehicle` (system id = ``vehicle.sysid``)."""

    def __init__(
        self,
        vehicle: Vehicle,
        mav_type: int = MAV_TYPE_FIXED_WING,
        signing_key: bytes | None = None,
        home_lat_deg: float = -35.363261,
        home_lon_deg: float = 149.165230,
        home_alt_m: float = 584.0,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.vehicle = vehicle
        self.sysid = vehicle.sysid
        self.mav_type = mav_type
        self.home = (home_lat_deg, home_lon_deg, home_alt_m)
        self.wall_clock = wall_clock
        self.out = _Collector()
        self.mav = mavlink.MAVLink(self.out, srcSystem=self.sysid, srcComponent=1)
        self.rx = self._new_parser()
        self.verifier: signing.Verifier | None = None
        if signing_key is not None:
            self.verifier = signing.Verifier(signing_key)
            self.mav.signing.secret_key = signing_key
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = signing.now_timestamp(wall_clock())
            self.mav.signing.sign_outgoing = True
        self.peers: OrderedDict[Address, float] = OrderedDict()
        self.senders: OrderedDict[tuple[int, int], SeqTracker] = OrderedDict()
        self.stats = LinkStats()
        self.missions = MissionStore(self.mav, self.stats.count)
        self.periods_s: dict[int, float] = {m: 1.0 / hz for m, hz in DEFAULT_RATES_HZ.items()}
        self.arduplane = vehicle.autopilot == "arduplane"
        if self.arduplane:
            self.periods_s[mavlink.MAVLINK_MSG_ID_WIND] = 1.0 / WIND_RATE_HZ
        self.next_due_s: dict[int, float] = dict.fromkeys(self.periods_s, 0.0)
        self._soonest_due_s = 0.0  # the earliest of next_due_s (-inf: to be found again)
        self._measured: Telemetry | None = None
        self._measured_at = math.nan
        self._last_text_s: dict[str, float] = {}
        self.traffic: list[Intruder] = []  # the pool's traffic fault: reported as ADSB_VEHICLE

    @staticmethod
    def _new_parser() -> mavlink.MAVLink:
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        return p

    # ------------------------------------------------------------------ helpers

    @property
    def now_s(self) -> float:
        return self.vehicle.state.t_s

    def _flush(self, to: list[Address]) -> list[tuple[bytes, Address]]:
        """What this step produced, as datagrams to each address: the frames packed in order,
        up to :data:`MAX_DATAGRAM_BYTES` a datagram, as an autopilot's UDP link sends its
        buffer (PX4 does; a vehicle's position and attitude of one step travel together, and
        both ends make half the system calls)."""
        frames, self.out.frames = self.out.frames, []
        self.stats.tx_frames += len(frames) * max(1, len(to))
        if len(frames) == 1:
            self.stats.tx_bytes += len(frames[0]) * max(1, len(to))
            return [(frames[0], a) for a in to]
        self.stats.tx_bytes += sum(len(f) for f in frames) * max(1, len(to))
        packed: list[bytes] = []
        for f in frames:
            if packed and len(packed[-1]) + len(f) <= MAX_DATAGRAM_BYTES:
                packed[-1] += f
            else:
                packed.append(f)
        return [(f, a) for f in packed for a in to]

    def _statustext(self, severity: int, text: str, key: str | None = None) -> None:
        k = key or text
        last = self._last_text_s.get(k)
        if last is not None and self.now_s - last < STATUSTEXT_MIN_INTERVAL_S:
            return
        self._last_text_s[k] = self.now_s
        self.mav.statustext_send(severity, text[:50].encode())

    def _ack(self, command: int, result: int, msg: mavlink.MAVLink_message) -> None:
        self.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    # ------------------------------------------------------------------ outgoing messages

    def _boot_ms(self) -> int:
        return int(self.now_s * 1000) & 0xFFFFFFFF

    def _emit(self, framer: wire.Framer, fields: tuple[float, ...]) -> None:
        """One streamed message in the outgoing buffer, numbered in the link's sequence:
        framed by the precompiled struct (pymavlink's bytes), or by pymavlink on a signed
        link (its signing timestamp and link id state)."""
        mav = self.mav
        if self.verifier is not None:
            mav.send(mavlink.mavlink_map[framer.msg_id](*fields))
            return
        self.out.frames.append(framer.frame(mav.seq, mav.srcSystem, mav.srcComponent, *fields))
        mav.seq = (mav.seq + 1) % 256

    def _measure(self) -> Telemetry:
        """The vehicle's measurement at this step: taken once a step, so the messages of one
        step (position, attitude, ...) report one state and one draw of sensor noise."""
        t_s = self.vehicle.state.t_s
        if self._measured_at != t_s or self._measured is None:
            self._measured, self._measured_at = self.vehicle.telemetry(), t_s
        return self._measured

    def _send_message(self, msg_id: int) -> bool:
        v = self.vehicle
        st = v.state
        tel = self._measure()
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            if st.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if st.mode == Mode.GUIDED:
                base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            if st.mode in (Mode.LOITER, Mode.RTL):
                base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
            status = mavlink.MAV_STATE_ACTIVE if st.armed else mavlink.MAV_STATE_STANDBY
            self.mav.heartbeat_send(self.mav_type, MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(st.mode), status, 3)
        elif msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = 0b1111111
            loss = max((s.loss_ratio for s in self.senders.values()), default=0.0)
            self.mav.sys_status_send(
                sensors,
                sensors,
                sensors,
                100,
                12600,
                -1,
                90,
                int(loss * 10000),
                sum(s.lost for s in self.senders.values()) & 0xFFFF,
                0,
                0,
                0,
                0,
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            fields = (
                self._boot_ms(),
                tel.north_m,
                tel.east_m,
                -tel.alt_m,
                tel.vn_mps,
                tel.ve_mps,
                -tel.climb_mps,
            )
            self._emit(wire.LOCAL_POSITION_NED, fields)
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            pitch = math.asin(max(-1.0, min(1.0, tel.climb_mps / tel.v_mps))) if tel.v_mps > 0.1 else 0.0
            fields = (self._boot_ms(), tel.roll_rad, pitch, tel.yaw_rad, 0.0, 0.0, tel.yaw_rate_radps)
            self._emit(wire.ATTITUDE, fields)
        elif msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            alt0 = self.home[2]
            lat, lon = latlon(self.home, tel.north_m, tel.east_m)
            hdg = round(math.degrees(tel.yaw_rad) * 100) % 36000
            fields = (
                self._boot_ms(),
                round(lat * 1e7),
                round(lon * 1e7),
                round((alt0 + tel.alt_m) * 1000),
                round(tel.alt_m * 1000),
                round(tel.vn_mps * 100),
                round(tel.ve_mps * 100),
                round(-tel.climb_mps * 100),
                hdg,
            )
            self._emit(wire.GLOBAL_POSITION_INT, fields)
        elif msg_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            gs = math.hypot(tel.vn_mps, tel.ve_mps)
            heading = round(math.degrees(tel.yaw_rad)) % 360
            alt = self.home[2] + tel.alt_m if self.arduplane else tel.alt_m  # ArduPilot: AMSL
            fields = (tel.v_mps, gs, heading, 50 if st.armed else 0, alt, tel.climb_mps)
            self._emit(wire.VFR_HUD, fields)
        elif msg_id == mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE:
            send_adsb(self.mav, self.traffic, self.now_s, self.home)
        elif msg_id == mavlink.MAVLINK_MSG_ID_WIND:
            # ArduPlane's send_wind: the direction the wind comes from, horizontal speed, vertical
            direction = math.degrees(math.atan2(-tel.wind_e_mps, -tel.wind_n_mps))
            self.mav.wind_send(direction, math.hypot(tel.wind_n_mps, tel.wind_e_mps), 0.0)
        elif msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | (
                    mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    if self.arduplane
                    else mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                )
            )
            self.mav.autopilot_version_send(
                caps, (4 << 24) | (5 << 16), 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, self.sysid
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            alt0, (hn, he) = self.home[2], self.vehicle.home
            lat, lon = latlon(self.home, hn, he)
            self.mav.home_position_send(
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt0 * 1000),
                hn,
                he,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )
        else:
            return False
        return True

    def _param_value(self, name: str) -> None:
        names = list(self.vehicle.param_table)
        self.mav.param_value_send(
            name.encode(),
            self.vehicle.param_value(name),
            mavlink.MAV_PARAM_TYPE_REAL32,
            len(names),
            names.index(name),
        )

    # ------------------------------------------------------------------ incoming

    def receive(self, data: bytes, addr: Address) -> list[tuple[bytes, Address]]:
        """Handle one datagram; returns the replies to send."""
        self.stats.rx_datagrams += 1
        self.stats.rx_bytes += len(data)
        msgs = self._parse(data)
        if self.rx.buf_len() > 0:  # a truncated frame at the end: drop it, start clean
            self.stats.count("truncated")
            self.rx = self._new_parser()
        replies_to_sender = False  # at least one valid frame came from addr
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                self.stats.count("bad_crc" if "CRC" in str(getattr(m, "reason", "")) else "bad_data")
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self.stats.count("unknown_msgid")
                continue
            if self.verifier is not None:
                if m.get_msgId() in UNSIGNED_OK and not (m.get_msgbuf()[0] == 0xFD and m.get_msgbuf()[2] & 1):
                    pass
                else:
                    reason = self.verifier.check(bytes(m.get_msgbuf()), self.wall_clock())
                    if reason is not None:
                        self.stats.count(reason)
                        self._statustext(mavlink.MAV_SEVERITY_WARNING, f"signing: {reason}", reason)
                        continue
            self.stats.rx_frames += 1
            self._track(m)
            self._add_peer(addr)
            replies_to_sender = True
            self._handle(m)
        # replies go to the sender once it is a valid peer; notices about rejected frames go to
        # the established peers only (an unauthenticated sender learns nothing)
        return self._flush([addr] if replies_to_sender else list(self.peers))

    def _parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """The frames in one datagram, as pymavlink's robust parser gives them. A datagram that
        is one good guided command is unpacked by a precompiled struct (:mod:`sim.wire`); any
        other single MAVLink 2 frame with known flags goes straight to pymavlink's ``decode``
        (what its parser calls for such a frame, without its byte-buffer steps)."""
        fast = wire.SET_POSITION_TARGET_LOCAL_NED.unframe(data)  # the guided command, most of them
        if fast is not None:
            return [fast]
        if wire.one_frame(data):
            try:
                return [self.rx.decode(bytearray(data))]
            except mavlink.MAVError as reason:
                return [mavlink.MAVLink_bad_data(bytearray(data), reason.message)]
        return self.rx.parse_buffer(data) or []

    def _add_peer(self, addr: Address) -> None:
        self.peers[addr] = self.now_s
        self.peers.move_to_end(addr)
        while len(self.peers) > MAX_PEERS:
            self.peers.popitem(last=False)

    def _track(self, m: mavlink.MAVLink_message) -> None:
        key = (m.get_srcSystem(), m.get_srcComponent())
        tr = self.senders.get(key)
        if tr is None:
            tr = self.senders[key] = SeqTracker()
            while len(self.senders) > MAX_SENDERS:
                self.senders.popitem(last=False)
        self.senders.move_to_end(key)
        tr.add(m.get_seq())

    def _for_me(self, m: mavlink.MAVLink_message, comp: bool = True) -> bool:
        ts = getattr(m, "target_system", 0)
        if ts not in (0, self.sysid):
            self.stats.count("other_target")
            return False
        tc = getattr(m, "target_component", 0)
        if comp and tc not in (0, 1):
            self.stats.count("other_target")
            return False
        return True

    def _handle(self, m: mavlink.MAVLink_message) -> None:
        v = self.vehicle
        mid = m.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            if m.type == MAV_TYPE_GCS:
                v.gcs_heartbeat()
        elif mid in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
            if self._for_me(m):
                self._command(m)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_MODE:
            if self._for_me(m, comp=False):
                ok, _why = (
                    v.set_mode(m.custom_mode)
                    if m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    else (False, "base_mode without custom mode")
                )
                self._ack(
                    mavlink.MAVLINK_MSG_ID_SET_MODE,
                    mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED,
                    m,
                )
        elif mid == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if self._for_me(m):
                ok, why = v.command(m.coordinate_frame, m.type_mask, m.vx, m.vy, m.vz, m.yaw_rate, m.z)
                if self.arduplane:  # ArduPlane ignores it silently, or says the altitude change
                    if ok:
                        self._statustext(
                            mavlink.MAV_SEVERITY_INFO, f"Change alt to {v.guided.alt_target_m:.1f}"
                        )
                elif not ok:
                    self._statustext(mavlink.MAV_SEVERITY_WARNING, f"guided cmd {why}", why)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            if self._for_me(m):
                v.attitude_target(m.type_mask, tuple(m.q), m.thrust)
        elif mid in MISSION_MESSAGES:
            if self._for_me(m):
                self.missions.handle(m)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_me(m):
                for name in v.param_table:
                    self._param_value(name)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._for_me(m):
                names = list(v.param_table)
                name = (
                    m.param_id
                    if m.param_index < 0
                    else (names[m.param_index] if m.param_index < len(names) else "")
                )
                if name in v.param_table:
                    self._param_value(name)
                else:
                    self.stats.count("param_unknown")
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_SET:
            if self._for_me(m):
                if m.param_id not in v.param_table:
                    self.stats.count("param_unknown")
                    self._statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown param {m.param_id}")
                    return
                why = v.set_param(m.param_id, float(m.param_value))
                if why is not None:
                    self.stats.count("param_refused")
                    self._statustext(mavlink.MAV_SEVERITY_WARNING, why)
                self._param_value(m.param_id)
        elif mid == mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            if self._for_me(m):
                ids = (
                    tuple(DATA_STREAMS.values())
                    if m.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                    else (DATA_STREAMS.get(m.req_stream_id, ()),)
                )
                for group in ids:
                    for msg_id in group:
                        self._set_rate(msg_id, float(m.req_message_rate) if m.start_stop else 0.0)
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC and m.tc1 == 0:
            # tc1: the responder's time since boot in ns (ArduPilot answers micros64() * 1000),
            # the clock of ``time_boot_ms``, so a ground station can map it like telemetry
            self.mav.timesync_send(max(1, round(self.now_s * 1e9)), m.ts1)

    def _set_rate(self, msg_id: int, hz: float) -> None:
        if hz <= 0:
            self.periods_s.pop(msg_id, None)
            self.next_due_s.pop(msg_id, None)
            self._soonest_due_s = -math.inf
        else:
            period = 1.0 / hz
            self.periods_s[msg_id] = period
            # on the grid of the period since boot (ArduPilot buckets its streams by interval):
            # messages at one rate go out at one step, in one datagram, whenever each was asked
            self.next_due_s[msg_id] = math.ceil(self.now_s / period - 1e-6) * period
            self._soonest_due_s = -math.inf

    def _command(self, m: mavlink.MAVLink_message) -> None:
        v = self.vehicle
        cmd = m.command
        R = mavlink
        result = R.MAV_RESULT_ACCEPTED
        after: int | None = None
        why = ""
        if cmd == R.MAV_CMD_COMPONENT_ARM_DISARM:
            ok, why = v.arm(m.param1 >= 0.5, force=round(m.param2) == FORCE_DISARM_MAGIC)
            result = R.MAV_RESULT_ACCEPTED if ok else R.MAV_RESULT_DENIED
        elif cmd == R.MAV_CMD_DO_SET_MODE:
            if int(m.param1) & R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                ok, why = v.set_mode(int(m.param2))
                result = R.MAV_RESULT_ACCEPTED if ok else R.MAV_RESULT_DENIED
            else:
                result, why = R.MAV_RESULT_DENIED, "DO_SET_MODE needs MAV_MODE_FLAG_CUSTOM_MODE_ENABLED"
        elif cmd == R.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(m.param1), m.param2
            if msg_id not in (STREAMABLE - ON_REQUEST_ONLY) | (
                {mavlink.MAVLINK_MSG_ID_WIND} if self.arduplane else set()
            ):
                result, why = R.MAV_RESULT_DENIED, f"message {msg_id} cannot be streamed"
            elif not math.isfinite(interval_us):
                result, why = R.MAV_RESULT_DENIED, "interval is not finite"
            elif interval_us == 0:
                self._set_rate(msg_id, DEFAULT_RATES_HZ.get(msg_id, 0.0))
            elif interval_us < 0:
                self._set_rate(msg_id, 0.0)
            else:
                self._set_rate(msg_id, min(1e6 / interval_us, 400.0))
        elif cmd == R.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(m.param1)
            if msg_id in STREAMABLE:
                after = msg_id
            else:
                result, why = R.MAV_RESULT_DENIED, f"message {msg_id} not supported"
        elif cmd == R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after = R.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        elif cmd == R.MAV_CMD_GET_HOME_POSITION:
            after = R.MAVLINK_MSG_ID_HOME_POSITION
        elif cmd in GUIDED_SLEW_COMMANDS and self.arduplane:
            if m.get_msgId() == R.MAVLINK_MSG_ID_COMMAND_INT:
                frame, z = m.frame, float(m.z)
            else:  # COMMAND_LONG: param7 as z, in the relative frame
                frame, z = R.MAV_FRAME_GLOBAL_RELATIVE_ALT, float(m.param7)
            result, why = v.guided_command(cmd, frame, m.param1, m.param2, m.param3, z)
        elif cmd == R.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            v.set_mode(Mode.RTL)
        elif cmd == R.MAV_CMD_NAV_LOITER_UNLIM:
            v.set_mode(Mode.LOITER)
        else:
            result, why = R.MAV_RESULT_UNSUPPORTED, f"command {cmd} unsupported"
            self.stats.count("unsupported_command")
        self._ack(cmd, result, m)
        if result != R.MAV_RESULT_ACCEPTED and why:
            self._statustext(R.MAV_SEVERITY_WARNING, why)
        if after is not None:
            self._send_message(after)

    # ------------------------------------------------------------------ periodic

    def tick(self) -> list[tuple[bytes, Address]]:
        """Telemetry that is due at the vehicle's current time, for every live peer."""
        now = self.now_s
        peers = self.peers
        while peers:  # least recently heard first (receive moves a sender to the end)
            addr, seen = next(iter(peers.items()))
            if now - seen <= PEER_EXPIRY_S:
                break
            del peers[addr]
        if not peers:
            return []
        if now + 1e-9 >= self._soonest_due_s:  # most steps of a fast physics rate send nothing
            due_times = self.next_due_s
            for msg_id, period in self.periods_s.items():
                due = due_times.get(msg_id, now)
                if now + 1e-9 >= due:
                    self._send_message(msg_id)
                    due_times[msg_id] = due + period if now - due < period else now + period
            self._soonest_due_s = min(due_times.values(), default=math.inf)
        if self.vehicle.state.events:
            for severity, text in self.vehicle.drain_events():
                self._statustext(severity, text)
        if not self.out.frames:
            return []
        return self._flush(list(peers))

    def set_traffic(self, traffic: list[Intruder]) -> None:
        """Report these aircraft from now on, ``ADSB_RATE_HZ`` each (none: the stream stops)."""
        self.traffic = list(traffic)
        self._set_rate(mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE, ADSB_RATE_HZ if self.traffic else 0.0)

    def counters(self) -> dict[str, int]:
        """Vehicle counters (rejections, failsafes) and endpoint counters (parsing, signing) merged."""
        out = dict(self.vehicle.state.counters)
        for k, n in self.stats.counters.items():
            out[k] = out.get(k, 0) + n
        return out
