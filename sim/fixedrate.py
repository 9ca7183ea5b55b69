"""One fixed-rate loop for every process that runs on a clock: the supervisor, the agents and
the vehicle pool.

It owns the schedule (the next tick's due time on a monotonic clock), measures each tick's
lateness and cost the same way everywhere, and says when the process is overloaded: more
than ``overload_fraction`` of the ticks of the last ``window`` were late (a tick is late when
it starts more than one period after its due time). No MAVLink, no Zenoh: ``sim`` and
``gcs`` both use it without sharing any protocol convention. It lives in ``sim`` because the
vehicles may not import ``gcs``; this module is the one part of ``sim`` that ``gcs`` imports
(tests/test_layering.py holds both rules).

The loop never sleeps by itself: the caller passes a ``wait(timeout_s)`` that does useful
work while it waits (reading sockets), so the loop adds no thread and no timer.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

RESYNC_BEHIND_S = 1.0  # further behind than this: drop the backlog (the late count says so)


@dataclass
class TickStats:
    """What a loop measured; times in seconds of the loop's clock (real time)."""

    ticks: int = 0
    late_ticks: int = 0
    max_late_s: float = 0.0
    busy_s: float = 0.0  # time spent inside ticks
    max_cost_s: float = 0.0
    resyncs: int = 0
    overloaded_since_s: float | None = None  # when the present overload began (None: not now)
    overload_episodes: int = 0
    overloaded_s: float = 0.0  # total time spent overloaded
    costs_s: deque[float] = field(default_factory=lambda: deque(maxlen=4096))

    @property
    def late_fraction(self) -> float:
        return self.late_ticks / self.ticks if self.ticks else 0.0

    def cost_quantile_s(self, q: float) -> float:
        if not self.costs_s:
            return 0.0
        xs = sorted(self.costs_s)
        return xs[min(len(xs) - 1, int(q * len(xs)))]

    def as_dict(self) -> dict[str, float | int | None]:
        """Plain numbers for reports: milliseconds and counts."""
        return {
            "ticks": self.ticks,
            "late_ticks": self.late_ticks,
            "late_tick_fraction": self.late_fraction,
            "max_late_ms": 1e3 * self.max_late_s,
            "tick_cost_ms": 1e3 * self.busy_s / max(self.ticks, 1),
            "tick_cost_p99_ms": 1e3 * self.cost_quantile_s(0.99),
            "max_tick_cost_ms": 1e3 * self.max_cost_s,
            "resyncs": self.resyncs,
            "overload_episodes": self.overload_episodes,
            "overloaded_s": self.overloaded_s,
        }


class WindowedFlag:
    """Share of the last ``window`` observations that were true, with hysteresis: it turns
    *on* above ``on_fraction`` (once ``min_count`` observations are in) and *off* again at or
    below half of it. :meth:`add` returns ``True`` / ``False`` on a change, else ``None``."""

    def __init__(self, window: int = 200, on_fraction: float = 0.01, min_count: int = 20) -> None:
        self._recent: deque[bool] = deque(maxlen=window)
        self._count = 0
        self.on_fraction = on_fraction
        self.min_count = min_count
        self.on = False

    @property
    def fraction(self) -> float:
        return self._count / len(self._recent) if self._recent else 0.0

    def reset(self) -> None:
        """Forget the observations (the state stays until the next :meth:`add` decides it)."""
        self._recent.clear()
        self._count = 0

    def add(self, flag: bool) -> bool | None:
        if len(self._recent) == self._recent.maxlen:
            self._count -= self._recent[0]
        self._recent.append(flag)
        self._count += flag
        frac = self.fraction
        if not self.on and len(self._recent) >= self.min_count and frac > self.on_fraction:
            self.on = True
            return True
        if self.on and frac <= 0.5 * self.on_fraction:
            self.on = False
            return False
        return None


