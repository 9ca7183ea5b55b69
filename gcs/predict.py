"""Carrying a measured planar state forward in time (pure).

Every place that forms relative positions (the centralised supervisor, each agent, the
distributed supervisor) predicts states from when the vehicle measured them to one common
instant with this function, so the same state gives the same prediction everywhere.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

MAX_PREDICT_S = 0.5  # never carry a state further than this (vehicle seconds)


def carry(
    x_m: ArrayLike,
    y_m: ArrayLike,
    psi_rad: ArrayLike,
    v_mps: ArrayLike,
    omega_radps: ArrayLike,
    dt_s: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Position and heading after ``dt_s`` (clipped to ``[-MAX_PREDICT_S, MAX_PREDICT_S]``) at
    constant speed and turn rate: the exact unicycle arc (eq. 1), a straight line for
    ``omega = 0``. Non-finite speed or turn rate count as zero."""
    dt = np.clip(np.asarray(dt_s, dtype=float), -MAX_PREDICT_S, MAX_PREDICT_S)
    v = np.nan_to_num(np.asarray(v_mps, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    w = np.nan_to_num(np.asarray(omega_radps, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    psi = np.asarray(psi_rad, dtype=float)
    dpsi = w * dt
    small = np.abs(dpsi) < 1e-9
    w_safe = np.where(small, 1.0, w)
    # chord of the arc: v dt sinc(dpsi / 2) along psi + dpsi / 2
    half = 0.5 * dpsi
    chord = np.where(small, v * dt, 2.0 * v / w_safe * np.sin(half))
    x = np.asarray(x_m, dtype=float) + chord * np.cos(psi + half)
    y = np.asarray(y_m, dtype=float) + chord * np.sin(psi + half)
    return x, y, psi + dpsi
