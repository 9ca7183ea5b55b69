"""The only conversion between the paper's planar frame and MAVLink's ``LOCAL_NED``.

Paper: ``x`` east, ``y`` north, heading ``psi`` counter-clockwise from ``+x`` (east), turn
rate ``omega`` counter-clockwise positive. NED: ``x`` north, ``y`` east, ``yaw`` clockwise
from north, yaw rate clockwise positive. So ``x_paper = east``, ``y_paper = north``,
``psi = pi/2 - yaw``, ``omega = -yaw_rate``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

HALF_PI = np.pi / 2.0
COURSE_MIN_SPEED_MPS = 1.0  # below this ground speed the course is noise: the heading stands in


def ned_to_planar(
    north_m: ArrayLike, east_m: ArrayLike, yaw_rad: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(x_m, y_m, psi_rad)`` in the paper's frame from NED position and yaw."""
    return np.asarray(east_m, float), np.asarray(north_m, float), HALF_PI - np.asarray(yaw_rad, float)


def planar_to_ned(
    x_m: ArrayLike, y_m: ArrayLike, psi_rad: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(north_m, east_m, yaw_rad)`` from the paper's frame (inverse of :func:`ned_to_planar`)."""
    return np.asarray(y_m, float), np.asarray(x_m, float), HALF_PI - np.asarray(psi_rad, float)


def yaw_rate_to_omega(yaw_rate_radps: ArrayLike) -> NDArray[np.float64]:
    return -np.asarray(yaw_rate_radps, float)


def body_command(v_mps: float, omega_radps: float) -> tuple[float, float, float]:
    """``SET_POSITION_TARGET_LOCAL_NED`` BODY_NED fields ``(vx, vy, yaw_rate)`` for ``(v, omega)``."""
    return float(v_mps), 0.0, -float(omega_radps)
