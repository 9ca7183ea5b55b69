"""Fences over the MAVLink mission protocol (MAV_MISSION_TYPE_FENCE): the pool's vehicles store
one as the protocol and ArduPilot's fence loader say, with pymavlink as the ground station (as
QGroundControl or MAVProxy upload one); the bridge reads the vehicles' fence at connect and
plans round its exclusion areas, or writes its obstacles as their fence."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.fence import FenceItem, fence_items, fence_obstacles, to_global, to_planar
from gcs.planning.obstacles import Obstacle
from gcs.planning.polygons import PolygonObstacle

pytestmark = pytest.mark.deterministic

ROOT = Path(__file__).resolve().parents[1]
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
POLY = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION


def _of(msgs: list, name: str) -> list:
    return [m for m in msgs if m.get_type() == name]


def _upload(ctl, gcs, items: list[tuple[int, float, int, int]], frame: int = mavlink.MAV_FRAME_GLOBAL_INT):
    """Upload ``items`` (command, param1, lat_e7, lon_e7) as the protocol says: the count, then
    each item the vehicle asks for; returns the vehicle's MISSION_ACK."""
    gcs.mav.mission_count_send(1, 1, len(items), FENCE)
    for _ in range(len(items) + 2):
        ctl.step(1)
        got = gcs.drain()
        acks = _of(got, "MISSION_ACK")
        if acks:
            return acks[-1]
        for r in _of(got, "MISSION_REQUEST_INT"):
            assert r.mission_type == FENCE and r.target_system == 255
            cmd, p1, lat, lon = items[r.seq]
            gcs.mav.mission_item_int_send(1, 1, r.seq, frame, cmd, 0, 1, p1, 0, 0, 0, lat, lon, 0.0, FENCE)
    raise AssertionError("no MISSION_ACK")


def _download(ctl, gcs) -> list[tuple[int, float, int, int]]:
    gcs.mav.mission_request_list_send(1, 1, FENCE)
    ctl.step(1)
    (count,) = _of(gcs.drain(), "MISSION_COUNT")
    assert count.mission_type == FENCE
    out = []
    for seq in range(count.count):
        gcs.mav.mission_request_int_send(1, 1, seq, FENCE)
        ctl.step(1)
        (it,) = _of(gcs.drain(), "MISSION_ITEM_INT")
        assert it.seq == seq and it.mission_type == FENCE
        out.append((it.command, it.param1, it.x, it.y))
    gcs.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, FENCE)
    return out


SQUARE = [
    (POLY, 4.0, -353630000 + d1, 1491650000 + d2) for d1, d2 in ((0, 0), (0, 9000), (9000, 9000), (9000, 0))
]
DISC = [(CIRCLE, 35.0, -353600000, 1491700000)]


