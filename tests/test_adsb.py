"""ADSB_VEHICLE as the MAVLink spec defines it: refused without valid coordinates, placed in
the planar frame from the reporting vehicle's origin, carried on by its age; the pool's
traffic request refuses bad fields by name."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.adsb import ADSB_STALE_S, EARTH_RADIUS_M, AdsbTable, adsb_traffic
from sim.traffic import FLAGS, Intruder

pytestmark = pytest.mark.deterministic

LAT0, LON0 = -35.363261, 149.165230


def _msg(lat: float, lon: float, heading_cdeg: int, speed_cms: int, flags: int, tslc: int = 0):
    return mavlink.MAVLink_adsb_vehicle_message(
        0xA1B2C3,
        round(lat * 1e7),
        round(lon * 1e7),
        1,
        600000,
        heading_cdeg,
        speed_cms,
        0,
        b"INTRUDE",
        1,
        tslc,
        flags,
        1200,
    )


def test_a_report_is_placed_east_north_of_the_origin_and_carried_by_its_age() -> None:
    table = AdsbTable()
    lat = LAT0 + math.degrees(300.0 / EARTH_RADIUS_M)  # 300 m north
    lon = LON0 + math.degrees(-200.0 / (EARTH_RADIUS_M * math.cos(math.radians(LAT0))))  # 200 m west
    table.take(_msg(lat, lon, 9000, 2000, FLAGS, tslc=1), now_s=10.0)  # course 090: east, 20 m/s
    tr = adsb_traffic([(r, (LAT0, LON0)) for r in table.reports.values()], now_s=10.5, speedup=2.0)
    assert tr is not None and tr.ids == ("ICAO A1B2C3 INTRUDE",)
    age = 0.5 * 2.0 + 1.0  # heard 0.5 s ago at speed-up 2, and 1 s old when sent
    assert tr.q_m[0] == pytest.approx([-200.0 + 20.0 * age, 300.0], abs=0.05)  # planar (east, north)
    assert tr.psi_rad[0] == pytest.approx(0.0) and tr.v_mps[0] == pytest.approx(20.0)
    assert tr.margin_m[0] > 0.0
    assert adsb_traffic([(r, (LAT0, LON0)) for r in table.reports.values()], 10.0 + ADSB_STALE_S, 1.0) is None


def test_reports_without_coordinates_are_refused_and_without_velocity_stand_still() -> None:
    table = AdsbTable()
    table.take(_msg(LAT0, LON0, 9000, 2000, FLAGS & ~mavlink.ADSB_FLAGS_VALID_COORDS), 0.0)
    table.take(_msg(95.0, LON0, 9000, 2000, FLAGS), 0.0)
    assert table.reports == {} and table.refused == {"no_coords": 1, "bad_coords": 1}
    table.take(_msg(LAT0, LON0, 9000, 2000, FLAGS & ~mavlink.ADSB_FLAGS_VALID_VELOCITY), 0.0)
    assert table.reports[0xA1B2C3].speed_mps == 0.0


@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("icao", 0, "intruders[0].icao: expected a 24-bit ICAO address"),
        ("speed_mps", -1.0, "intruders[0].speed_mps: expected a number in [0, 600]"),
        ("north_m", float("nan"), "intruders[0].north_m: expected a number"),
        ("callsign", "TOOLONGNAME", "intruders[0].callsign: expected up to 8 ASCII characters"),
        ("colour", "red", "intruders[0].colour: expected one of"),
    ],
)
def test_the_pools_traffic_request_names_a_bad_field(field: str, value: object, says: str) -> None:
    good = {"icao": 1, "north_m": 0.0, "east_m": 0.0, "course_deg": 90.0, "speed_mps": 20.0}
    with pytest.raises(ValueError, match=says.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        Intruder.from_dict({**good, field: value}, 0.0, "intruders[0]")
    a = Intruder.from_dict(good, 5.0, "intruders[0]")
    assert a.at(7.0) == pytest.approx((0.0, 40.0))  # course 090: east
