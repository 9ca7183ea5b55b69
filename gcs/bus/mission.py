"""The mission message the supervisor publishes to distributed agents (``formation/<fleet>/mission``).

One versioned, self-checking JSON document: the law's parameters, each agent's own gain row
(its neighbours, their blocks ``(a, b)`` and desired distances), the phase, the desired
direction while assembling, and once on the path the planned path, its start time and each
agent's offset in the rigid formation. A SHA-256 digest over the canonical body means an agent
never flies a mission it has not fully received; it flies the newest valid version and
acknowledges it in its state samples (``AgentState.mission_version``).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.bus.zenoh import AGENT_PHASES
from gcs.formation.law import LawGraph, LawParams
from gcs.planning.dubins import Path

SCHEMA = 1


@dataclass(frozen=True)
class GainRow:
    """What agent ``sysid`` needs of the design: its neighbours (system ids) and their terms."""

    neighbours: tuple[int, ...]
    a: tuple[float, ...]
    b: tuple[float, ...]
    d_star_m: tuple[float, ...]


@dataclass(frozen=True)
class Leg:
    """One vehicle's rendezvous: its slot, and the curvature-bounded path it flies at a
    constant speed from the rendezvous start so it is at its slot's pose at ``T``."""

    slot: int  # formation slot (0-based) this vehicle takes
    path: Path
    speed_mps: float  # mean speed: the path's length over T
    knots: tuple[tuple[float, float], ...] = ()  # (t_s, s_m) of a piecewise-linear profile (none: constant)


