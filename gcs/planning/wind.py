"""Flying through a steady wind, for vehicles whose speed limits are airspeeds (pure): the
ground speeds they reach on a course, the turn radius they fly on every course, and the cruise
that keeps them speed authority.

The planar frame is the paper's; a wind is the air's velocity over the ground.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from gcs.formation.law import LawParams

KEEP_FULL_WIND_MPS = 2.0  # the cruise's speed authority is kept in full from this wind up
WIND_CALM_MPS = 0.5  # a wind estimate below this is still air (the planner does not chase noise)


def wind_radius_m(
    radius_m: float, c_mps: float, v_min_mps: float, wind_mps: float, speed_mps: float | None = None
) -> float:
    """The turn radius over the ground that a formation at ``c`` can fly on every course in a
    steady wind, from the radius ``radius_m`` it flies in still air. Downwind a vehicle goes
    at least ``V = max(speed, v_min + wind)`` over the ground (``speed``: the formation's ground
    speed on the path, default ``c``) with the airspeed ``V - wind``, and a circle of radius R
    there turns its heading at ``V^2 / (R (V - wind))``; that rate may be at most the still-air
    one, ``c / radius_m``. (A turn at the heading-rate limit in wind is a trochoid over the
    ground; this is the circle every such turn contains.)"""
    if wind_mps <= 0:
        return radius_m
    v = max(c_mps if speed_mps is None else speed_mps, v_min_mps + wind_mps)
    return max(radius_m, radius_m * v * v / ((v - wind_mps) * c_mps))


def path_speed_in_wind(
    law: LawParams, wind_mps: float, airspeeds_mps: tuple[float, float] | None = None
) -> float:
    """The ground speed a formation of vehicles flying airspeeds in ``airspeeds_mps`` (default
    the law's limits) holds on every course of a path in a steady wind of ``wind_mps``: ``c``,
    moved inside ``[a_lo + wind, a_hi - wind]`` (the ground speeds reachable on every course)
    by the speed authority ``keep`` of :func:`cruise_in_wind`; the middle of a window the wind
    closes. Downwind an airspeed of ``a_lo`` is ``a_lo + wind`` over the ground: a path timed at
    a slower ``c`` is one the vehicles run ahead of on every downwind leg."""
    a_lo, a_hi = (law.v_min_mps, law.v_max_mps) if airspeeds_mps is None else airspeeds_mps
    w = max(0.0, float(wind_mps))
    if w == 0.0:
        return law.c_mps
    lo, hi = a_lo + w, a_hi - w
    if lo >= hi:
        return 0.5 * (lo + hi)
    keep = min(law.u_max_mps, 0.25 * (hi - lo)) * min(1.0, w / KEEP_FULL_WIND_MPS)
    return min(max(law.c_mps, lo + keep), hi - keep)


def cruise_in_wind(
    law: LawParams,
    p: NDArray[np.float64],
    wind_xy_mps: NDArray[np.float64],
    airspeeds_mps: tuple[float, float] | None = None,
) -> float:
    """The cruise ground speed for vehicles flying airspeeds in ``airspeeds_mps`` (default the
    law's limits; an ArduPlane's ``AIRSPEED_MIN..MAX``), along the unit direction ``p`` in a
    steady wind (planar, m/s): at least ``keep`` above the slowest
    ground speed reachable along ``p`` and below the fastest, where ``keep`` is the smaller of
    ``u_max`` and a quarter of their width, scaled in from zero at still air to full at
    ``KEEP_FULL_WIND_MPS``. Downwind an airspeed of ``v_min`` can be faster than ``c`` over the
    ground: every vehicle would sit at its lower limit, and the law could slow none."""
    w = np.asarray(wind_xy_mps, dtype=float)
    speed = math.hypot(w[0], w[1])
    along = float(w @ np.asarray(p, dtype=float))
    cross2 = max(speed * speed - along * along, 0.0)
    a_lo, a_hi = (law.v_min_mps, law.v_max_mps) if airspeeds_mps is None else airspeeds_mps
    if speed == 0.0 or cross2 >= a_hi**2:
        return law.c_mps
    lo = along + math.sqrt(max(a_lo**2 - cross2, 0.0))
    hi = along + math.sqrt(a_hi**2 - cross2)
    keep = min(law.u_max_mps, 0.25 * (hi - lo)) * min(1.0, speed / KEEP_FULL_WIND_MPS)
    return min(max(law.c_mps, lo + keep), hi - keep)


WINDOW_KEPT = 0.25  # in a strong wind the legs still keep this share of the still-air speed window


def ground_speed_window(
    v_min_mps: float, v_max_mps: float, c_mps: float, wind_mps: float
) -> tuple[float, float]:
    """The ground speeds a vehicle whose speed limits are airspeeds reaches on every course in a
    wind of ``wind_mps``: ``[v_min + w, v_max - w]``, holding ``c``. A wind that would leave
    less than ``WINDOW_KEPT`` of the window is taken as that much less (the legs need a speed
    window to be timed at all; a vehicle then meets its schedule only on its better courses).
    The turns need no change: a steady wind adds no acceleration, so a path within
    ``v_max - w`` and ``omega_max`` asks no more bank than ``v_max`` and ``omega_max`` do."""
    width = v_max_mps - v_min_mps
    w = min(max(0.0, float(wind_mps)), 0.5 * (1.0 - WINDOW_KEPT) * width)
    lo, hi = v_min_mps + w, v_max_mps - w
    if c_mps < lo:
        return c_mps, c_mps + hi - lo
    if c_mps > hi:
        return c_mps - (hi - lo), c_mps
    return lo, hi
