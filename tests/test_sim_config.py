"""A scenario's ``[sim]`` table: checked at the configuration boundary, and reaching the pool."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from gcs import config
from gcs.errors import ConfigError
from gcs.fleet import Fleet
from sim.control import PoolControl

ROOT = Path(__file__).resolve().parent.parent
ASSEMBLY = ROOT / "configs" / "paper-assembly-6.toml"


def _with_sim(table: str) -> dict:
    return tomllib.loads(ASSEMBLY.read_text() + "\n[sim]\n" + table)


@pytest.mark.deterministic
@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('vehicle = "jet"', "sim.vehicle: expected one of 'unicycle', 'fixed-wing', 'jsbsim', got 'jet'"),
        ('autopilot = "px4"', "sim.autopilot: expected one of 'velocity', 'arduplane', got 'px4'"),
        ("roll_limit_deg = 95.0", "sim.roll_limit_deg: expected a number <= 89, got 95"),
        ("gust_mps = -1.0", "sim.gust_mps: expected a number >= 0, got -1"),
        ("pos_noise_m = nan", "sim.pos_noise_m: expected a finite number, got nan"),
        ("cruise_mps = 30.0", "sim.cruise_mps: expected a speed within limits [3, 5] m/s, got 30"),
        ("wind_n_mps = 1.0\nwind_speed_mps = 2.0", "sim.wind_speed_mps: expected the wind either as"),
        ("gusts = 1.0", "sim.gusts: expected one of the known keys"),
        ("seed = -3", "sim.seed: expected an integer >= 0, got -3"),
    ],
)
def test_a_bad_sim_table_is_one_clear_error(table: str, message: str) -> None:
    with pytest.raises(ConfigError) as exc:
        config.parse(_with_sim(table))
    assert message in str(exc.value)


@pytest.mark.deterministic
def test_wind_from_a_direction_is_the_air_moving_the_other_way() -> None:
    cfg = config.parse(_with_sim("wind_speed_mps = 2.5\nwind_from_deg = 45.0"))
    assert cfg.sim.wind_n_mps == pytest.approx(-2.5 / math.sqrt(2))
    assert cfg.sim.wind_e_mps == pytest.approx(-2.5 / math.sqrt(2))
    assert "wind 2.5 m/s from 45 deg" in cfg.sim.said()
    assert config.parse(tomllib.loads(ASSEMBLY.read_text())).sim.table() == {
        "vehicle": "unicycle",
        "autopilot": "velocity",
        "wind_n_mps": 0.0,
        "wind_e_mps": 0.0,
        "gust_mps": 0.0,
        "pos_noise_m": 0.0,
        "yaw_noise_rad": 0.0,
    }


@pytest.mark.deterministic
def test_the_sim_table_reaches_the_pool(tmp_path: Path) -> None:
    """A fixed-wing ArduPlane-like pool in wind from the scenario alone: the pool's true states
    show the model (bank, airspeed against ground velocity) and the wind."""
    text = ASSEMBLY.read_text() + (
        '\n[sim]\nvehicle = "fixed-wing"\nautopilot = "arduplane"\nwind_n_mps = 3.0\nwind_e_mps = -1.0\n'
    )
    cfg = tmp_path / "fw.toml"
    cfg.write_text(text)
    with Fleet.connect(cfg, sim=True, lockstep=True, out_dir=tmp_path / "run") as fleet:
        assert fleet.sim is not None
        ctl = PoolControl("127.0.0.1", fleet.sim.pools[0].control_port)
        try:
            fleet.arm()
            ctl.step(500)  # 10 s: armed, in GUIDED, loitering where GUIDED began
            st = ctl.request("state", id=1)
        finally:
            ctl.close()
        vn, ve = st["ground_velocity_mps"]
        air_n = st["v_mps"] * math.cos(st["yaw_rad"])
        air_e = st["v_mps"] * math.sin(st["yaw_rad"])
        assert (vn - air_n, ve - air_e) == pytest.approx((3.0, -1.0), abs=1e-6)
        assert (
            st["mode"] == "GUIDED" and abs(st["bank_rad"]) > 0.01
        )  # an ArduPlane in GUIDED without a target circles


@pytest.mark.deterministic
def test_gcs_check_says_on_which_courses_the_wind_leaves_no_speed_for_cruise() -> None:
    from gcs.formation.cache import cached_design
    from gcs.preflight import preflight

    # limits 3..5 m/s, c = 4 m/s: 1.5 m/s from the north leaves cruise reachable everywhere
    ok = config.parse(_with_sim("wind_speed_mps = 0.9\nwind_from_deg = 0.0"))
    d = cached_design(ok.formation, ok.gains.method, ok.gains.gain_max_per_s, ok.gains.formulation)
    f = {x.key: x for x in preflight(ok, d)}["wind_speed_margin_mps"]
    assert f.ok and f.value == pytest.approx(0.1)  # downwind: 4 m/s needs 3.1 m/s of air, 0.1 spare
    bad = config.parse(_with_sim("wind_speed_mps = 1.5\nwind_from_deg = 0.0"))
    f = {x.key: x for x in preflight(bad, d)}["wind_speed_margin_mps"]
    assert not f.ok and "on courses" in f.problem
    # blowing south at 1.5: course c needs sqrt(18.25 + 12 cos c) m/s of air, above 5 upwind
    # (cos c > 0.5625: within 55.8 deg of north) and below 3 downwind (within 39.6 deg of south)
    assert "on courses 0-55, 141-219, 305-359 deg" in f.problem and f.value == pytest.approx(-0.5)


@pytest.mark.deterministic
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--aircraft", "J3Cub"],
            "--aircraft: expected --vehicle jsbsim with an aircraft, got vehicle 'unicycle'",
        ),
        (["--vehicle", "jsbsim", "--aircraft", "Spitfire"], "aircraft: expected one of the jsbsim package's"),
        (["--vehicle", "glider"], "argument --vehicle: invalid choice"),
    ],
)
def test_gcs_sim_refuses_a_bad_airframe_in_one_line(args: list[str], message: str) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "sim.cli", "--count", "1", "--base-port", "0", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr
