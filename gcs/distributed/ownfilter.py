"""The state filter of one ``gcs agent`` process's own vehicles (distributed mode): one batched
:class:`gcs.statefilter.SampleFilter` over the links of all its agents, fed every link's newest
telemetry sample once, so each agent flies its vehicle's estimate as the centralised supervisor
flies every vehicle's, and a process of many agents pays for one filter step a tick, not one
each (:func:`gcs.distributed.ticks.tick_agents` fuses; a state published between ticks carries
the last estimate forward)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs.link.telemetry import FleetTelemetry
from gcs.link.vehicle import VehicleLink
from gcs.statefilter import FilterNoise, SampleFilter


@dataclass(frozen=True)
class OwnEstimate:
    """One vehicle's estimate at its newest position sample (planar frame, radians)."""

    x_m: float
    y_m: float
    course_rad: float
    heading_rad: float
    speed_mps: float
    omega_radps: float  # the course's turn rate
    boot_ms: int  # the position sample (its time_boot_ms) the estimate is at


class OwnFilter:
    """The estimates of ``links`` (one row a link), all rows fused in one call."""

    def __init__(self, links: Sequence[VehicleLink], noise: FilterNoise | None = None) -> None:
        self.links = list(links)
        self.filter = SampleFilter(len(self.links), noise)
        self._row = {id(lk): k for k, lk in enumerate(self.links)}
        self._boot_ms = [-1] * len(self.links)  # the position sample each row's estimate is at
        self._heading = np.full(len(self.links), np.nan)
        self.updates = 0

    def stale(self) -> bool:
        """Whether some link has a sample not fused yet."""
        pairs = zip(self.links, self._boot_ms, strict=True)
        return any(lk.tel.valid and lk.tel.boot_ms != b for lk, b in pairs)

    def update(self, speedup: float) -> None:
        """Fuse every link's newest sample (``speedup``: vehicle seconds per local second)."""
        ft = FleetTelemetry.of(self.links)
        x0, y0, vx, vy, psi0, omega = ft.planar(speedup)
        t = np.where(ft.valid, ft.pos_boot_s, np.nan)
        air, air_t = ft.airspeed_at_position(speedup)
        self.filter.fuse(x0, y0, vx, vy, psi0, omega, t, air, air_t)
        self._boot_ms = [lk.tel.boot_ms if lk.tel.valid else -1 for lk in self.links]
        self._heading = self.filter.f.heading_rad
        self.updates += 1

    def of(self, link: VehicleLink) -> OwnEstimate | None:
        """``link``'s estimate at the last sample fused; None before its first."""
        k = self._row[id(link)]
        f = self.filter.f
        if self._boot_ms[k] < 0 or not math.isfinite(float(f.t_s[k])):
            return None
        x, y, course, speed, omega = (float(v) for v in f.s[k, :5])
        return OwnEstimate(x, y, course, float(self._heading[k]), speed, omega, self._boot_ms[k])

    def sigmas(self, link: VehicleLink) -> tuple[float, float, float] | None:
        """``link``'s estimate's standard deviations: position (its worst axis), course and
        heading (rad); None before its first sample."""
        k = self._row[id(link)]
        if self._boot_ms[k] < 0 or not math.isfinite(float(self.filter.f.t_s[k])):
            return None
        e = self.filter.estimate()
        return float(e.pos_sigma_m[k]), float(e.course_sigma_rad[k]), float(e.heading_sigma_rad[k])