@dataclass(frozen=True)
class MissionMessage:
    version: int
    fleet: str
    phase: str  # one of gcs.bus.zenoh.AGENT_PHASES
    law: LawParams
    p0: tuple[float, float]
    rows: dict[int, GainRow]
    path: Path | None = None
    path_t0_s: float | None = None  # mission time at which the reference starts along the path
    offsets_m: dict[int, tuple[float, float]] | None = None
    tracking: bool = False
    lookahead_m: float = 20.0
    t_pub_s: float = 0.0  # the supervisor's mission time when it published this version
    wall_pub_s: float = 0.0  # its wall clock (Unix s) then
    speedup: float = 1.0  # vehicle seconds per wall second (the sim pool's speed-up)
    # the rendezvous (phase "rendezvous"): each vehicle's leg, when the legs start (mission
    # time) and how long they last (T); None while it is being planned (fly straight at c)
    legs: dict[int, Leg] | None = None
    rendezvous_t0_s: float | None = None
    rendezvous_t_s: float | None = None
    # while the legs are being planned: each vehicle's lead turn (+1 left, -1 right, 0 straight)
    # at c, radius c / (0.9 omega_max), flown from when it is heard (None: straight on)
    lead_turns: dict[int, int] | None = None
    # the safety filter's distance (0: off): every agent keeps clear of every vehicle near it
    safety_m: float = 0.0

    def mission_time(self, wall_s: float) -> float:
        """Mission time (s of vehicle time) at wall clock ``wall_s``, from the publication
        instant; agents use it to anchor their own clock, then count their vehicle's time."""
        return self.t_pub_s + (wall_s - self.wall_pub_s) * self.speedup

    def body(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "version": self.version,
            "fleet": self.fleet,
            "phase": self.phase,
            "law": {
                "c_mps": self.law.c_mps,
                "m": self.law.m,
                "v_min_mps": self.law.v_min_mps,
                "v_max_mps": self.law.v_max_mps,
                "omega_max_radps": self.law.omega_max_radps,
                "turn_length_m": self.law.turn_length_m,
            },
            "p0": list(self.p0),
            "rows": {
                str(k): {
                    "neighbours": list(r.neighbours),
                    "a": list(r.a),
                    "b": list(r.b),
                    "d_star_m": list(r.d_star_m),
                }
                for k, r in sorted(self.rows.items())
            },
            "path": None if self.path is None else self.path.to_dict(),
            "path_t0_s": self.path_t0_s,
            "offsets_m": None
            if self.offsets_m is None
            else {str(k): list(v) for k, v in sorted(self.offsets_m.items())},
            "tracking": self.tracking,
            "lookahead_m": self.lookahead_m,
            "t_pub_s": self.t_pub_s,
            "wall_pub_s": self.wall_pub_s,
            "speedup": self.speedup,
            "legs": None
            if self.legs is None
            else {
                str(k): {
                    "slot": g.slot,
                    "path": g.path.to_dict(),
                    "speed_mps": g.speed_mps,
                    "knots": [list(kn) for kn in g.knots],
                }
                for k, g in sorted(self.legs.items())
            },
            "rendezvous_t0_s": self.rendezvous_t0_s,
            "rendezvous_t_s": self.rendezvous_t_s,
            "safety_m": self.safety_m,
            "lead_turns": None
            if self.lead_turns is None
            else {str(k): int(v) for k, v in sorted(self.lead_turns.items())},
        }

    def encode(self) -> bytes:
        body = json.dumps(self.body(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        digest = hashlib.sha256(body.encode()).hexdigest()
        return json.dumps({"digest": digest, "body": body}, separators=(",", ":")).encode()


def gain_rows(graph: LawGraph, vehicle_of: np.ndarray | None = None) -> dict[int, GainRow]:
    """Every vehicle's row of the design, keyed by system id. The design's agents are the
    formation's slots; ``vehicle_of[slot]`` (0-based, default: the identity) is the vehicle
    flying each slot after a rendezvous assignment, so each vehicle gets its slot's row with
    its neighbours named by the vehicles in theirs."""
    veh = np.arange(graph.n) if vehicle_of is None else np.asarray(vehicle_of)
    rows = {}
    for i in range(graph.n):
        nb, a, b, d = graph.row(i)
        rows[int(veh[i]) + 1] = GainRow(
            tuple(int(veh[j]) + 1 for j in nb),
            tuple(map(float, a)),
            tuple(map(float, b)),
            tuple(map(float, d)),
        )
    return rows


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def decode_mission(payload: bytes) -> MissionMessage | str:
    """The mission in ``payload``, or why it was refused (truncated, tampered, malformed)."""
    try:
        outer = json.loads(payload)
        body_text = outer["body"]
        if hashlib.sha256(body_text.encode()).hexdigest() != outer["digest"]:
            return "bad_digest"
        d = json.loads(body_text)
    except (ValueError, KeyError, TypeError, AttributeError):
        return "malformed"
    try:
        if d["schema"] != SCHEMA:
            return "bad_schema"
        law = LawParams(**d["law"])
        rows = {}
        for k, r in d["rows"].items():
            vals = (r["a"], r["b"], r["d_star_m"])
            if not all(len(v) == len(r["neighbours"]) and all(_finite(x) for x in v) for v in vals):
                return "bad_row"
            rows[int(k)] = GainRow(
                tuple(int(j) for j in r["neighbours"]), *(tuple(map(float, v)) for v in vals)
            )
        path = None if d["path"] is None else Path.from_dict(d["path"])
        legs = None
        if d.get("legs") is not None:
            legs = {}
            for k, g in d["legs"].items():
                if not (_finite(g["speed_mps"]) and g["speed_mps"] > 0 and isinstance(g["slot"], int)):
                    return "bad_leg"
                leg_path = Path.from_dict(g["path"])
                knots = tuple((float(a), float(b)) for a, b in g.get("knots", []))
                if not _profile_ok(knots, leg_path.length_m, float(g["speed_mps"])):
                    return "bad_leg"
                legs[int(k)] = Leg(int(g["slot"]), leg_path, float(g["speed_mps"]), knots)
            if not (_finite(d["rendezvous_t0_s"]) and _finite(d["rendezvous_t_s"])):
                return "bad_leg"
        lead = None
        if d.get("lead_turns") is not None:
            lead = {int(k): v for k, v in d["lead_turns"].items()}
            if not all(
                isinstance(v, int) and not isinstance(v, bool) and v in (-1, 0, 1) for v in lead.values()
            ):
                return "bad_leg"
        offsets = (
            None
            if d["offsets_m"] is None
            else {int(k): (float(v[0]), float(v[1])) for k, v in d["offsets_m"].items()}
        )
        if d["phase"] not in AGENT_PHASES or not all(_finite(x) for x in d["p0"]):
            return "bad_phase"
        clock = (d["t_pub_s"], d["wall_pub_s"], d["speedup"])
        if not (all(_finite(x) for x in clock) and d["speedup"] > 0):
            return "bad_clock"
        safety = d.get("safety_m", 0.0)
        if isinstance(safety, bool) or not isinstance(safety, int | float) or not (0.0 <= safety < 1e4):
            return "bad_safety"
        return MissionMessage(
            int(d["version"]),
            str(d["fleet"]),
            d["phase"],
            law,
            (float(d["p0"][0]), float(d["p0"][1])),
            rows,
            path,
            d["path_t0_s"],
            offsets,
            bool(d["tracking"]),
            float(d["lookahead_m"]),
            float(d["t_pub_s"]),
            float(d["wall_pub_s"]),
            float(d["speedup"]),
            legs,
            None if legs is None else float(d["rendezvous_t0_s"]),
            None if legs is None else float(d["rendezvous_t_s"]),
            lead,
            float(safety),
        )
    except (KeyError, TypeError, ValueError, IndexError):
        return "malformed"


class MissionDecoder:
    """:func:`decode_mission` with its last few results kept: the agents of one process get
    every mission payload once each, and decode it once between them. They then share one
    (frozen) message, so what they derive from it (the path reference) is shared too."""

    def __init__(self, keep: int = 4) -> None:
        self.keep = keep
        self.decoded = 0  # payloads actually decoded (not served from what was kept)
        self._lock = threading.Lock()
        self._kept: dict[bytes, MissionMessage | str] = {}

    def __call__(self, payload: bytes) -> MissionMessage | str:
        with self._lock:
            m = self._kept.get(payload)
            if m is None:
                m = decode_mission(payload)
                self.decoded += 1
                if len(self._kept) >= self.keep:
                    del self._kept[next(iter(self._kept))]  # the oldest
                self._kept[payload] = m
            return m


class MissionFollower:
    """An agent's view: the newest fully received, valid mission version, and what was refused."""

    def __init__(self, decode: Callable[[bytes], MissionMessage | str] = decode_mission) -> None:
        """``decode``: a :class:`MissionDecoder` shared by the agents of a process, or the plain
        :func:`decode_mission`."""
        self.current: MissionMessage | None = None
        self.refused: dict[str, int] = {}
        self._decode = decode

    def offer(self, payload: bytes) -> bool:
        """True when ``payload`` became the mission to fly."""
        m = self._decode(payload)
        if isinstance(m, str):
            self.refused[m] = self.refused.get(m, 0) + 1
            return False
        if self.current is not None and m.version <= self.current.version:
            self.refused["old_version"] = self.refused.get("old_version", 0) + 1
            return False
        self.current = m
        return True

    @property
    def version(self) -> int:
        return 0 if self.current is None else self.current.version


def offsets_dict(offsets_m: np.ndarray | None) -> dict[int, tuple[float, float]] | None:
    """Formation offsets (n, 2) keyed by system id."""
    if offsets_m is None:
        return None
    return {i + 1: (float(x), float(y)) for i, (x, y) in enumerate(offsets_m)}


def _profile_ok(knots: tuple[tuple[float, float], ...], length_m: float, speed_mps: float) -> bool:
    """Knots inside the leg, both coordinates strictly increasing (every piece moves forward)."""
    dur = length_m / speed_mps
    ts = [0.0, *(k[0] for k in knots), dur]
    ss = [0.0, *(k[1] for k in knots), length_m]
    if not all(_finite(x) for x in ts + ss):
        return False
    return all(b > a for a, b in itertools.pairwise(ts)) and all(b > a for a, b in itertools.pairwise(ss))
