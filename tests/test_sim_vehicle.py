"""The pure vehicle model: determinism, lag, wind, noise, modes and arming rules."""

from __future__ import annotations

import math

import pytest

from sim.vehicle import Mode, Vehicle, VehicleParams, set_param

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core


def _fly(v: Vehicle, seconds: float, dt: float = 0.02) -> None:
    for _ in range(round(seconds / dt)):
        v.step(dt)


def test_step_is_deterministic_for_a_seed() -> None:
    """Same seed: the same flight and the same telemetry, bit for bit; another seed: other
    sensor noise, the same true flight (the vehicle really moves, and the seed only drives noise)."""

    def run(seed: int) -> tuple[tuple[float, float], tuple[float, float]]:
        p = VehicleParams(pos_noise_m=0.5, yaw_noise_rad=0.01, lag_v_s=0.5, lag_omega_s=0.3)
        v = Vehicle(1, p, seed=seed)
        v.arm(True)
        v.set_mode(Mode.GUIDED)
        v.command(8, 1511, 12.0, 0.0, 0.0, 0.05)
        _fly(v, 2.0)
        t = v.telemetry()
        return (v.state.north_m, v.state.east_m), (t.north_m, t.east_m)

    true3, seen3 = run(3)
    true4, seen4 = run(4)
    assert run(3) == (true3, seen3)
    assert math.hypot(*true3) > 5.0, true3  # it flew
    assert true3 == true4 and seen3 != seen4


def test_noise_is_on_the_telemetry_not_the_state() -> None:
    v = Vehicle(1, VehicleParams(pos_noise_m=2.0), seed=1)
    samples = [v.telemetry().north_m for _ in range(400)]
    assert v.state.north_m == 0.0
    mean = sum(samples) / len(samples)
    sd = math.sqrt(sum((s - mean) ** 2 for s in samples) / len(samples))
    assert abs(mean) < 0.3 and 1.7 < sd < 2.3


def test_first_order_lag_and_wind() -> None:
    v = Vehicle(1, VehicleParams(lag_v_s=1.0, cmd_ttl_s=100.0, wind_e_mps=3.0))
    v.arm(True)
    v.set_mode(Mode.GUIDED)
    start = v.state.v_mps
    v.command(8, 1511, 15.0, 0.0, 0.0, 0.0)
    _fly(v, 1.0)
    # one time constant: 63 % of the step
    assert v.state.v_mps - start == pytest.approx((15.0 - start) * (1 - math.exp(-1.0)), rel=1e-6)
    assert v.state.east_m == pytest.approx(3.0, rel=1e-9)  # heading north, drifted east by the wind


def test_arming_and_disarming_rules() -> None:
    v = Vehicle(1, VehicleParams(arm_deny=True))
    assert v.arm(True) == (False, "PreArm: SIM_ARM_DENY is set")
    v.params.arm_deny = False
    assert v.arm(True)[0] and v.state.v_mps > 0
    ok, why = v.arm(False)
    assert not ok and "flying" in why
    assert v.arm(False, force=True)[0] and v.state.v_mps == 0.0
    assert not v.set_mode(99)[0]


def test_rtl_flies_home_and_circles() -> None:
    v = Vehicle(1, VehicleParams(), north_m=2000.0, east_m=-500.0, yaw_rad=0.0)
    v.home = (0.0, 0.0)
    v.arm(True)
    v.set_mode(Mode.RTL)
    r = v.params.v_min_mps / v.params.omega_max_radps
    _fly(v, 250.0)  # about 2 km at cruise
    dist = []
    for _ in range(200):
        _fly(v, 1.0)
        dist.append(math.hypot(v.state.north_m, v.state.east_m))
    assert min(dist) < 1.5 * r and max(dist) < 4 * r


def test_local_ned_velocity_steers_toward_the_vector() -> None:
    v = Vehicle(1, VehicleParams(cmd_ttl_s=1000.0))
    v.arm(True)
    v.set_mode(Mode.GUIDED)
    for _ in range(3000):
        v.gcs_heartbeat()
        v.command(1, 1479, 0.0, 10.0, 0.0, 0.0)  # due east
        v.step(0.02)
    assert math.remainder(v.state.yaw_rad - math.pi / 2, 2 * math.pi) == pytest.approx(0.0, abs=1e-3)


def test_param_rules() -> None:
    p = VehicleParams()
    assert set_param(p, "SIM_V_MAX", 5.0) is not None  # below SIM_V_MIN
    assert set_param(p, "CMD_TTL", float("nan")) is not None
    assert set_param(p, "CMD_TTL", 2.0) is None and p.cmd_ttl_s == 2.0
