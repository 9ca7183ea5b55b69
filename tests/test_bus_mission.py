"""The mission message: versioned, self-checking, delivered over Zenoh, enough for an agent's law."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from gcs import config, model
from gcs.bus.endpoints import bound_endpoints
from gcs.bus.mission import (
    MissionDecoder,
    MissionFollower,
    MissionMessage,
    decode_mission,
    gain_rows,
    offsets_dict,
)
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


def test_the_agents_of_a_process_decode_each_mission_once_and_share_it(flown) -> None:
    _, _, msg, _, _, _ = flown
    import dataclasses

    dec = MissionDecoder(keep=2)
    agents = [MissionFollower(dec) for _ in range(5)]
    raw = msg.encode()
    assert all(f.offer(raw) for f in agents)
    assert dec.decoded == 1 and len({id(f.current) for f in agents}) == 1
    assert agents[0].current == decode_mission(raw)  # what a follower of its own decodes
    assert not any(f.offer(raw[:-10]) for f in agents)  # a refusal is refused by each, decoded once
    assert dec.decoded == 2 and all(f.refused == {"malformed": 1} for f in agents)
    newer = [dataclasses.replace(msg, version=v).encode() for v in (8, 9)]
    for raw_v in newer:
        assert all(f.offer(raw_v) for f in agents)
    assert dec.decoded == 4 and agents[3].version == 9
    assert not agents[0].offer(raw) and dec.decoded == 5  # kept 2: the first was let go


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
    bus = BusConfig(fleet=f"m{os.getpid()}", listen=("tcp/127.0.0.1:0",))
    a = open_session(bus)
    b = open_session(bus, listen=[], connect=bound_endpoints(a))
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


def test_rendezvous_legs_and_slot_rows_give_each_agent_the_centralised_command() -> None:
    """A distributed agent flies its own rendezvous leg and then its slot's gain row: from the
    decoded message alone it computes the centralised mission's command, during the legs (the
    tracking law) and after ``T`` (the law on the slots, neighbours named by vehicle)."""
    from gcs.bus.mission import Leg
    from gcs.distributed.law import AgentLaw
    from gcs.mission import ASSEMBLE, RENDEZVOUS

    text = (CONFIGS / "paper-assembly-6.toml").read_text(encoding="utf-8")
    cfg = config.parse(
        __import__("tomllib").loads(text.replace('method = "law"', 'method = "rendezvous"')), "rv6"
    )
    m = Mission(cfg, design(cfg.formation, "sdp", 1.0))
    q, psi = model.initial_states(cfg)
    assert m.phase == RENDEZVOUS
    m.step(0.0, q, psi)  # plans synchronously (no lead): the plan starts now
    plan, t0 = m.rendezvous, m.rendezvous_t0_s
    assert plan is not None and t0 is not None
    assert not np.array_equal(plan.assignment, np.arange(cfg.formation.n))  # a real permutation

    def message(phase: str) -> MissionMessage:
        legs = {k + 1: Leg(vp.slot, vp.path, vp.speed_mps, vp.knots) for k, vp in enumerate(plan.vehicles)}
        msg = MissionMessage(
            3, "f", phase, cfg.law, tuple(m.p0), gain_rows(m.graph, m.vehicle_of), legs=legs,
            rendezvous_t0_s=t0, rendezvous_t_s=plan.t_s,
        )  # fmt: skip
        back = decode_mission(msg.encode())
        assert isinstance(back, MissionMessage) and back == msg
        return back

    msg = message("rendezvous")
    laws = {k: AgentLaw(k) for k in msg.rows}
    rng = np.random.default_rng(4)
    for t_rel in (0.3 * plan.t_s, 0.8 * plan.t_s):  # vehicles off their legs by a few metres
        t = t0 + t_rel
        qq = plan.poses_at(t_rel)[:, :2] + rng.normal(0.0, 3.0, (cfg.formation.n, 2))
        pp = plan.poses_at(t_rel)[:, 2] + rng.normal(0.0, 0.1, cfg.formation.n)
        cmd = m.step(t, qq, pp)
        assert cmd.phase == RENDEZVOUS
        for k, law in laws.items():
            c = law.command(msg, t, qq[k - 1, 0], qq[k - 1, 1], float(pp[k - 1]), {})
            assert c is not None and not c.law
            assert (c.v_mps, c.omega_radps) == pytest.approx(
                (cmd.v_mps[k - 1], cmd.omega_radps[k - 1]), abs=1e-9
            )
    t = t0 + plan.t_s + 0.5  # past T: the law on the slots
    qq = plan.poses_at(plan.t_s + 0.5)[:, :2] + rng.normal(0.0, 2.0, (cfg.formation.n, 2))
    pp = plan.poses_at(plan.t_s + 0.5)[:, 2]
    cmd = m.step(t, qq, pp)
    assert m.phase == ASSEMBLE
    for k, law in laws.items():
        row = msg.rows[k]
        nb = {j: (qq[j - 1, 0], qq[j - 1, 1]) for j in row.neighbours}
        c = law.command(msg, t, qq[k - 1, 0], qq[k - 1, 1], float(pp[k - 1]), nb)
        assert c is not None and c.law and set(c.used) == set(row.neighbours)
        assert (c.v_mps, c.omega_radps) == pytest.approx((cmd.v_mps[k - 1], cmd.omega_radps[k - 1]), abs=1e-9)
