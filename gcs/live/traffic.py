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
from gcs.link.vehicle import VehicleLink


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
        x, y, crs, spd, w, age = (np.asarray(a, dtype=float)[lost] for a in motion)
        who = np.flatnonzero(lost)
        wind = np.array([wind_of(links[k], now_s, speedup) for k in who]).reshape(-1, 2)
        out.append(
            lost_vehicles(
                cfg.law,
                flies_straight(cfg.live.lost_model, profile),
                cfg.live.command_ttl_s,
                cfg.live.failsafe_hold_s,
                cfg.live.failsafe_loiter_radius_m,
                np.column_stack([x, y]),
                crs,
                spd,
                w,
                age,
                since_command_s[lost],
                tuple(f"vehicle {k + 1}" for k in who),
                wind[:, ::-1],  # (north, east) -> planar (east, north)
                None if pos_sigma_m is None else np.asarray(pos_sigma_m)[lost],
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
