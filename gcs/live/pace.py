"""The pace of a simulated real-time run: when its control loops run late, the run slows down.

A pool started by the bridge (``--sim``) keeps the time the bridge gives it, so a run asked to
fly at speed-up 4 on a machine that cannot hold it (a busy laptop, a loaded CI box) need not
fly worse: the supervisor lowers the pool's speed-up and tells every agent, and the vehicles
fly the same mission in more real time. :class:`PaceGovernor` decides when and to what; it is
pure (times and late fractions come in as numbers), the supervisors apply its decisions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PACE_FACTOR = 0.7  # each step down multiplies the speed-up by this
# a loop this late is overloaded, not hiccuping: at speed-up 4 the paper's 16 agents ran 44-100 %
# of their ticks late on 2 cores, at 2.8 up to 30 %; a quiet machine at 1.96 still shows 0-4 %
# (a tick now and then a period late, which the vehicles' held commands and the prediction absorb)
PACE_LATE_FRACTION = 0.05
SETTLE_TICKS = 100  # a loop's late fraction counts once this many ticks ran at the new pace


@dataclass(frozen=True)
class PaceDecision:
    """Slow down to ``speedup`` because of ``reason``."""

    speedup: float
    reason: str


class PaceGovernor:
    """Steps the speed-up down (never up: a run that once lacked the CPU keeps its margin) when
    the supervisor's own loop or an agent's loop ran more than ``late_fraction`` (5 %) of its
    recent ticks late, never below ``min_speedup``. After each step it waits until the loops' windows
    hold only ticks at the new pace.

    ``window_ticks``: the ticks a loop's late fraction is measured over; ``rate_hz``: the
    control rate (vehicle time), so a window lasts ``window_ticks / (rate_hz * speedup)`` real
    seconds."""

    def __init__(
        self,
        min_speedup: float,
        rate_hz: float,
        late_fraction: float = PACE_LATE_FRACTION,
        window_ticks: int = 200,
        factor: float = PACE_FACTOR,
    ) -> None:
        if not (math.isfinite(min_speedup) and min_speedup > 0):
            raise ValueError(f"min_speedup: expected a positive factor, got {min_speedup!r}")
        if not 0 < factor < 1:
            raise ValueError(f"factor: expected a factor in (0, 1), got {factor!r}")
        self.min_speedup = min_speedup
        self.rate_hz = rate_hz
        self.late_fraction = late_fraction
        self.window_ticks = window_ticks
        self.factor = factor
        self.changed_at_s = -math.inf  # when the last step took effect (the caller's clock)

    def window_s(self, speedup: float) -> float:
        """Real seconds a loop's window of ticks lasts at ``speedup``."""
        return self.window_ticks / (self.rate_hz * speedup)

    def changed(self, now_s: float) -> None:
        """The speed-up changed at ``now_s`` (by this governor or by the operator)."""
        self.changed_at_s = now_s

    def decide(
        self,
        now_s: float,
        speedup: float,
        own_late_fraction: float,
        own_ticks_since_change: int,
        agents_late: dict[int, tuple[float, float]] | None = None,
    ) -> PaceDecision | None:
        """A step down, or None. ``agents_late``: agent id -> (when its report was made, the
        late fraction of its loop's recent ticks), on the same clock as ``now_s``; reports made
        before the agents' windows refilled at the present pace are not counted."""
        if speedup <= self.min_speedup * (1 + 1e-9):
            return None
        why: list[str] = []
        if own_ticks_since_change >= SETTLE_TICKS and own_late_fraction > self.late_fraction:
            why.append(f"the supervisor's loop ran {100 * own_late_fraction:.1f} % of its recent ticks late")
        fresh_after = self.changed_at_s + self.window_s(speedup)
        reports = sorted((agents_late or {}).items())
        late = {k: f for k, (t, f) in reports if t >= fresh_after and f > self.late_fraction}
        if late:
            worst = max(late, key=lambda k: late[k])
            others = f" and {len(late) - 1} more" if len(late) > 1 else ""
            why.append(f"agent {worst} ran {100 * late[worst]:.1f} % of its recent ticks late{others}")
        if not why:
            return None
        to = max(self.min_speedup, round(speedup * self.factor, 3))
        return PaceDecision(
            to, "; ".join(why) + f": this machine does not hold {self.rate_hz:g} Hz at speed-up {speedup:g}"
        )
