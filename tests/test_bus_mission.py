"""The mission message: versioned, self-checking, delivered over Zenoh, enough for an agent's law."""

from __future__ import annotations

import math
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from gcs import config, model
from gcs.bus.mission import MissionFollower, MissionMessage, decode_mission, gain_rows, offsets_dict
from gcs.bus.zenoh import BusConfig, mission_key, open_session
from gcs.formation.gains import design
from gcs.formation.law import LawGraph, agent_step, formation_step
from gcs.mission import PATH, Mission

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture(scope="module")
def flown():
    """Example 1 flown in the model up to the path phase: the supervisor's mission at that moment."""
    cfg = config.load(CONFIGS / "paper-example1-16.toml")
    d = design(cfg.formation, "sdp", 1.0)
    m = Mission(cfg, d)
    q, psi = model.initial_states(cfg)
    t = 0.0
    while m.phase != PATH:
        cmd = m.step(t, q, psi)
        q, psi = model.unicycle_step(q, psi, cmd.v_mps, cmd.omega_radps, cfg.dt_s)
        t += cfg.dt_s
    msg = MissionMessage(
        7,
        "f",
        m.phase,
        cfg.law,
        tuple(m.p0),
        gain_rows(m.graph),
        m.reference.path,
        m.reference.t0_s,
        offsets_dict(m.offsets_m),
    )
    return cfg, m, msg, q, psi, t


def test_round_trip_and_refusals(flown) -> None:
    _, _, msg, _, _, _ = flown
    raw = msg.encode()
    back = decode_mission(raw)
    assert isinstance(back, MissionMessage) and back == msg
    assert back.path.length_m == pytest.approx(945.4867, abs=1e-3)
    assert decode_mission(raw[: len(raw) // 2]) == "malformed"  # not fully received
    tampered = raw.replace(b'\\"version\\":7', b'\\"version\\":8')
    assert tampered != raw and decode_mission(tampered) == "bad_digest"
    assert decode_mission(b"\xff\x00garbage") == "malformed"


def test_follower_flies_only_the_newest_complete_version(flown) -> None:
    _, _, msg, _, _, _ = flown
    f = MissionFollower()
    import dataclasses

    assert f.offer(msg.encode()) and f.version == 7
    assert not f.offer(dataclasses.replace(msg, version=6).encode())  # older
    assert not f.offer(msg.encode()[:-10])  # truncated
    assert f.offer(dataclasses.replace(msg, version=9).encode()) and f.version == 9
    assert f.refused == {"old_version": 1, "malformed": 1}


def test_the_message_is_enough_for_each_agent_to_compute_the_centralised_command(flown) -> None:
    cfg, m, msg, q, psi, t = flown
    got = decode_mission(msg.encode())
    assert isinstance(got, MissionMessage)
    ref_psi = m.reference.pose(t)[2]
    p = np.array([math.cos(ref_psi), math.sin(ref_psi)])
    v_c, w_c = formation_step(q, psi, LawGraph.build(cfg.formation, m.design), cfg.law, p)
    for k, row in got.rows.items():
        nb = np.array(row.neighbours) - 1
        v, w = agent_step(float(psi[k - 1]), q[nb] - q[k - 1], row.a, row.b, row.d_star_m, got.law, p)
        assert abs(v - v_c[k - 1]) < 1e-9 and abs(w - w_c[k - 1]) < 1e-9


def test_mission_delivered_over_zenoh(flown) -> None:
    _, _, msg, _, _, _ = flown
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    bus = BusConfig(fleet=f"m{os.getpid()}", listen=(f"tcp/127.0.0.1:{port}",))
    a = open_session(bus)
    b = open_session(bus, listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    try:
        follower = MissionFollower()
        sub = b.declare_subscriber(
            mission_key(bus.fleet), lambda smp: follower.offer(bytes(smp.payload.to_bytes()))
        )
        time.sleep(0.3)
        a.put(mission_key(bus.fleet), msg.encode())
        t_end = time.monotonic() + 3.0
        while follower.version != 7 and time.monotonic() < t_end:
            time.sleep(0.01)
        assert follower.version == 7 and follower.current == msg
        sub.undeclare()
    finally:
        b.close()
        a.close()
