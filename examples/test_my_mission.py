"""A user's SITL-style tests of their own mission, outside the project's tests: only the
``gcs.testing`` plugin's fixtures (no import needed for them) and its helpers. The worked
example of docs/testing.md, run as written by `make test`."""

import math

from gcs.testing import GroundStation, arm_guided


def test_my_formation_assembles_and_keeps_apart(fleet) -> None:
    f = fleet("configs/paper-assembly-6.toml")  # lockstep: the same result on every machine
    f.arm()
    t_s = f.assemble(timeout_s=120.0)
    m = f.write_report(compare_model=False)
    assert t_s < 60.0 and m["final_distance_error_max_m"] < 0.5


def test_a_vehicle_turns_as_commanded(vehicle_pool) -> None:
    pool = vehicle_pool(1, lockstep=True)
    gs = GroundStation(pool.ports[1])
    arm_guided(gs, pool.step)
    yaw0 = pool.state(1)["yaw_rad"]
    for _ in range(50):  # 1 s at the pool's 50 Hz: 0.05 rad/s to the right (NED yaw rate)
        gs.velocity(12.0, 0.05)
        pool.step(1)
    st = pool.state(1)
    assert st["mode"] == "GUIDED" and st["armed"] and st["counters"]["commands"] >= 50
    assert math.isclose(st["v_mps"], 12.0, abs_tol=0.5)
    assert math.isclose((st["yaw_rad"] - yaw0) % (2 * math.pi), 0.05, abs_tol=0.005)
    gs.close()
