"""What one agent's tick sees (:class:`Sensed`) and counts (:class:`AgentStats`);
:mod:`gcs.distributed.agent` fills them."""

from __future__ import annotations

from dataclasses import dataclass, field

from gcs.bus.mission import MissionMessage


@dataclass(frozen=True)
class Sensed:
    """The own vehicle as one tick sees it, on the vehicle's clock."""

    mission: MissionMessage | None
    phase: str
    vt_meas: float  # vehicle time of the last position sample
    vt_now: float | None  # vehicle time now (None without telemetry)
    own: tuple[float, float, float, float, float] | None  # own_pose at vt_now
    active: bool
    flags: int
    t_m: float  # mission time now
    now_s: float  # the local clock and the wall clock this was sensed at
    wall_s: float


@dataclass
class AgentStats:
    ticks: int = 0
    late_ticks: int = 0
    commands: int = 0
    published: int = 0
    missions: int = 0
    max_used_age_ms: float = 0.0  # the oldest neighbour sample that entered a command
    stale_used: int = 0  # neighbour samples that entered a command older than the stale window
    absent_ticks: int = 0  # ticks that flew with at least one row neighbour absent
    busy_s: float = 0.0  # time spent in ticks (observe, publish, law, send)
    max_command_gap_s: float = 0.0  # longest time (vehicle s) the flying vehicle went without a command
    recent_late_fraction: float = 0.0  # of the loop's last window of ticks
    process_cpu_s: float = 0.0  # CPU time of the whole agent process (all its agents, all threads)
    law_refusals: int = 0  # ticks whose law input was refused (non-finite): no command sent
    safety_interventions: int = 0  # ticks on which the safety filter changed its command
    traffic_heard: set[str] = field(default_factory=set)  # ADS-B aircraft kept clear of
