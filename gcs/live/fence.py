"""The vehicles' fences at connect (``[live] fence``): read, each exclusion area is planned
round with the scenario's ``[[obstacles]]``; written, the obstacles become every vehicle's
fence. What was read, written or refused is said as an event."""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from gcs.link.fence import fence_items, fence_obstacles, transfer_all
from gcs.planning.obstacles import AnyObstacle
from gcs.planning.polygons import PolygonObstacle

log = logging.getLogger(__name__)
SAME_M = 0.5  # obstacles this close, vertex by vertex (centre and radius), are one
ORIGIN_WAIT_S = 2.0  # how long to wait for each vehicle's planar origin (its GLOBAL_POSITION_INT)


def _same(a: AnyObstacle, b: AnyObstacle) -> bool:
    if isinstance(a, PolygonObstacle) != isinstance(b, PolygonObstacle):
        return False
    if isinstance(a, PolygonObstacle) and isinstance(b, PolygonObstacle):
        va, vb = a.vertices, b.vertices
        if va.shape != vb.shape:
            return False
        # the same ring, from any vertex
        return any(np.abs(np.roll(vb, k, axis=0) - va).max() <= SAME_M for k in range(len(vb)))
    return max(abs(a.x_m - b.x_m), abs(a.y_m - b.y_m), abs(a.radius_m - b.radius_m)) <= SAME_M  # type: ignore[union-attr]


def _placed(lk: Any) -> bool:
    """Whether the link knows its planar origin's latitude and longitude."""
    return math.isfinite(lk.tel.origin_lat_deg) and math.isfinite(lk.tel.origin_lon_deg)


def sync_fence(sup: Any) -> None:
    """Read or write every vehicle's fence (``sup``: a centralised supervisor after arming)."""
    mode = sup.cfg.live.fence
    if mode == "off":
        return
    lks = sup.by_agent
    sup.links.wait(lambda: all(_placed(lk) for lk in lks), ORIGIN_WAIT_S)
    placed = [lk for lk in lks if _placed(lk)]
    if len(placed) < len(lks):
        missing = sorted(lk.sysid for lk in lks if lk not in placed)
        sup.event(f"fence: vehicles {missing} report no position origin yet; their fences are not {mode}")
    live = sup.cfg.live
    timeout = live.ack_timeout_s / sup.speedup + 0.2
    if mode == "write":
        obstacles = sup.mission.cfg.obstacles
        uploads = [fence_items(obstacles, (lk.tel.origin_lat_deg, lk.tel.origin_lon_deg)) for lk in placed]
        ts = transfer_all(placed, sup.links.wait, uploads, timeout, live.ack_retries)
        refused = [
            f"{t.link.sysid} ({'no answer' if t.result is None else t.result})" for t in ts if t.result != 0
        ]
        sup.event(
            f"fence: {len(obstacles)} obstacles written to {len(ts) - len(refused)} vehicles' fences"
            + (f"; refused or not answered by {', '.join(refused)}" if refused else "")
        )
        return
    ts = transfer_all(placed, sup.links.wait, None, timeout, live.ack_retries)
    found: list[AnyObstacle] = []
    skipped, failed = 0, []
    for t in ts:
        if t.result != 0:
            failed.append(f"{t.link.sysid} ({'no answer' if t.result is None else t.result})")
            continue
        obs, n = fence_obstacles(t.received, (t.link.tel.origin_lat_deg, t.link.tel.origin_lon_deg))
        skipped += n
        found += [o for o in obs if not any(_same(o, f) for f in found)]
    new = [o for o in found if not any(_same(o, c) for c in sup.mission.cfg.obstacles)]
    path = sup.mission.cfg.path
    if new and (path is None or path.anchor == "translate"):
        sup.event(
            f"fence: {len(new)} exclusion areas read from the vehicles, not planned round: "
            + ("the scenario has no path" if path is None else "[path] anchor = 'translate' keeps its path")
        )
    elif new:
        sup.mission.add_obstacles(new)
        sup.cfg = sup.mission.cfg
        sup.event(f"fence: {len(new)} exclusion areas read from the vehicles' fences, planned round")
    if skipped or failed:
        sup.event(
            "fence: "
            + (f"{skipped} items (inclusion areas, return points) not planned round" if skipped else "")
            + ("; " if skipped and failed else "")
            + (f"not read from {', '.join(failed)}" if failed else "")
        )
