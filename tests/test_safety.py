"""The safety filter (pure): every pair and every vehicle it does not command, predicted a
few seconds ahead; the commands unchanged when nobody is predicted close."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs.errors import InputError
from gcs.formation.law import LawParams
from gcs.formation.lost import lost_traffic
from gcs.formation.safety import (
    AGE_CAP_S,
    DRIFT_MPS,
    FOLLOW_TOL_MPS,
    FOLLOW_WINDOW_S,
    GUARD_MARGIN,
    Response,
    Traffic,
    arcs,
    drift_margin_m,
    guard_times,
    speed_range_flown,
)
from gcs.formation.safety import safety_filter as avoid

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core

LAW = LawParams(c_mps=12.0, m=8.0, v_min_mps=10.0, v_max_mps=18.0, omega_max_radps=0.15)
SAFETY_M = 10.0
DT_S = 0.05


def closest_flown(
    q: np.ndarray, psi: np.ndarray, v: np.ndarray, w: np.ndarray, on: bool, seconds: float = 30.0
) -> float:
    """Closest approach of any pair flying the commands ``v``, ``w`` (through :func:`avoid` if
    ``on``) for ``seconds``; positions integrated exactly over each tick."""
    best = math.inf
    for _ in range(round(seconds / DT_S)):
        vc, wc = (avoid(q, psi, v, w, SAFETY_M, LAW)[:2]) if on else (v, w)
        q, psi = arcs(q, psi, vc, wc, np.array([DT_S]))[:, 0], psi + wc * DT_S
        d = np.linalg.norm(q[:, None] - q[None], axis=-1)
        np.fill_diagonal(d, math.inf)
        best = min(best, float(d.min()))
    return best


def _ring(n: int, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    ang = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return radius_m * np.column_stack([np.cos(ang), np.sin(ang)]), ang + math.pi


ENCOUNTERS = {  # positions, headings, speeds: straight on, every one of them meets
    "head-on": (np.array([[0.0, 0.0], [200.0, 0.0]]), np.array([0.0, math.pi]), np.array([14.0, 14.0])),
    # mirror images of each other: deciding at once, both would slow down (or speed up) alike
    "crossing": (
        np.array([[0.0, -100.0], [-100.0, 0.0]]),
        np.array([math.pi / 2, 0.0]),
        np.array([14.0, 14.0]),
    ),
    "overtaking": (np.array([[0.0, 0.0], [60.0, 0.5]]), np.array([0.0, 0.0]), np.array([18.0, 10.0])),
    "ring of 6": (*_ring(6, 150.0), np.full(6, 14.0)),
}


@pytest.mark.parametrize("name", sorted(ENCOUNTERS))
def test_every_pair_is_kept_apart_where_the_commands_alone_collide(name: str) -> None:
    q, psi, v = ENCOUNTERS[name]
    w = np.zeros(len(q))
    assert closest_flown(q, psi, v, w, on=False) < 1.0  # the commands alone: a collision
    assert closest_flown(q, psi, v, w, on=True) >= SAFETY_M


def test_eight_converging_at_once_is_the_known_limit() -> None:
    """Eight vehicles heading for one point from a ring, all at once: the term's horizon
    (3.8 s here) leaves them 9.78 m apart, 2 % inside the safety distance (a 4.8 s horizon
    keeps 10.76 m, but it slows the law's fine assembly of agile vehicles: the paper's six
    agents took 91.6 s instead of 35.8 s). Asserted so that a change for better or worse shows."""
    q, psi = _ring(8, 150.0)
    assert closest_flown(q, psi, np.full(8, 14.0), np.zeros(8), on=False) < 1.0
    assert 0.95 * SAFETY_M <= closest_flown(q, psi, np.full(8, 14.0), np.zeros(8), on=True) < SAFETY_M


def test_random_traffic_keeps_the_safety_distance() -> None:
    """40 vehicles in a 600 m box, straight on at random speeds and headings, starts 40 m
    apart: without the term several pairs meet; with it none comes within the safety
    distance (seeds not chosen: 0-5)."""
    for seed in range(6):
        rng = np.random.default_rng(seed)
        pts: list[np.ndarray] = []
        while len(pts) < 40:
            c = rng.uniform(-300.0, 300.0, 2)
            if all(np.hypot(*(c - x)) > 40.0 for x in pts):
                pts.append(c)
        q, psi, v = np.array(pts), rng.uniform(-math.pi, math.pi, 40), rng.uniform(10.0, 18.0, 40)
        w = np.zeros(40)
        assert closest_flown(q, psi, v, w, on=False) < SAFETY_M
        assert closest_flown(q, psi, v, w, on=True) >= SAFETY_M, seed


def test_nobody_predicted_close_changes_nothing() -> None:
    """A formation 30 m apart on parallel courses: the commands come back as they went in."""
    xy = np.array([[x, y] for x in (0.0, 30.0, 60.0) for y in (0.0, 30.0)])
    psi = np.zeros(6)
    v, w = np.full(6, 12.0), np.full(6, 0.01)
    v2, w2, changed = avoid(xy, psi, v, w, SAFETY_M, LAW)
    assert not changed.any() and np.array_equal(v2, v) and np.array_equal(w2, w)
    # closing in slowly still outside the guard over the horizon: unchanged too
    assert not avoid(
        np.array([[0.0, 0.0], [0.0, 12.0]]), np.zeros(2), np.full(2, 12.0), np.zeros(2), SAFETY_M, LAW
    )[2].any()
    assert avoid(
        np.array([[0.0, 0.0], [0.0, SAFETY_M * (1 + GUARD_MARGIN) - 0.5]]),
        np.zeros(2),
        np.full(2, 12.0),
        np.zeros(2),
        SAFETY_M,
        LAW,
    )[2].any()


def test_inactive_vehicles_neither_move_nor_count() -> None:
    q, psi, v = ENCOUNTERS["head-on"]
    w = np.zeros(2)
    _, _, changed = avoid(q, psi, v, w, SAFETY_M, LAW, active=np.array([True, False]))
    assert not changed.any()
    v2, w2, _ = avoid(q, psi, v, w, 0.0, LAW)  # no safety distance: off
    assert np.array_equal(v2, v) and np.array_equal(w2, w)


def test_manoeuvres_stay_within_the_limits() -> None:
    q, psi = _ring(8, 60.0)
    v2, w2, changed = avoid(q, psi, np.full(8, 14.0), np.zeros(8), SAFETY_M, LAW)
    assert changed.sum() >= 4  # who decides later may find the others already out of its way
    assert (v2 >= LAW.v_min_mps).all() and (v2 <= LAW.v_max_mps).all()
    assert (np.abs(w2) <= LAW.omega_max_radps + 1e-12).all()


def test_predicted_arcs_are_the_unicycle_integrated_finely() -> None:
    q, psi = np.array([[5.0, -3.0], [0.0, 0.0]]), np.array([0.3, -2.0])
    v, w = np.array([14.0, 10.0]), np.array([0.15, 0.0])
    got = arcs(q, psi, v, w, np.array([4.0]))[:, 0]
    x, p = q.copy(), psi.copy()
    for _ in range(40000):
        x = x + 1e-4 * np.column_stack([v * np.cos(p), v * np.sin(p)])
        p = p + 1e-4 * w
    assert np.allclose(got, x, atol=5e-3)


def test_a_planned_pass_is_judged_by_the_plan_not_by_held_commands() -> None:
    """Two vehicles whose plans keep them 12.6 m apart on parallel lines, one turning toward
    the other right now (its tracking law rounding off a small error): held, that turn would
    bring them within the guard, and the term would push a vehicle off a leg that keeps the
    distance; told where the plan takes them, it leaves both alone. A plan that does bring
    them together is acted on."""
    q = np.array([[0.0, 0.0], [0.0, 12.6]])
    psi = np.zeros(2)
    v, w = np.full(2, 14.0), np.array([0.15, 0.0])
    tau = guard_times(SAFETY_M, LAW)
    straight = q[:, None, :] + np.stack([14.0 * tau, np.zeros_like(tau)], axis=-1)[None]  # (2, K, 2)
    assert avoid(q, psi, v, w, SAFETY_M, LAW)[2].any()
    v2, w2, changed = avoid(q, psi, v, w, SAFETY_M, LAW, predicted_m=straight)
    assert not changed.any() and np.array_equal(v2, v) and np.array_equal(w2, w)
    closing = straight.copy()
    closing[0, :, 1] += np.linspace(0.0, 8.0, len(tau))  # the plan itself closes to 4.6 m
    assert avoid(q, psi, v, w, SAFETY_M, LAW, predicted_m=closing)[2].any()
    with pytest.raises(InputError, match="predicted_m"):
        avoid(q, psi, v, w, SAFETY_M, LAW, predicted_m=straight[:, :3])


def test_the_mission_reads_the_plan_ahead_with_each_vehicles_tracking_error() -> None:
    """What the mission hands the term during a rendezvous: each vehicle's planned positions
    over the horizon (after T its slot moving with the leader), shifted by its tracking error
    now."""
    import tomllib

    from gcs import config, model
    from gcs.formation.gains import design
    from gcs.mission import Mission

    # the rendezvous sweep's scenario (bench/rendezvous_sweep.py), 6 vehicles, seed 3
    base = Path(__file__).resolve().parent.parent / "configs" / "sweeps" / "lattice-chaotic.toml"
    doc = tomllib.loads(base.read_text())
    doc["initial"]["seed"] = 3
    cfg = config.parse(doc, "t")
    m = Mission(cfg, design(cfg.formation, "closed-form", 1.0))
    q, psi = model.initial_states(cfg)
    plan = m.plan_rendezvous(0.0, q, psi)
    tau = guard_times(cfg.report.safety_distance_m, cfg.law)
    for t_rel in (0.0, 10.3, plan.t_s - 1.0):
        on_plan = plan.poses_at(t_rel)[:, :2]
        want = np.stack([plan.poses_at(t_rel + x)[:, :2] for x in tau], axis=1)
        assert np.abs(m._planned_ahead(t_rel, on_plan) - want).max() < 0.1  # sampled every 0.25 s
        off = on_plan + np.array([3.0, -2.0])
        assert np.allclose(m._planned_ahead(t_rel, off), m._planned_ahead(t_rel, on_plan) + [3.0, -2.0])


def _fly_with_traffic(
    q: np.ndarray, psi: np.ndarray, v: np.ndarray, tr: Traffic, on: bool, seconds: float = 30.0
) -> float:
    """Closest approach of any commanded vehicle to the traffic (which flies its own held
    speed and turn rate, as predicted) over ``seconds``."""
    best = math.inf
    w = np.zeros(len(q))
    for _ in range(round(seconds / DT_S)):
        vc, wc = avoid(q, psi, v, w, SAFETY_M, LAW, traffic=tr)[:2] if on else (v, w)
        q, psi = arcs(q, psi, vc, wc, np.array([DT_S]))[:, 0], psi + wc * DT_S
        tq = tr.paths(np.array([DT_S]))[:, 0]
        tr = Traffic(tq, tr.psi_rad + tr.omega_radps * DT_S, tr.v_mps, tr.omega_radps, tr.margin_m)
        best = min(best, float(np.linalg.norm(q[:, None] - tr.q_m[None], axis=-1).min()))
    return best


def test_traffic_is_kept_clear_and_never_commanded() -> None:
    """One vehicle (a distributed agent's own) head-on with an aircraft that does not
    cooperate, a loitering one crossing a pair, and a faster intruder overtaking: without the
    filter they meet; with it every commanded vehicle keeps the safety distance plus the
    traffic's margin."""
    one = Traffic(np.array([[200.0, 0.0]]), np.array([math.pi]), np.array([14.0]), np.zeros(1), np.zeros(1))
    q, psi, v = np.array([[0.0, 0.0]]), np.zeros(1), np.array([14.0])
    assert _fly_with_traffic(q, psi, v, one, on=False) < 1.0
    assert _fly_with_traffic(q, psi, v, one, on=True) >= SAFETY_M
    # loitering at 0.1 rad/s through the path of two side by side, with a 2 m margin
    loiter = Traffic(
        np.array([[49.9, -159.6]]), np.array([0.071]), np.array([14.0]), np.array([0.1]), np.array([2.0])
    )
    q2, psi2, v2 = np.array([[0.0, -20.0], [0.0, 20.0]]), np.zeros(2), np.full(2, 12.0)
    assert _fly_with_traffic(q2, psi2, v2, loiter, on=False, seconds=40.0) < SAFETY_M
    assert _fly_with_traffic(q2, psi2, v2, loiter, on=True, seconds=40.0) >= SAFETY_M + 2.0
    fast = Traffic(np.array([[-150.0, 0.5]]), np.zeros(1), np.array([30.0]), np.zeros(1), np.zeros(1))
    assert _fly_with_traffic(q, psi, np.array([10.0]), fast, on=False) < 1.0
    assert _fly_with_traffic(q, psi, np.array([10.0]), fast, on=True) >= SAFETY_M


def test_far_traffic_and_small_margins_change_nothing_and_margins_widen_the_guard() -> None:
    xy = np.array([[0.0, 0.0], [0.0, 14.0]])
    psi, v, w = np.zeros(2), np.full(2, 12.0), np.zeros(2)
    far = Traffic(np.array([[0.0, 500.0]]), np.zeros(1), np.array([14.0]), np.zeros(1), np.zeros(1))
    v2, w2, changed = avoid(xy, psi, v, w, SAFETY_M, LAW, traffic=far)
    assert not changed.any() and np.array_equal(v2, v) and np.array_equal(w2, w)
    # 14 m apart on parallel courses: outside the 11 m guard, inside it with 2 m margins each
    assert not avoid(xy, psi, v, w, SAFETY_M, LAW, margin_m=1.0)[2].any()
    assert avoid(xy, psi, v, w, SAFETY_M, LAW, margin_m=np.array([2.0, 2.0]))[2].any()
    # a NaN margin (no estimate) counts as none
    assert not avoid(xy, psi, v, w, SAFETY_M, LAW, margin_m=np.array([np.nan, np.nan]))[2].any()
    # the filter's output stays within the limits with traffic too
    tr = Traffic(np.array([[30.0, 7.0]]), np.array([math.pi]), np.array([14.0]), np.zeros(1), np.zeros(1))
    v3, w3, ch = avoid(xy, psi, v, w, SAFETY_M, LAW, traffic=tr)
    assert ch.any() and ((v3 >= LAW.v_min_mps) & (v3 <= LAW.v_max_mps)).all()
    assert (np.abs(w3) <= LAW.omega_max_radps + 1e-12).all()


def test_the_drift_margin_grows_with_age_and_is_capped() -> None:
    assert drift_margin_m(2.0) == pytest.approx(2.0 * DRIFT_MPS)
    assert drift_margin_m(AGE_CAP_S + 50.0) == pytest.approx(drift_margin_m(AGE_CAP_S))
    assert drift_margin_m(-1.0) == 0.0


def _integrate(x, y, p, phases, wind, t_s, dt=1e-3):
    """A phase schedule ``[(until_s, v, omega), ...]`` integrated by small steps, the wind
    added after the first phase (independent of the closed form)."""
    t = 0.0
    while t < t_s - 1e-12:
        k = next(i for i, ph in enumerate(phases) if t < ph[0])
        until, v, w = phases[k]
        h = min(dt, t_s - t, until - t)
        drift = wind if k >= 1 else (0.0, 0.0)
        x, y = x + h * (v * math.cos(p) + drift[0]), y + h * (v * math.sin(p) + drift[1])
        p += h * w
        t += h
    return x, y


def test_a_lost_vehicle_flies_its_last_command_holds_then_loiters_in_the_wind() -> None:
    """Two vehicles that stopped hearing the ground station (``lost_traffic``): the first flies
    its last command (turning) for 0.8 s, holds its heading at c for 2 s more, then loiters
    clockwise at v_min; the second (ArduPlane) flies on straight after its command."""
    law = LAW
    wind = np.array([[1.5, -2.0], [1.5, -2.0]])
    tr = lost_traffic(
        np.array([[0.0, 0.0], [50.0, 20.0]]),
        np.array([0.3, -1.0]),
        np.array([14.0, 16.0]),
        np.array([0.05, -0.1]),
        np.zeros(2),
        np.array([0.8, 0.5]),
        np.array([2.8, math.inf]),
        law,
        wind_xy_mps=wind,
    )
    tau = np.array([0.0, 0.5, 1.0, 2.8, 4.0, 9.0])
    got = tr.paths(tau)
    rate = min(law.v_min_mps / (law.v_min_mps / law.omega_max_radps), law.omega_max_radps)
    schedules = [
        [(0.8, 14.0, 0.05), (2.8, law.c_mps, 0.0), (math.inf, law.v_min_mps, -rate)],
        [(0.5, 16.0, -0.1), (math.inf, law.c_mps, 0.0)],
    ]
    for i in range(2):
        want = [_integrate(*tr.q_m[i], tr.psi_rad[i], schedules[i], wind[i], t) for t in tau]
        assert np.allclose(got[i], want, atol=0.02), (i, got[i], want)
    # carried on by 3 s (two phases ended meanwhile), then predicted: the same positions
    later = tr.advanced(np.array([3.0, 3.0]))
    assert np.allclose(later.paths(tau), tr.paths(tau + 3.0), atol=1e-9)
    both = tr.plus(Traffic.none()).plus(
        Traffic(np.array([[9.0, 9.0]]), np.zeros(1), np.array([12.0]), np.zeros(1), np.zeros(1))
    )
    assert np.allclose(both.paths(tau)[:2], got) and np.allclose(both.paths(tau)[2, :, 0], 9.0 + 12.0 * tau)


def _flown(cmd_mps: float | list[float], meas_mps: float, seconds: float = 3.0) -> np.ndarray:
    """speed_range_flown of one vehicle sent ``cmd_mps`` every tick for ``seconds``."""
    t = np.arange(0.0, seconds, DT_S)
    v = np.broadcast_to(np.asarray(cmd_mps, dtype=float), t.shape).reshape(-1, 1)
    return speed_range_flown(t, v, seconds, np.array([meas_mps]), LAW.v_min_mps, LAW.v_max_mps)[0]


def test_the_speeds_a_vehicle_is_seen_to_fly() -> None:
    lim = [LAW.v_min_mps, LAW.v_max_mps]
    assert list(_flown(15.0, 14.5)) == lim  # it flies what it is sent
    assert list(_flown(15.0, 10.7)) == [10.0, 10.7 + FOLLOW_TOL_MPS]  # it cannot reach it
    assert list(_flown(12.0, 8.2)) == [8.2 + FOLLOW_TOL_MPS] * 2  # below v_min: a headwind it cannot beat
    assert list(_flown(10.0, 14.0)) == [14.0 - FOLLOW_TOL_MPS, 18.0]  # a tailwind it cannot shed
    assert list(_flown(15.0, 10.7, seconds=FOLLOW_WINDOW_S)) == lim  # not sent anything long enough
    assert list(_flown([15.0] * 40 + [math.nan] + [15.0] * 19, 10.7)) == lim  # sent nothing once: not judged
    # a step from 12 to 18 m/s flown through a 1 s speed lag is never taken for a slow vehicle
    t = np.arange(0.0, 10.0, DT_S)
    cmd = np.where(t < 3.0, 12.0, 18.0)
    meas = np.where(t < 3.0, 12.0, 18.0 - 6.0 * np.exp(-(t - 3.0)))
    for k in range(len(t)):
        rng = speed_range_flown(t[:k], cmd[:k, None], t[k], meas[k : k + 1], LAW.v_min_mps, LAW.v_max_mps)
        assert list(rng[0]) == lim, t[k]


def _crossing_with_a_slow_vehicle(judge: bool) -> float:
    """Two vehicles crossing at right angles, both sent 14 m/s; the first flies at most 9 m/s,
    so it reaches the crossing when the other does, not 2.5 s before it as its commands say.
    The closest approach flown, with the filter judging who flies what (or not)."""
    q, psi = np.array([[0.0, -80.0], [-100.0, 0.0]]), np.array([math.pi / 2, 0.0])
    v, w = np.full(2, 14.0), np.zeros(2)
    flown, ts, vs, best = v.copy(), [], [], math.inf
    for k in range(400):
        t = k * DT_S
        rng = speed_range_flown(np.array(ts), np.array(vs).reshape(-1, 2), t, flown, 10.0, 18.0)
        vc, wc, _ = avoid(q, psi, v, w, SAFETY_M, LAW, v_range_mps=rng if judge else None)
        ts.append(t)
        vs.append(vc.copy())
        flown = np.array([min(vc[0], 9.0), vc[1]])
        q, psi = arcs(q, psi, flown, wc, np.array([DT_S]))[:, 0], psi + wc * DT_S
        best = min(best, float(np.linalg.norm(q[0] - q[1])))
    return best


def test_a_vehicle_that_cannot_fly_its_command_is_predicted_from_what_it_does() -> None:
    assert _crossing_with_a_slow_vehicle(judge=True) >= SAFETY_M  # 13.8 m
    assert _crossing_with_a_slow_vehicle(judge=False) < 0.2 * SAFETY_M  # 0.95 m from its commands


def test_a_lost_arduplane_turns_onto_its_course_target_then_flies_it_at_its_speed() -> None:
    """ArduPlane keeps its last guided course and airspeed: its last turn lasts the course
    target's look-ahead, then it flies that course at its speed, not at c (13 m/s below)."""
    from gcs.formation.lost import lost_vehicles
    from gcs.profiles import lookahead_s

    v, w = 15.0, 0.1
    tr = lost_vehicles(
        LAW, True, 0.5, 2.0, 0.0, np.zeros((1, 2)), np.zeros(1), np.array([v]), np.array([w]),
        np.zeros(1), np.zeros(1), ("vehicle 1",),
    )  # fmt: skip
    pos, course = tr.positions(np.array([0.0, 60.0]))
    turned = w * float(lookahead_s(np.array([v]))[0])
    assert course[0, 1] == pytest.approx(turned)
    # 60 s on: the arc, then straight on at 15 m/s along the turned course
    t_turn = float(lookahead_s(np.array([v]))[0])
    arc = arcs(np.zeros((1, 2)), np.zeros(1), np.array([v]), np.array([w]), np.array([t_turn]))[0, 0]
    want = arc + v * (60.0 - t_turn) * np.array([math.cos(turned), math.sin(turned)])
    assert np.allclose(pos[0, 1], want, atol=1e-6)


def test_the_course_targets_a_vehicle_may_hold_after_its_link_went() -> None:
    from gcs.link.setpoints import CHANGE_HEADING, CHANGE_SPEED, SetpointSender

    sp = SetpointSender()
    for t, deg in ((0.0, 10.0), (1.0, 20.0), (2.0, 30.0), (2.1, 40.0)):
        sp.sent(CHANGE_HEADING, deg, t)
        sp.sent(CHANGE_SPEED, 14.0, t)
    assert sp.held_since(CHANGE_HEADING, 1.5) == [20.0, 30.0, 40.0]  # the last before, then all after
    assert sp.held_since(CHANGE_HEADING, 5.0) == [40.0]
    assert sp.held_since(CHANGE_HEADING, -1.0) == [10.0, 20.0, 30.0, 40.0]


LAG_S, ACCEL_MPS2 = 0.5, 1.0  # a fixed wing's turn lag (RLL2SRV_TCONST) and its speed rate


def _lagged_truth(
    v0: float, w0: float, v1: float, w1: float, tau: np.ndarray, dt_s: float = 1e-4
) -> np.ndarray:
    """Positions at ``tau`` of a vehicle whose turn rate follows ``w1`` through a first-order
    lag of ``LAG_S`` and whose speed ramps to ``v1`` at ``ACCEL_MPS2``, integrated finely."""
    x = np.zeros(2)
    p, v, w = 0.0, v0, w0
    out, k = [], 0
    for step in range(round(tau[-1] / dt_s) + 1):
        if k < len(tau) and step * dt_s >= tau[k] - 1e-12:
            out.append(x.copy())
            k += 1
        w += (w1 - w) * dt_s / LAG_S
        v += float(np.clip(v1 - v, -ACCEL_MPS2 * dt_s, ACCEL_MPS2 * dt_s))
        x += dt_s * v * np.array([math.cos(p), math.sin(p)])
        p += w * dt_s
    return np.array(out)


def test_the_response_is_flown_by_its_equivalent_dead_times() -> None:
    """A first-order turn lag falls behind by ``(omega_now - omega) lag`` of heading: the turn
    now held that long; a speed ramp at ``a`` as a staircase of the same distance. The
    prediction keeps within 1 m of the lagged vehicle over 4 s (1.5 m while its speed ramps),
    where the manoeuvre flown from now is 9-15 m off. With no lag and no speed change it is
    :func:`arcs` exactly."""
    tau = np.linspace(0.0, 4.0, 17)
    q, psi = np.array([[0.0, 0.0], [10.0, 5.0]]), np.array([0.3, -1.0])
    v, w = np.array([12.0, 14.0]), np.array([0.2, -0.1])
    still = Response(v, w, np.zeros(2), np.ones(2), np.ones(2))
    assert np.array_equal(still.arcs(q, psi, v, w, tau), arcs(q, psi, v, w, tau))
    for v0, w0, v1, w1, within in [
        (10.0, 0.38, 10.0, -0.25, 1.0),
        (10.0, 0.0, 16.0, 0.25, 2.5),
        (16.0, 0.25, 10.0, -0.25, 2.5),
    ]:
        truth = _lagged_truth(v0, w0, v1, w1, tau)
        r = Response(
            np.array([v0]), np.array([w0]), np.array([LAG_S]), np.array([ACCEL_MPS2]), np.array([ACCEL_MPS2])
        )
        got = r.arcs(np.zeros((1, 2)), np.zeros(1), np.array([v1]), np.array([w1]), tau)[0]
        naive = arcs(np.zeros((1, 2)), np.zeros(1), np.array([v1]), np.array([w1]), tau)[0]
        assert np.linalg.norm(got - truth, axis=1).max() < within
        assert np.linalg.norm(naive - truth, axis=1).max() > 9.0
    with pytest.raises(InputError, match=r"Response\.turn_lag_s"):
        Response(v, w, np.array([0.5, -0.1]), np.ones(2), np.ones(2))
    with pytest.raises(InputError, match=r"Response\.accel_up_mps2"):
        Response(v, w, np.zeros(2), np.zeros(2), np.ones(2))


def _fly_lagged(q: np.ndarray, psi: np.ndarray, v: np.ndarray, w: np.ndarray, told: bool) -> float:
    """Closest approach of two vehicles asked to fly straight at 12 m/s through the filter
    for 8 s, each answering through ``LAG_S`` and ``ACCEL_MPS2`` (the filter ``told`` so)."""
    best, dt = math.inf, 0.05
    for _ in range(160):
        r = Response(v.copy(), w.copy(), np.full(2, LAG_S), np.full(2, ACCEL_MPS2), np.full(2, ACCEL_MPS2))
        vc, wc, _ = avoid(q, psi, np.full(2, 12.0), np.zeros(2), SAFETY_M, LAW, response=r if told else None)
        for _sub in range(5):
            h = dt / 5
            w = w + (wc - w) * (1.0 - math.exp(-h / LAG_S))
            v = v + np.clip(vc - v, -ACCEL_MPS2 * h, ACCEL_MPS2 * h)
            q, psi = arcs(q, psi, v, w, np.array([h]))[:, 0], psi + w * h
        best = min(best, float(np.linalg.norm(q[0] - q[1])))
    return best


def test_vehicles_that_roll_into_their_turns_are_kept_apart_when_the_filter_knows_it() -> None:
    """24 seeded encounters of two fixed wings 70-110 m apart, pointed roughly at each other,
    each in a turn of its own and at a speed of its own when the filter takes over: told how
    they answer (a 0.5 s turn lag, 1 m/s/s), it keeps every pair the safety distance apart;
    predicting every manoeuvre flown from now, it loses it in some."""
    rng = np.random.default_rng(1)
    told, untold = [], []
    for _ in range(24):
        d, b = rng.uniform(70.0, 110.0), rng.uniform(-math.pi, math.pi)
        q = np.array([[0.0, 0.0], [d * math.cos(b), d * math.sin(b)]])
        psi = np.array([b + rng.uniform(-0.6, 0.6), b + math.pi + rng.uniform(-0.6, 0.6)])
        w, v = rng.uniform(-0.3, 0.3, 2), rng.uniform(10.0, 18.0, 2)
        told.append(_fly_lagged(q, psi, v, w, True))
        untold.append(_fly_lagged(q, psi, v, w, False))
    assert min(told) >= SAFETY_M, min(told)
    assert sum(x < SAFETY_M for x in untold) >= 3, sorted(untold)[:5]


def test_a_vehicle_off_its_plan_is_judged_by_its_commands() -> None:
    """A plan that keeps two vehicles 30 m apart on parallel lines, while they fly at each other
    (a start, a turn they are late into): their velocities are not the plan's, so the filter
    predicts them by their commands and acts."""
    q = np.array([[0.0, 0.0], [60.0, 30.0]])
    psi = np.array([math.atan2(30.0, 60.0), math.atan2(-30.0, -60.0)])
    v, w = np.full(2, 14.0), np.zeros(2)
    tau = guard_times(SAFETY_M, LAW)
    parallel = (
        q[:, None, :]
        + np.stack([14.0 * tau, np.zeros_like(tau)], axis=-1)[None] * np.array([1.0, -1.0])[:, None, None]
    )
    parallel[1] = q[1] + np.stack([-14.0 * tau, np.zeros_like(tau)], axis=-1)
    assert avoid(q, psi, v, w, SAFETY_M, LAW, predicted_m=parallel)[2].any()


def test_a_lost_arduplanes_candidate_set_points_are_the_values_sent() -> None:
    """The rows a lost ArduPlane is predicted along are the course and airspeed targets as they
    were sent, not rounded to the step that tells them apart: encounter seed 10 rounded them to
    0.25 m/s, and 160 s on the truth lay 17-24 m from both rows, inside the 5 m margins of
    neither; a neighbour passed 0.28 m from it."""
    from gcs.live.traffic import _spread

    sent = np.array([13.37, 13.41, 14.02, 15.99])
    assert np.array_equal(_spread(sent, 0.25, 4), sent)
    assert np.array_equal(_spread(np.array([13.31, 13.30, 13.32]), 0.25, 4), [13.30])
    many = np.linspace(0.0, 1.0, 101)
    got = _spread(many, 0.01, 5)
    assert len(got) == 5 and got[0] == 0.0 and got[-1] == pytest.approx(1.0) and set(got) <= set(many)


def test_a_lost_velocity_vehicle_holds_its_heading_at_its_cruise() -> None:
    """A velocity autopilot that stops hearing its ground station flies its last command for
    ``command_ttl_s``, then holds its heading at its cruise (``hold_mps``) for
    ``failsafe_hold_s``, then loiters: 2 s at 11.5 m/s, not at c = 12 m/s below (the pool's
    vehicles cruise at ``(v_min + v_max) / 2`` unless told otherwise)."""
    from gcs.formation.lost import lost_vehicles

    def at(t: float, hold_mps: float | None) -> np.ndarray:
        tr = lost_vehicles(
            LAW, False, 0.5, 2.0, 0.0, np.zeros((1, 2)), np.zeros(1), np.array([14.0]), np.zeros(1),
            np.zeros(1), np.zeros(1), ("vehicle 1",), hold_mps=hold_mps,
        )  # fmt: skip
        return tr.positions(np.array([t]))[0][0, 0]

    assert at(2.5, 11.5) == pytest.approx([0.5 * 14.0 + 2.0 * 11.5, 0.0])
    assert at(2.5, None) == pytest.approx([0.5 * 14.0 + 2.0 * LAW.c_mps, 0.0])
