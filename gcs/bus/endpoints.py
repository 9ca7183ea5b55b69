"""Listen endpoints with an ephemeral port (``tcp/127.0.0.1:0``) and the ports they really got,
and the transport setting every session and router of the fleet shares (:func:`tune_transport`).

A ``:0`` port is bound by the OS when the session opens, so nothing can take it in between (as
it can with a port found free and released). The bound endpoints are read back from the
session's admin space, which is switched on only for such sessions.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

from gcs.errors import GcsError


def ephemeral(endpoints: Iterable[str]) -> bool:
    """Whether any endpoint asks for a port the OS picks (``...:0``)."""
    return any(e.split("#")[0].rstrip("/").endswith(":0") for e in endpoints)


SEND_QUEUE_BATCHES = 16  # Zenoh's largest; its default is 2


def tune_transport(cfg: Any) -> None:
    """Room for 16 batches in each link's send queue for data (Zenoh's default is 2). A state
    sample is express, a batch of its own; an agent process of several agents publishes their
    states in a burst, and with room for 2 each further put waited for the link's send thread
    (up to 1 ms, then dropped) in the control loop (``bench/bench_bus.py``, "burst": 124-142 us
    a put against 379-386 us; docs/bus.md)."""
    cfg.insert_json5("transport/link/tx/queue/size/data", json.dumps(SEND_QUEUE_BATCHES))


def enable_readback(cfg: Any, endpoints: Iterable[str]) -> None:
    """Switch a ``zenoh.Config``'s admin space on (local reads) when it listens on a ``:0`` port."""
    if ephemeral(endpoints):
        cfg.insert_json5("adminspace/enabled", "true")
        cfg.insert_json5("adminspace/permissions", json.dumps({"read": True, "write": False}))


def bound_endpoints(session: Any, timeout_s: float = 2.0) -> list[str]:
    """The endpoints ``session`` listens on, ports resolved (needs :func:`enable_readback`)."""
    zid = str(session.info.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout_s):
        try:
            doc = json.loads(reply.ok.payload.to_string())
        except (AttributeError, TypeError, ValueError, UnicodeDecodeError):
            continue  # an error reply or a non-JSON entry (the link-state graph)
        if isinstance(doc, dict) and isinstance(doc.get("locators"), list):
            return [str(x) for x in doc["locators"]]
    raise GcsError(f"bus: session {zid} reported no listen endpoints (is its admin space on?)")


__all__ = ["bound_endpoints", "enable_readback", "ephemeral"]
