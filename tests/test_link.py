"""The bridge's link layer on bad input: garbage, NaN telemetry, foreign systems, silent vehicles."""

from __future__ import annotations

import dataclasses
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs import config
from gcs.errors import LinkError
from gcs.fleet import Fleet
from gcs.link import tlog
from gcs.link.estimators import SeqWindow
from gcs.link.telemetry import FleetTelemetry
from gcs.link.tlog import TlogWriter
from gcs.link.transport import UdpHubs
from gcs.link.vehicle import VehicleLink

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _frame(msg, sysid: int = 1, comp: int = 1, seq: int = 0) -> bytes:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    m.seq = seq
    return msg.pack(m)


def test_garbage_nan_and_foreign_frames_never_reach_the_state() -> None:
    lk = VehicleLink("udpout:127.0.0.1:9", sysid=1)
    try:
        good = mav.MAVLink_local_position_ned_message(1000, 10.0, 20.0, -100.0, 1.0, 2.0, 0.0)
        lk.receive(_frame(good, seq=1))
        assert (lk.tel.north_m, lk.tel.east_m) == (10.0, 20.0)
        rng = np.random.default_rng(1)
        for _ in range(2000):
            lk.receive(rng.bytes(int(rng.integers(1, 200))))
        lk.receive(_frame(good)[:-5])  # truncated
        nan = mav.MAVLink_local_position_ned_message(1100, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0)
        lk.receive(_frame(nan, seq=2))
        other = mav.MAVLink_local_position_ned_message(1200, 99.0, 99.0, 0.0, 0.0, 0.0, 0.0)
        lk.receive(_frame(other, sysid=7, seq=3))  # another vehicle on this link
        lk.receive(_frame(other, comp=154, seq=4))  # a camera component of the same vehicle
        assert (lk.tel.north_m, lk.tel.east_m) == (10.0, 20.0)
        assert lk.counters["non_finite_telemetry"] == 1 and lk.counters["other_system"] == 1
        assert lk.counters.get("bad_data", 0) + lk.counters.get("truncated", 0) > 100
    finally:
        lk.close()


def test_bridge_loss_window_ignores_duplicates_and_reordering() -> None:
    w = SeqWindow()
    for s in [10, 11, 13, 12, 12, 14, 16, 17]:
        w.add(s)
    assert (w.received, w.duplicates, w.lost) == (7, 1, 1)  # 15 never came


def test_silent_vehicles_are_one_clear_error(tmp_path: Path) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port that never answers
    port = s.getsockname()[1]
    cfg = config.load(CONFIGS / "paper-assembly-6.toml")
    cfg = dataclasses.replace(cfg, live=dataclasses.replace(cfg.live, connect_timeout_s=1.0))
    with pytest.raises(
        LinkError, match=r"connect: expected a heartbeat from every vehicle within 1 s, got none"
    ):
        Fleet.connect(cfg, urls=[f"udpout:127.0.0.1:{port}"] * 6, out_dir=tmp_path)
    s.close()


def test_telemetry_delivered_out_of_order_never_moves_the_state_back() -> None:
    """A jittery link reorders datagrams: an older sample arriving after a newer one is
    counted and dropped (before this, +-40 ms of jitter on 100 ms of delay kept Example 1
    from ever assembling); a big step back is a reboot and is taken."""
    lk = VehicleLink("udpout:127.0.0.1:9", sysid=1)
    try:
        pos = mav.MAVLink_local_position_ned_message
        att = mav.MAVLink_attitude_message
        lk.receive(_frame(pos(5050, 10.0, 0.0, -100.0, 8.0, 0.0, 0.0), seq=1))
        lk.receive(_frame(att(5050, 0.0, 0.0, 0.5, 0.0, 0.0, 0.01), seq=2))
        lk.receive(_frame(pos(5000, 9.6, 0.0, -100.0, 8.0, 0.0, 0.0), seq=3))  # measured earlier
        lk.receive(_frame(att(5000, 0.0, 0.0, 0.4, 0.0, 0.0, 0.01), seq=4))
        assert (lk.tel.north_m, lk.tel.boot_ms, lk.tel.yaw_rad) == (10.0, 5050, 0.5)
        assert lk.counters["out_of_order_telemetry"] == 2
        lk.receive(_frame(pos(100, 0.0, 1.0, -100.0, 0.0, 0.0, 0.0), seq=5))  # rebooted
        assert (lk.tel.east_m, lk.tel.boot_ms) == (1.0, 100)
    finally:
        lk.close()


