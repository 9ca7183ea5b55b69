"""Loop delay: measured from TIMESYNC answers over the real pool, compensated by replaying the
commands in flight (a Smith predictor); Example 1 in lockstep holds the paper's 2.98 m with
300 ms +- 40 ms of telemetry delay and breaks without the compensation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs import config as config_mod
from gcs.fleet import Fleet
from gcs.predict import MAX_PREDICT_S, carry, replay, replay_one


def _integrate(x, y, psi, segments, dt=1e-4):
    """Euler reference for the unicycle (eq. 1) through (duration, v, omega) segments."""
    for dur, v, w in segments:
        for _ in range(round(dur / dt)):
            x += v * math.cos(psi) * dt
            y += v * math.sin(psi) * dt
            psi += w * dt
    return x, y, psi


@pytest.mark.deterministic
def test_replay_flies_the_commands_in_flight_and_the_measured_rates_before_them() -> None:
    # measured at t = -0.3 s turning at 0.05 rad/s; commands act from -0.2 s (hard left) and -0.1 s
    x, y, psi = replay(
        [0.0],
        [0.0],
        [0.3],
        [0.3],
        [10.0],
        [0.05],
        [-0.3],
        0.0,
        [-0.2, -0.1],
        [[12.0], [9.0]],
        [[0.4], [-0.2]],
    )
    ref = _integrate(0.0, 0.0, 0.3, [(0.1, 10.0, 0.05), (0.1, 12.0, 0.4), (0.1, 9.0, -0.2)])
    assert (x[0], y[0], psi[0]) == pytest.approx(ref, abs=2e-3)
    # a NaN command (not sent to this vehicle) is its measured rates; vectorised over vehicles
    x2, y2, p2 = replay(
        [0.0, 5.0],
        [0.0, 0.0],
        [0.0, 0.0],
        [0.0, 0.0],
        [10.0, 8.0],
        [0.1, 0.0],
        [-0.2, -0.2],
        0.0,
        [-0.1],
        [[10.0, np.nan]],
        [[-0.3, np.nan]],
    )
    assert (x2[1], y2[1], p2[1]) == pytest.approx((5.0 + 8.0 * 0.2, 0.0, 0.0))
    ref0 = _integrate(0.0, 0.0, 0.0, [(0.1, 10.0, 0.1), (0.1, 10.0, -0.3)])
    assert (x2[0], y2[0], p2[0]) == pytest.approx(ref0, abs=2e-3)
    # no commands: the exact arc of the measured rates, and never further than MAX_PREDICT_S
    c = carry(1.0, 2.0, 0.5, 9.0, 0.08, MAX_PREDICT_S)
    r = replay(
        [1.0], [2.0], [0.5], [0.5], [9.0], [0.08], [-50.0], 0.0, [], np.zeros((0, 1)), np.zeros((0, 1))
    )
    assert (r[0][0], r[1][0], r[2][0]) == pytest.approx((float(c[0]), float(c[1]), float(c[2])))


@pytest.mark.deterministic
def test_one_vehicle_replay_in_floats_equals_the_vectorised_one() -> None:
    """An agent's own prediction (:func:`replay_one`) is the supervisors' :func:`replay`: the
    same arcs on 3,000 random cases, with states ahead of the target, older than the replay
    window, non-finite stamps and rates, NaN commands and commands after the target."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for case in range(3000):
        k = int(rng.integers(0, 8))
        ct = np.sort(rng.uniform(-1.5, 0.3, k))
        cv, cw = rng.uniform(0.0, 20.0, k), rng.uniform(-0.5, 0.5, k)
        cv[rng.random(k) < 0.15] = np.nan
        cw[rng.random(k) < 0.15] = np.nan
        t = float(rng.uniform(-2.0, 0.4))
        v, w = float(rng.uniform(0.0, 20.0)), float(rng.choice([0.0, 1e-12, rng.uniform(-0.5, 0.5)]))
        if case % 97 == 0:
            t = float(rng.choice([np.nan, np.inf, -np.inf]))
        if case % 89 == 0:
            v, w = float(rng.choice([np.nan, np.inf])), float(rng.choice([np.nan, -np.inf]))
        x0, y0 = rng.uniform(-100, 100, 2)
        c0, p0 = rng.uniform(-4, 4, 2)
        ref = replay([x0], [y0], [c0], [p0], [v], [w], [t], 0.0, ct, cv[:, None], cw[:, None])
        got = replay_one(x0, y0, c0, p0, v, w, t, 0.0, list(zip(ct, cv, cw, strict=True)))
        worst = max(worst, *(abs(g - float(r[0])) for g, r in zip(got, ref, strict=True)))
    assert worst <= 1e-9, worst


