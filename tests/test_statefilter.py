"""The state filter (gcs.statefilter): a constant-turn-rate Kalman filter per vehicle, batched.
Its error against the true states it is fed noisy samples of, in still air and in wind, and how
it starts, restarts and skips what was not measured."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gcs import config as config_mod
from gcs.config.estimation import _NOISE
from gcs.errors import ConfigError
from gcs.statefilter import (
    RESTART_GAP_S,
    CtrvFilter,
    FilterNoise,
    SampleFilter,
    ctrv_jacobian,
    ctrv_move,
    measure,
    wrap_pi,
)

pytestmark = pytest.mark.deterministic

ROOT = Path(__file__).resolve().parents[1]
DT_S = 0.05


def _fly(
    n: int,
    steps: int,
    wind_xy: tuple[float, float],
    pos_noise_m: float,
    yaw_noise_rad: float,
    seed: int,
    airspeed_every: int = 0,
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Unicycles at 10 m/s through the air, turning at varying rates, in a steady wind: their
    true (x, y, heading, course) and the samples a ground station reads (noisy position and
    heading, exact ground velocity and yaw rate, as the pool sends them; the airspeed with every
    ``airspeed_every``-th sample, as VFR_HUD comes at 4 Hz beside 20 Hz positions; 0: never)."""
    rng = np.random.default_rng(seed)
    q = np.zeros((n, 2))
    psi = rng.uniform(-math.pi, math.pi, n)
    wind = np.array(wind_xy)
    nan = np.full(n, np.nan)  # no airspeed
    truth, samples, times = [], [], []
    for k in range(steps):
        t = k * DT_S
        w = 0.08 * np.sin(0.05 * t + np.arange(n))
        vel = 10.0 * np.stack([np.cos(psi), np.sin(psi)], axis=1) + wind
        q = q + vel * DT_S
        psi = psi + w * DT_S
        course = np.arctan2(vel[:, 1], vel[:, 0])
        truth.append(np.column_stack([q, psi, course]))
        z = np.column_stack(
            [
                q + rng.normal(0.0, pos_noise_m, (n, 2)),
                vel,
                psi + rng.normal(0.0, yaw_noise_rad, n),
                w,
                np.full(n, 10.0) if airspeed_every and k % airspeed_every == 0 else nan,
            ]
        )
        samples.append(z)
        times.append(np.full(n, t))
    return truth, samples, times


