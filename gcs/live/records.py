"""What a supervisor records of its run and its fleet, in either mode: the loop's counters
(:class:`LoopStats`), the degradation record (:class:`Degradation`), one tick's observation
(:class:`Observation`) and the rows it reports per vehicle (:class:`VehicleRow`,
:class:`HealthRow`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NotRequired, TypedDict

import numpy as np
from numpy.typing import NDArray

from sim.fixedrate import TickStats


@dataclass
class LoopStats:
    """The run's counters; ``ticks``, ``late_ticks`` and ``max_late_s`` (real seconds) are
    the :class:`sim.fixedrate.FixedRateLoop`'s own, the costs are split by stage."""

    loop: TickStats = field(default_factory=TickStats)
    receive_s: float = 0.0
    law_s: float = 0.0
    send_s: float = 0.0
    rejoins: int = 0
    downs: int = 0
    stale_ticks: int = 0  # ticks that flew on a state older than two control periods
    shed_datagrams: int = 0  # older state datagrams dropped unread while the bridge was behind
    budget_spent_polls: int = 0  # polls that used up their receive budget before every socket
    kernel_drops: int = 0  # datagrams the kernel dropped on the bridge's full receive buffers
    max_state_age_s: float = 0.0  # oldest state (vehicle seconds) that entered a tick
    max_command_gap_s: float = 0.0  # longest time (vehicle s) a flying vehicle went without a command
    events: list[tuple[float, str]] = field(default_factory=list)

    @property
    def ticks(self) -> int:
        return self.loop.ticks

    @property
    def late_ticks(self) -> int:
        return self.loop.late_ticks

    @property
    def max_late_s(self) -> float:
        return self.loop.max_late_s


class Degradation:
    """Why a run is not as good as the machine and the link should allow, said while it happens.

    Each reason has a key (``late_ticks``, ``telemetry_age``, ...); the first time a key is
    raised it is logged as a warning (the console shows the open ones), and every key ever
    raised lands in ``metrics.json`` as ``degraded: true`` with its text and counts."""

    def __init__(self, say: Callable[[str], None]) -> None:
        self.say = say
        self.reasons: dict[str, dict[str, Any]] = {}
        self.open: dict[str, str] = {}

    def raise_(self, key: str, text: str, t_s: float) -> None:
        r = self.reasons.get(key)
        if r is None:
            self.reasons[key] = {"reason": text, "first_t_s": t_s, "episodes": 1}
            self.say(f"DEGRADED: {text}")
        elif key not in self.open:
            r["episodes"] += 1
            r["reason"] = text
        self.open[key] = text

    def clear(self, key: str) -> None:
        self.open.pop(key, None)

    @property
    def degraded(self) -> bool:
        return bool(self.reasons)

    def summary(self) -> dict[str, Any]:
        reasons = [dict(v, key=k) for k, v in self.reasons.items()]
        return {"degraded": self.degraded, "degraded_reasons": reasons}


class VehicleRow(TypedDict):
    """One vehicle as either supervisor reports it (:meth:`SupervisorLoop.states`)."""

    x_m: float
    y_m: float
    psi_rad: float
    speed_mps: float
    omega_radps: float
    mode: str
    armed: bool
    active: bool  # flies the formation now
    heard_age_s: float  # since its last telemetry (centralised) or its agent's last state
    loss: float  # link loss, 0..1
    phase: NotRequired[str | None]  # distributed: the phase its agent flies
    mission_version: NotRequired[int | None]  # distributed: the mission version it acknowledged


@dataclass(frozen=True)
class Observation:
    """What one tick observed of the fleet, carried to the instant its commands act."""

    now_s: float  # the supervisor's clock at the tick
    t_m: float  # mission time at that instant
    q_m: NDArray[np.float64]  # (n, 2) planar positions
    psi_rad: NDArray[np.float64]  # (n,) headings
    active: NDArray[np.bool_]  # (n,) flying the formation now
    age_s: float  # the oldest state's age (vehicle s)
    receive_s: float = 0.0  # reading done between ticks, counted as this tick's
    present: Any = None  # what the mode needs again when it acts (distributed: the states)


@dataclass(frozen=True)
class HealthRow:
    """One vehicle's health as either supervisor sees it (:meth:`SupervisorLoop.health`)."""

    agent: int  # the fleet's agent number (1-based)
    up: bool  # heard recently (centralised: its link; distributed: its agent's report)
    mode: str
    armed: bool
    loss: float  # link loss, 0..1
    heard_age_s: float  # since its last telemetry (centralised) or its agent's last report
    telemetry_hz: float = math.nan  # centralised: the link's telemetry rate
    command_age_s: float = math.nan  # centralised: since the last command sent
    report: dict[str, Any] | None = None  # distributed: the agent's own last health report
