"""The Zenoh neighbour-state bus: encoding, config errors, delivery, liveliness and staleness."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from simtools import wait_for

from gcs.bus.endpoints import bound_endpoints
from gcs.bus.zenoh import (
    AGENT_PHASES,
    STATE_FORMAT,
    AgentState,
    AgeWindow,
    BusConfig,
    FleetLiveliness,
    LocalStates,
    NeighbourStats,
    NeighbourTable,
    StatePublisher,
    decode_state,
    open_session,
    state_key,
)
from gcs.config.bus import parse_bus
from gcs.errors import ConfigError
from gcs.formation import gains as G
from gcs.formation.law import LawGraph, LawParams, agent_step, formation_step
from gcs.formation.shapes import square_triangle

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def hub():
    bus = BusConfig(fleet=f"t{os.getpid()}", listen=("tcp/127.0.0.1:0",), lease_ms=1000)
    s = open_session(bus)
    try:
        yield bus, bound_endpoints(s)[0], s
    finally:
        s.close()


def _peer(bus: BusConfig, hub_ep: str):
    return open_session(bus, listen=["tcp/127.0.0.1:0"], connect=[hub_ep])


def test_state_encoding_round_trip_and_refusals() -> None:
    s = AgentState(7, 42, 1.7e9, 10.5, -3.25, 1.2, 8.0, 1, 3)
    assert decode_state(s.encode()) == s
    raw = s.encode()
    assert decode_state(raw[:-1]) == "bad_length"
    assert decode_state(b"XX" + raw[2:]) == "bad_magic"
    assert decode_state(raw[:2] + bytes([9]) + raw[3:]) == "bad_version"
    assert decode_state(AgentState(0, 1, 0.0, 0, 0, 0, 0, 0, 0).encode()) == "bad_sysid"
    assert decode_state(AgentState(3, 1, 0.0, math.nan, 0, 0, 0, 0, 0).encode()) == "non_finite"
    assert decode_state(AgentState(3, 1, 0.0, 0, 0, 0, 0, len(AGENT_PHASES), 0).encode()) == "bad_phase"


@settings(max_examples=500, deadline=None)
@given(st.binary(min_size=0, max_size=2 * STATE_FORMAT.size))
def test_decoding_garbage_never_raises(data: bytes) -> None:
    out = decode_state(data)
    assert isinstance(out, AgentState | str)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"mode": "router"}, "bus.mode: expected 'peer' or 'client', got 'router'"),
        ({"connect": ["127.0.0.1:7447"]}, "bus.connect[0]: expected an endpoint like 'tcp/127.0.0.1:7447'"),
        ({"mode": "client"}, "bus.connect: expected at least one router endpoint in client mode"),
        ({"publish_hz": 0}, "bus.publish_hz: expected a number in [0.1, 1000]"),
        ({"fleet": "a/b"}, "bus.fleet: expected a name"),
        ({"lease": 5}, "bus.lease: expected one of"),
    ],
)
def test_bus_config_errors_are_one_clear_line(data, message) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_bus(data)
    assert message in str(exc.value)


def test_delivery_sequence_numbers_wrong_keys_and_garbage(hub) -> None:
    bus, hub_ep, s1 = hub
    s2 = _peer(bus, hub_ep)
    try:
        table = NeighbourTable(s2, bus, own_id=2, neighbours=[1, 3])
        pub = StatePublisher(s1, bus, 1)
        assert wait_for(lambda: 1 in table.alive)
        pub.publish(1.0, 2.0, 0.5, 9.0)
        assert wait_for(lambda: 1 in table.present())
        raw = s1.declare_publisher(state_key(bus.fleet, 1))
        raw.put(AgentState(1, 0, time.time(), 5, 5, 0, 9, 0, 0).encode())  # older sequence number
        raw.put(AgentState(1, 1, time.time(), 5, 5, 0, 9, 0, 0).encode())  # the same one again
        raw.put(AgentState(3, 9, time.time(), 5, 5, 0, 9, 0, 0).encode())  # agent 3 on agent 1's key
        raw.put(b"\x00" * 10)
        assert wait_for(lambda: sum(table.stats.drops.values()) >= 4)
        assert table.stats.drops == {"stale_seq": 1, "duplicate": 1, "wrong_key": 1, "bad_length": 1}
        assert table.present()[1].x_m == 1.0  # the valid newest sample stands
        raw.undeclare()
        pub.close()
        table.close()
    finally:
        s2.close()


def test_agents_sharing_a_session_get_each_others_states_once_and_as_over_zenoh(hub) -> None:
    """Agents 1 and 2 share the hub's session (as in one ``gcs agent`` process) with its
    LocalStates; agent 3 and a watcher (agent 4) are in another session. Agent 2's table gets
    agent 1 through LocalStates and agent 3 over Zenoh; the watcher gets 1 and 2 over Zenoh.
    Both tables see the same decoded states (``ahead_s`` rounded as on the wire), the same
    refusals, nothing twice; a closed table is no longer fed."""
    bus, hub_ep, s1 = hub
    s2 = _peer(bus, hub_ep)
    local = LocalStates()
    try:
        mine = NeighbourTable(s1, bus, own_id=2, neighbours=[1, 3], local=local)
        watcher = NeighbourTable(s2, bus, own_id=4, neighbours=[1, 2])
        p1 = StatePublisher(s1, bus, 1, local=local)
        p2 = StatePublisher(s1, bus, 2, local=local)
        p3 = StatePublisher(s2, bus, 3)
        assert wait_for(lambda: {1, 3} <= mine.alive and {1, 2} <= watcher.alive)

        # every route works first (discovery, however long it takes), then the counted part
        def routes() -> bool:
            for p in (p1, p2, p3):
                p.publish(0.0, 0.0, 0.0, 9.0)
            return 3 in mine.latest and {1, 2} <= set(watcher.latest)

        assert wait_for(routes)
        time.sleep(0.3)  # the discovery samples still on the way arrive
        base_mine, base_watch = mine.stats.received, watcher.stats.received
        for k in range(20):
            p1.publish(float(k), 1.0, 0.5, 9.0, ahead_s=0.1)
            p2.publish(float(k), 2.0, 0.5, 9.0)
            p3.publish(float(k), 3.0, 0.5, 9.0)
            time.sleep(0.005)
        p1.publish(math.nan, 1.0, 0.5, 9.0)  # refused by every table that follows agent 1
        assert wait_for(
            lambda: mine.stats.received - base_mine >= 40 and watcher.stats.received - base_watch >= 40
        )
        assert wait_for(lambda: mine.stats.drops == {"non_finite": 1} == watcher.stats.drops)
        time.sleep(0.2)  # anything delivered twice would be counted by now
        assert mine.stats.received - base_mine == 40, mine.stats  # 20 of agent 1, 20 of agent 3
        assert watcher.stats.received - base_watch == 40, watcher.stats
        assert mine.latest[1][0] == watcher.latest[1][0]  # the same decoded state
        assert mine.latest[1][0].ahead_s == float(np.float32(0.1)) and mine.latest[1][0].x_m == 19.0
        assert mine.latest[3][0].x_m == 19.0 and watcher.latest[2][0].x_m == 19.0
        mine.close()
        p1.publish(99.0, 1.0, 0.5, 9.0)
        assert mine.latest[1][0].x_m == 19.0
        for x in (p1, p2, p3, watcher):
            x.close()
    finally:
        s2.close()


def test_per_agent_commands_from_zenoh_equal_the_centralised_step(hub) -> None:
    bus, hub_ep, _hub_s = hub
    f = square_triangle(4, 40.0)
    graph = LawGraph.build(f, G.design_closed_form(f, 1.0))
    params = LawParams(8.0, 10.0, 8.0, 15.0, math.pi / 35)
    rng = np.random.default_rng(4)
    q = f.positions_m + rng.normal(0, 6.0, f.positions_m.shape) + [250.0, -40.0]
    psi = rng.uniform(-math.pi, math.pi, f.n)
    p = np.array([-1.0, 0.0])
    v_c, w_c = formation_step(q, psi, graph, params, p)
    sessions, pubs, tables = [], [], []
    try:
        for i in range(f.n):
            s = _peer(bus, hub_ep)
            sessions.append(s)
            nb, _, _, _ = graph.row(i)
            tables.append(NeighbourTable(s, bus, i + 1, (nb + 1).tolist()))
            pubs.append(StatePublisher(s, bus, i + 1))
        for _ in range(200):
            for i, pb in enumerate(pubs):
                pb.publish(float(q[i, 0]), float(q[i, 1]), float(psi[i]), 8.0)
            if all(len(t.present()) == len(t.ids) for t in tables):
                break
            time.sleep(0.02)
        worst = 0.0
        for i in range(f.n):
            nb, a, b, d = graph.row(i)
            got = tables[i].present()
            assert sorted(got) == sorted((nb + 1).tolist())
            rel = np.array([[got[j + 1].x_m - q[i, 0], got[j + 1].y_m - q[i, 1]] for j in nb])
            v, w = agent_step(float(psi[i]), rel, a, b, d, params, p)
            worst = max(worst, abs(v - v_c[i]), abs(w - w_c[i]))
        assert worst <= 1e-9, worst
    finally:
        for x in tables + pubs:
            x.close()
        for s in sessions:
            s.close()


AGENT_SCRIPT = """
import signal, sys, time
from gcs.bus.zenoh import BusConfig, StatePublisher, open_session
bus = BusConfig(fleet=sys.argv[1], lease_ms=1000)
s = open_session(bus, listen=[], connect=[sys.argv[2]])
pub = StatePublisher(s, bus, int(sys.argv[3]))
stalled = []
if sys.argv[4] == "stall":  # stops publishing (keeping its token) when told: SIGUSR1
    signal.signal(signal.SIGUSR1, lambda *_: stalled.append(True))
