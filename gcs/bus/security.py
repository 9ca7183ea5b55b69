"""Zenoh security for a fleet: user/password, TLS and mTLS for every session, and the router's
access-control list (``[bus.security]``, ``[bus.router]``; ``gcs router``).

Each session has an identity: ``supervisor`` or ``agent-K``. ``{name}`` in a security path or
user name is replaced by it, so one config file serves the whole fleet while each host holds
only its own password file and key. Relative paths are taken from the config file's folder.

The router (eclipse-zenoh in router mode) checks passwords against a ``user:password``
dictionary, requires client certificates from the fleet's CA with ``mtls``, and with ``acl``
enforces: ``agent-K`` may publish only under ``formation/<fleet>/agent/K/`` and declare only the
liveliness token ``formation/<fleet>/alive/K``; only ``supervisor`` may publish or serve the
mission; everyone may subscribe and query within the fleet's keys; everything else is denied.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.errors import ConfigError, GcsError, describe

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
        return (
            None
            if v is None
            else _file(self.base_dir, _expand(v, identity, f"bus.security.{key}"), f"bus.security.{key}")
        )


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


def _expand(text: str, identity: str | None, where: str) -> str:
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


def apply(cfg: Any, sec: SecurityConfig, identity: str | None, tls: bool) -> None:
    """Put a session's credentials into a ``zenoh.Config``."""
    if sec.user is not None:
        pw_path = sec.path("password_file", identity)
        assert pw_path is not None
        lines = pw_path.read_text(encoding="utf-8").splitlines()
        if not lines or not lines[0].strip():
            raise GcsError(
                f"bus.security.password_file: expected a password on line 1 of {str(pw_path)!r}, got none"
            )
        cfg.insert_json5(
            "transport/auth/usrpwd/user", json.dumps(_expand(sec.user, identity, "bus.security.user"))
        )
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(lines[0].strip()))
    if tls or sec.tls_ca is not None:
        ca = sec.path("tls_ca", identity)
        if ca is not None:
            cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
        if sec.tls_cert is not None:
            cfg.insert_json5(
                "transport/link/tls/connect_certificate", json.dumps(str(sec.path("tls_cert", identity)))
            )
            cfg.insert_json5(
                "transport/link/tls/connect_private_key", json.dumps(str(sec.path("tls_key", identity)))
            )
            cfg.insert_json5("transport/link/tls/enable_mtls", "true")


def acl(fleet: str, n_agents: int, by_user: bool, by_cert: bool) -> dict[str, Any]:
    """The router's access-control list for a fleet of ``n_agents`` (see the module text)."""
    f = f"formation/{fleet}"

    def subject(sid: str, names: list[str]) -> dict[str, Any]:
        s: dict[str, Any] = {"id": sid}
        if by_user:
            s["usernames"] = names
        if by_cert:
            s["cert_common_names"] = names
        return s

    agents = [f"agent-{k}" for k in range(1, n_agents + 1)]
    rules: list[dict[str, Any]] = [
        {
            "id": f"own-{k}",
            "messages": ["put", "delete", "liveliness_token"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{f}/agent/{k}/**", f"{f}/alive/{k}"],
        }
        for k in range(1, n_agents + 1)
    ]
    rules += [
        {
            "id": "mission",
            "messages": ["put", "declare_queryable", "reply"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{f}/mission"],
        },
        {
            "id": "read",
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{f}/**"],
        },
        {
            "id": "deliver",
            "messages": [
                "put",
                "delete",
                "liveliness_token",
                "reply",
                "query",
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "declare_queryable",
                "liveliness_query",
            ],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [f"{f}/**"],
        },
    ]
    subjects = [subject(a, [a]) for a in agents] + [
        subject("supervisor", ["supervisor"]),
        subject("fleet", [*agents, "supervisor"]),
    ]
    policies = [{"rules": [f"own-{k}"], "subjects": [f"agent-{k}"]} for k in range(1, n_agents + 1)]
    policies += [
        {"rules": ["mission"], "subjects": ["supervisor"]},
        {"rules": ["read", "deliver"], "subjects": ["fleet"]},
    ]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def open_router(
    router: RouterConfig, fleet: str, n_agents: int, lease_ms: int, listen: list[str] | None = None
) -> Any:
    """An eclipse-zenoh session in router mode for the fleet, with auth, TLS and ACL as configured."""
    import zenoh

    cfg = zenoh.Config()
    eps = list(router.listen if listen is None else listen)
    try:
        cfg.insert_json5("mode", '"router"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("listen/endpoints", json.dumps(eps))
        cfg.insert_json5("transport/link/tx/lease", json.dumps(lease_ms))
        if router.users_file is not None:
            cfg.insert_json5(
                "transport/auth/usrpwd/dictionary_file", json.dumps(str(router.path("users_file")))
            )
        if router.tls_cert is not None:
            cfg.insert_json5(
                "transport/link/tls/listen_certificate", json.dumps(str(router.path("tls_cert")))
            )
            cfg.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(router.path("tls_key"))))
        if router.tls_ca is not None:
            cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(router.path("tls_ca"))))
        if router.mtls:
            cfg.insert_json5("transport/link/tls/enable_mtls", "true")
        if router.acl:
            rules = acl(fleet, n_agents, router.users_file is not None, router.mtls)
            cfg.insert_json5("access_control", json.dumps(rules))
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise GcsError(f"bus.router: could not start the Zenoh router on {eps}: {exc}") from None


__all__ = ["RouterConfig", "SecurityConfig", "acl", "apply", "open_router", "parse_router", "parse_security"]
