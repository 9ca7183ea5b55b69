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
from typing import Any

from gcs.bus.endpoints import enable_readback, tune_transport
from gcs.config.bus import RouterConfig, SecurityConfig, expand_identity
from gcs.errors import GcsError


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
            "transport/auth/usrpwd/user", json.dumps(expand_identity(sec.user, identity, "bus.security.user"))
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
        enable_readback(cfg, eps)
        cfg.insert_json5("transport/link/tx/lease", json.dumps(lease_ms))
        tune_transport(cfg)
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


__all__ = ["acl", "apply", "open_router"]