print("up", flush=True)
k = 0
while True:
    k += 1
    if not stalled:
        pub.publish(float(k), 0.0, 0.0, 9.0)
    time.sleep(0.05)
"""


def _agent_process(bus: BusConfig, hub_ep: str, sysid: int, behaviour: str = "run") -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", AGENT_SCRIPT, bus.fleet, hub_ep, str(sysid), behaviour],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "up"
    return proc


def _kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
    proc.wait(10)
    if proc.stdout is not None:
        proc.stdout.close()


TOKENS = pytest.mark.parametrize("shared", [False, True], ids=["own-tokens", "fleet-liveliness"])


@TOKENS
def test_sigkilled_agent_loses_liveliness(hub, shared: bool) -> None:
    """The token goes when the process dies (not after the lease). How fast is measured (about
    a millisecond here) and printed, not asserted: a busy machine may take longer. The same
    through a session's :class:`FleetLiveliness`."""
    bus, hub_ep, s = hub
    tokens = FleetLiveliness(s, bus) if shared else None
    table = NeighbourTable(s, bus, own_id=1, neighbours=[5], liveliness=tokens)
    proc = _agent_process(bus, hub_ep, 5)
    try:
        assert wait_for(lambda: 5 in table.present(), 10.0)
        t0 = time.time()
        proc.kill()
        assert wait_for(lambda: 5 not in table.alive, 2.0, 0.001)
        gone_ms = 1e3 * (table.alive_changed_s[5] - t0)
        assert 5 not in table.present()
        print(f"SIGKILL -> liveliness gone after {gone_ms:.1f} ms")
    finally:
        _kill(proc)
        table.close()
        if tokens is not None:
            tokens.close()