def test_streamed_state_read_without_messages_lands_as_the_parser_lands_it(tmp_path: Path) -> None:
    """The datagram of position, attitude, global position and HUD a vehicle streams is taken
    straight into the telemetry (``codec.state_frames``). The same datagrams with a junk byte after them go
    through the general parser; both links then hold the same state, sequence window,
    counters (but the junk) and tlog frames: in order, reordered, repeated, NaN, after a
    reboot, from another system or component."""
    pos = mav.MAVLink_local_position_ned_message
    att = mav.MAVLink_attitude_message
    rng = np.random.default_rng(4)
    datagrams = []
    seq = foreign = 0
    for k in range(400):
        boot = 20 * k if k < 300 else 20 * (k - 300)  # a reboot at k = 300
        boot = max(0, boot + int(rng.choice([0, 0, 0, -40, 20])))  # some reordered, some repeated
        x = float(rng.choice([rng.normal(0, 100), float("nan")], p=[0.95, 0.05]))
        sysid = int(rng.choice([1, 1, 1, 1, 2]))
        comp = int(rng.choice([1, 1, 1, 1, 154]))
        frames = []
        streamed = [
            pos(boot, x, 3.0, -100.0, 8.0, -1.0, 0.0),
            att(boot, 0.0, 0.1, 0.7, 0.0, 0.0, 0.02),
            mav.MAVLink_global_position_int_message(boot, 473977000 + k, 85456000, 10**5, 10**5, 0, 0, 0, 90),
            mav.MAVLink_vfr_hud_message(12.0, 12.0, 90, 0, 100.0, 0.0),
        ]
        for i in rng.permutation(4)[: int(rng.integers(1, 5))]:  # some of them, any order
            frames.append(_frame(streamed[i], sysid=sysid, comp=comp, seq=seq))
            seq = (seq + int(rng.choice([1, 1, 1, 2]))) % 256
        datagrams.append(b"".join(frames))
        foreign += (sysid, comp) != (1, 1)
    fast = VehicleLink("udpout:127.0.0.1:9", sysid=1, clock=lambda: 0.0)
    slow = VehicleLink("udpout:127.0.0.1:9", sysid=1, clock=lambda: 0.0)
    try:
        t = [0.0]
        for lk in (fast, slow):
            lk.clock = lambda: t[0]
            lk.tlog = TlogWriter(tmp_path / f"{id(lk)}.tlog")
        parsed = []  # what reached the general parser
        feed = fast.decoder.feed
        fast.decoder.feed = lambda data, stream=False: parsed.append(data) or feed(data, stream)
        for k, d in enumerate(datagrams):
            t[0] = 0.02 * k
            fast.receive(d)
            slow.receive(d + b"\x00")
        assert fast.counters.get("bad_data", 0) == 0 and slow.counters.pop("bad_data") == len(datagrams)
        assert fast.counters == slow.counters and fast.counters["out_of_order_telemetry"] > 20
        assert len(parsed) == foreign > 40  # only another system's or component's frames
        assert _nan_equal(fast.tel, slow.tel)
        assert vars(fast.seq) == vars(slow.seq)
        assert (fast.last_heard_s, list(fast._pos_times)) == (slow.last_heard_s, list(slow._pos_times))
        assert list(fast.vclock._q) == list(slow.vclock._q)
        for lk in (fast, slow):
            lk.tlog.close()
        frames = [[f for _t, f in tlog.read(lk.tlog.path)] for lk in (fast, slow)]
        assert frames[0] == frames[1] and len(frames[0]) > 400
    finally:
        fast.close()
        slow.close()


