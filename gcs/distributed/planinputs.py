"""What the distributed supervisor plans with from its agents' health reports: each agent's
filter sigmas, its vehicle's measured wind and airspeed envelope, and whether it has said it
has them (the rendezvous plan waits for that, bounded)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.mission import ASSEMBLE, RENDEZVOUS, Mission

PLAN_INPUTS_WAIT_REAL_S = 15.0  # how long the rendezvous plan waits for the agents' winds


class PlanInputs:
    """Per agent (1-based ``k``): the numbers of its newest report that the mission uses."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.pos_sigma_m = np.full(n, np.nan)  # NaN: the agent does not filter (or said nothing)
        self.heading_sigma_rad = np.full(n, np.nan)
        self.winds: dict[int, dict[str, Any]] = {}  # measured winds of vehicles flying through air
        self.ready = np.zeros(n, dtype=bool)  # the agent said it has its profile and wind
        self._hold_since_s: float | None = None  # the plan has waited for them since (wall)
        self._said = False

    def take(self, k: int, report: dict[str, Any]) -> None:
        """Agent ``k``'s health report: its sigmas, its wind (kept when measured numbers), and
        its ``plan_ready``."""
        if not 1 <= k <= self.n:
            return
        pos = head = math.nan
        f = report.get("filter")
        if isinstance(f, dict):
            p, h = f.get("pos_sigma_m"), f.get("heading_sigma_deg")
            pos = float(p) if isinstance(p, int | float) else math.nan
            head = math.radians(h) if isinstance(h, int | float) else math.nan
        self.pos_sigma_m[k - 1], self.heading_sigma_rad[k - 1] = pos, head
        self.ready[k - 1] = report.get("plan_ready") is True
        w = report.get("wind")
        env = w.get("envelope_mps") if isinstance(w, dict) else None
        pair = env if isinstance(env, list) and len(env) == 2 else [None]
        nums = [w.get("n_mps"), w.get("e_mps"), *pair] if isinstance(w, dict) else [None]
        measured = isinstance(w, dict) and w.get("measured") is not False
        if measured and all(isinstance(x, int | float) and math.isfinite(x) for x in nums):
            self.winds[k] = w  # type: ignore[assignment]
        else:
            self.winds.pop(k, None)

    def hold(self, active: NDArray[np.bool_], now_s: float) -> tuple[list[int], str | None]:
        """The vehicles the rendezvous plan waits for (active, their agent not ready: a plan
        made before their wind times the legs for still air), for at most
        ``PLAN_INPUTS_WAIT_REAL_S`` from ``now_s`` of the first wait; then none, and the event
        that says so (once)."""
        hold = [int(k) + 1 for k in np.flatnonzero(np.asarray(active) & ~self.ready)]
        if not hold:
            return [], None
        if self._hold_since_s is None:
            self._hold_since_s = now_s
        if now_s - self._hold_since_s <= PLAN_INPUTS_WAIT_REAL_S:
            return hold, None
        if self._said:
            return [], None
        self._said = True
        return [], (
            f"rendezvous planned without the wind and profile of agents {hold}: none reported "
            f"in {PLAN_INPUTS_WAIT_REAL_S:.0f} s"
        )

    def apply(self, m: Mission, active: NDArray[np.bool_], now_s: float) -> str | None:
        """Give the mission what it plans and judges with; returns an event to record, if any."""
        planning = m.phase == RENDEZVOUS and m.rendezvous is None and m.pending_rendezvous is None
        m.plan_hold, said = self.hold(active, now_s) if planning else ([], None)
        ws = [w for k, w in self.winds.items() if active[k - 1]]
        if ws and (planning or m.phase == ASSEMBLE):  # as the centralised supervisor
            lo = max(float(w["envelope_mps"][0]) for w in ws)  # what every vehicle flies
            hi = min(float(w["envelope_mps"][1]) for w in ws)
            winds = np.array([(float(w["n_mps"]), float(w["e_mps"])) for w in ws])
            m.take_wind(winds, any(bool(w.get("banks")) for w in ws), (lo, hi))
        if np.isfinite(self.pos_sigma_m).any():  # the agents filter: judge with their uncertainty
            m.pos_sigma_m = self.pos_sigma_m.copy()
            m.heading_sigma_rad = self.heading_sigma_rad.copy()
        return said