def test_stalled_publisher_is_stale_and_stopped_one_is_excluded_after_the_lease(hub) -> None:
    bus, hub_ep, s = hub
    table = NeighbourTable(s, bus, own_id=1, neighbours=[6, 7])
    stall = _agent_process(bus, hub_ep, 6, "stall")
    stop = _agent_process(bus, hub_ep, 7)
    try:
        assert wait_for(lambda: {6, 7} <= set(table.present()), 10.0)
        # agent 6 stops publishing but keeps its token: its samples go stale (told to once both
        # are seen: a fixed 1 s of publishing from its start was missed whole on a busy machine)
        stall.send_signal(signal.SIGUSR1)
        assert wait_for(lambda: 6 not in table.present(), 5.0)
        assert 6 in table.alive
        t0 = time.time()
        stop.send_signal(signal.SIGSTOP)  # alive but frozen: the transport lease decides
        assert wait_for(lambda: 7 not in table.present(), 5.0, 0.001)
        excluded_s = time.time() - t0
        assert excluded_s <= bus.lease_ms / 1e3 + 1.0 / bus.publish_hz + 0.2
        assert wait_for(lambda: 7 not in table.alive, bus.lease_ms / 1e3 * 2 + 1.0)
        print(
            f"stalled publisher stale after {bus.stale_after_s:.2f} s; "
            f"SIGSTOP excluded after {excluded_s:.2f} s"
        )
        stop.send_signal(signal.SIGCONT)
    finally:
        _kill(stall)
        _kill(stop)
        table.close()


