"""What the centralised supervisor's safety filter keeps clear of besides the fleet it
commands: its vehicles that stopped flying the formation (:func:`gcs.formation.lost.lost_vehicles`)
and the aircraft its vehicles' ADS-B receivers report (:func:`gcs.link.adsb.adsb_traffic`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from gcs.config import ScenarioConfig
from gcs.formation.lost import flies_straight, lost_vehicles
from gcs.formation.safety import Traffic
from gcs.link.adsb import adsb_traffic
from gcs.link.commanding import wind_of
from gcs.link.setpoints import CHANGE_HEADING, CHANGE_SPEED
from gcs.link.vehicle import VehicleLink

HELD_SLACK_S = 0.2  # vehicle s: commands sent this long before the loop delay's start may be held
HELD_COURSES, HELD_SPEEDS = 24, 4  # a lost ArduPlane's candidate set-points, at most ...
COURSE_STEP_RAD, SPEED_STEP_MPS = 0.01, 0.25  # ... told apart this finely


def fleet_traffic(
    cfg: ScenarioConfig,
    profile: str,
    links: Sequence[VehicleLink],
    lost: NDArray[np.bool_],
    motion: tuple[NDArray[np.float64], ...],
    since_command_s: NDArray[np.float64],
    pos_sigma_m: NDArray[np.float64] | None,
    now_s: float,
    speedup: float,
) -> Traffic | None:
    """The lost vehicles (``lost`` (n,), from ``motion``: each vehicle's measured x, y, course,
    speed, turn rate and age) and the ADS-B traffic, carried to ``now_s``; None: neither."""
    out: list[Traffic] = []
    if lost.any():
        who = np.flatnonzero(lost)
        x, y, crs, spd, w, age = (np.asarray(a, dtype=float)[lost] for a in motion)
        since = np.asarray(since_command_s, dtype=float)[lost]
        sigma = np.zeros(len(who)) if pos_sigma_m is None else np.asarray(pos_sigma_m, dtype=float)[lost]
        wind = np.array([wind_of(links[k], now_s, speedup) for k in who]).reshape(-1, 2)
        straight = flies_straight(cfg.live.lost_model, profile)
        rep = np.ones(len(who), dtype=np.int64)
        held_v = spd
        if straight:  # ArduPlane flies on along a course and airspeed it was sent: a row each it may hold
            held = [
                _held_setpoints(links[k], speedup, float(crs[i]), float(spd[i])) for i, k in enumerate(who)
            ]
            rep = np.array([len(h[0]) for h in held])
            crs, held_v = np.concatenate([h[0] for h in held]), np.concatenate([h[1] for h in held])
            w = np.where(np.repeat([h[2] for h in held], rep), 0.0, np.repeat(w, rep))
        x, y, age, since, sigma, wind = (np.repeat(a, rep, axis=0) for a in (x, y, age, since, sigma, wind))
        spd = held_v if straight else spd
        out.append(
            lost_vehicles(
                cfg.law,
                straight,
                cfg.live.command_ttl_s,
                cfg.live.failsafe_hold_s,
                cfg.live.failsafe_loiter_radius_m,
                np.column_stack([x, y]),
                crs,
                spd,
                w,
                age,
                since,
                tuple(f"vehicle {k + 1}" for k in np.repeat(who, rep)),
                wind[:, ::-1],  # (north, east) -> planar (east, north)
                sigma,
                cfg.live.failsafe_hold_mps,
            )
        )
    heard = [
        (r, (lk.tel.origin_lat_deg, lk.tel.origin_lon_deg)) for lk in links for r in lk.adsb.reports.values()
    ]
    adsb = adsb_traffic(heard, now_s, speedup) if heard else None
    if adsb is not None:
        out.append(adsb)
    if not out:
        return None
    return out[0] if len(out) == 1 else out[0].plus(out[1])


def _held_setpoints(
    link: VehicleLink, speedup: float, course_rad: float, speed_mps: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """The planar courses and airspeeds an ArduPlane whose link went may hold, as rows: each
    course and airspeed target sent to it since its last telemetry less the loop delay and a
    little more (what was in flight may or may not have arrived) and the one before each, at
    most ``HELD_COURSES`` courses by ``HELD_SPEEDS`` speeds spread over their range; its measured
    course and speed where none was sent. The flag: a course target was known."""
    delay = link.loop_delay_s or 0.0
    since = link.tel.t_pos_s - delay - HELD_SLACK_S / speedup
    deg = link.setpoints.held_since(CHANGE_HEADING, since)
    crs = (
        _spread(np.pi / 2 - np.radians(deg), COURSE_STEP_RAD, HELD_COURSES) if deg else np.array([course_rad])
    )
    air = link.setpoints.held_since(CHANGE_SPEED, since)
    spd = _spread(np.asarray(air, dtype=float), SPEED_STEP_MPS, HELD_SPEEDS) if air else np.array([speed_mps])
    c, v = np.meshgrid(crs, spd, indexing="ij")
    return c.ravel(), v.ravel(), bool(deg)


def _spread(values: NDArray[np.float64], step: float, k: int) -> NDArray[np.float64]:
    """At most ``k`` of the distinct ``values`` (told apart to ``step``: the least of each
    group), the least and the greatest group included, each as it was sent (a course rounded to
    0.01 rad put a vehicle flying it for 160 s at 13 m/s 21 m aside)."""
    x = np.sort(np.asarray(values, dtype=float))
    _, first = np.unique(np.round(x / step), return_index=True)
    u = x[first]
    return u if len(u) <= k else u[np.round(np.linspace(0, len(u) - 1, k)).astype(int)]
