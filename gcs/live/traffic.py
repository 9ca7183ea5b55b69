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
from gcs.link.setpoints import CHANGE_HEADING
from gcs.link.vehicle import VehicleLink

HELD_SLACK_S = 0.2  # vehicle s: commands sent this long before the loop delay's start may be held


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
        if straight:  # ArduPlane flies on along a course target it was sent: a row for each it may hold
            held = [_held_courses(links[k], speedup) for k in who]
            rep = np.array([max(len(h), 1) for h in held])
            crs = np.concatenate([h if len(h) else crs[i : i + 1] for i, h in enumerate(held)])
            w = np.where(np.repeat([len(h) > 0 for h in held], rep), 0.0, np.repeat(w, rep))
        x, y, spd, age, since, sigma, wind = (
            np.repeat(a, rep, axis=0) for a in (x, y, spd, age, since, sigma, wind)
        )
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


def _held_courses(link: VehicleLink, speedup: float) -> NDArray[np.float64]:
    """The planar courses an ArduPlane whose link went may hold: each course target sent to it
    since its last telemetry less the loop delay and a control period or two (what was in flight
    may or may not have arrived), and the one before; empty when none was sent."""
    delay = link.loop_delay_s or 0.0
    since = link.tel.t_pos_s - delay - HELD_SLACK_S / speedup
    deg = link.setpoints.held_since(CHANGE_HEADING, since)
    return np.unique(np.round(np.pi / 2 - np.radians(deg), 3))  # distinct to the milliradian