@pytest.mark.parametrize("wind_xy", [(0.0, 0.0), (-1.77, -1.77), (3.0, -4.0)])
def test_the_filter_leaves_a_fraction_of_the_gps_noise_in_still_air_and_in_wind(
    wind_xy: tuple[float, float],
) -> None:
    n = 16
    truth, samples, times = _fly(n, 2000, wind_xy, 0.5, math.radians(0.5), seed=3, airspeed_every=5)
    f = CtrvFilter(n, FilterNoise(yaw_rad=math.radians(0.5)))  # told the heading's noise (no sideslip)
    pos_err, raw_err, head_err, course_err, wind_err = [], [], [], [], []
    for k, (x, z, t) in enumerate(zip(truth, samples, times, strict=True)):
        f.step(z, t)
        if k < 200:  # settling
            continue
        pos_err.append(np.hypot(*(f.s[:, :2] - x[:, :2]).T))
        raw_err.append(np.hypot(*(z[:, :2] - x[:, :2]).T))
        head_err.append(np.abs(wrap_pi(f.heading_rad - x[:, 2])))
        course_err.append(np.abs(wrap_pi(f.s[:, 2] - x[:, 3])))
        wind_err.append(np.hypot(*(f.s[:, 5:7] - np.array(wind_xy)).T))
    pos, raw = np.array(pos_err), np.array(raw_err)
    assert np.percentile(raw, 95) > 1.0  # 0.5 m per axis
    assert np.percentile(pos, 95) < 0.25 * np.percentile(raw, 95)
    assert pos.max() < 0.5
    # 0.5 deg of noise on each heading sample (1.0 deg at the 95th percentile)
    assert math.degrees(np.percentile(head_err, 95)) < 0.5
    # the course, from the ground velocity: in a strong wind it turns at no constant rate
    assert math.degrees(np.percentile(course_err, 95)) < (0.1 if wind_xy == (0.0, 0.0) else 0.5)
    # the wind: ground velocity minus the air velocity (airspeed along the heading)
    # (within the 1 m/s the filter allows VFR_HUD's airspeed; 5 m/s of wind is 0.23 / 0.74 m/s off)
    assert np.percentile(wind_err, 50) < 0.3 and np.percentile(wind_err, 95) < 1.0
    assert f.restarts.sum() == 0
    # without airspeeds the wind along the heading shows only as the vehicles turn; the states
    # the law reads are as good
    _, samples_no_air, _ = _fly(n, 2000, wind_xy, 0.5, math.radians(0.5), seed=3)
    g = CtrvFilter(n)
    settled_err = []  # position errors once settled (samples, not seconds of wall clock)
    for k, (x, z, t) in enumerate(zip(truth, samples_no_air, times, strict=True)):
        g.step(z, t)
        if k >= 200:
            settled_err.append(np.hypot(*(g.s[:, :2] - x[:, :2]).T))
    assert np.percentile(settled_err, 95) < 0.25 * np.percentile(raw, 95)
    # its own standard deviations are of the size of the errors it leaves
    assert 0.2 < np.percentile(pos, 50) / np.median(f.pos_sigma_m) < 5.0


def test_exact_samples_are_followed_closely() -> None:
    """Within centimetres: the samples' truth is stepped by Euler steps, and in wind its course
    does not turn at a constant rate, so it is not quite the filter's model."""
    n = 4
    truth, samples, times = _fly(n, 400, (1.0, 2.0), 0.0, 0.0, seed=1)
    f = CtrvFilter(n, FilterNoise(pos_m=0.01, vel_mps=0.01, yaw_rad=1e-4))
    for z, t in zip(samples, times, strict=True):
        f.step(z, t)
    assert np.allclose(f.s[:, :2], truth[-1][:, :2], atol=0.05)
    assert np.allclose(wrap_pi(f.heading_rad - truth[-1][:, 2]), 0.0, atol=1e-3)


def test_the_arc_the_measurements_and_their_jacobians() -> None:
    """The move is the exact constant-turn arc (a quarter circle of radius v / omega here); the
    closed-form Jacobians of the move and of the measurements match central differences, also
    at zero turn rate and in wind."""
    s = np.array([[0.0, 0.0, 0.0, 10.0, 0.1, 0.0, 0.0], [1.0, 2.0, 1.0, 5.0, 0.0, 0.2, -1.0]])
    dt = np.array([math.pi / 2 / 0.1, 2.0])
    out = ctrv_move(s, dt)
    assert out[0, :3] == pytest.approx([100.0, 100.0, math.pi / 2])
    assert out[1, :2] == pytest.approx([1.0 + 10.0 * math.cos(1.0), 2.0 + 10.0 * math.sin(1.0)])
    jac = ctrv_jacobian(s, dt)
    _, hj = measure(s)
    z0 = measure(s)[0]
    for k in range(7):
        h = np.zeros(7)
        h[k] = 1e-5
        num = (ctrv_move(s + h, dt) - ctrv_move(s - h, dt)) / 2e-5
        assert np.allclose(jac[:, :, k], num, atol=1e-5)
        dz = measure(s + h)[0] - measure(s - h)[0]
        dz[:, 4] = wrap_pi(dz[:, 4])
        assert np.allclose(hj[:, :, k], dz / 2e-5, atol=1e-5), (k, hj[:, :, k], dz / 2e-5)
    assert np.all(np.isfinite(z0))


