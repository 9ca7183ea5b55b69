"""Two vehicles whose rendezvous legs cross, one of them late: the vehicle that was to pass
the crossing first flies slower than its leg (its airframe's top speed cut, so it cannot fly
what it is commanded) and reaches the crossing as the other one does. Lockstep, both modes."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from gcs.fleet import Fleet
from sim.control import PoolControl

pytestmark = pytest.mark.deterministic
BASE = Path(__file__).resolve().parent.parent / "configs" / "sweeps" / "lattice-chaotic.toml"
MODES = ["centralised", "distributed"]
CROSS_M = 3.0  # legs closer than this at some point cross
LEAD_S = 15.0  # the slow vehicle has this long at least to fall behind before the crossing


def _crossing(t: np.ndarray, pos: np.ndarray, t_now: float) -> tuple[int, int, float, float]:
    """The pair of legs that cross with the smallest gap in time of more than 4 s: (first
    through, second, when each passes), plan seconds."""
    best: tuple[int, int, float, float] | None = None
    n = pos.shape[0]
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            d = np.linalg.norm(pos[i][:, None] - pos[j][None], axis=-1)
            a, b = np.unravel_index(np.argmin(d), d.shape)
            gap = t[b] - t[a]
            if (
                d[a, b] < CROSS_M
                and gap > 4.0
                and t[a] - t_now > LEAD_S
                and (best is None or gap < best[3] - best[2])
            ):
                best = (i, j, float(t[a]), float(t[b]))
    assert best is not None, "no crossing legs in the plan"
    return best


def _fly_late(tmp_path: Path, mode: str, repel: bool) -> tuple[float, dict]:
    doc = tomllib.loads(BASE.read_text())
    doc["assembly"]["repel"] = repel
    doc["bus"] = {"fleet": f"late-{mode}-{int(repel)}"}
    p = tmp_path / "scenario.toml"
    p.write_text(tomli_w.dumps(doc))
    with Fleet.connect(
        p, sim=True, lockstep=True, distributed=mode == "distributed", out_dir=tmp_path / "run"
    ) as fleet:
        sup, sim = fleet.supervisor, fleet.sim
        assert sim is not None
        fleet.arm()
        sup.run(until=lambda s: s.mission.rendezvous is not None)
        m = sup.mission
        plan, t0 = m.rendezvous, m.rendezvous_t0_s
        assert plan is not None and t0 is not None
        t_now = sup.mission_time() - t0
        i, j, ti, tj = _crossing(*plan.trajectories(0.5), t_now)
        slow = doc["law"]["c_mps"] * (ti - t_now) / (tj - t_now)  # there when the other one is
        with PoolControl("127.0.0.1", sim.control_port) as ctl:  # vehicle k flies plan row k - 1
            ctl.request("set_params", id=i + 1, params={"SIM_V_MIN": 4.0, "SIM_V_MAX": slow})
        closest = [math.inf]

        def tick(s: object) -> None:
            st = sim.true_states()
            q = np.column_stack([st.north_m, st.east_m])
            d = np.linalg.norm(q[:, None] - q[None], axis=-1)
            np.fill_diagonal(d, math.inf)
            closest[0] = min(closest[0], float(d.min()))

        sup.run(on_tick=tick, max_time_s=t0 + plan.t_s + 20.0)
        report = fleet.write_report(compare_model=False, figures_png=False)
    print(f"{mode}: vehicle {i + 1} late at vehicle {j + 1}'s crossing ({ti:.1f} s vs {tj:.1f} s)")
    return closest[0], report


@pytest.mark.parametrize("mode", MODES)
def test_legs_that_cross_when_one_vehicle_is_late_keep_the_safety_distance(tmp_path: Path, mode: str) -> None:
    """The filter predicts the late vehicle from the speed it is seen to fly, not from the one it
    is sent (gcs.formation.safety.speed_range_flown): 11.19 m centralised, 10.40 m distributed.
    From its commands, 9.63 m and 9.14 m."""
    closest, m = _fly_late(tmp_path, mode, repel=True)
    print(f"closest {closest:.2f} m, interventions {m['safety_interventions']}")
    assert closest >= m["safety_distance_m"], closest


@pytest.mark.parametrize("mode", MODES)
def test_without_the_filter_the_late_vehicle_meets_the_other(tmp_path: Path, mode: str) -> None:
    """The plan alone keeps them apart only if both fly it on time (6.43 m centralised, 2.08 m
    distributed without the filter)."""
    closest, m = _fly_late(tmp_path, mode, repel=False)
    print(f"no filter: closest {closest:.2f} m")
    assert closest < m["safety_distance_m"], closest