def test_the_fleet_table_reads_each_link_as_its_own_methods_do() -> None:
    """``FleetTelemetry`` (one read of every link, as arrays) gives what each link's stamps,
    liveness, validity and loop delay say: before any telemetry, with a position but no
    attitude, after a clock reset, with and without TIMESYNC answers, armed or not, GUIDED
    or not."""
    pos = mav.MAVLink_local_position_ned_message
    att = mav.MAVLink_attitude_message
    hb = mav.MAVLink_heartbeat_message
    t = [0.0]
    links = [VehicleLink("udpout:127.0.0.1:9", sysid=1, clock=lambda: t[0]) for _ in range(7)]
    try:
        rng = np.random.default_rng(9)
        for k, lk in enumerate(links):
            lk.speedup = 1.0 + 0.5 * (k % 3)
            for j in range(k):  # link 0 hears nothing; link 1 a position only
                t[0] = 0.05 * j + 0.003 * k
                boot = 40 * j + (5000 if k == 5 and j == 0 else 0)  # link 5 steps back: a reset
                lk.receive(_frame(pos(boot, float(rng.normal()), 1.0, -50.0, 9.0, 1.0, 0.0), seq=2 * j))
                if k > 1:
                    lk.receive(_frame(att(boot, 0.0, 0.0, float(rng.normal()), 0.0, 0.0, 0.1), seq=2 * j + 1))
            if k % 2:
                lk.receive(_frame(hb(1, 3, 129 if k > 2 else 1, 15 if k != 3 else 12, 4, 3), seq=99))
            if k >= 4:  # a TIMESYNC answer: the loop delay is measured
                lk.loop_delay.add(0.2 * k, 0.01 * k, lk.speedup)
        now = 0.4
        ft = FleetTelemetry.of(links)
        for k, lk in enumerate(links):
            p_s, a_s = lk.stamps()
            assert _same(ft.t_pos_meas_s[k], p_s) and _same(ft.t_att_meas_s[k], a_s), k
            assert ft.up(now)[k] == lk.is_up(now) and ft.valid[k] == lk.tel.valid, k
            assert ft.armed[k] == lk.tel.armed and ft.guided[k] == (lk.tel.mode == 15), k
            d = lk.loop_delay_s
            assert _same(np.maximum(0.0, ft.loop_least_s[k] + ft.offset_s[k]), np.nan if d is None else d), k
            assert (ft.north_m[k], ft.yaw_rad[k]) == (lk.tel.north_m, lk.tel.yaw_rad) or not lk.tel.valid
        assert ft.valid.tolist() == [False, False, True, True, True, True, True]
        assert links[5].vclock.resets >= 2 and ft.armed.any() and not ft.armed.all()
    finally:
        for lk in links:
            lk.close()


def _same(a: float, b: float) -> bool:
    return a == b or (np.isnan(a) and np.isnan(b))


def _nan_equal(a: object, b: object) -> bool:
    da, db = dataclasses.asdict(a), dataclasses.asdict(b)
    return da.keys() == db.keys() and all(
        da[k] == db[k] or (isinstance(da[k], float) and np.isnan(da[k]) and np.isnan(db[k])) for k in da
    )


def test_udpout_hears_only_its_vehicle_and_counts_the_rest() -> None:
    """Real sockets on loopback: the vehicle's port is heard, a stranger's datagram is counted
    and dropped before parsing."""
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    stranger.bind(("127.0.0.1", 0))
    lk = VehicleLink(f"udpout:localhost:{vehicle.getsockname()[1]}", sysid=1)
    try:
        lk.heartbeat()  # the vehicle learns where we are
        _, addr = vehicle.recvfrom(65535)
        fake = mav.MAVLink_local_position_ned_message(1000, 99.0, 99.0, 0.0, 0.0, 0.0, 0.0)
        real = mav.MAVLink_local_position_ned_message(1000, 10.0, 20.0, 0.0, 0.0, 0.0, 0.0)
        stranger.sendto(_frame(fake, seq=1), addr)
        vehicle.sendto(_frame(real, seq=2), addr)
        import time

        t_end = time.monotonic() + 5.0
        while lk.tel.t_pos_s == float("-inf") and time.monotonic() < t_end:
            for d, age in lk.transport.recv():
                lk.receive(d, age)
            time.sleep(0.01)
        for d, age in lk.transport.recv():
            lk.receive(d, age)
        assert (lk.tel.north_m, lk.tel.east_m) == (10.0, 20.0)
        assert lk.counters.get("foreign_datagram") == 1
    finally:
        lk.close()
        vehicle.close()
        stranger.close()