def test_a_gap_a_reboot_and_a_jump_start_the_row_again() -> None:
    _, samples, times = _fly(3, 100, (0.0, 0.0), 0.1, 0.0, seed=2)
    f = CtrvFilter(3)
    for z, t in zip(samples, times, strict=True):
        f.step(z, t)
    z, t = samples[-1].copy(), times[-1].copy()
    t[0] += RESTART_GAP_S + 0.5  # row 0: a long gap
    t[1] -= 3.0  # row 1: an older sample (the vehicle rebooted)
    t[2] += DT_S
    z[2, :2] += 500.0  # row 2: an impossible jump
    f.step(z, t)
    assert f.restarts.tolist() == [1, 1, 1]
    assert np.allclose(f.s[:, :2], z[:, :2])  # each started from its sample alone
    assert np.all(f.t_s == t)


def test_what_was_not_measured_is_skipped() -> None:
    """NaN entries are measurements not taken: a row with no velocity still follows its
    positions; a row with no position is left alone; nothing becomes NaN."""
    truth, samples, times = _fly(2, 200, (0.0, 0.0), 0.0, 0.0, seed=4)
    f = CtrvFilter(2)
    for k, (z, t) in enumerate(zip(samples, times, strict=True)):
        z = z.copy()
        z[0, 2:4] = np.nan
        if k == 150:
            z[1, :2] = np.nan
            before = f.s[1].copy()
            f.step(z, t)
            assert np.array_equal(f.s[1], before)
            continue
        f.step(z, t)
    assert np.all(np.isfinite(f.s)) and np.all(np.isfinite(f.p))
    assert np.hypot(*(f.s[0, :2] - truth[-1][0, :2])) < 0.2


def test_a_sample_is_fused_once() -> None:
    """The loop may read the same latest sample several ticks running: only a new sample time
    is fused."""
    _, samples, times = _fly(2, 50, (0.0, 0.0), 0.3, 0.0, seed=5)
    sf = SampleFilter(2)
    for z, t in zip(samples, times, strict=True):
        args = (z[:, 0], z[:, 1], z[:, 2], z[:, 3], z[:, 4], z[:, 5], t)
        a = sf.observe(*args)
        b = sf.observe(*args)
        assert np.array_equal(a.x_m, b.x_m) and np.array_equal(a.pos_sigma_m, b.pos_sigma_m)
    assert sf.samples == 100
    never = sf.observe(*(np.full(2, np.nan) for _ in range(8)))
    assert np.all(np.isfinite(never.x_m))  # rows keep their estimate without a new sample


def test_noise_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="pos_m: expected a standard deviation > 0, got 0"):
        FilterNoise(pos_m=0.0)


def test_every_filter_key_reaches_the_filter_noise() -> None:
    """Each ``[filter]`` key of docs/commands.md sets its FilterNoise field, in the file's unit."""
    data = tomllib.loads((ROOT / "configs/paper-example1-16.toml").read_text())
    values = {key: 0.5 * hi for key, (_name, _deg, hi) in _NOISE.items()}
    data["filter"] = {"kind": "ctrv", "sigmas": 2.0, **values}
    cfg = config_mod.parse(data)
    for key, (name, degrees, hi) in _NOISE.items():
        want = math.radians(0.5 * hi) if degrees else 0.5 * hi
        assert getattr(cfg.filter.noise, name) == pytest.approx(want), key
    assert cfg.filter.sigmas == 2.0 and cfg.filter.agents is False
    data["filter"] = {"agents": True}
    assert config_mod.parse(data).filter.agents is True
    data["filter"] = {"agents": "yes"}
    with pytest.raises(ConfigError, match=r"filter\.agents: expected true or false, got 'yes'"):
        config_mod.parse(data)
    data["filter"] = {"airspeed_sigma_mps": -1.0}
    with pytest.raises(ConfigError, match=r"filter\.airspeed_sigma_mps"):
        config_mod.parse(data)


