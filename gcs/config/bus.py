"""The ``[bus]`` table and its ``[bus.security]`` and ``[bus.router]`` parts: parsed and range
checked here, at the configuration boundary; the Zenoh adapter (``gcs.bus``) only uses them."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.errors import ConfigError, GcsError, describe

ENDPOINT_RE = re.compile(r"^(tcp|tls|udp|quic)/[^:/\s]+:\d{1,5}$")

TEMPLATE_RE = re.compile(r"\{(?!name\})[^}]*\}")


@dataclass(frozen=True)
class SecurityConfig:
    """A session's credentials (``[bus.security]``); strings may contain ``{name}``."""

    user: str | None = None
    password_file: str | None = None
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    base_dir: str = "."

    @property
    def enabled(self) -> bool:
        return any((self.user, self.tls_ca, self.tls_cert))

    @property
    def per_identity(self) -> bool:
        """Whether any credential names its session (``{name}``): then every agent needs a
        session of its own; otherwise the agents of one process share one."""
        vals = (self.user, self.password_file, self.tls_cert, self.tls_key)
        return any(v is not None and "{name}" in v for v in vals)

    def path(self, key: str, identity: str | None) -> Path | None:
        v = getattr(self, key)
        if v is None:
            return None
        where = f"bus.security.{key}"
        return _file(self.base_dir, expand_identity(v, identity, where), where)


@dataclass(frozen=True)
class RouterConfig:
    """What ``gcs router`` runs (``[bus.router]``)."""

    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    users_file: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    tls_ca: str | None = None
    mtls: bool = False
    acl: bool = False
    base_dir: str = "."

    def path(self, key: str) -> Path | None:
        v = getattr(self, key)
        return None if v is None else _file(self.base_dir, v, f"bus.router.{key}")


def _file(base_dir: str, value: str, where: str) -> Path:
    """``value`` as an existing file, relative to the config file's folder."""
    p = Path(value) if Path(value).is_absolute() else Path(base_dir) / value
    if not p.is_file():
        raise GcsError(f"{where}: expected a readable file, got {str(p)!r} (not found)")
    return p


def expand_identity(text: str, identity: str | None, where: str) -> str:
    """``text`` with ``{name}`` replaced by the session's identity."""
    if "{name}" in text:
        if identity is None:
            raise GcsError(f"{where}: expected a session identity for '{{name}}', got none")
        return text.replace("{name}", identity)
    return text


def _strings(data: dict[str, Any], where: str, keys: tuple[str, ...]) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for k in keys:
        v = data.get(k)
        if v is not None and (not isinstance(v, str) or not v or TEMPLATE_RE.search(v)):
            raise ConfigError(
                f"{where}.{k}: expected a non-empty string ('{{name}}' the only field), got {describe(v)}"
            )
        out[k] = v
    return out


def parse_security(data: Any, base_dir: str, where: str = "bus.security") -> SecurityConfig:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {describe(data)}")
    keys = ("user", "password_file", "tls_ca", "tls_cert", "tls_key")
    extra = sorted(set(data) - set(keys))
    if extra:
        raise ConfigError(f"{where}.{extra[0]}: expected one of {', '.join(keys)}, got an unknown key")
    s = _strings(data, where, keys)
    if (s["user"] is None) != (s["password_file"] is None):
        raise ConfigError(
            f"{where}.password_file: expected 'user' and 'password_file' together, got only one"
        )
    if (s["tls_cert"] is None) != (s["tls_key"] is None):
        raise ConfigError(f"{where}.tls_key: expected 'tls_cert' and 'tls_key' together, got only one")
    if s["tls_cert"] is not None and s["tls_ca"] is None:
        raise ConfigError(f"{where}.tls_ca: expected the fleet's CA with a client certificate, got none")
    return SecurityConfig(**s, base_dir=base_dir)


def parse_router(
    data: Any, base_dir: str, endpoint_re: re.Pattern[str], where: str = "bus.router"
) -> RouterConfig:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {describe(data)}")
    keys = ("listen", "users_file", "tls_cert", "tls_key", "tls_ca", "mtls", "acl")
    extra = sorted(set(data) - set(keys))
    if extra:
        raise ConfigError(f"{where}.{extra[0]}: expected one of {', '.join(keys)}, got an unknown key")
    listen = data.get("listen", ["tcp/127.0.0.1:7447"])
    if (
        not isinstance(listen, list)
        or not listen
        or not all(isinstance(e, str) and endpoint_re.match(e) for e in listen)
    ):
        raise ConfigError(
            f"{where}.listen: expected a list of endpoints like 'tls/0.0.0.0:7447', got {describe(listen)}"
        )
    s = _strings(data, where, ("users_file", "tls_cert", "tls_key", "tls_ca"))
    flags = {}
    for k in ("mtls", "acl"):
        v = data.get(k, False)
        if not isinstance(v, bool):
            raise ConfigError(f"{where}.{k}: expected true or false, got {describe(v)}")
        flags[k] = v
    if any(e.startswith("tls/") for e in listen) and (s["tls_cert"] is None or s["tls_key"] is None):
        raise ConfigError(
            f"{where}.tls_cert: expected the router's certificate and key for tls/ endpoints, got none"
        )
    if flags["mtls"] and s["tls_ca"] is None:
        raise ConfigError(
            f"{where}.tls_ca: expected the CA that signs client certificates with mtls, got none"
        )
    if flags["acl"] and not (flags["mtls"] or s["users_file"]):
        raise ConfigError(f"{where}.acl: expected mtls or users_file (the ACL needs identities), got neither")
    return RouterConfig(tuple(listen), **s, **flags, base_dir=base_dir)


