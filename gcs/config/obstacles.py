"""The scenario's ``[[obstacles]]``: circles (``centre_m``, ``radius_m``) and polygons, convex
or not (``polygon_m = [[x, y], ...]``), each checked here with the key that is wrong."""

from __future__ import annotations

import math
from typing import Any

from gcs.errors import ConfigError, InputError, describe, expected
from gcs.planning.obstacles import AnyObstacle, Obstacle
from gcs.planning.polygons import PolygonObstacle

CIRCLE_KEYS = ("centre_m", "radius_m")
POLYGON_KEYS = ("polygon_m",)


def _number(x: Any) -> bool:
    return not isinstance(x, bool) and isinstance(x, int | float) and math.isfinite(float(x))


def parse_obstacle(raw: Any, key: str) -> AnyObstacle:
    """One ``[[obstacles]]`` table: a circle or a polygon."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{key}: expected a table, got {describe(raw)}")
    unknown = sorted(set(raw) - set(CIRCLE_KEYS) - set(POLYGON_KEYS))
    if unknown:
        raise ConfigError(
            f"{key}.{unknown[0]}: expected one of the known keys ({', '.join(CIRCLE_KEYS + POLYGON_KEYS)}), "
            "got an unknown key"
        )
    if "polygon_m" in raw:
        if set(raw) & set(CIRCLE_KEYS):
            raise ConfigError(
                f"{key}: expected a circle (centre_m, radius_m) or a polygon (polygon_m), got both"
            )
        pts = raw["polygon_m"]
        if not isinstance(pts, list) or len(pts) < 3:
            raise ConfigError(expected(f"{key}.polygon_m", "a list of at least 3 [x, y] vertices", pts))
        for k, p in enumerate(pts):
            if not isinstance(p, list) or len(p) != 2 or not all(_number(x) for x in p):
                raise ConfigError(expected(f"{key}.polygon_m[{k}]", "[x, y], two finite numbers", p))
        try:
            return PolygonObstacle(tuple((float(p[0]), float(p[1])) for p in pts))
        except InputError as e:
            raise ConfigError(str(e).replace("obstacle.polygon_m", f"{key}.polygon_m")) from None
    missing = [k for k in CIRCLE_KEYS if k not in raw]
    if missing:
        raise ConfigError(
            f"{key}.{missing[0]}: expected a value, got nothing (a circle needs centre_m and "
            "radius_m; a polygon, polygon_m)"
        )
    c, r = raw["centre_m"], raw["radius_m"]
    if not isinstance(c, list) or len(c) != 2 or not all(_number(x) for x in c):
        raise ConfigError(expected(f"{key}.centre_m", "a list of 2 numbers", c))
    if not _number(r) or float(r) <= 0.0:
        raise ConfigError(expected(f"{key}.radius_m", "a number > 0", r))
    return Obstacle(float(c[0]), float(c[1]), float(r))


def parse_obstacles(raw: Any) -> tuple[AnyObstacle, ...]:
    """Every ``[[obstacles]]`` table, in order."""
    if not isinstance(raw, list):
        raise ConfigError(f"obstacles: expected an array of tables ([[obstacles]]), got {describe(raw)}")
    return tuple(parse_obstacle(ob, f"obstacles[{k}]") for k, ob in enumerate(raw))