def _lockstep(cfg, out, faults):
    return Fleet.connect(cfg, sim=True, lockstep=True, out_dir=out, link_faults=faults)


@pytest.mark.deterministic
def test_timesync_measures_the_command_to_effect_delay_whatever_the_split(tmp_path) -> None:
    """200 ms on telemetry and 100 ms on commands: the TIMESYNC answer's vehicle clock, mapped
    like telemetry, gives 300 ms; the raw round trip reads the same here (lockstep)."""
    cfg = config_mod.load("configs/paper-assembly-6.toml")
    faults = {"down": {"latency_s": 0.2}, "up": {"latency_s": 0.1}}
    with _lockstep(cfg, tmp_path / "run", faults) as fleet:
        sup = fleet.supervisor
        for _ in range(80):  # 4 s of pool time: a few TIMESYNC round trips per vehicle
            sup._due()
            sup._heartbeat(sup.clock())
        delays = [lk.loop_delay_s for lk in sup.by_agent]
        assert all(d is not None for d in delays), delays
        # the clock mapping is as good as the pool's physics tick (1/60 s): 283 ms measured
        assert all(0.3 - 1 / 60 - 1e-6 <= d <= 0.3 + 1e-6 for d in delays), delays
        assert sup.loop_delay_s() == pytest.approx(float(np.median(delays)))
        assert all(lk.counters.get("timesync_unmatched", 0) == 0 for lk in sup.by_agent)


@pytest.mark.deterministic
def test_example1_holds_the_paper_under_300ms_telemetry_delay_with_jitter(tmp_path) -> None:
    """Compensated (the default). Without compensation the same run never assembles (distance
    error chatters around 0.7 m): `make delays` measures that cell, too long for this suite.
    Started within 1 m and 3 deg of the shape, so the suite flies the fine assembly under the
    delay and the whole path, not the law's 160 s approach from the paper's 10 m. Measured:
    1.52 m, assembled at 11.1 s; uncompensated from the same start it is not
    assembled after 120 s (distance error 0.57 m)."""
    import dataclasses

    cfg = config_mod.load("configs/paper-example1-16.toml")
    cfg = dataclasses.replace(
        cfg, initial=dataclasses.replace(cfg.initial, spread_m=1.0, heading_spread_deg=3.0)
    )
    assert cfg.live.delay_compensation
    with _lockstep(cfg, tmp_path / "run", {"down": {"latency_s": 0.3, "jitter_s": 0.04}}) as fleet:
        fleet.arm()
        final = fleet.fly()
        m = fleet.write_report(compare_model=False, figures_png=False)
    reasons = [r["key"] for r in m["degraded_reasons"]]
    assert m["degraded"] and "state_age" in reasons  # said: states older than two control periods
    # from the paper's start: 1.81 m, assembly 183 s (no delay: 1.66 m, 159 s)
    assert final == "done" and m["waypoint_error_max_m"] <= 2.98, m["waypoint_error_max_m"]
    assert m["min_interagent_distance_m"] >= m["safety_distance_m"]
    print(f"300 ms delay, near start: {m['waypoint_error_max_m']} m, assembly {m['assembly_time_s']:.1f} s")


def test_an_overloaded_loop_is_said_while_it_happens_and_lands_in_the_report(tmp_path, caplog) -> None:
    """The work of each tick is made 2.5 periods long (a deliberately too-big load on any
    machine): the overload is raised within the loop's window, shown in the console snapshot,
    logged once as DEGRADED and written to metrics.json."""
    import logging
    import time

    caplog.set_level(logging.WARNING)
    with Fleet.connect("configs/paper-assembly-6.toml", sim=True, out_dir=tmp_path, speedup=5.0) as fleet:
        sup = fleet.supervisor
        fleet.arm()
        t0 = sup.mission_time()

        def heavy(s) -> None:
            time.sleep(2.5 * s.loop.period_s)

        sup.run(until=lambda s: "late_ticks" in s.degradation.open, on_tick=heavy, max_time_s=t0 + 60.0)
        assert "late_ticks" in sup.degradation.open
        assert any("late" in w for w in sup.snapshot()["warnings"])
        m = fleet.write_report(compare_model=False, figures_png=False)
    assert m["degraded"] and "late_ticks" in [r["key"] for r in m["degraded_reasons"]]
    assert m["late_ticks"] > 0
    said = [r.getMessage() for r in caplog.records if r.getMessage().startswith("DEGRADED")]
    assert len([t for t in said if "control ticks" in t]) == 1, said  # said once, not every tick