@TOKENS
def test_restarted_agent_rejoins(hub, shared: bool) -> None:
    bus, hub_ep, s = hub
    tokens = FleetLiveliness(s, bus) if shared else None
    table = NeighbourTable(s, bus, own_id=1, neighbours=[8], liveliness=tokens)
    proc = _agent_process(bus, hub_ep, 8)
    try:
        assert wait_for(lambda: 8 in table.present(), 10.0)
        _kill(proc)
        assert wait_for(lambda: 8 not in table.alive, 2.0)
        proc = _agent_process(bus, hub_ep, 8)  # a new process starts its sequence numbers again
        assert wait_for(lambda: 8 in table.alive, 10.0)
        # its sequence numbers start again at 1: accepted, because the old stream was forgotten with
        # its token
        assert wait_for(lambda: 8 in table.present(), 10.0)
        assert table.present()[8].seq < 50
    finally:
        _kill(proc)
        table.close()
        if tokens is not None:
            tokens.close()


def test_a_table_made_after_the_tokens_arrived_is_told_them_and_only_its_own(hub) -> None:
    """A session's :class:`FleetLiveliness` subscribes once for the fleet: a table made later
    (an agent's, as its flight starts) knows its neighbours' tokens at once, with when they
    came, and hears of its neighbours only; a closed table is no longer told."""
    bus, hub_ep, s = hub
    tokens = FleetLiveliness(s, bus)
    s2 = _peer(bus, hub_ep)
    pubs = {k: StatePublisher(s2, bus, k) for k in (3, 4)}
    table = None
    try:
        assert wait_for(lambda: {3, 4} <= tokens.alive, 10.0)
        table = NeighbourTable(s, bus, own_id=1, neighbours=[3, 9], liveliness=tokens)
        assert table.alive == {3}  # at once: no wait, no subscriber of its own
        assert table.alive_changed_s == {3: tokens.changed_s[3]}
        other = NeighbourTable(s, bus, own_id=2, neighbours=[3], liveliness=tokens)
        other.close()
        pubs.pop(3).close()
        assert wait_for(lambda: 3 not in table.alive, 5.0)
        assert 3 not in tokens.alive and 4 in tokens.alive
        assert table.alive_changed_s[3] == tokens.changed_s[3]
        assert other.alive == {3}  # closed before the token went: not told
        p9 = StatePublisher(s2, bus, 9)
        assert wait_for(lambda: 9 in table.alive, 10.0)
        p9.close()
    finally:
        for p in pubs.values():
            p.close()
        if table is not None:
            table.close()
        tokens.close()
        s2.close()


def test_a_state_published_ahead_is_carried_from_the_instant_it_refers_to() -> None:
    """Agents publish where their commands sent so far will have put the vehicle: ``ahead_s``
    after the send time; receivers carry it from there."""
    import dataclasses

    from gcs.distributed.law import predicted_position

    s = AgentState(7, 42, 100.0, 10.0, 0.0, math.pi / 2, 8.0, 1, 3, ahead_s=0.25)
    d = decode_state(s.encode())
    assert isinstance(d, AgentState) and d.ahead_s == 0.25 and d.t_state_s == 100.25
    assert predicted_position(d, 100.25, 2.0) == pytest.approx((10.0, 0.0))
    assert predicted_position(d, 100.5, 2.0) == pytest.approx((10.0, 4.0))
    assert decode_state(dataclasses.replace(s, ahead_s=-1.0).encode()) == "bad_ahead"


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 5.0), min_size=0, max_size=60), st.integers(1, 20))
def test_the_age_window_keeps_the_last_ages(ages: list[float], size: int) -> None:
    """Once full, each new age replaces the oldest; the window's quantiles are over what it keeps."""
    w = AgeWindow(size)
    w.extend(ages)
    kept = ages[-size:] if ages else []
    assert len(w) == len(kept) and sorted(w) == sorted(kept)
    s = NeighbourStats(ages_s=w)
    a = sorted(kept)
    assert s.age_quantiles_ms(0.5) == [1e3 * a[min(len(a) - 1, len(a) // 2)] if a else None]
    w.clear()
    assert len(w) == 0 and s.age_quantiles_ms(0.5, 0.99) == [None, None]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 5.0), min_size=0, max_size=300))
def test_age_quantiles_are_the_sorted_windows_elements(ages: list[float]) -> None:
    """A health report's ages: element ``int(q n)`` of the sorted window, as documented."""
    s = NeighbourStats()
    s.ages_s.extend(ages)
    a = sorted(ages)
    want = [1e3 * a[min(len(a) - 1, int(q * len(a)))] if a else None for q in (0.5, 0.99, 0.0, 1.0)]
    assert s.age_quantiles_ms(0.5, 0.99, 0.0, 1.0) == want
