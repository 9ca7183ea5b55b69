"""How far the states the law flies on are from the truth: in a lockstep run on the simulated
pool, every ``every_s`` of mission time the pool's own states (its control port) against the
filter's estimates and against the raw samples, each carried to the instant of the truth."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.link.frames import ned_to_planar
from gcs.live.pools import TrueStates
from gcs.statefilter import SampleFilter, air_velocity, ctrv_move, wrap_pi

TRUTH_EVERY_S = 1.0  # mission seconds between comparisons


class TruthCheck:
    """Errors of the estimates and of the raw samples against the pool's true states."""

    def __init__(self, truth: Callable[[], TrueStates], every_s: float = TRUTH_EVERY_S) -> None:
        self.truth = truth
        self.every_s = every_s
        self._next_s = 0.0
        self.filtered: list[NDArray[np.float64]] = []  # position errors (m) per comparison
        self.raw: list[NDArray[np.float64]] = []
        self.heading: list[NDArray[np.float64]] = []  # filtered heading errors (rad)
        self.wind: list[NDArray[np.float64]] = []  # filtered wind errors (m/s)

    def sample(
        self,
        t_m: float,
        active: NDArray[np.bool_],
        filt: SampleFilter | None,
        raw: tuple[NDArray[np.float64], ...],
    ) -> None:
        """At most every ``every_s``: ``raw`` is ``(x, y, vx, vy, sample_t_s)`` of the latest
        samples (planar; vehicle seconds)."""
        if t_m < self._next_s or not active.any():
            return
        self._next_s = t_m + self.every_s
        tr = self.truth()
        x, y, psi = ned_to_planar(tr.north_m, tr.east_m, tr.yaw_rad)
        rx, ry, rvx, rvy, rt = raw
        dt = np.nan_to_num(tr.t_s - rt)
        self.raw.append(np.hypot(rx + rvx * dt - x, ry + rvy * dt - y)[active])
        if filt is not None:
            f = filt.f
            ok = active & np.isfinite(f.t_s)
            s = ctrv_move(f.s, np.nan_to_num(tr.t_s - f.t_s))
            ax, ay = air_velocity(s)
            self.filtered.append(np.hypot(s[:, 0] - x, s[:, 1] - y)[ok])
            self.heading.append(np.abs(wrap_pi(np.arctan2(ay, ax) - psi))[ok])
            wx, wy, _ = ned_to_planar(tr.wind_n_mps, tr.wind_e_mps, 0.0)
            self.wind.append(np.hypot(s[:, 5] - wx, s[:, 6] - wy)[ok])

    def metrics(self) -> dict[str, Any]:
        """Percentiles over every vehicle and comparison (``None`` where there was none)."""

        def pct(chunks: list[NDArray[np.float64]], q: float, scale: float = 1.0) -> float | None:
            a = np.concatenate(chunks) if chunks else np.zeros(0)
            return round(float(np.percentile(a, q)) * scale, 4) if a.size else None

        deg = 180.0 / np.pi
        return {
            "comparisons": len(self.raw),
            "filtered_p50_m": pct(self.filtered, 50),
            "filtered_p95_m": pct(self.filtered, 95),
            "filtered_max_m": pct(self.filtered, 100),
            "raw_p95_m": pct(self.raw, 95),
            "heading_p95_deg": pct(self.heading, 95, deg),
            "wind_p50_mps": pct(self.wind, 50),
            "wind_p95_mps": pct(self.wind, 95),
        }