def test_a_fence_uploaded_as_the_protocol_says_is_stored_and_read_back(one) -> None:
    _, ctl, gcs = one
    ack = _upload(ctl, gcs, SQUARE + DISC)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == FENCE
    assert _download(ctl, gcs) == [(c, float(p), la, lo) for c, p, la, lo in SQUARE + DISC]
    c = ctl.state(1)["counters"]
    assert c["mission_uploads"] == 1 and c["mission_list_requests"] == 1 and c["mission_acks"] == 1
    # the plan (type 0) is a store of its own: still empty
    gcs.mav.mission_request_list_send(1, 1, 0)
    ctl.step(1)
    assert _of(gcs.drain(), "MISSION_COUNT")[0].count == 0
    gcs.mav.mission_clear_all_send(1, 1, FENCE)
    ctl.step(1)
    assert _of(gcs.drain(), "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert _download(ctl, gcs) == []


@pytest.mark.parametrize(
    ("items", "frame", "result"),
    [
        # a polygon's vertices each carry its vertex count: 3 of a 4-vertex polygon
        (SQUARE[:3], mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_MISSION_INVALID_PARAM1),
        (
            [(POLY, 2.0, 0, 0), (POLY, 2.0, 1, 1)],
            mavlink.MAV_FRAME_GLOBAL_INT,
            mavlink.MAV_MISSION_INVALID_PARAM1,
        ),
        ([(CIRCLE, 0.0, 0, 0)], mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_MISSION_INVALID_PARAM1),
        (
            [(mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, 0, 0)],
            mavlink.MAV_FRAME_GLOBAL_INT,
            mavlink.MAV_MISSION_UNSUPPORTED,
        ),
        (DISC, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
    ],
    ids=["vertices-missing", "two-vertices", "zero-radius", "waypoint", "local-frame"],
)
def test_a_fence_that_breaks_the_rules_is_refused_and_the_stored_one_kept(one, items, frame, result) -> None:
    _, ctl, gcs = one
    assert _upload(ctl, gcs, DISC).type == mavlink.MAV_MISSION_ACCEPTED
    assert _upload(ctl, gcs, items, frame).type == result
    assert _download(ctl, gcs) == [(c, float(p), la, lo) for c, p, la, lo in DISC]


def test_fence_items_and_obstacles_convert_both_ways() -> None:
    origin = (-35.363261, 149.165230)
    assert to_planar(*to_global(120.0, -45.0, origin), origin) == pytest.approx((120.0, -45.0), abs=0.02)
    obs = [
        PolygonObstacle(((0.0, 0.0), (50.0, 0.0), (50.0, 80.0), (0.0, 80.0))),
        Obstacle(200.0, -30.0, 25.0),
    ]
    items = fence_items(obs, origin)
    assert [i.command for i in items] == [POLY] * 4 + [CIRCLE] and items[0].param1 == 4.0
    back, skipped = fence_obstacles([FenceItem(INCLUSION, 3.0, 0, 0)] * 3 + items, origin)
    assert skipped == 3  # an inclusion polygon is not an obstacle
    assert isinstance(back[0], PolygonObstacle) and isinstance(back[1], Obstacle)
    assert back[0].vertices == pytest.approx(obs[0].vertices, abs=0.02)
    assert (back[1].x_m, back[1].y_m, back[1].radius_m) == pytest.approx((200.0, -30.0, 25.0), abs=0.02)


def test_the_bridge_plans_round_the_fence_its_vehicles_hold(tmp_path: Path) -> None:
    """A fence on every vehicle (written by the bridge's own mission client, as QGroundControl
    would write it), none in the scenario: at arm the bridge reads it, says so, and the path
    it plans goes round it."""
    import tomli_w

    from gcs.fleet import Fleet
    from gcs.link.fence import transfer_all

    doc = tomllib.loads((ROOT / "configs" / "sweeps" / "lattice-chaotic.toml").read_text())
    doc["path"] = {"start": [0.0, 0.0, 0.0], "goal": [1300.0, 0.0, 0.0], "radius_m": 150.0}
    p = tmp_path / "fenced.toml"
    p.write_text(tomli_w.dumps(doc))
    wall = PolygonObstacle(((600.0, -150.0), (650.0, -150.0), (650.0, 250.0), (600.0, 250.0)))
    with Fleet.connect(p, sim=True, lockstep=True, out_dir=tmp_path / "run") as fleet:
        sup = fleet.supervisor
        assert sup.mission.nominal_plan.method == "direct"
        lks = sup.by_agent
        sup.links.wait(lambda: all(math.isfinite(lk.tel.origin_lat_deg) for lk in lks), 5.0)
        uploads = [fence_items([wall], (lk.tel.origin_lat_deg, lk.tel.origin_lon_deg)) for lk in lks]
        ts = transfer_all(lks, sup.links.wait, uploads, 0.5, 3)
        assert [t.result for t in ts] == [mavlink.MAV_MISSION_ACCEPTED] * len(lks)
        fleet.arm()
        events = [e for _, e in sup.stats.events]
        assert "fence: 1 exclusion areas read from the vehicles' fences, planned round" in events, events
        assert len(fleet.cfg.obstacles) == 1
        plan = sup.mission.nominal_plan
        assert plan.method == "roadmap" and plan.clearance_m >= 0.0


def test_the_bridge_writes_its_obstacles_as_every_vehicles_fence(tmp_path: Path) -> None:
    import tomli_w

    from gcs.fleet import Fleet
    from gcs.link.fence import transfer_all

    doc = tomllib.loads((ROOT / "configs" / "sweeps" / "lattice-chaotic.toml").read_text())
    doc["path"] = {"start": [0.0, 0.0, 0.0], "goal": [1300.0, 0.0, 0.0], "radius_m": 150.0}
    doc["obstacles"] = [
        {"polygon_m": [[600, -150], [650, -150], [650, 250], [600, 250]]},
        {"centre_m": [900.0, -200.0], "radius_m": 40.0},
    ]
    doc["live"] = {"fence": "write"}
    p = tmp_path / "writes.toml"
    p.write_text(tomli_w.dumps(doc))
    with Fleet.connect(p, sim=True, lockstep=True, out_dir=tmp_path / "run") as fleet:
        fleet.arm()
        sup = fleet.supervisor
        events = [e for _, e in sup.stats.events]
        assert f"fence: 2 obstacles written to {len(sup.by_agent)} vehicles' fences" in events, events
        ts = transfer_all(sup.by_agent, sup.links.wait, None, 0.5, 3)
        for t in ts:
            assert t.result == mavlink.MAV_MISSION_ACCEPTED
            back, skipped = fence_obstacles(
                t.received, (t.link.tel.origin_lat_deg, t.link.tel.origin_lon_deg)
            )
            assert skipped == 0 and len(back) == 2
            assert back[0].vertices == pytest.approx(fleet.cfg.obstacles[0].vertices, abs=0.02)
            assert back[1].radius_m == pytest.approx(40.0)