def test_a_datagram_read_late_is_stamped_when_it_arrived() -> None:
    """A process descheduled on a busy machine reads its socket late; the kernel's receive stamp
    keeps that lateness out of the vehicle clock mapping (distributed agents read their links at
    independent moments, so read-time stamps put noise into every relative position)."""
    import time

    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    lk = VehicleLink(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}", sysid=1)
    try:
        assert lk.transport.kernel_stamps
        lk.heartbeat()
        _, addr = vehicle.recvfrom(65535)
        vehicle.sendto(
            _frame(mav.MAVLink_local_position_ned_message(1000, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0), seq=1), addr
        )
        sent = time.monotonic()  # loopback delivery happens inside sendto
        time.sleep(0.3)
        for d, age in lk.transport.recv():
            lk.receive(d, age)
        read = time.monotonic()
        assert lk.tel.t_pos_s <= sent + 0.005 < read - 0.25, (sent, lk.tel.t_pos_s, read)
    finally:
        lk.close()
        vehicle.close()


def test_plan_accepts_negative_values_after_a_space() -> None:
    import subprocess
    import sys

    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs.cli",
            "plan",
            "--start",
            "-100,50,90",
            "--goal",
            "-300,-20,0",
            "--radius",
            "50",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert '"candidates"' in res.stdout


def test_the_links_sequence_window_wraps_without_counting_loss() -> None:
    """The bridge's own loss count across the 255 -> 0 wrap: reordering and duplicates are not
    loss, a gap is, and a late arrival inside the window takes its loss back; 3 wraps in a row."""
    from gcs.link.estimators import SeqWindow

    w = SeqWindow()
    for s in [250, 251, 253, 252, 252, 254, 255, 0, 1, 3]:  # reorder, duplicate, wrap, one gap (2)
        w.add(s)
    assert (w.received, w.duplicates, w.lost) == (9, 1, 1)
    w.add(2)  # late but inside the window
    assert (w.received, w.lost) == (10, 0)
    for k in range(4, 4 + 3 * 256):  # three more wraps, every 10th frame missing
        if k % 10:
            w.add(k % 256)
    missing = len([k for k in range(4, 4 + 3 * 256) if k % 10 == 0])
    assert w.lost == missing and w.duplicates == 1
    assert w.loss == pytest.approx(missing / (w.received + missing))


def test_the_links_sequence_window_equals_the_set_reading_on_random_streams() -> None:
    """The bit-mask window counts what a set of unwrapped positions counts: 40 streams of
    loss, duplicates, reordering, late frames and jumps of every size."""
    from gcs.link.estimators import SeqWindow

    rng = np.random.default_rng(12)
    for _ in range(40):
        w = SeqWindow()
        top = None
        members: set[int] = set()
        received = duplicates = 0
        start = seq = int(rng.integers(256))
        for _ in range(600):
            r = rng.random()
            seq = (
                seq + (1 if r < 0.6 else int(rng.integers(-140, 141)) if r < 0.9 else int(rng.integers(256)))
            ) % 256
            w.add(seq)
            if top is None:
                top, members, received, start = seq, {seq}, 1, seq
                continue
            step = (seq - top) % 256
            pos = top + step if 0 < step < 128 else top - ((256 - step) % 256)
            if pos in members or pos <= top - 128:
                duplicates += 1
            else:
                top = max(top, pos)
                members = {p for p in members | {pos} if p > top - 128}
                received += 1
            assert (w.top, w.received, w.duplicates) == (top, received, duplicates)
        assert w.lost == max(0, top - start + 1 - received)


