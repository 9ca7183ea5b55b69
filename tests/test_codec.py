"""The fast codec decides and decodes exactly as pymavlink does: on a stream recorded from a
real pool vehicle over UDP, on fuzzed frames of every fast message (signed and unsigned, any
values), and on those frames mutated (bit flips, cuts, joins, garbage); so does the streamed
state's reader (``codec.state_frames``); and its guided command is byte for byte pymavlink's."""

from __future__ import annotations

import math
import random
import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link import codec

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core


def reference(datagram: bytes) -> tuple[list, bool]:
    """pymavlink's robust parser on one datagram, fresh: (messages, an incomplete frame left)."""
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    msgs = p.parse_buffer(datagram) or []
    return msgs, p.buf_len() > 0


def fields(m: object) -> dict:
    d = m.to_dict()
    d.pop("mavpackettype", None)
    return d


def _same_values(a: object, b: object) -> bool:
    """Equal, NaN equal to NaN: the same bits decoded the same way."""
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def state_frames_as_pymavlink(datagram: bytes, want: list, want_cut: bool) -> None:
    """:func:`codec.state_frames` takes a datagram exactly when pymavlink reads it as nothing
    but good unsigned frames of streamed state (``LOCAL_POSITION_NED``, ``ATTITUDE``,
    ``GLOBAL_POSITION_INT``, ``VFR_HUD``), and gives their values."""
    streamed = (
        bool(want)
        and not want_cut
        and all(
            not isinstance(w, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown)
            and w.get_msgId() in codec.STREAMED_STATE_IDS
            and not bytes(w.get_msgbuf())[2] & codec.SIGNED  # a signed frame is for the verifier
            for w in want
        )
    )
    got = codec.state_frames(datagram)
    assert (got is not None) == streamed, datagram.hex()
    for g, w in zip(got, want, strict=True) if got is not None else ():
        assert g[:4] == (w.get_msgId(), w.get_seq(), w.get_srcSystem(), w.get_srcComponent())
        assert g[4] == bytes(w.get_msgbuf())
        assert len(g[5]) == len(w.fieldnames)
        assert all(_same_values(a, getattr(w, k)) for a, k in zip(g[5], w.fieldnames, strict=True))


def same_as_pymavlink(datagram: bytes) -> None:
    want, want_cut = reference(datagram)
    state_frames_as_pymavlink(datagram, want, want_cut)
    got, got_cut = codec.Decoder().feed(datagram)
    assert got_cut == want_cut, datagram.hex()
    assert len(got) == len(want), (datagram.hex(), want, got)
    for g, w in zip(got, want, strict=True):
        bad_w = isinstance(w, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown)
        bad_g = isinstance(g, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown)
        assert bad_g == bad_w, (datagram.hex(), w, g)
        assert type(g) is type(w) if bad_w else True
        if bad_w:
            assert bytes(g.get_msgbuf()) == bytes(w.get_msgbuf())
            continue
        assert g.get_msgId() == w.get_msgId() and g.get_seq() == w.get_seq()
        assert (g.get_srcSystem(), g.get_srcComponent()) == (w.get_srcSystem(), w.get_srcComponent())
        assert bytes(g.get_msgbuf()) == bytes(w.get_msgbuf())
        fg, fw = fields(g), fields(w)
        assert fg.keys() == fw.keys()
        for k in fw:
            assert _same_values(fg[k], fw[k]), (k, fg[k], fw[k])


def _random_message(rng: random.Random, msg_id: int) -> mavlink.MAVLink_message:
    cls = mavlink.mavlink_map[msg_id]
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        if ftype == "char":
            n = rng.randrange(0, 51)
            args.append(bytes(rng.choice(b"abcXYZ 019:.\x7f\x80\xff") for _ in range(n)))
        elif ftype == "float":
            args.append(rng.choice([0.0, -0.0, rng.uniform(-1e4, 1e4), math.inf, math.nan, 1e-40]))
        else:
            bits = int(ftype.replace("uint", "").replace("int", "").replace("_t", ""))
            lo, hi = (0, 2**bits - 1) if ftype.startswith("u") else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
            args.append(rng.choice([0, lo, hi, rng.randint(lo, hi)]))
        del name
    return cls(*args)


def _frames(rng: random.Random, count: int) -> list[bytes]:
    out = []
    for k in range(count):
        mav = mavlink.MAVLink(None, srcSystem=rng.randrange(256), srcComponent=rng.randrange(256))
        mav.seq = rng.randrange(256)
        if k % 3 == 0:
            mav.signing.secret_key = bytes(range(32))
            mav.signing.link_id = 1
            mav.signing.timestamp = 1_000_000 + k
            mav.signing.sign_outgoing = True
        ids = (*codec.FAST_IDS, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_TIMESYNC)
        out.append(_random_message(rng, rng.choice(ids)).pack(mav))
    return out


