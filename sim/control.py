"""A small client for the pool's control port (tests, tools and the bridge's ``--sim``)."""

from __future__ import annotations

import itertools
import json
import socket
from typing import Any


class PoolControlError(Exception):
    """The pool refused a control request; names the request and the pool's reason."""


class PoolControl:
    """Request/response over UDP on loopback; each request carries an id matched in the reply."""

    def __init__(self, host: str, port: int, timeout_s: float = 5.0) -> None:
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(timeout_s)
        self._rid = itertools.count(1)

    def request(self, cmd: str, **kw: Any) -> dict[str, Any]:
        rid = next(self._rid)
        self.sock.sendto(json.dumps({"cmd": cmd, "rid": rid, **kw}).encode(), self.addr)
        while True:
            data, _ = self.sock.recvfrom(1 << 22)
            reply = json.loads(data)
            if reply.get("rid") == rid:
                if not reply.get("ok"):
                    raise PoolControlError(f"pool control {cmd}: {reply.get('error')}")
                return reply

    def step(self, n: int = 1) -> float:
        return float(self.request("step", n=n)["t_s"])

    def state(self, sysid: int) -> dict[str, Any]:
        return self.request("state", id=sysid)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> PoolControl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
