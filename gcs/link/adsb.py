"""Traffic from outside the fleet: ``ADSB_VEHICLE`` (MAVLink common, id 246) as a vehicle
forwards its ADS-B receiver's reports, kept per ICAO address and turned into the planar
frame (pure apart from the table).

Fields as the MAVLink spec defines them: ``lat``/``lon`` degE7, ``altitude`` mm, ``heading``
the course over ground in cdeg, ``hor_velocity`` cm/s, ``tslc`` the age of the information
in seconds, ``flags`` which fields are valid. A report without ``ADSB_FLAGS_VALID_COORDS`` is
refused (counted by reason); without a valid heading or velocity the aircraft is taken as
standing where it is, its margin growing with the report's age.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.formation.safety import Traffic, drift_margin_m

EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial, as the position conversions of the link
ADSB_STALE_S = 10.0  # a report older than this (vehicle s, its tslc included) is dropped


@dataclass(frozen=True)
class AdsbReport:
    icao: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # as reported (ASL)
    course_rad: float  # over ground, clockwise from north
    speed_mps: float
    t_heard_s: float  # local clock when heard
    tslc_s: float  # the report's own age when sent
    callsign: str


class AdsbTable:
    """The newest report of each aircraft a vehicle's link hears; refusals counted by reason."""

    def __init__(self) -> None:
        self.reports: dict[int, AdsbReport] = {}
        self.refused: Counter[str] = Counter()

    def take(self, m: mavlink.MAVLink_adsb_vehicle_message, now_s: float) -> None:
        flags = int(m.flags)
        if not flags & mavlink.ADSB_FLAGS_VALID_COORDS:
            self.refused["no_coords"] += 1
            return
        lat, lon = m.lat / 1e7, m.lon / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.refused["bad_coords"] += 1
            return
        moving = flags & mavlink.ADSB_FLAGS_VALID_HEADING and flags & mavlink.ADSB_FLAGS_VALID_VELOCITY
        sign = m.callsign if flags & mavlink.ADSB_FLAGS_VALID_CALLSIGN else ""
        self.reports[int(m.ICAO_address)] = AdsbReport(
            int(m.ICAO_address),
            lat,
            lon,
            m.altitude / 1e3,
            math.radians(m.heading / 100.0) if moving else 0.0,
            m.hor_velocity / 100.0 if moving else 0.0,
            now_s,
            float(m.tslc),
            sign.rstrip("\x00") if isinstance(sign, str) else "",
        )


def adsb_traffic(
    reports: Iterable[tuple[AdsbReport, tuple[float, float]]],
    now_s: float,
    speedup: float,
) -> Traffic | None:
    """The aircraft of ``reports`` (each with the lat/lon of its reporting vehicle's planar
    origin), newest per ICAO address, carried to ``now_s`` straight on at their speed; a
    margin of :func:`drift_margin_m` of each report's age. None: no fresh report."""
    best: dict[int, tuple[float, AdsbReport, tuple[float, float]]] = {}
    for r, origin in reports:
        age = (now_s - r.t_heard_s) * speedup + r.tslc_s
        if (
            age <= ADSB_STALE_S
            and all(map(math.isfinite, origin))
            and (r.icao not in best or age < best[r.icao][0])
        ):
            best[r.icao] = (age, r, origin)
    if not best:
        return None
    rows = list(best.values())
    age = np.array([a for a, _, _ in rows])
    xy = np.array(
        [
            (
                math.radians(r.lon_deg - o[1]) * EARTH_RADIUS_M * math.cos(math.radians(o[0])),  # east
                math.radians(r.lat_deg - o[0]) * EARTH_RADIUS_M,  # north
            )
            for _, r, o in rows
        ]
    )
    psi = np.array([math.pi / 2 - r.course_rad for _, r, _ in rows])  # planar: from east, counter-clockwise
    v = np.array([r.speed_mps for _, r, _ in rows])
    xy = xy + (v * age)[:, None] * np.column_stack([np.cos(psi), np.sin(psi)])
    ids = tuple(f"ICAO {r.icao:06X}" + (f" {r.callsign}" if r.callsign else "") for _, r, _ in rows)
    return Traffic(xy, psi, v, np.zeros(len(rows)), drift_margin_m(age), ids)