def _mutate(rng: random.Random, frame: bytes, others: list[bytes]) -> bytes:
    b = bytearray(frame)
    kind = rng.randrange(7)
    if kind == 0:  # a bit flipped anywhere (header, payload, CRC, signature)
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    elif kind == 1:  # cut short
        b = b[: rng.randrange(len(b))]
    elif kind == 2:  # two or three frames in one datagram
        b += rng.choice(others) + (rng.choice(others) if rng.random() < 0.5 else b"")
    elif kind == 3:  # garbage before, between or after
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
        b = bytearray(junk) + b if rng.random() < 0.5 else b + junk
    elif kind == 4:  # the length byte changed
        b[1] = rng.randrange(256)
    elif kind == 5:  # an incompatibility flag it does not know
        b[2] |= 1 << rng.randrange(1, 8)
    else:  # a message id it has no definition of, or another known one
        b[7] = rng.randrange(256)
    return bytes(b)


def test_fuzzed_frames_decode_as_pymavlink_decodes_them() -> None:
    rng = random.Random(7)
    frames = _frames(rng, 600)
    for f in frames:
        same_as_pymavlink(f)
    for _ in range(3000):
        same_as_pymavlink(_mutate(rng, rng.choice(frames), frames))
    for _ in range(300):  # noise, and noise with start markers in it
        same_as_pymavlink(
            bytes(rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(rng.randrange(1, 80)))
        )


def test_a_recorded_pool_stream_decodes_as_pymavlink_decodes_it(vehicle_pool) -> None:
    """Every datagram a real pool vehicle sent over UDP while it was armed, put in GUIDED,
    commanded and stepped (heartbeats, positions, attitudes, status, acks, texts), as
    recorded, and mutated."""
    pool = vehicle_pool(1, lockstep=True)
    gs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.05)
    recorded: list[bytes] = []
    try:
        dest = ("127.0.0.1", pool.ports[1])

        def send(m: mavlink.MAVLink_message) -> None:
            sock.sendto(m.pack(gs), dest)
            gs.seq = (gs.seq + 1) % 256

        def drain() -> None:
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                try:
                    recorded.append(sock.recvfrom(4096)[0])
                except TimeoutError:
                    continue

        send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        for msg_id in (32, 30, 1):
            send(mavlink.MAVLink_command_long_message(1, 1, 511, 0, msg_id, 50_000, 0, 0, 0, 0, 0))
        send(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0))  # GUIDED
        send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # arm
        send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # again: acked again
        send(mavlink.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))  # unsupported
        drain()
        for _ in range(20):
            send(
                mavlink.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, 8, 1511, 0, 0, 0, 12, 0, 0, 0, 0, 0, 0, 0.1
                )
            )
            pool.step(5)
            drain()
    finally:
        sock.close()
    ids = set()
    for d in recorded:
        same_as_pymavlink(d)
        ids |= {m.get_msgId() for m in reference(d)[0]}
    assert {0, 1, 30, 32, 77, 253} <= ids, ids  # every fast message was in the recording
    rng = random.Random(3)
    for _ in range(1500):
        same_as_pymavlink(_mutate(rng, rng.choice(recorded), recorded))


def test_a_stream_keeps_an_incomplete_frame_for_the_next_chunk() -> None:
    rng = random.Random(11)
    data = b"".join(_frames(rng, 40))
    dec = codec.Decoder()
    got = []
    i = 0
    while i < len(data):
        k = rng.randrange(1, 40)
        msgs, cut = dec.feed(data[i : i + k], stream=True)
        assert not cut
        got += msgs
        i += k
    assert dec.pending == 0
    want, _ = reference(data)
    assert [bytes(m.get_msgbuf()) for m in got] == [bytes(m.get_msgbuf()) for m in want]


def test_the_guided_command_is_packed_byte_for_byte_as_pymavlink_packs_it() -> None:
    rng = random.Random(5)
    for _ in range(500):
        seq, src, comp = rng.randrange(256), rng.randrange(256), rng.randrange(256)
        vals = tuple(rng.choice([0.0, -0.0, rng.uniform(-50, 50), math.nan, math.inf]) for _ in range(11))
        t_ms, tsys, tcomp, frame, mask = (
            rng.randrange(2**32),
            rng.randrange(256),
            rng.randrange(256),
            rng.choice([1, 8, 0]),
            rng.choice([1511, 0, 65535]),
        )
        mav = mavlink.MAVLink(None, srcSystem=src, srcComponent=comp)
        mav.seq = seq
        want = mavlink.MAVLink_set_position_target_local_ned_message(
            t_ms, tsys, tcomp, frame, mask, *vals
        ).pack(mav)
        got = codec.pack_set_position_target_local_ned(seq, src, comp, t_ms, tsys, tcomp, frame, mask, vals)
        assert got == want
    assert struct.unpack_from("<B", got, 0)[0] == codec.MARKER_V2