def _udp_pair() -> tuple[socket.socket, int]:
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    return vehicle, vehicle.getsockname()[1]


SOCKETS = pytest.mark.parametrize("shared", [False, True], ids=["per-vehicle", "shared"])


@SOCKETS
def test_a_link_set_behind_its_telemetry_drops_superseded_states_and_says_so(shared: bool) -> None:
    """Over real UDP: a vehicle's backlog of 30 position+attitude datagrams, an ack and a
    heartbeat among them. A set that is not behind reads them all; behind, it keeps the
    newest state, the ack and the heartbeat, drops the rest unread, counts them, and does not
    take them for loss."""
    from gcs.link.linkset import LinkSet

    vehicle, port = _udp_pair()
    links = LinkSet([VehicleLink(f"udpout:127.0.0.1:{port}", sysid=1, hubs=UdpHubs() if shared else None)])
    lk = links.links[0]
    try:
        lk.heartbeat()  # the vehicle learns our address
        _, gcs_addr = vehicle.recvfrom(1024)
        enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)

        def pack(msg) -> bytes:
            frame = msg.pack(enc)
            enc.seq = (enc.seq + 1) % 256
            return frame

        def burst(t0_ms: int) -> None:
            for k in range(30):
                pos = mav.MAVLink_local_position_ned_message(t0_ms + 20 * k, float(k), 0.0, -100.0, 0, 0, 0)
                att = mav.MAVLink_attitude_message(t0_ms + 20 * k, 0, 0, 0.1 * k, 0, 0, 0)
                vehicle.sendto(pack(pos) + pack(att), gcs_addr)
                if k == 10:
                    vehicle.sendto(pack(mav.MAVLink_command_ack_message(400, 0)), gcs_addr)
                if k == 20:
                    vehicle.sendto(pack(mav.MAVLink_heartbeat_message(1, 3, 0x80, 15, 4, 3)), gcs_addr)

        burst(1000)
        assert links.poll(1.0) == 32 and "shed_datagrams" not in lk.counters
        links.behind = True
        burst(2000)
        assert links.poll(1.0) == 3  # the ack, the heartbeat, the newest state
        assert lk.counters["shed_datagrams"] == 29
        assert (lk.tel.north_m, lk.tel.yaw_rad) == (29.0, pytest.approx(2.9))
        assert lk.tel.armed and lk.seq.lost == 0 and lk.seq.received == 2 * (2 * 30 + 2)
        # what only looks newer is no evidence: a corrupted state (bad CRC) and another
        # system's state after the real one; the real one is read, the two are refused
        real = pack(mav.MAVLink_local_position_ned_message(9000, 55.0, 0.0, -100.0, 0, 0, 0))
        bad = bytearray(pack(mav.MAVLink_local_position_ned_message(9020, 66.0, 0.0, -100.0, 0, 0, 0)))
        bad[-1] ^= 0xFF
        other = mav.MAVLink(None, srcSystem=7, srcComponent=1)
        foreign = mav.MAVLink_local_position_ned_message(9040, 77.0, 0.0, -100.0, 0, 0, 0).pack(other)
        links.behind = True
        for d in (real, bytes(bad), foreign):
            vehicle.sendto(d, gcs_addr)
        assert links.poll(1.0) == 3 and lk.counters["shed_datagrams"] == 29
        assert lk.tel.north_m == 55.0 and lk.counters["bad_data"] == 1 and lk.counters["other_system"] == 1
    finally:
        links.close()
        vehicle.close()


@pytest.mark.parametrize("sockets", [None, 0, 8], ids=["per-vehicle", "shared", "three-shared"])
def test_a_receive_budget_defers_the_unread_sockets_to_the_next_poll_first(sockets: int | None) -> None:
    """Twenty vehicles ready and no budget to speak of: one poll handles one vehicle, says it is
    behind, and the vehicles it left go first next time, so every vehicle is read in turn
    (shared: a socket read waits in its links' inboxes, and a socket not read yet waits too)."""
    import selectors

    from gcs.link.linkset import LinkSet

    class Watched(selectors.DefaultSelector):  # the real selector, remembering how long it was asked to wait
        def __init__(self) -> None:
            super().__init__()
            self.timeouts: list[float | None] = []

        def select(self, timeout: float | None = None) -> list:
            self.timeouts.append(timeout)
            return super().select(timeout)

    pairs = [_udp_pair() for _ in range(20)]
    hubs = None if sockets is None else UdpHubs(max_links=sockets or None)
    sel = Watched()
    links = LinkSet(
        [VehicleLink(f"udpout:127.0.0.1:{p}", sysid=1, hubs=hubs) for _, p in pairs],
        receive_budget_s=0.0,
        sel=sel,
    )
    try:
        enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        for lk, (vehicle, _) in zip(links.links, pairs, strict=True):
            lk.heartbeat()
            _, addr = vehicle.recvfrom(1024)
            vehicle.sendto(mav.MAVLink_heartbeat_message(1, 3, 0x80, 15, 4, 3).pack(enc), addr)
        assert len(links.sel.get_map()) == {None: 20, 0: 1, 8: 3}[sockets]
        sel.timeouts.clear()
        read = [links.poll(1.0) for _ in range(20)]
        assert read == [1] * 20 and all(lk.tel.armed for lk in links.links)
        # datagrams already read and left in a link's inbox are handled without waiting for more
        # (a poll may wait only when nothing was carried over: once for each socket read)
        sockets_read = {None: 20, 0: 1, 8: 3}[sockets]
        assert sel.timeouts.count(1.0) == sockets_read and sel.timeouts.count(0.0) == 20 - sockets_read
        assert links.budget_spent_polls == 19 and not links.behind  # the last poll read the last socket
    finally:
        links.close()
        for v, _ in pairs:
            v.close()


def _position(sysid: int, seq: int, boot_ms: int, north_m: float) -> bytes:
    msg = mav.MAVLink_local_position_ned_message(boot_ms, north_m, 0.0, -100.0, 0, 0, 0)
    return _frame(msg, sysid, seq=seq)


def test_a_shared_socket_hands_each_vehicle_its_own_datagrams_and_counts_strangers() -> None:
    """Three vehicles on one bridge socket, over real UDP: each hears the bridge at the same
    address, each link gets its own vehicle's states in order, and a stranger's datagram (one
    claiming to be vehicle 1) is counted and reaches no link."""
    from gcs.link.linkset import LinkSet

    pairs = [_udp_pair() for _ in range(3)]
    stranger, _ = _udp_pair()
    hubs = UdpHubs()
    links = LinkSet(
        [VehicleLink(f"udpout:127.0.0.1:{p}", sysid=k + 1, hubs=hubs) for k, (_, p) in enumerate(pairs)]
    )
    try:
        assert len(links.hubs) == 1 and len(links.sel.get_map()) == 1  # one socket for three vehicles
        heard = set()
        for lk, (v, _) in zip(links.links, pairs, strict=True):
            lk.heartbeat()
            heard.add(v.recvfrom(1024)[1])
        assert len(heard) == 1
        gcs_addr = heard.pop()
        stranger.sendto(_position(1, 0, 5000, 99.0), gcs_addr)
        for s in range(3):
            for k, (v, _) in enumerate(pairs):
                v.sendto(_position(k + 1, s, 1000 + 20 * s, 10.0 * (k + 1) + s), gcs_addr)
        got, t_end = 0, time.monotonic() + 5.0
        while got < 9 and time.monotonic() < t_end:
            got += links.poll(0.5)
        assert got == 9 and links.foreign_datagrams == 1
        assert [lk.tel.north_m for lk in links.links] == [12.0, 22.0, 32.0]
        assert [lk.seq.received for lk in links.links] == [3, 3, 3]
        assert all(lk.seq.lost == 0 and "out_of_order_telemetry" not in lk.counters for lk in links.links)
    finally:
        links.close()
        stranger.close()
        for v, _ in pairs:
            v.close()
    assert all(h.sock.fileno() == -1 for h in hubs.hubs)  # closed with its last link


