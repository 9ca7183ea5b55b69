"""Real flight conditions on the paper's Example 1: wind, GPS-grade noise and bank and speed
lags at once, flown in lockstep over the real pool and sockets; the phases that noise cannot
stall; flying through a steady wind (gcs.planning.wind)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from simtools import fly_lockstep_report

from gcs import config as config_mod
from gcs import model
from gcs.formation.cache import cached_design
from gcs.mission import Mission
from gcs.planning.wind import cruise_in_wind, path_speed_in_wind, wind_radius_m

pytestmark = pytest.mark.deterministic

ROOT = Path(__file__).resolve().parents[1]
# the "all of these at once": 2.5 m/s from the north-east, 0.5 m / 0.5 deg of noise on
# every sample, a 0.5 s turn-rate lag and a 1 s speed lag
ALL_AT_ONCE = """
[sim]
wind_speed_mps = 2.5
wind_from_deg = 45.0
pos_noise_m = 0.5
yaw_noise_rad = 0.008726646259971648
lag_omega_s = 0.5
lag_v_s = 1.0
"""


def _example1(tmp_path: Path, extra: str = "", tracking: bool = True) -> Path:
    """Example 1 with the issue's conditions; its path ends 200 m short, after one half turn
    (the suite's time goes to the assembly, where the noise and the wind bite)."""
    text = (ROOT / "configs" / "paper-example1-16.toml").read_text()
    text = text.replace("goal = [380.0, 0.0, 180.0]", "goal = [-200.0, -180.0, 0.0]").replace(
        '"RSR"', '"LSL"'
    )
    if tracking:
        text = text.replace("path_tracking = false", "path_tracking = true")
    p = tmp_path / "example1-all-at-once.toml"
    p.write_text(text + ALL_AT_ONCE + extra)
    return p


def test_example1_in_wind_with_noise_and_lags_completes_on_its_path(tmp_path: Path) -> None:
    """Velocity profile on the paper's unicycles (fixed-wing MAV_TYPE: their speeds are
    airspeeds), path tracking on."""
    m = fly_lockstep_report(_example1(tmp_path), tmp_path / "run")
    events = [e["event"] for e in m["events"]]
    assert m["completed"], events
    assert m["waypoint_error_max_m"] <= 2.98  # the paper's Table 3
    assert m["min_interagent_distance_m"] >= 15.0
    err = m["state_filter"]["error_against_truth"]
    assert err["comparisons"] > 100
    assert err["raw_p95_m"] > 1.0 and err["filtered_p95_m"] < 0.2 * err["raw_p95_m"]
    # c = v_min = 8 m/s is too slow over the ground downwind: the path is flown at the ground
    # speed every course reaches (11 m/s in 2.5 m/s), its arcs wider for it, and both are said
    assert any(e.startswith("path: flown at 11.0") for e in events), events
    assert any(e.startswith("path: turns of radius 16") for e in events), events
    assert m["path_length_m"] > 483.0  # the 90 m arcs' length
    print(
        f"all at once: assembly {m['assembly_time_s']:.1f} s, waypoint {m['waypoint_error_max_m']} m, "
        f"closest {m['min_interagent_distance_m']:.2f} m, filter {err['filtered_p95_m']} m, "
        f"raw {err['raw_p95_m']} m, wind {err['wind_p50_mps']} / {err['wind_p95_mps']} m/s (p50 / p95), "
        f"{m['state_filter']['airspeeds']} airspeeds fused"
    )


def test_without_the_filter_the_assembly_stops_at_its_timeout_and_says_why(tmp_path: Path) -> None:
    """The raw samples' noise keeps the distance error above the tolerance: the run does not wait
    for ever, it ends at the assembly's timeout, the vehicles loiter, and the report says why."""
    extra = '\n[filter]\nkind = "none"\n'
    cfg = _example1(tmp_path, extra).read_text().replace("timeout_s = 600.0", "timeout_s = 60.0")
    p = tmp_path / "none.toml"
    p.write_text(cfg)
    m = fly_lockstep_report(p, tmp_path / "run")
    assert m["final_state"] == "stalled" and not m["completed"]
    why = m["phase_unreachable"]
    assert why.startswith("assembly not reached in 60 s: distance error "), why
    assert float(why.split("distance error ")[1].split(" m")[0]) > 0.5
    sf = m["state_filter"]
    assert sf["kind"] == "none" and sf["samples"] is None
    assert sf["error_against_truth"]["filtered_p95_m"] is None  # only the raw samples' error
    assert sf["error_against_truth"]["raw_p95_m"] > 1.0
    assert m["ticks"] < 90.0 * 20  # the run ended soon after its 60 s timeout: under 90 s of 20 Hz ticks


def test_the_assembly_tolerance_widens_to_three_sigma_of_the_estimates() -> None:
    cfg = config_mod.load(ROOT / "configs" / "paper-example1-16.toml")
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    m = Mission(cfg, d)
    assert m.assembly_tolerances() == (0.5, math.radians(2.0))
    m.pos_sigma_m = np.full(16, 0.05)  # 3 * sqrt(2) * 0.05 = 0.21 m: the configured 0.5 m stays
    m.heading_sigma_rad = np.full(16, math.radians(0.1))
    assert m.assembly_tolerances() == (0.5, math.radians(2.0))
    m.pos_sigma_m[3] = 0.3  # vehicle 4's estimate: its edges' relative sigma sqrt(0.3^2 + 0.05^2)
    m.heading_sigma_rad[5] = math.radians(1.0)
    tol_d, tol_h = m.assembly_tolerances()
    assert tol_d == pytest.approx(3.0 * math.hypot(0.3, 0.05))
    assert tol_h == pytest.approx(math.radians(3.0))
    absent = np.ones(16, dtype=bool)
    absent[3] = False  # an absent vehicle's uncertainty judges nothing
    assert m.assembly_tolerances(absent)[0] == 0.5


def test_a_model_run_whose_assembly_cannot_be_reached_ends_at_the_timeout() -> None:
    cfg = config_mod.load(ROOT / "configs" / "paper-assembly-6.toml")
    cfg = dataclasses.replace(
        cfg, assembly=dataclasses.replace(cfg.assembly, distance_tol_m=1e-9, timeout_s=20.0)
    )
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    r = model.run(cfg, d)
    assert r.assembly_time_s is None and not r.completed
    assert r.data["t_s"][-1] == pytest.approx(20.05)


def _heading_rates(radius_m: float, c: float, v_min: float, v_max: float, wind: float) -> np.ndarray:
    """The heading rate each course of a circle of ``radius_m`` over the ground needs: the
    slowest ground speed >= c the airspeeds reach on that course, its air velocity and
    ``V^2 (a . h) / (R |a|^2)``."""
    chi = np.radians(np.arange(0.0, 360.0, 0.5))
    h = np.stack([np.cos(chi), np.sin(chi)], axis=1)
    w = np.array([wind, 0.0])
    along = h @ w
    cross2 = wind * wind - along * along
    lo = along + np.sqrt(np.maximum(v_min**2 - cross2, 0.0))
    v = np.maximum(c, lo)
    a = v[:, None] * h - w
    assert np.all(np.hypot(a[:, 0], a[:, 1]) <= v_max + 1e-9)
    return v * v * np.einsum("ij,ij->i", a, h) / (radius_m * np.einsum("ij,ij->i", a, a))


@pytest.mark.parametrize("wind", [0.5, 2.5, 5.0])
def test_the_wind_radius_keeps_every_course_within_the_still_air_heading_rate(wind: float) -> None:
    """Example 1's limits: downwind, an airspeed of v_min is faster than c over the ground; a
    circle of the wind radius needs no more heading rate on any course than the 90 m circle
    at c in still air, and downwind exactly that."""
    c, v_min, v_max, r0 = 8.0, 8.0, 15.0, 90.0
    assert wind_radius_m(r0, c, v_min, 0.0) == r0
    r = wind_radius_m(r0, c, v_min, wind)
    rates = _heading_rates(r, c, v_min, v_max, wind)
    assert rates.max() <= c / r0 * (1 + 1e-9)
    assert rates.max() == pytest.approx(c / r0)
    assert _heading_rates(0.99 * r, c, v_min, v_max, wind).max() > c / r0


def test_the_assembly_cruises_where_the_wind_leaves_it_speed_authority() -> None:
    cfg = config_mod.load(ROOT / "configs" / "paper-example1-16.toml")
    law = cfg.law  # c = v_min = 8, v_max = 15
    west = np.array([-1.0, 0.0])
    assert cruise_in_wind(law, west, np.zeros(2)) == 8.0
    assert cruise_in_wind(law, west, np.array([2.0, 0.0])) == 8.0  # headwind: 6..13 m/s, c fits
    tail = cruise_in_wind(law, west, np.array([-3.0, 0.0]))  # tailwind: 11..18 m/s over the ground
    assert tail == pytest.approx(11.0 + min(law.u_max_mps, 0.25 * 7.0))
    lo = math.sqrt(8.0**2 - 4.0**2)  # crosswind: 6.93 m/s over the ground at v_min
    hi = math.sqrt(15.0**2 - 4.0**2)
    assert cruise_in_wind(law, west, np.array([0.0, 4.0])) == pytest.approx(max(8.0, lo + 0.25 * (hi - lo)))
    # a light wind keeps a share of that authority: the cruise moves in from c continuously
    light = [cruise_in_wind(law, west, np.array([-x, 0.0])) for x in (0.0, 0.1, 1.0, 2.0)]
    assert light[0] == 8.0 and all(b > a for a, b in itertools.pairwise(light))
    assert light[1] < 8.2


@pytest.mark.parametrize("wind", [0.5, 2.5, 3.4])
def test_the_path_speed_is_a_ground_speed_every_course_reaches(wind: float) -> None:
    """Example 1's limits (airspeeds 8..15 m/s, c = 8): on every course of the path, the
    airspeed that flies the path speed over the ground is inside the limits with the speed
    authority kept on both sides; a path timed at c = 8 is not (downwind it needs 8 - wind)."""
    cfg = config_mod.load(ROOT / "configs" / "paper-example1-16.toml")
    law = cfg.law
    v = path_speed_in_wind(law, wind)
    course = np.radians(np.arange(0.0, 360.0, 1.0))
    w = np.array([wind, 0.0])  # towards +x: the direction does not matter for a constant speed

    def airspeed(ground: float) -> np.ndarray:
        return np.hypot(ground * np.cos(course) - w[0], ground * np.sin(course) - w[1])

    keep = min(law.u_max_mps, 0.25 * (law.v_max_mps - law.v_min_mps - 2 * wind)) * min(1.0, wind / 2.0)
    a = airspeed(v)
    assert a.min() >= law.v_min_mps + keep - 1e-9 and a.max() <= law.v_max_mps - keep + 1e-9
    assert airspeed(law.c_mps).min() < law.v_min_mps  # c itself is too slow downwind
    assert path_speed_in_wind(law, 0.0) == law.c_mps
    # a wind above half the window leaves no speed every course reaches: the middle of it
    assert path_speed_in_wind(law, 5.0) == pytest.approx(0.5 * (law.v_min_mps + law.v_max_mps))