class FixedRateLoop:
    """Ticks at ``period_s`` of ``clock`` time.

    >>> loop = FixedRateLoop(0.05)
    >>> while running:
    ...     if loop.due(wait=links.poll):   # waits (doing ``wait``'s work) until the next tick
    ...         with loop.tick():           # measured: cost, lateness
    ...             step()

    ``on_overload(True/False, stats)`` is called when the late fraction over the last
    ``window`` ticks crosses ``overload_fraction`` (and when it falls back under half of it).
    """

    def __init__(
        self,
        period_s: float,
        clock: Callable[[], float] = time.monotonic,
        window: int = 200,
        overload_fraction: float = 0.01,
        on_overload: Callable[[bool, TickStats], None] | None = None,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s: expected a positive number of seconds, got {period_s!r}")
        self.period_s = period_s
        self.clock = clock
        self.stats = TickStats()
        self.on_overload = on_overload
        self._late = WindowedFlag(window, overload_fraction)
        self._next: float | None = None
        self._tick_start: float | None = None
        self.late_s = 0.0  # lateness of the present tick

    def set_period(self, period_s: float, fresh_window: bool = False) -> None:
        """A new period from the next tick on (a new speed-up); ``fresh_window``: the next tick
        is due now and the late fraction counts only ticks from now on (the old period's
        backlog and lateness say nothing of the new one)."""
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s: expected a positive number of seconds, got {period_s!r}")
        if fresh_window and period_s != self.period_s:
            self._late.reset()
            self._next = None  # the new pace starts now, without the old one's backlog
        self.period_s = period_s

    def restart(self) -> None:
        """The next tick is due now (after a pause in which the loop did not run)."""
        self._next = None

    def due(self, wait: Callable[[float], object] | None = None, max_wait_s: float = 0.05) -> bool:
        """True when a tick is due (its lateness is then in :attr:`late_s`); otherwise waits at
        most ``max_wait_s`` (calling ``wait(timeout_s)``, or sleeping) and returns False, so the
        caller can check its own stop conditions between waits."""
        now = self.clock()
        if self._next is None:
            self._next = now
        if now < self._next:
            dt = min(self._next - now, max_wait_s)
            if wait is not None:
                wait(dt)
            else:
                time.sleep(dt)
            return False
        self._account(now - self._next)
        self._next += self.period_s
        if now - self._next > RESYNC_BEHIND_S:
            self._next = now + self.period_s
            self.stats.resyncs += 1
        return True

    def mark(self, late_s: float = 0.0) -> None:
        """Count a tick that something else scheduled (a lockstep step) as this loop's own."""
        self._account(late_s)

    def _account(self, late_s: float) -> None:
        st = self.stats
        self.late_s = late_s
        late = late_s > self.period_s
        st.ticks += 1
        st.late_ticks += late
        st.max_late_s = max(st.max_late_s, late_s)
        change = self._late.add(late)
        if change is None:
            return
        now = self.clock()
        if change:
            st.overloaded_since_s = now
            st.overload_episodes += 1
        else:
            assert st.overloaded_since_s is not None
            st.overloaded_s += now - st.overloaded_since_s
            st.overloaded_since_s = None
        if self.on_overload is not None:
            self.on_overload(change, st)

    def recent_late_fraction(self) -> float:
        return self._late.fraction

    def begin(self) -> None:
        self._tick_start = time.perf_counter()

    def end(self) -> float:
        """Close the tick opened by :meth:`begin`; returns its cost in seconds."""
        if self._tick_start is None:
            return 0.0
        cost = time.perf_counter() - self._tick_start
        self._tick_start = None
        st = self.stats
        st.busy_s += cost
        st.max_cost_s = max(st.max_cost_s, cost)
        st.costs_s.append(cost)
        return cost

    def tick(self) -> _TickScope:
        """``with loop.tick(): ...`` measures the block as this tick's cost."""
        return _TickScope(self)

    def finish(self) -> TickStats:
        """Close a running overload episode into the totals (at the end of a run)."""
        st = self.stats
        if st.overloaded_since_s is not None:  # count the running episode up to now, once
            now = self.clock()
            st.overloaded_s += now - st.overloaded_since_s
            st.overloaded_since_s = now
        return st


class _TickScope:
    def __init__(self, loop: FixedRateLoop) -> None:
        self.loop = loop

    def __enter__(self) -> FixedRateLoop:
        self.loop.begin()
        return self.loop

    def __exit__(self, *exc: object) -> None:
        self.loop.end()


__all__ = ["RESYNC_BEHIND_S", "FixedRateLoop", "TickStats", "WindowedFlag"]