@SOCKETS
def test_datagrams_the_kernel_drops_on_a_full_buffer_are_counted(shared: bool) -> None:
    """A burst into the kernel's smallest receive buffer: what did not fit is dropped by the
    kernel, and the link set counts exactly those (``SO_RXQ_OVFL``), so an overload is said."""
    from gcs.link.linkset import LinkSet

    vehicle, port = _udp_pair()
    links = LinkSet([VehicleLink(f"udpout:127.0.0.1:{port}", sysid=1, hubs=UdpHubs() if shared else None)])
    lk = links.links[0]
    try:
        lk.transport.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)  # the kernel's minimum
        lk.heartbeat()
        _, gcs_addr = vehicle.recvfrom(1024)
        sent = 300
        for s in range(sent):
            vehicle.sendto(_position(1, s % 256, 1000 + 20 * s, float(s)), gcs_addr)
        got = links.poll(1.0)
        assert 0 < got < sent  # the buffer holds a few
        vehicle.sendto(_position(1, 44, 1000 + 20 * sent, 1.0), gcs_addr)  # brings the kernel's count
        got += links.poll(1.0)
        assert links.kernel_drops == sent + 1 - got
    finally:
        links.close()
        vehicle.close()


def test_a_fleet_larger_than_the_open_file_limit_connects_over_shared_sockets() -> None:
    """1,000 links under a limit of 256 open files (a desktop's default is 1,024): over shared
    sockets they open (a few sockets), with a socket each they cannot. No datagram is sent."""
    import subprocess
    import sys

    code = """
import resource
_, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
resource.setrlimit(resource.RLIMIT_NOFILE, (256, hard))
from gcs.link.linkset import LinkSet
from gcs.link.vehicle import VehicleLink
from gcs.link.transport import UdpHubs
hubs = UdpHubs()
links = LinkSet([VehicleLink(f"udpout:127.0.0.1:{20000 + k}", sysid=1, hubs=hubs) for k in range(1000)])
print("shared", len(links.hubs), len(links.sel.get_map()))
links.close()
opened = []
try:
    for k in range(1000):
        opened.append(VehicleLink(f"udpout:127.0.0.1:{20000 + k}", sysid=1))
except OSError as exc:
    print("per-vehicle", len(opened), exc.errno)
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    hubs, registered = map(int, lines["shared"].split())
    assert 1 <= hubs <= 64 and registered == hubs, out.stdout
    opened, errno = map(int, lines["per-vehicle"].split())
    assert opened < 256 and errno == 24, out.stdout  # EMFILE


def test_a_command_refused_by_many_vehicles_is_one_readable_error() -> None:
    """Twelve silent vehicles: one line naming eight and counting the rest, not twelve clauses."""
    from gcs.link.linkset import LinkSet

    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    port = silent.getsockname()[1]
    links = LinkSet([VehicleLink(f"udpout:127.0.0.1:{port}", sysid=k) for k in range(1, 13)])
    try:
        with pytest.raises(LinkError) as exc:
            links.command(links.links, 400, (1.0,), timeout_s=0.05, retries=0, what="arm")
        assert str(exc.value) == (
            "arm: expected ACCEPTED from every vehicle, got 12 of 12 vehicles "
            "(1, 2, 3, 4, 5, 6, 7, 8 and 4 more): no COMMAND_ACK after 1 tries"
        )
        with pytest.raises(LinkError, match=r"got vehicles 1, 2: no COMMAND_ACK after 1 tries$"):
            links.command(links.links[:2], 400, (1.0,), timeout_s=0.05, retries=0, what="arm")
    finally:
        links.close()
        silent.close()
