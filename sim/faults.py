"""Seeded fault injection for one direction of one vehicle's link.

Loss, duplication, reordering, added latency with jitter and scripted outages, all in the
pool's simulated time, so a lockstep run with faults is still deterministic.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

Address = tuple[str, int]


@dataclass(frozen=True)
class FaultSpec:
    """Probabilities in [0, 1]; times in seconds of simulated time."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0  # probability a datagram is held back behind later ones
    latency_s: float = 0.0
    jitter_s: float = 0.0
    outages: tuple[tuple[float, float], ...] = ()  # [start, end) windows: everything dropped

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "faults") -> FaultSpec:
        """Validate a mapping (from JSON or TOML) into a spec; errors name the key."""
        known = {"loss", "duplicate", "reorder", "latency_s", "jitter_s", "outages"}
        extra = set(d) - known
        if extra:
            raise ValueError(f"{where}.{sorted(extra)[0]}: expected one of {', '.join(sorted(known))}")
        vals: dict[str, Any] = {}
        for k in ("loss", "duplicate", "reorder"):
            v = d.get(k, 0.0)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (0.0 <= float(v) <= 1.0):
                raise ValueError(f"{where}.{k}: expected a probability in [0, 1], got {v!r}")
            vals[k] = float(v)
        for k in ("latency_s", "jitter_s"):
            v = d.get(k, 0.0)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (0.0 <= float(v) < 60.0):
                raise ValueError(f"{where}.{k}: expected seconds in [0, 60), got {v!r}")
            vals[k] = float(v)
        outs = []
        for i, w in enumerate(d.get("outages", [])):
            if (
                not isinstance(w, list | tuple)
                or len(w) != 2
                or not all(isinstance(x, int | float) for x in w)
                or not (math.isfinite(w[0]) and math.isfinite(w[1]) and w[0] < w[1])
            ):
                raise ValueError(
                    f"{where}.outages[{i}]: expected [start_s, end_s] with start < end, got {w!r}"
                )
            outs.append((float(w[0]), float(w[1])))
        return cls(outages=tuple(outs), **vals)


class FaultChannel:
    """A delay line applying one :class:`FaultSpec`; counts what it did."""

    def __init__(self, spec: FaultSpec, seed: int) -> None:
        self.spec = spec
        self.rng = np.random.default_rng(seed)
        self.queue: list[tuple[float, int, bytes, Address]] = []
        self._order = itertools.count()
        self.dropped = self.duplicated = self.reordered = 0

    def push(self, now_s: float, data: bytes, addr: Address) -> None:
        sp = self.spec
        if any(a <= now_s < b for a, b in sp.outages) or (sp.loss and self.rng.random() < sp.loss):
            self.dropped += 1
            return
        copies = 2 if sp.duplicate and self.rng.random() < sp.duplicate else 1
        self.duplicated += copies - 1
        for _ in range(copies):
            delay = sp.latency_s + (self.rng.uniform(-sp.jitter_s, sp.jitter_s) if sp.jitter_s else 0.0)
            if sp.reorder and self.rng.random() < sp.reorder:
                delay += 2.0 * max(sp.latency_s, 0.01) + 0.02
                self.reordered += 1
            heapq.heappush(self.queue, (now_s + max(0.0, delay), next(self._order), data, addr))

    def pop_ready(self, now_s: float) -> list[tuple[bytes, Address]]:
        out = []
        while self.queue and self.queue[0][0] <= now_s + 1e-12:
            _, _, data, addr = heapq.heappop(self.queue)
            out.append((data, addr))
        return out
