"""The vehicle pool over real UDP on loopback, with pymavlink as the ground station."""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from simtools import Gcs, arm_guided, running_pool

from sim import wire
from sim.control import PoolControlError
from sim.endpoint import Endpoint
from sim.fixedrate import RESYNC_BEHIND_S, FixedRateLoop
from sim.linkstats import SeqTracker
from sim.pool import Pool, PoolConfig, VehicleSpec
from sim.vehicle import Vehicle, VehicleParams

DT = 0.02  # 50 Hz physics


def f32(x: float) -> float:
    return float(np.float32(x))


def _types(msgs, name):
    return [m for m in msgs if m.get_type() == name]


@pytest.mark.deterministic
def test_heartbeat_and_telemetry_at_their_rates(one) -> None:
    _, ctl, gcs = one
    gcs.heartbeat()
    ctl.step(250)  # 5 s of simulated time
    msgs = gcs.drain()
    hb = _types(msgs, "HEARTBEAT")
    assert 5 <= len(hb) <= 6 and hb[0].autopilot == 3 and hb[0].type == 1
    assert 20 <= len(_types(msgs, "LOCAL_POSITION_NED")) <= 21
    for name in ("SYS_STATUS", "ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD"):
        assert _types(msgs, name), name
    # SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED at 25 Hz, ATTITUDE off
    gcs.command(511, 32, 40_000)
    gcs.command(511, 30, -1)
    ctl.step(100)  # 2 s
    msgs = gcs.drain()
    assert [(a.command, a.result) for a in _types(msgs, "COMMAND_ACK")] == [(511, 0), (511, 0)]
    assert 50 <= len(_types(msgs, "LOCAL_POSITION_NED")) <= 51
    assert not _types(msgs, "ATTITUDE")
    # REQUEST_DATA_STREAM (MAVProxy-style): EXTRA1 (ATTITUDE) at 10 Hz
    gcs.mav.request_data_stream_send(1, 1, 10, 10, 1)
    ctl.step(50)
    assert 10 <= len(_types(gcs.drain(), "ATTITUDE")) <= 11
    # REQUEST_MESSAGE and AUTOPILOT_VERSION
    gcs.command(512, 148)
    ctl.step(1)
    msgs = gcs.drain()
    assert _types(msgs, "COMMAND_ACK")[0].result == 0
    av = _types(msgs, "AUTOPILOT_VERSION")
    assert av and av[0].capabilities & 8192 and av[0].uid == 1


def _expected_ned(n, e, yaw, v, w, ticks):
    for _ in range(ticks):
        if abs(w) < 1e-12:
            n, e = n + v * DT * math.cos(yaw), e + v * DT * math.sin(yaw)
        else:
            n += v / w * (math.sin(yaw + w * DT) - math.sin(yaw))
            e += -v / w * (math.cos(yaw + w * DT) - math.cos(yaw))
        yaw += w * DT
    return n, e, yaw


