"""The pace governor: when a simulated real-time run's loops run late, the run slows down."""

from __future__ import annotations

import math

import pytest

from gcs.live.pace import SETTLE_TICKS, PaceGovernor

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core


def gov(min_speedup: float = 1.0) -> PaceGovernor:
    return PaceGovernor(min_speedup, rate_hz=20.0, window_ticks=200)


def test_loops_on_time_keep_the_pace() -> None:
    g = gov()
    # a tick late now and then (up to 5 % of the window) is a hiccup, not an overload
    assert g.decide(100.0, 4.0, 0.05, 500, {1: (99.0, 0.05), 2: (99.5, 0.0)}) is None


def test_a_late_supervisor_loop_steps_the_speedup_down_by_the_factor() -> None:
    g = gov()
    d = g.decide(100.0, 4.0, 0.06, SETTLE_TICKS, {})
    assert d is not None and d.speedup == pytest.approx(2.8)
    assert "supervisor's loop ran 6.0 %" in d.reason and "speed-up 4" in d.reason


def test_the_own_loop_counts_only_once_its_window_ran_at_the_new_pace() -> None:
    g = gov()
    assert g.decide(100.0, 4.0, 0.5, SETTLE_TICKS - 1, {}) is None


def test_agent_reports_made_before_the_windows_refilled_are_not_counted() -> None:
    g = gov()
    g.changed(100.0)
    window = g.window_s(2.8)  # 200 ticks at 20 Hz x 2.8 = 3.57 s
    assert window == pytest.approx(200 / 56)
    stale = {3: (100.0 + window - 0.01, 0.5)}
    assert g.decide(110.0, 2.8, 0.0, 0, stale) is None
    fresh = {3: (100.0 + window, 0.08), 4: (104.0, 0.2), 5: (104.0, 0.0)}
    d = g.decide(110.0, 2.8, 0.0, 0, fresh)
    assert d is not None and d.speedup == pytest.approx(1.96)
    assert d.reason.startswith("agent 4 ran 20.0 % of its recent ticks late and 1 more")


def test_never_below_the_floor_and_nothing_at_it() -> None:
    g = gov(min_speedup=1.5)
    d = g.decide(100.0, 1.9, 0.5, SETTLE_TICKS, {})
    assert d is not None and d.speedup == 1.5
    assert g.decide(100.0, 1.5, 0.5, SETTLE_TICKS, {1: (100.0, 1.0)}) is None
    assert g.decide(100.0, 1.0, 0.5, SETTLE_TICKS, {}) is None


def test_a_run_slowed_to_the_floor_takes_a_bounded_number_of_steps() -> None:
    g, s, steps = gov(), 8.0, 0
    while (d := g.decide(1e3 * steps, s, 1.0, SETTLE_TICKS, {})) is not None:
        s, steps = d.speedup, steps + 1
        g.changed(1e3 * steps)
    assert s == 1.0 and steps == math.ceil(math.log(1 / 8) / math.log(0.7))


def test_bad_parameters_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="min_speedup: expected a positive factor, got 0"):
        PaceGovernor(0.0, 20.0)
    with pytest.raises(ValueError, match="factor: expected a factor in"):
        PaceGovernor(1.0, 20.0, factor=1.0)
