"""The airframe arrays (sim.dynamics): the fixed-wing model against the physics it claims, and
one step for many vehicles equal to each stepped alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.dynamics import G_MPS2, Airframes

pytestmark = pytest.mark.deterministic

DT = 0.02


def _plane(n: int = 1, **limits: float) -> Airframes:
    af = Airframes(n, "fixed-wing", seed=3)
    for i in range(n):
        af.reset(i, 0.0, 0.0, 100.0, 0.0)
    af.v_mps[:] = 12.0
    af.v_target_mps[:] = 12.0
    af.v_min_mps[:], af.v_max_mps[:] = 8.0, 20.0
    for k, v in limits.items():
        getattr(af, k)[:] = v
    return af


def _fly(af: Airframes, seconds: float) -> None:
    on = np.ones(af.n, dtype=bool)
    for _ in range(round(seconds / DT)):
        af.step(DT, on)


def test_a_steady_coordinated_turn_has_omega_g_tan_bank_over_airspeed() -> None:
    af = _plane(bank_limit_rad=math.radians(60))
    af.bank_target_rad[:] = math.radians(30)
    _fly(af, 10.0)  # 20 roll time constants: steady
    y0 = af.yaw_rad[0]
    _fly(af, 1.0)
    rate = math.remainder(af.yaw_rad[0] - y0, 2 * math.pi) / 1.0
    assert af.bank_rad[0] == pytest.approx(math.radians(30), rel=1e-6)
    assert rate == pytest.approx(G_MPS2 * math.tan(math.radians(30)) / 12.0, rel=1e-3)
    # the circle it flies has radius V^2 / (g tan(bank))
    pts = []
    for _ in range(200):
        _fly(af, 0.1)
        pts.append((af.north_m[0], af.east_m[0]))
    x, y = np.array(pts).T  # least-squares circle: x^2 + y^2 = 2ax + 2by + c
    a, b, c = np.linalg.lstsq(np.c_[2 * x, 2 * y, np.ones_like(x)], x * x + y * y, rcond=None)[0]
    radius = math.sqrt(c + a * a + b * b)
    assert radius == pytest.approx(144.0 / (G_MPS2 * math.tan(math.radians(30))), rel=1e-3)


def test_bank_follows_its_command_through_the_roll_time_constant_inside_the_limit() -> None:
    af = _plane(roll_tau_s=0.4, bank_limit_rad=math.radians(45))
    af.bank_target_rad[:] = math.radians(20)
    _fly(af, 0.4)  # one time constant: 63 % of the step
    assert af.bank_rad[0] == pytest.approx(math.radians(20) * (1 - math.exp(-1.0)), rel=1e-6)
    af.bank_target_rad[:] = math.radians(80)  # beyond the limit: held at 45
    _fly(af, 10.0)
    assert af.bank_rad[0] == pytest.approx(math.radians(45), rel=1e-6)


def test_airspeed_follows_its_target_at_the_acceleration_limit_inside_the_envelope() -> None:
    af = _plane(accel_max_mps2=1.5)
    af.v_target_mps[:] = 18.0
    _fly(af, 2.0)
    assert af.v_mps[0] == pytest.approx(12.0 + 1.5 * 2.0, rel=1e-9)  # acceleration-limited
    _fly(af, 10.0)
    assert af.v_mps[0] == pytest.approx(18.0)
    af.v_target_mps[:] = 3.0  # below AIRSPEED_MIN: held at 8
    _fly(af, 20.0)
    assert af.v_mps[0] == pytest.approx(8.0)
    # with a speed lag: first order toward the target (the limit not reached)
    af2 = _plane(lag_v_s=2.0, accel_max_mps2=50.0)
    af2.v_target_mps[:] = 14.0
    _fly(af2, 2.0)
    assert af2.v_mps[0] == pytest.approx(12.0 + 2.0 * (1 - math.exp(-1.0)), rel=2e-3)


def test_altitude_follows_its_target_inside_the_climb_and_sink_limits() -> None:
    af = _plane(climb_max_mps=3.0, sink_max_mps=2.0)
    af.alt_target_m[:] = 200.0
    _fly(af, 10.0)
    assert af.climb_mps[0] == pytest.approx(3.0, rel=1e-3)
    _fly(af, 60.0)
    assert af.alt_m[0] == pytest.approx(200.0, abs=0.5)
    af.alt_target_m[:] = 100.0
    _fly(af, 10.0)
    assert af.climb_mps[0] == pytest.approx(-2.0, rel=1e-3)
    af.climb_target_max_mps[:] = 0.5  # a commanded rate limits further
    _fly(af, 10.0)
    assert af.climb_mps[0] == pytest.approx(-0.5, rel=1e-3)


def test_ground_track_in_wind_is_the_air_track_plus_wind_times_t() -> None:
    still, windy = _plane(), _plane(wind_n_mps=-2.0, wind_e_mps=3.0)
    for af in (still, windy):
        af.bank_target_rad[:] = math.radians(15)
    _fly(still, 30.0)
    _fly(windy, 30.0)
    assert windy.north_m[0] - still.north_m[0] == pytest.approx(-2.0 * 30.0, rel=1e-9)
    assert windy.east_m[0] - still.east_m[0] == pytest.approx(3.0 * 30.0, rel=1e-9)
    vn, ve = windy.ground_velocity(0)
    y = windy.yaw_rad[0]
    assert (vn, ve) == pytest.approx((12.0 * math.cos(y) - 2.0, 12.0 * math.sin(y) + 3.0))


def test_gusts_are_seeded_and_have_their_standard_deviation() -> None:
    def run(seed: int) -> np.ndarray:
        af = _plane(4, gust_mps=1.5)
        af.rng = np.random.default_rng(seed)
        out = []
        for _ in range(20):
            _fly(af, 10.0)
            out.append(af.gust_n_mps.copy())
        return np.array(out)

    a, b = run(1), run(1)
    assert np.array_equal(a, b) and not np.array_equal(a, run(2))
    assert np.std(a) == pytest.approx(1.5, rel=0.35)


def test_one_step_of_many_equals_each_stepped_alone_and_inactive_rows_stay() -> None:
    many = _plane(3)
    many.bank_target_rad[:] = [0.1, -0.2, 0.3]
    many.v_target_mps[:] = [10.0, 14.0, 19.0]
    active = np.array([True, False, True])
    for _ in range(500):
        many.step(DT, active)
    for i, (bank, v) in enumerate([(0.1, 10.0), (-0.2, 14.0), (0.3, 19.0)]):
        one = _plane()
        one.bank_target_rad[:], one.v_target_mps[:] = bank, v
        if active[i]:
            _fly(one, 500 * DT)
        for name in ("north_m", "east_m", "alt_m", "yaw_rad", "v_mps", "bank_rad"):
            assert getattr(many, name)[i] == getattr(one, name)[0], (i, name)


def test_the_unicycle_rows_are_the_papers_model() -> None:
    """An exact arc at constant speed and turn rate: a circle of radius v / omega."""
    af = Airframes(1, "unicycle")
    af.reset(0, 0.0, 0.0, 100.0, 0.0)
    af.v_mps[:] = af.v_target_mps[:] = 10.0
    w = math.pi / (3000 * DT)
    af.w_target_radps[:] = w
    _fly(af, 3000 * DT)  # half a circle
    assert af.east_m[0] == pytest.approx(2 * 10.0 / w, rel=1e-9)
    assert af.north_m[0] == pytest.approx(0.0, abs=1e-6)
    assert af.alt_m[0] == 100.0