@dataclass(frozen=True)
class BusConfig:
    """How sessions reach each other (the ``[bus]`` table)."""

    fleet: str = "default"
    mode: str = "peer"  # "peer" or "client"
    listen: tuple[str, ...] = ()  # peer mode: endpoints to listen on (tcp/127.0.0.1:0 = any free port)
    connect: tuple[str, ...] = ()  # peers or routers to connect to
    multicast_scouting: bool = False
    lease_ms: int = 10_000  # transport lease: a silent peer is dropped after it
    publish_hz: float = 20.0
    stale_periods: float = 5.0  # a neighbour sample older than this many publish periods is stale
    min_stale_ms: float = 250.0  # but never sooner than this much real time (scheduling hiccups)
    # fault injection for rehearsals: every neighbour sample is held this long (vehicle ms)
    # plus a uniform jitter of up to +-inject_jitter_ms before the agent sees it
    inject_delay_ms: float = 0.0
    inject_jitter_ms: float = 0.0
    security: SecurityConfig = field(default_factory=SecurityConfig)  # [bus.security]
    router: RouterConfig = field(default_factory=RouterConfig)  # [bus.router]: what `gcs router` runs

    @property
    def stale_after_s(self) -> float:
        return self.stale_periods / self.publish_hz

    def stale_window_s(self, speedup: float = 1.0) -> float:
        """Real seconds after which a sample is stale: ``stale_periods`` publish periods of
        vehicle time, at least ``min_stale_ms``."""
        return max(self.stale_after_s / speedup, self.min_stale_ms / 1e3)


def parse_bus(data: dict[str, Any], where: str = "bus", base_dir: str = ".") -> BusConfig:
    """Validate a ``[bus]`` mapping; one clear error naming the key. ``base_dir``: where
    relative security paths start (the config file's folder)."""
    known = {
        "fleet",
        "mode",
        "listen",
        "connect",
        "multicast_scouting",
        "lease_ms",
        "publish_hz",
        "stale_periods",
        "min_stale_ms",
        "inject_delay_ms",
        "inject_jitter_ms",
        "security",
        "router",
    }
    extra = sorted(set(data) - known)
    if extra:
        raise ConfigError(
            f"{where}.{extra[0]}: expected one of {', '.join(sorted(known))}, got an unknown key"
        )
    fleet = data.get("fleet", "default")
    if not isinstance(fleet, str) or not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", fleet):
        raise ConfigError(
            f"{where}.fleet: expected a name of letters, digits, '_' or '-', got {describe(fleet)}"
        )
    mode = data.get("mode", "peer")
    if mode not in ("peer", "client"):
        raise ConfigError(f"{where}.mode: expected 'peer' or 'client', got {describe(mode)}")
    eps: dict[str, tuple[str, ...]] = {}
    for k in ("listen", "connect"):
        v = data.get(k, [])
        if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
            raise ConfigError(
                f"{where}.{k}: expected a list of endpoints like 'tcp/127.0.0.1:7447', got {describe(v)}"
            )
        for i, e in enumerate(v):
            if not ENDPOINT_RE.match(e) or not 0 <= int(e.rsplit(":", 1)[1]) <= 65535:
                raise ConfigError(
                    f"{where}.{k}[{i}]: expected an endpoint like 'tcp/127.0.0.1:7447', got {e!r}"
                )
        eps[k] = tuple(v)
    if mode == "client" and not eps["connect"]:
        raise ConfigError(f"{where}.connect: expected at least one router endpoint in client mode, got none")
    scouting = data.get("multicast_scouting", False)
    if not isinstance(scouting, bool):
        raise ConfigError(f"{where}.multicast_scouting: expected true or false, got {describe(scouting)}")
    nums = {}
    for k, lo, hi, default in (
        ("lease_ms", 100, 600_000, 10_000),
        ("publish_hz", 0.1, 1000.0, 20.0),
        ("stale_periods", 1.0, 1000.0, 5.0),
        ("min_stale_ms", 0.0, 60_000.0, 250.0),
        ("inject_delay_ms", 0.0, 10_000.0, 0.0),
        ("inject_jitter_ms", 0.0, 10_000.0, 0.0),
    ):
        v = data.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not (lo <= v <= hi):
            raise ConfigError(f"{where}.{k}: expected a number in [{lo:g}, {hi:g}], got {describe(v)}")
        nums[k] = v
    return BusConfig(
        fleet,
        mode,
        eps["listen"],
        eps["connect"],
        scouting,
        int(nums["lease_ms"]),
        float(nums["publish_hz"]),
        float(nums["stale_periods"]),
        float(nums["min_stale_ms"]),
        float(nums["inject_delay_ms"]),
        float(nums["inject_jitter_ms"]),
        parse_security(data.get("security", {}), base_dir, f"{where}.security"),
        parse_router(data.get("router", {}), base_dir, ENDPOINT_RE, f"{where}.router"),
    )