def _bang_bang(n: int, steps: int, flip_p: float, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Unicycles at 10 m/s in still air whose turn rate flips between +-0.2 rad/s at random
    (a saturated law chattering: a 0.4 rad/s step in one 20 Hz sample), exact ground velocity
    and yaw rate, 0.5 m of position noise: per sample, (truth heading, z with the airspeed)."""
    rng = np.random.default_rng(seed)
    q, psi, w = np.zeros((n, 2)), rng.uniform(-math.pi, math.pi, n), np.full(n, 0.2)
    out = []
    for _ in range(steps):
        w = np.where(rng.random(n) < flip_p, -w, w)
        vel = 10.0 * np.column_stack([np.cos(psi), np.sin(psi)])
        q, psi = q + vel * DT_S, psi + w * DT_S
        z = np.column_stack([q + rng.normal(0.0, 0.5, (n, 2)), vel, psi, w, np.full(n, 10.0)])
        out.append((psi.copy(), z))
    return out


def test_turn_rate_steps_go_into_the_turn_rate_and_each_airspeed_is_fused_once() -> None:
    """A turn-rate step is not a wind: the yaw rate depends on both, and a filter whose turn
    rate cannot follow a step explains the innovation with a wind. Still air, so any wind the
    filter holds is its error. The airspeed (VFR_HUD, 4 Hz beside 20 Hz positions, stamped by
    its arrival) pins the wind along the heading; a stamp already fused is not fused again."""
    n = 16
    data = _bang_bang(n, 1600, 0.3, seed=4)
    with_air, without = SampleFilter(n), SampleFilter(n)
    wind_air, wind_none, head_air = [], [], []
    for k, (psi, z) in enumerate(data):
        t = np.full(n, k * DT_S)
        stamp = np.full(n, float(k // 5 * 5) * DT_S)  # the airspeed of every 5th sample, held
        args = (z[:, 0], z[:, 1], z[:, 2], z[:, 3], z[:, 4], z[:, 5], t)
        with_air.fuse(*args, z[:, 6], stamp)
        without.fuse(*args)
        if k >= 200:
            wind_air.append(np.hypot(*with_air.f.s[:, 5:7].T))
            wind_none.append(np.hypot(*without.f.s[:, 5:7].T))
            head_air.append(np.abs(wrap_pi(with_air.f.heading_rad - psi)))
    assert with_air.airspeeds == n * 1600 // 5  # each stamp once, though given with five samples
    assert np.percentile(wind_air, 95) < 0.2
    assert math.degrees(np.percentile(head_air, 95)) < 1.0
    # without airspeeds the wind along the heading shows only through the yaw rate: steps still
    # leak into it, but it stays of the size of the speed the law moves by (it was 6.4 m/s at
    # p95 and 11 m/s at most before turn-rate steps went into the turn rate)
    assert np.percentile(wind_none, 50) < 0.5 and np.percentile(wind_none, 95) < 3.0


def test_an_airspeed_pairs_with_the_position_it_came_near() -> None:
    """``FleetTelemetry.airspeed_at_position``: within AIR_PAIR_S vehicle seconds of the
    position's arrival (here at speed-up 2), else not of that sample."""
    from dataclasses import fields

    from gcs.link.telemetry import AIR_PAIR_S, FleetTelemetry

    rows = {f.name: np.full(3, np.nan) for f in fields(FleetTelemetry)}
    rows["t_pos_s"] = np.full(3, 10.0)
    rows["airspeed_mps"] = np.array([12.0, 13.0, np.nan])
    rows["t_air_s"] = np.array([10.0 + 0.4 * AIR_PAIR_S, 10.0 + 0.6 * AIR_PAIR_S, 10.0])
    ft = FleetTelemetry(**rows)
    air, stamp = ft.airspeed_at_position(2.0)
    assert air[0] == 12.0 and math.isnan(air[1]) and math.isnan(air[2])
    assert stamp[0] == 10.0 + 0.4 * AIR_PAIR_S
