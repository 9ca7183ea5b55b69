"""Command profiles: the law's ground speed and turn rate, per vehicle, as the set-points an
autopilot takes. Pure functions of arrays; the links send what they return.

* ``velocity``: body velocity + yaw rate in ``SET_POSITION_TARGET_LOCAL_NED`` (ArduCopter's
  GUIDED, PX4's offboard mode, this project's ``velocity`` pool).
* ``arduplane-heading``: ArduPlane's ``MAV_CMD_GUIDED_CHANGE_SPEED`` (an airspeed) and
  ``MAV_CMD_GUIDED_CHANGE_HEADING`` (a course over ground a look-ahead of the turn rate ahead,
  with the acceleration limit ``V·omega_max``).
* ``arduplane-attitude``: ``GUIDED_CHANGE_SPEED`` and ``SET_ATTITUDE_TARGET`` roll, the
  coordinated bank ``atan(V_air·yaw_rate/g)``; pitch and throttle stay ArduPlane's (TECS).

For both ArduPlane profiles the ground speed the law asks for becomes the airspeed that gives it
along the course the vehicle is turning onto, in the estimated wind; every value stays inside
the vehicle's ``AIRSPEED_MIN..AIRSPEED_MAX`` and ``ROLL_LIMIT_DEG``.

ArduPlane's heading controller (``ArduPlane/mode_guided.cpp``) banks ``GUIDED_P`` (5000 cdeg
per radian) times the course error. Aiming the course ``T = V / (g·GUIDED_P)`` seconds of turn
ahead makes its bank the coordinated bank of the turn rate asked (small angles), so the
heading profile flies the law's turn rate, not a delayed one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_MPS2 = 9.80665
PROFILES = ("velocity", "arduplane-heading", "arduplane-attitude")
GUIDED_P_RAD_PER_RAD = math.radians(5000 / 100)  # ArduPlane's GUIDED_P default, as a bank per error
ACCEL_HEADROOM = 1.2  # the heading command's acceleration limit over V omega_max


@dataclass(frozen=True)
class PlaneLimits:
    """What the vehicle's parameters allow (read at connect)."""

    airspeed_min_mps: float
    airspeed_max_mps: float
    roll_limit_rad: float
    roll_tau_s: float = 0.5  # RLL2SRV_TCONST: how long the bank takes to follow its demand
    climb_max_mps: float = 5.0  # TECS_CLMB_MAX: TECS lets the speed demand rise g CLMB_MAX / 2V
    sink_min_mps: float = 2.0  # TECS_SINK_MIN: and fall g SINK_MIN / 2V

    def accel_mps2(self, v_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TECS's rate limits on the speed demand at airspeeds ``v_mps`` (``AP_TECS``
        ``_update_speed_demand``: half the energy rates, ``0.5 g CLMB_MAX / V`` up and
        ``0.5 g SINK_MIN / V`` down, ``V`` at least ``AIRSPEED_MIN``)."""
        v = np.maximum(
            np.nan_to_num(np.asarray(v_mps, dtype=float), nan=self.airspeed_min_mps), self.airspeed_min_mps
        )
        return 0.5 * G_MPS2 * self.climb_max_mps / v, 0.5 * G_MPS2 * self.sink_min_mps / v


@dataclass(frozen=True)
class PlaneSetpoints:
    """Per vehicle: airspeed, course over ground (rad, clockwise from north, [0, 2pi)),
    the heading command's acceleration limit, and the roll of the attitude profile."""

    airspeed_mps: np.ndarray
    course_rad: np.ndarray
    accel_limit_mps2: np.ndarray
    roll_rad: np.ndarray
    airspeed_clamped: np.ndarray  # bool: the wind asked for more (or less) than the envelope


def lookahead_s(speed_mps: np.ndarray) -> np.ndarray:
    """The course look-ahead that makes ArduPlane's heading loop (``GUIDED_P`` degrees of bank
    per radian of course error) bank ``atan(V omega / g)`` to first order."""
    return np.asarray(speed_mps) / (G_MPS2 * GUIDED_P_RAD_PER_RAD)


def airspeed_for(
    ground_speed_mps: np.ndarray, course_rad: np.ndarray, wind_n_mps: np.ndarray, wind_e_mps: np.ndarray
) -> np.ndarray:
    """The airspeed that flies ``ground_speed_mps`` along ``course_rad`` (NED, clockwise from
    north) in the wind: the air vector is the ground vector minus the wind's."""
    an = ground_speed_mps * np.cos(course_rad) - wind_n_mps
    ae = ground_speed_mps * np.sin(course_rad) - wind_e_mps
    return np.hypot(an, ae)


def ground_speed_range(
    course_rad: np.ndarray,
    wind_n_mps: np.ndarray,
    wind_e_mps: np.ndarray,
    airspeed_min_mps: float,
    airspeed_max_mps: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The ground speeds reachable along ``course_rad`` with an airspeed inside the envelope:
    the wind's component along the course plus the airspeed's, where the crosswind takes its
    share (``sqrt(V^2 - crosswind^2)``). Where even the maximum airspeed cannot hold the course
    against the crosswind, both are NaN."""
    along = wind_n_mps * np.cos(course_rad) + wind_e_mps * np.sin(course_rad)
    cross = -wind_n_mps * np.sin(course_rad) + wind_e_mps * np.cos(course_rad)
    c2 = cross * cross
    with np.errstate(invalid="ignore"):
        lo = along + np.sqrt(np.maximum(airspeed_min_mps**2 - c2, 0.0))
        hi = along + np.sqrt(airspeed_max_mps**2 - c2)
    bad = c2 > airspeed_max_mps**2
    return np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)


def arduplane_setpoints(
    v_mps: np.ndarray,
    yaw_rate_radps: np.ndarray,
    course_rad: np.ndarray,
    wind_n_mps: np.ndarray,
    wind_e_mps: np.ndarray,
    limits: PlaneLimits,
    omega_max_radps: float,
) -> PlaneSetpoints:
    """ArduPlane set-points for the law's ground speed and turn rate per vehicle, all in NED
    (``yaw_rate_radps`` clockwise positive: ``gcs.link.frames`` converts the law's omega).

    ``course_rad``: the present course over ground; the wind is the air's velocity. The law's
    turn rate is a rate of the course over ground: a steady wind adds no acceleration, so it
    needs the lateral acceleration ``V_ground omega`` whatever the airspeed. The look-ahead,
    the bank and the heading command's acceleration limit are all sized at the ground speed
    asked (sized at the airspeed, a turn downwind falls short by ``V_air / V_ground``)."""
    v = np.asarray(v_mps, dtype=float)
    w_ned = np.asarray(yaw_rate_radps, dtype=float)
    gs = np.maximum(v, 1.0)
    ahead = np.mod(course_rad + w_ned * lookahead_s(gs), 2 * math.pi)
    want = airspeed_for(v, ahead, wind_n_mps, wind_e_mps)
    air = np.clip(want, limits.airspeed_min_mps, limits.airspeed_max_mps)
    roll = np.clip(np.arctan(gs * w_ned / G_MPS2), -limits.roll_limit_rad, limits.roll_limit_rad)
    # the limit leaves headroom over the fastest turn the law asks, so it never clips one
    accel = np.maximum(ACCEL_HEADROOM * gs * omega_max_radps, 0.05)
    return PlaneSetpoints(
        air, ahead, accel, roll, (want < limits.airspeed_min_mps) | (want > limits.airspeed_max_mps)
    )
