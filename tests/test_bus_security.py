"""Zenoh security: passwords, TLS / mTLS and the router's ACL refuse what they must; the
multi-host recipe (router in between, agents and pool as separate processes) flies."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from gcs import config
from gcs.bus.endpoints import bound_endpoints
from gcs.bus.pki import fleet_pki, issue, make_ca
from gcs.bus.security import open_router
from gcs.bus.zenoh import AgentState, StatePublisher, alive_key, open_session, state_key
from gcs.config.bus import parse_bus
from gcs.errors import ConfigError, GcsError
from gcs.fleet import Fleet
from gcs.live.pools import SimProcess

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def secure_bus_table(d: Path, fleet: str, n: int) -> dict:
    """PKI, passwords and the [bus] table of a secured fleet (as a user writes it); the router
    listens on a port the OS picks, and ``connect`` is filled in once it is known."""
    fleet_pki(d / "pki", n, ["127.0.0.1", "localhost"])
    names = ["supervisor", *(f"agent-{k}" for k in range(1, n + 1))]
    (d / "secrets").mkdir()
    (d / "secrets" / "users.txt").write_text("".join(f"{x}:pw-{x}-{os.getpid()}\n" for x in names))
    for x in names:
        (d / "secrets" / f"{x}.pw").write_text(f"pw-{x}-{os.getpid()}\n")
    return {
        "fleet": fleet,
        "mode": "client",
        "connect": [],
        "lease_ms": 1000,
        "security": {
            "user": "{name}",
            "password_file": "secrets/{name}.pw",
            "tls_ca": "pki/ca.pem",
            "tls_cert": "pki/{name}.pem",
            "tls_key": "pki/{name}.key",
        },
        "router": {
            "listen": ["tls/127.0.0.1:0"],
            "users_file": "secrets/users.txt",
            "tls_cert": "pki/router.pem",
            "tls_key": "pki/router.key",
            "tls_ca": "pki/ca.pem",
            "mtls": True,
            "acl": True,
        },
    }


@pytest.fixture()
def secured(tmp_path: Path):
    table = secure_bus_table(tmp_path, f"sec{os.getpid()}", 3)
    rt = parse_bus({**table, "mode": "peer"}, base_dir=str(tmp_path)).router  # the router's host
    router = open_router(rt, table["fleet"], 3, table["lease_ms"])
    table["connect"] = bound_endpoints(router)
    bus = parse_bus(table, base_dir=str(tmp_path))
    try:
        yield tmp_path, table, bus
    finally:
        router.close()


def test_valid_credentials_open_a_session_and_bad_ones_get_none(secured) -> None:
    d, table, bus = secured
    open_session(bus, identity="agent-1").close()
    (d / "secrets" / "agent-2.pw").write_text("wrong password\n")
    with pytest.raises(GcsError, match="could not open a Zenoh session"):
        open_session(bus, identity="agent-2")  # wrong password
    no_cert = dict(table["security"])
    del no_cert["tls_cert"], no_cert["tls_key"]
    bus_nc = parse_bus({**table, "security": no_cert}, base_dir=str(d))
    with pytest.raises(GcsError, match="could not open a Zenoh session"):
        open_session(bus_nc, identity="agent-3")  # right password, no client certificate
    rogue_dir = d / "rogue"
    issue(rogue_dir, "agent-3", make_ca(rogue_dir, "rogue-ca"))
    rogue = {**table["security"], "tls_cert": "rogue/{name}.pem", "tls_key": "rogue/{name}.key"}
    with pytest.raises(GcsError, match="could not open a Zenoh session"):
        open_session(parse_bus({**table, "security": rogue}, base_dir=str(d)), identity="agent-3")
    with pytest.raises(
        GcsError, match=r"bus.security.password_file: expected a readable file, got .*agent-9.pw"
    ):
        open_session(bus, identity="agent-9")


def test_acl_lets_an_agent_publish_only_its_own_state(secured) -> None:
    _d, _table, bus = secured
    sup = open_session(bus, identity="supervisor")
    a1 = open_session(bus, identity="agent-1")
    a2 = open_session(bus, identity="agent-2")  # a session of its own: no local delivery
    got: list[tuple[str, bytes]] = []
    alive: list[str] = []
    missions: list[bytes] = []
    try:
        sup.declare_subscriber(
            state_key(bus.fleet, "*"), lambda s: got.append((str(s.key_expr), bytes(s.payload.to_bytes())))
        )
        sup.liveliness().declare_subscriber(
            alive_key(bus.fleet, "*"), lambda s: alive.append(str(s.key_expr)), history=True
        )
        a2.declare_subscriber(
            f"formation/{bus.fleet}/mission", lambda s: missions.append(bytes(s.payload.to_bytes()))
        )
        own = StatePublisher(a1, bus, 1)  # agent-1's own key and token: allowed
        # first the allowed routes work (however long discovery takes on a busy machine) ...
        k = 0
        while not (got and missions) and k < 3000:
            own.publish(float(k), 0.0, 0.0, 8.0)
            sup.put(f"formation/{bus.fleet}/mission", b"from-supervisor")  # allowed
            k += 1
            time.sleep(0.01)
        assert got and missions, "the allowed routes never worked"
        # ... then the denied ones, then allowed ones again: those arrive after anything forged
        # would. The forged puts block rather than drop when Zenoh's send queue is full (its
        # default for a put is to drop), so only the router's ACL can stop them; the allowed
        # states are best effort like every state sample (a burst can lose some on a busy
        # machine), so they are repeated until they arrive, as in discovery above.
        block = zenoh.CongestionControl.BLOCK
        forged = AgentState(2, 1, time.time(), 0.0, 0.0, 0.0, 8.0, 0, 0).encode()
        a1.put(state_key(bus.fleet, 2), forged, congestion_control=block)  # another agent's key: denied
        token2 = a1.liveliness().declare_token(alive_key(bus.fleet, 2))  # another agent's token: denied
        a1.put(f"formation/{bus.fleet}/mission", b"{}", congestion_control=block)  # supervisor's: denied
        n_got = len(got)
        deadline = time.monotonic() + 30.0
        while not (len(got) >= n_got + 5 and b"after" in missions) and time.monotonic() < deadline:
            own.publish(float(k), 0.0, 0.0, 8.0)
            sup.put(f"formation/{bus.fleet}/mission", b"after")
            k += 1
            time.sleep(0.01)
        assert len(got) >= n_got + 5 and b"after" in missions, (len(got) - n_got, missions[-3:])
        time.sleep(0.3)
        assert {k for k, _ in got} == {state_key(bus.fleet, 1)}, got
        assert alive == [alive_key(bus.fleet, 1)], alive
        assert set(missions) == {b"from-supervisor", b"after"}, missions
        token2.undeclare()
        own.close()
    finally:
        a1.close()
        a2.close()
        sup.close()


def test_security_config_errors_name_the_key(tmp_path: Path) -> None:
    base = {"fleet": "f", "mode": "client", "connect": ["tls/127.0.0.1:7447"]}
    cases = [
        (
            {"security": {"user": "{name}"}},
            "bus.security.password_file: expected 'user' and 'password_file' together",
        ),
        (
            {"security": {"tls_cert": "a.pem"}},
            "bus.security.tls_key: expected 'tls_cert' and 'tls_key' together",
        ),
        (
            {"security": {"tls_cert": "a.pem", "tls_key": "a.key"}},
            "bus.security.tls_ca: expected the fleet's CA",
        ),
        (
            {"security": {"user": "{id}", "password_file": "p"}},
            "bus.security.user: expected a non-empty string",
        ),
        ({"security": {"token": "x"}}, "bus.security.token: expected one of"),
        ({"router": {"acl": True}}, "bus.router.acl: expected mtls or users_file"),
        (
            {"router": {"listen": ["tls/0.0.0.0:7447"]}},
            "bus.router.tls_cert: expected the router's certificate",
        ),
        ({"router": {"mtls": "yes"}}, "bus.router.mtls: expected true or false, got 'yes'"),
    ]
    for extra, msg in cases:
        with pytest.raises(ConfigError) as exc:
            parse_bus({**base, **extra}, base_dir=str(tmp_path))
        assert str(exc.value).startswith(msg), (extra, str(exc.value))


def test_multi_host_recipe_through_a_secured_router(tmp_path: Path) -> None:
    """The docs' recipe on one machine: `gcs router`, a `gcs-sim` pool, six `gcs agent` processes
    (clients of the router, each with its own password and certificate) and the supervisor
    (`gcs run --external-agents`), each a separate process as on separate hosts."""
    table = secure_bus_table(tmp_path, "multihost", 6)
    toml = (CONFIGS / "paper-assembly-6.toml").read_text()
    sec, rt = table.pop("security"), table.pop("router")

    def t(d: dict) -> str:
        return "".join(f"{k} = {json.dumps(v)}\n" for k, v in d.items())

    def write(path: Path, bus: dict) -> Path:
        path.write_text(
            toml + "\n[bus]\n" + t(bus) + "\n[bus.security]\n" + t(sec) + "\n[bus.router]\n" + t(rt)
        )
        return path

    # the router's host needs only [bus.router]; the others learn its port from its ready line
    router_cfg = write(tmp_path / "router.toml", {**table, "mode": "peer", "connect": []})
    procs: list[subprocess.Popen[str]] = []

    def spawn(*args: str) -> tuple[subprocess.Popen[str], Path]:
        log = tmp_path / f"proc-{len(procs)}.log"  # a file, not a pipe nobody reads
        with log.open("w", encoding="utf-8") as err:
            p = subprocess.Popen(
                [sys.executable, "-m", "gcs.cli", *args],
                stdout=subprocess.PIPE,
                stderr=err,
                text=True,
                cwd=ROOT,
            )
        procs.append(p)
        return p, log

    def ready_line(p: subprocess.Popen[str], log: Path) -> dict:
        line = p.stdout.readline() if p.stdout else ""
        assert line.startswith("{"), log.read_text(encoding="utf-8")
        return json.loads(line)

    def start(*args: str) -> dict:
        return ready_line(*spawn(*args))

    pool = None
    try:
        ready = start("router", str(router_cfg))
        assert ready["listen"][0].startswith("tls/127.0.0.1:") and not ready["listen"][0].endswith(":0")
        cfg_path = write(tmp_path / "fleet.toml", {**table, "connect": ready["listen"]})
        cfg = config.load(cfg_path)
        work = tmp_path / "pool"
        work.mkdir()
        pool = SimProcess(cfg, work, 4.0)
        agents = [  # started together, as on separate hosts; then each one's ready line
            spawn("agent", str(cfg_path), "--id", str(k), "--vehicle", url, "--speedup", "4")
            for k, url in enumerate(pool.urls(), start=1)
        ]
        for p, log in agents:
            ready_line(p, log)
        with Fleet.connect(
            cfg_path, out_dir=tmp_path / "run", speedup=4.0, distributed=True, external_agents=True
        ) as fleet:
            fleet.arm()
            # coarse health in real time: every agent flies through the secured router and the
            # formation closes in (from errors of metres); exact convergence is a lockstep matter
            fleet.supervisor.run(max_time_s=80.0)
            m = fleet.write_report(compare_model=False, figures_png=False)
        summary = {
            k: m.get(k)
            for k in ("final_distance_error_max_m", "events", "degraded_reasons", "neighbours_per_agent")
        }
        assert m["final_distance_error_max_m"] < 0.5, summary
        assert m["mode"] == "live-distributed" and m["neighbour_drops"] == 0
        assert all(v["commands"] > 0 for v in m["neighbours_per_agent"].values()), summary
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            if p.stdout is not None:
                p.stdout.close()
        if pool is not None:
            pool.stop()
