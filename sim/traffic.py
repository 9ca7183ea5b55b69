"""The pool's ``traffic`` fault: aircraft outside the fleet, each flying a straight line at
its speed, reported by a vehicle as ArduPilot forwards an ADS-B receiver's traffic: one
``ADSB_VEHICLE`` (MAVLink common, id 246) per intruder at ``ADSB_RATE_HZ``.

Fields as the MAVLink spec defines them: ``lat``/``lon`` in degE7, ``altitude`` in mm above
mean sea level (``ADSB_ALTITUDE_TYPE_GEOMETRIC``), ``heading`` the course over ground in
cdeg, ``hor_velocity`` cm/s, ``ver_velocity`` cm/s positive up, ``tslc`` the age of the
information in s, ``flags`` which fields are valid (and ``SIMULATED``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

ADSB_RATE_HZ = 2.0
EARTH_RADIUS_M = 6378137.0
FLAGS = (
    mavlink.ADSB_FLAGS_VALID_COORDS
    | mavlink.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink.ADSB_FLAGS_VALID_HEADING
    | mavlink.ADSB_FLAGS_VALID_VELOCITY
    | mavlink.ADSB_FLAGS_VALID_CALLSIGN
    | mavlink.ADSB_FLAGS_SIMULATED
)


@dataclass(frozen=True)
class Intruder:
    """One aircraft: where it is at simulated time ``t0_s`` (north/east of home, m; altitude
    above home, m), its course over ground (deg from north) and speed."""

    icao: int
    north_m: float
    east_m: float
    alt_m: float
    course_deg: float
    speed_mps: float
    t0_s: float
    callsign: str = ""

    def at(self, t_s: float) -> tuple[float, float]:
        """North and east of home at simulated time ``t_s``."""
        d = self.speed_mps * (t_s - self.t0_s)
        c = math.radians(self.course_deg)
        return self.north_m + d * math.cos(c), self.east_m + d * math.sin(c)

    @staticmethod
    def from_dict(d: Any, t_s: float, where: str) -> Intruder:
        """An intruder from a request (its position at ``t0_s``, default now ``t_s``); errors
        name the field, what was expected and what came."""
        if not isinstance(d, dict):
            raise ValueError(
                f"{where}: expected a table of icao, north_m, east_m, course_deg, speed_mps, got {d!r}"
            )
        known = {"icao", "north_m", "east_m", "alt_m", "course_deg", "speed_mps", "t0_s", "callsign"}
        extra = sorted(set(d) - known)
        if extra:
            raise ValueError(f"{where}.{extra[0]}: expected one of {', '.join(sorted(known))}")
        icao = d.get("icao")
        if isinstance(icao, bool) or not isinstance(icao, int) or not 0 < icao < 1 << 24:
            raise ValueError(f"{where}.icao: expected a 24-bit ICAO address (1..16777215), got {icao!r}")
        vals = {}
        for k, lo, hi, default in (
            ("north_m", -1e6, 1e6, None),
            ("east_m", -1e6, 1e6, None),
            ("alt_m", -1e4, 1e5, 0.0),
            ("course_deg", -360.0, 360.0, None),
            ("speed_mps", 0.0, 600.0, None),
            ("t0_s", -1e9, 1e9, t_s),
        ):
            v = d.get(k, default)
            ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi
            if not ok:
                raise ValueError(f"{where}.{k}: expected a number in [{lo:g}, {hi:g}], got {v!r}")
            vals[k] = float(v)
        sign = d.get("callsign", "")
        if not isinstance(sign, str) or len(sign) > 8 or not sign.isascii():
            raise ValueError(f"{where}.callsign: expected up to 8 ASCII characters, got {sign!r}")
        return Intruder(icao, callsign=sign, **vals)


def latlon(home: tuple[float, float, float], north_m: float, east_m: float) -> tuple[float, float]:
    """Latitude and longitude (deg) of a point north/east of ``home`` (flat earth)."""
    lat0, lon0, _ = home
    lat = lat0 + math.degrees(north_m / EARTH_RADIUS_M)
    return lat, lon0 + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))


def send_adsb(
    mav: mavlink.MAVLink, traffic: list[Intruder], t_s: float, home: tuple[float, float, float]
) -> None:
    """One ``ADSB_VEHICLE`` per intruder at simulated time ``t_s`` (home: lat, lon deg, alt m AMSL)."""
    for a in traffic:
        lat, lon = latlon(home, *a.at(t_s))
        mav.adsb_vehicle_send(
            a.icao,
            round(lat * 1e7),
            round(lon * 1e7),
            mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC,
            round((home[2] + a.alt_m) * 1000),
            round(a.course_deg * 100) % 36000,
            round(a.speed_mps * 100),
            0,
            a.callsign.encode(),
            mavlink.ADSB_EMITTER_TYPE_LIGHT,
            0,
            FLAGS,
            1200,
        )