@pytest.mark.deterministic
def test_guided_commands_move_the_vehicle_as_the_unicycle_says(one) -> None:
    _, ctl, gcs = one
    gcs.mav.param_set_send(1, 1, b"CMD_TTL", 100.0, 9)
    arm_guided(gcs, ctl)  # one tick at cruise, straight north
    st = ctl.state(1)
    n, e, yaw = st["north_m"], st["east_m"], st["yaw_rad"]
    assert (n, e, yaw) == (pytest.approx(11.5 * DT), 0.0, 0.0)
    for v, w, ticks in ((10.0, 0.0, 50), (12.0, 0.05, 100), (9.0, -0.08, 75), (14.0, 0.0, 25)):
        gcs.velocity(v, w)
        ctl.step(ticks)
        n, e, yaw = _expected_ned(n, e, yaw, f32(v), f32(w), ticks)
    st = ctl.state(1)
    assert st["north_m"] == pytest.approx(n, abs=1e-6)
    assert st["east_m"] == pytest.approx(e, abs=1e-6)
    assert math.remainder(st["yaw_rad"] - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    gcs.command(511, 32, 20_000)  # LOCAL_POSITION_NED every tick
    ctl.step(3)
    gcs.drain()
    ctl.step(1)  # the telemetry agrees to float32 precision
    pos = _types(gcs.drain(), "LOCAL_POSITION_NED")[-1]
    st = ctl.state(1)
    assert pos.x == pytest.approx(st["north_m"], abs=1e-3) and pos.y == pytest.approx(st["east_m"], abs=1e-3)


@pytest.mark.deterministic
def test_positive_yaw_rate_turns_clockwise_seen_from_above(one) -> None:
    _, ctl, gcs = one
    arm_guided(gcs, ctl)
    gcs.velocity(10.0, 0.05)
    ctl.step(20)
    st = ctl.state(1)
    # heading north, turning clockwise (seen from above, north up): toward east
    assert st["yaw_rad"] > 0 and st["east_m"] > 0 and st["north_m"] > 0
    att = _types(gcs.drain(), "ATTITUDE")[-1]
    assert att.yawspeed > 0 and att.roll > 0  # right wing down in a right turn


@pytest.mark.deterministic
def test_every_bad_command_is_rejected_and_counted(one) -> None:
    _, ctl, gcs = one
    gcs.heartbeat()
    gcs.velocity(10.0, 0.0)  # disarmed
    gcs.command(400, 1)
    ctl.step(1)
    gcs.velocity(10.0, 0.0)  # armed but MANUAL
    gcs.command(176, 1, 15)
    ctl.step(1)
    gcs.velocity(10.0, 0.0, frame=7)  # MAV_FRAME_LOCAL_OFFSET_NED
    gcs.velocity(10.0, 0.0, mask=0)  # position + everything
    gcs.velocity(float("nan"), 0.0)
    gcs.velocity(10.0, float("inf"))
    gcs.velocity(50.0, 1.0)  # valid, clamped to the limits
    ctl.step(1)
    st = ctl.state(1)
    c = st["counters"]
    assert c["rejected_disarmed"] == 1 and c["rejected_mode"] == 1
    assert c["rejected_frame"] == 1 and c["rejected_mask"] == 1 and c["rejected_non_finite"] == 2
    assert c["commands"] == 1 and c["clamped"] == 1
    texts = [m.text for m in _types(gcs.drain(), "STATUSTEXT")]
    assert any("rejected_frame" in t for t in texts) and any("rejected_non_finite" in t for t in texts)
    ctl.step(10)
    st = ctl.state(1)
    assert st["v_mps"] == pytest.approx(15.0) and st["yaw_rate_radps"] == pytest.approx(math.pi / 35)
    # LOCAL_NED velocity (MAVSDK mask 1479) is accepted too
    gcs.velocity(9.0, 0.0, frame=1, mask=1479)
    ctl.step(1)
    assert ctl.state(1)["counters"]["commands"] == 2


@pytest.mark.deterministic
def test_command_ttl_then_hold_then_loiter_then_resume(one) -> None:
    _, ctl, gcs = one
    gcs.mav.param_set_send(1, 1, b"CMD_TTL", 0.5, 9)
    gcs.mav.param_set_send(1, 1, b"FS_HOLD_S", 2.0, 9)
    gcs.mav.param_set_send(1, 1, b"FS_GCS_TIMEOUT", 1000.0, 9)
    arm_guided(gcs, ctl)
    gcs.velocity(14.0, 0.06)
    ctl.step(25)  # 0.5 s: still the command
    st = ctl.state(1)
    assert st["failsafe"] == "" and st["yaw_rate_radps"] == pytest.approx(0.06, abs=1e-6)
    ctl.step(2)  # 0.54 s: time-to-live passed -> straight at cruise
    st = ctl.state(1)
    assert st["failsafe"] == "hold" and st["yaw_rate_radps"] == 0.0 and st["v_mps"] == pytest.approx(11.5)
    ctl.step(98)  # 2.5 s: still holding
    assert ctl.state(1)["failsafe"] == "hold"
    ctl.step(2)  # 2.54 s: loiter at v_min on the tightest circle
    st = ctl.state(1)
    assert st["failsafe"] == "loiter" and st["v_mps"] == pytest.approx(8.0)
    assert st["yaw_rate_radps"] == pytest.approx(math.pi / 35)
    assert st["mode"] == "GUIDED"
    gcs.velocity(12.0, -0.02)
    ctl.step(1)
    st = ctl.state(1)
    assert st["failsafe"] == "" and st["v_mps"] == pytest.approx(12.0)
    texts = [m.text for m in _types(gcs.drain(), "STATUSTEXT")]
    assert any("holding heading" in t for t in texts) and any("loitering" in t for t in texts)


@pytest.mark.deterministic
def test_gcs_heartbeat_loss_switches_to_loiter(one) -> None:
    _, ctl, gcs = one
    gcs.mav.param_set_send(1, 1, b"CMD_TTL", 100.0, 9)
    arm_guided(gcs, ctl)
    gcs.velocity(10.0, 0.0)
    ctl.step(245)  # 4.9 s after the last heartbeat
    assert ctl.state(1)["mode"] == "GUIDED"
    ctl.step(10)  # 5.1 s
    st = ctl.state(1)
    assert st["mode"] == "LOITER" and st["counters"]["failsafe_gcs"] == 1
    ctl.step(50)  # the next 1 Hz heartbeat reports it
    msgs = gcs.drain()
    assert _types(msgs, "HEARTBEAT")[-1].custom_mode == 12
    assert any("GCS heartbeat lost" in m.text for m in _types(msgs, "STATUSTEXT"))
    gcs.heartbeat()  # the link comes back: the mode stays LOITER until the GCS sets one
    ctl.step(5)
    assert ctl.state(1)["mode"] == "LOITER"


@pytest.mark.deterministic
def test_exactly_one_ack_per_command(one) -> None:
    _, ctl, gcs = one
    gcs.heartbeat()
    sent = [
        (400, (1,), 0),
        (400, (1,), 0),
        (176, (1, 15), 0),
        (176, (1, 99), 2),
        (176, (0, 15), 2),
        (9999, (), 3),
        (511, (33, 100_000), 0),
        (511, (999, 1000), 2),
        (512, (148,), 0),
        (512, (7,), 2),
        (410, (), 0),
        (520, (1,), 0),
        (400, (0,), 2),
        (400, (0, 21196), 0),
    ]
    for cmd, params, _ in sent:
        gcs.command(cmd, *params)
    gcs.mav.command_int_send(1, 1, 0, 176, 0, 0, 1, 12, 0, 0, 0, 0, 0)
    gcs.mav.set_mode_send(1, 1, 15)
    ctl.step(1)
    acks = _types(gcs.drain(), "COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [(c, r) for c, _, r in sent] + [(176, 0), (11, 0)]
    assert all(a.target_system == 255 and a.target_component == 190 for a in acks)


@pytest.mark.deterministic
def test_parameter_read_set_round_trip(one) -> None:
    _, ctl, gcs = one
    gcs.mav.param_request_list_send(1, 1)
    ctl.step(1)
    values = _types(gcs.drain(), "PARAM_VALUE")
    names = {v.param_id for v in values}
    assert {"SIM_V_MIN", "SIM_V_MAX", "SIM_OMEGA_MAX", "CMD_TTL", "FS_GCS_TIMEOUT"} <= names
    assert all(v.param_count == len(values) for v in values)
    assert sorted(v.param_index for v in values) == list(range(len(values)))
    gcs.mav.param_set_send(1, 1, b"CMD_TTL", 1.25, 9)
    gcs.mav.param_request_read_send(1, 1, b"CMD_TTL", -1)
    gcs.mav.param_set_send(1, 1, b"SIM_V_MIN", 99.0, 9)  # above SIM_V_MAX: refused
    gcs.mav.param_set_send(1, 1, b"NO_SUCH", 1.0, 9)
    ctl.step(1)
    msgs = gcs.drain()
    vals = [(v.param_id, round(v.param_value, 4)) for v in _types(msgs, "PARAM_VALUE")]
    assert vals == [("CMD_TTL", 1.25), ("CMD_TTL", 1.25), ("SIM_V_MIN", 8.0)]
    assert any("SIM_V_MIN" in m.text for m in _types(msgs, "STATUSTEXT"))
    assert ctl.state(1)["counters"]["param_unknown"] == 1


@pytest.mark.deterministic
def test_messages_for_another_system_are_ignored(one) -> None:
    _, ctl, gcs = one
    gcs.heartbeat()
    gcs.command(400, 1, target=7)
    gcs.velocity(10.0, 0.0, target=7)
    ctl.step(1)
    assert not _types(gcs.drain(), "COMMAND_ACK")
    st = ctl.state(1)
    assert not st["armed"] and st["counters"]["other_target"] == 2


@pytest.mark.deterministic
def test_sequence_tracking_is_windowed() -> None:
    t = SeqTracker()
    for s in [250, 251, 253, 252, 252, 254, 255, 0, 1, 3]:  # reorder, duplicate, wrap, one loss (2)
        t.add(s)
    assert (t.received, t.duplicates, t.reordered, t.lost) == (9, 1, 1, 1)
    t.add(2)  # late but inside the window: not lost after all
    assert (t.lost, t.reordered) == (0, 2)


@pytest.mark.deterministic
def test_the_vehicles_telemetry_frames_are_pymavlinks_bytes() -> None:
    """Position, attitude, global position and HUD framed by the precompiled structs equal
    pymavlink's packing, for random values, zeros (the payload's trailing zeros are dropped)
    and every sequence number (the HUD's fields are not in wire order)."""
    rng = np.random.default_rng(8)
    ref = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    for k in range(600):
        ref.seq = k % 256
        vals = [float(np.float32(v)) for v in rng.normal(0, 100, 6)]
        if k % 3 == 0:
            cut = int(rng.integers(6))
            vals[cut:] = [0.0] * (6 - cut)
        boot = int(rng.integers(0, 2**32)) if k % 5 else 0
        for framer, cls in ((wire.LOCAL_POSITION_NED, mavlink.MAVLink_local_position_ned_message),
                            (wire.ATTITUDE, mavlink.MAVLink_attitude_message)):  # fmt: skip
            assert framer.frame(k % 256, 7, 1, boot, *vals) == bytes(cls(boot, *vals).pack(ref))
        i32, i16 = rng.integers(-(2**31), 2**31, 4).tolist(), rng.integers(-(2**15), 2**15, 3).tolist()
        gpi = (boot, *i32, *i16, int(rng.integers(0, 36000)) if k % 4 else 0)
        hud = (vals[0], vals[1], int(rng.integers(0, 360)), int(rng.integers(0, 101)), vals[2], vals[3])
        assert wire.GLOBAL_POSITION_INT.frame(k % 256, 7, 1, *gpi) == bytes(
            mavlink.MAVLink_global_position_int_message(*gpi).pack(ref)
        )
        hud_ref = mavlink.MAVLink_vfr_hud_message(*hud).pack(ref)
        assert wire.VFR_HUD.frame(k % 256, 7, 1, *hud) == bytes(hud_ref)
    with pytest.raises(ValueError, match="array"):
        wire.Framer(mavlink.MAVLINK_MSG_ID_STATUSTEXT)


class _SetTracker:
    """The window as a set of unwrapped positions: the straightforward reading of the spec
    that :class:`SeqTracker`'s bit mask must equal."""

    def __init__(self) -> None:
        self.newest = None
        self.seen: set[int] = set()
        self.received = self.duplicates = self.reordered = self.late = 0

    def add(self, seq: int) -> None:
        if self.newest is None:
            self.newest, self.seen, self.received = seq, {seq}, 1
            return
        delta = (seq - self.newest) % 256
        if 0 < delta < 128:
            pos = self.newest = self.newest + delta
            self.seen = {p for p in self.seen if p > pos - SeqTracker.WINDOW}
        else:
            pos = self.newest - ((256 - delta) % 256)
            if pos <= self.newest - SeqTracker.WINDOW:
                self.late += 1
                return
            if pos not in self.seen:
                self.reordered += 1
        if pos in self.seen:
            self.duplicates += 1
            return
        self.seen.add(pos)
        self.received += 1


@pytest.mark.deterministic
def test_sequence_tracking_equals_the_set_reading_on_random_streams() -> None:
    """Loss, duplicates, reordering, late frames and jumps of every size, 40 streams."""
    rng = np.random.default_rng(11)
    for _ in range(40):
        fast, ref = SeqTracker(), _SetTracker()
        seq = int(rng.integers(256))
        for _ in range(600):
            r = rng.random()
            step = 1 if r < 0.6 else int(rng.integers(-140, 141)) if r < 0.9 else int(rng.integers(256))
            seq = (seq + step) % 256
            fast.add(seq)
            ref.add(seq)
            assert (fast.newest, fast.received, fast.duplicates, fast.reordered, fast.late) == (
                ref.newest, ref.received, ref.duplicates, ref.reordered, ref.late,
            )  # fmt: skip
        assert fast.lost == max(0, ref.newest - fast.first + 1 - ref.received)


def _decoded(m) -> tuple:
    if isinstance(m, mavlink.MAVLink_bad_data):
        return ("bad", bytes(m.data), m.reason)
    return (m.get_type(), m.get_msgId(), m.get_seq(), m.get_srcSystem(), str(m.to_dict()))


@pytest.mark.deterministic
def test_the_endpoints_datagram_parse_equals_pymavlinks_parser() -> None:
    """The shortcuts (the guided command's precompiled struct, pymavlink's ``decode`` for
    other single frames) decide and decode as ``parse_buffer`` does: valid frames of several
    types, signed ones, a command whose payload is all zeros (truncated on the wire), every
    single-byte mutation of a command, truncations, two frames in one datagram, random bytes."""
    ep = Endpoint(Vehicle(1))
    src = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frames = [
        src.set_position_target_local_ned_encode(
            0, 1, 1, 8, 0xDC7, 0, 0, 0, 12.0, 0, 0, 0, 0, 0, 0, -0.05
        ).pack(src),
        src.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(src),
        src.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(src),
        src.timesync_encode(0, 123456789).pack(src),
        src.statustext_encode(4, b"hello").pack(src),
    ]
    signer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    signer.signing.secret_key, signer.signing.sign_outgoing, signer.signing.link_id = bytes(32), True, 0
    frames.append(signer.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(signer))
    frames.append(signer.set_position_target_local_ned_encode(0, 1, 1, 8, 0xDC7, *[0.5] * 11).pack(signer))
    frames.append(src.set_position_target_local_ned_encode(0, 1, 1, 8, 0xDC7, *[0.0] * 11).pack(src))
    cases = list(frames)
    cmd = frames[0]
    for i in range(len(cmd)):  # every byte changed (the CRC, the length, the flags, the id...)
        cases.append(cmd[:i] + bytes([cmd[i] ^ 0x5A]) + cmd[i + 1 :])
    cases += [cmd[:k] for k in (1, 3, 11, len(cmd) - 1)] + [cmd + frames[1], b"\x00" + cmd]
    rng = np.random.default_rng(5)
    cases += [bytes(rng.integers(0, 256, int(rng.integers(1, 80)), dtype=np.uint8)) for _ in range(300)]
    cases += [
        bytes([0xFD, len(cmd) - 12, *rng.integers(0, 256, len(cmd) - 2, dtype=np.uint8)]) for _ in range(300)
    ]
    for data in cases:
        ref = mavlink.MAVLink(None)
        ref.robust_parsing = True
        want = [_decoded(m) for m in ref.parse_buffer(bytearray(data)) or []]
        ep.rx = Endpoint._new_parser()
        assert [_decoded(m) for m in ep._parse(data)] == want, data.hex()


@pytest.mark.deterministic
def test_mission_requests_are_answered_as_an_empty_mission(one) -> None:
    """QGroundControl and MAVProxy's wp module ask for the mission at connect."""
    _, ctl, gcs = one
    gcs.mav.mission_request_list_send(1, 1, 0)
    ctl.step(1)
    counts = _types(gcs.drain(), "MISSION_COUNT")
    assert len(counts) == 1 and counts[0].count == 0
    assert counts[0].target_system == 255 and counts[0].mission_type == 0
    gcs.mav.mission_request_int_send(1, 1, 0, 0)  # no item 0 in an empty mission
    gcs.mav.mission_ack_send(1, 1, 0, 0)
    ctl.step(1)
    acks = _types(gcs.drain(), "MISSION_ACK")
    assert [a.type for a in acks] == [13]  # MAV_MISSION_INVALID_SEQUENCE
    c = ctl.state(1)["counters"]
    assert c["mission_list_requests"] == 1 and c["mission_item_requests"] == 1 and c["mission_acks"] == 1


def test_set_speedup_changes_the_pace_and_refuses_what_is_not_a_factor() -> None:
    """``set_speedup`` (the bridge's pace governor): the pool keeps the new pace from then on;
    anything but a factor in (0, 1000] is refused by name, and a lockstep pool has no pace."""
    spec = VehicleSpec(1, 0.0, 0.0, 0.0, VehicleParams(), seed=1)
    with running_pool([spec], speedup=10.0, rate_hz=50.0) as (_, ctl):
        for bad in ("fast", True, 0, -1.0, 2000, None, float("nan")):
            with pytest.raises(PoolControlError, match=r"speedup: expected a factor in \(0, 1000\], got"):
                ctl.request("set_speedup", speedup=bad)
        assert ctl.request("stats")["speedup"] == 10.0  # refused: unchanged
        assert ctl.request("set_speedup", speedup=1.0)["speedup"] == 1.0
        assert ctl.request("stats")["speedup"] == 1.0
        t0, real0 = ctl.request("ping")["t_s"], time.monotonic()
        time.sleep(1.0)
        advanced, real = ctl.request("ping")["t_s"] - t0, time.monotonic() - real0
        # at most one simulated second per real second (plus a backlog it may catch up on); at
        # the old pace it would have been ten
        assert advanced <= real + RESYNC_BEHIND_S + 0.05, (advanced, real)
    with (
        running_pool([spec], lockstep=True) as (_, ctl),
        pytest.raises(PoolControlError, match="a lockstep pool runs at its stepper's pace"),
    ):
        ctl.request("set_speedup", speedup=2.0)


class _BehindClock:
    """A clock that advances two periods per reading: the loop is always due, never ahead."""

    def __init__(self, step_s: float) -> None:
        self.t_s, self.step_s = 0.0, step_s

    def __call__(self) -> float:
        self.t_s += self.step_s
        return self.t_s


@pytest.mark.deterministic
def test_a_pool_behind_its_pace_still_reads_its_control_port_and_its_vehicles() -> None:
    """A real-time pool that runs behind (a loaded machine) reads its sockets before every
    tick, not only when it is ahead and waits: one turn of its loop answers a control request
    and takes in a ground station's heartbeat. Deterministic: the loop's clock always says due."""
    spec = VehicleSpec(1, 0.0, 0.0, 0.0, VehicleParams(), seed=1)
    pool = Pool(PoolConfig(base_port=0, control_port=0, rate_hz=50.0), [spec])
    pool.open()
    pool.loop = FixedRateLoop(pool.dt_s, clock=_BehindClock(2 * pool.dt_s))
    ask = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs = Gcs(pool.ports[1])
    try:
        ask.bind(("127.0.0.1", 0))
        ask.settimeout(5.0)  # the answer is in the socket when serve_once returns; a bound, not a speed
        for _ in range(3):  # a few turns first: due every time, never waiting
            pool.serve_once()
        ticks = pool.ticks
        assert ticks == 3 and pool.loop.late_s > pool.loop.period_s  # behind, not ahead
        ask.sendto(json.dumps({"cmd": "ping", "rid": 7}).encode(), ("127.0.0.1", pool.control_port))
        gcs.heartbeat()
        pool.serve_once()
        assert pool.ticks == ticks + 1
        reply = json.loads(ask.recv(65535))
        assert reply["ok"] and reply["rid"] == 7 and reply["t_s"] == pytest.approx(ticks * pool.dt_s)
        senders = pool.slots[1].summary()["senders"]
        assert senders and sum(s["received"] for s in senders.values()) == 1, senders
    finally:
        gcs.close()
        ask.close()
        pool.close()
