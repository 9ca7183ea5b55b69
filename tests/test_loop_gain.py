"""The law's loop gain against how fast its vehicles answer (gcs.formation.law:
loop_gains_per_s, tuned_for_response) and the pre-flight finding that says it (``gcs check``'s
``loop_gain``): the rule checked against the roots of the loop it is derived from, and on the
shipped configs and a fixed wing flown with the paper's law."""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gcs import config
from gcs.formation.cache import cached_design
from gcs.formation.law import tuned_for_response
from gcs.preflight import ARDUPLANE_ROLL_TAU_S, preflight, response_time_s

pytestmark = pytest.mark.deterministic
ROOT = Path(__file__).resolve().parents[1]


def _lateral_roots(k_per_s: float, tau_s: float, c_mps: float, length_m: float) -> np.ndarray:
    """The lateral loop's poles: ``y' = c psi``, ``psi' = omega``, and ``omega`` following
    ``(-k y - c psi) / L`` through a first-order lag ``tau``."""
    return np.roots([tau_s * length_m, length_m, c_mps, c_mps * k_per_s])


def test_the_lateral_loop_is_stable_exactly_while_k_tau_is_below_one() -> None:
    rng = np.random.default_rng(0)
    seen = {True: 0, False: 0}
    for _ in range(400):
        k, tau = rng.uniform(0.05, 20.0), rng.uniform(0.02, 1.5)
        c, length = rng.uniform(8.0, 30.0), rng.uniform(0.5, 40.0)
        if abs(k * tau - 1.0) < 1e-3:
            continue
        stable = bool(_lateral_roots(k, tau, c, length).real.max() < 0.0)
        assert stable == (k * tau < 1.0), (k, tau, c, length)
        seen[stable] += 1
    assert min(seen.values()) > 50  # both sides drawn


def test_the_tuned_law_is_stable_damped_and_leaves_a_slow_enough_law_alone() -> None:
    rng = np.random.default_rng(1)
    for _ in range(300):
        blocks, distance = rng.uniform(0.0, 5.0), rng.uniform(0.01, 200.0)
        tau, c = rng.uniform(0.02, 1.2), rng.uniform(8.0, 30.0)
        m, gain_max = rng.uniform(1.0, 20.0), rng.uniform(0.1, 2.0)
        g, m2, length = tuned_for_response(blocks, distance, tau, c, m, gain_max)
        assert g <= gain_max and m2 >= m
        k = blocks * g / gain_max + distance * m / m2  # blocks scale with their cap, the term with 1/m
        assert k * tau <= 0.25 + 1e-9
        if (blocks + distance) * tau <= 0.25 and blocks * tau <= 0.125:
            assert (g, m2) == (gain_max, m)
        assert _lateral_roots(k, tau, c, length).real.max() < 0.0
        assert c / length <= 1.0 / tau  # the turn loop under the vehicle's lag
        assert math.sqrt(c / (k * length)) / 2.0 >= 1.0 / math.sqrt(2.0) - 1e-9  # damped without it


def _loop_finding(doc: dict) -> tuple[config.ScenarioConfig, object]:
    cfg = config.parse(doc)
    d = cached_design(cfg.formation, cfg.gains.method, cfg.gains.gain_max_per_s, cfg.gains.formulation)
    return cfg, {f.key: f for f in preflight(cfg, d)}["loop_gain"]


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("*.toml")), ids=lambda p: p.stem)
def test_the_shipped_configs_fly_a_loop_their_vehicles_can_follow(path: Path) -> None:
    _, f = _loop_finding(tomllib.loads(path.read_text()))
    assert f.ok, f.problem


def test_a_fixed_wing_flown_with_the_papers_law_is_flagged_and_the_suggestion_passes() -> None:
    doc = tomllib.loads((ROOT / "configs" / "paper-example1-16.toml").read_text())
    doc["sim"] = {"vehicle": "fixed-wing", "autopilot": "arduplane"}
    doc["law"].update(m=3.0, turn_length_m=1.0)  # the paper's
    cfg, f = _loop_finding(doc)
    assert response_time_s(cfg) == pytest.approx(0.5 / cfg.live.rate_hz + ARDUPLANE_ROLL_TAU_S)
    assert not f.ok and f.value > 1.0
    assert "weaves" in f.problem and "[gains] gain_max_per_s = " in f.problem
    got = dict(re.findall(r"(gain_max_per_s|m|turn_length_m) = ([0-9.e+-]+)", f.problem))
    doc.setdefault("gains", {})["gain_max_per_s"] = float(got["gain_max_per_s"])
    doc["law"].update(m=float(got["m"]), turn_length_m=float(got["turn_length_m"]))
    _, f2 = _loop_finding(doc)
    assert f2.ok and f2.value < 0.3, f2.value  # 1/4, within the gain design's rounding
    doc["sim"]["roll_tau_s"] = 0.05  # a vehicle that answers ten times faster: the same law passes
    doc["law"].update(m=3.0)
    _, f3 = _loop_finding(doc)
    assert f3.value < f.value / 5.0
