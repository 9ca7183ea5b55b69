"""Following a planned trajectory, and keeping every pair apart (pure; beyond the paper).

:func:`track` is the Kanayama tracking law: each vehicle follows its own moving reference
pose (feed-forward speed and turn rate of the planned path, feedback on the errors in its own
frame), within the vehicle limits. :func:`repel` is the last-resort separation: for any
vehicle with another closer than the safety distance it blends in a turn away from the
intruder (and a speed change opening the gap), growing to the full limit at half the safety
distance; nobody closer than that, nothing changes.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.formation.law import LawParams


def _wrap(a: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def track(
    q: NDArray[np.float64],
    psi: NDArray[np.float64],
    ref_poses: NDArray[np.float64],
    v_ref_mps: NDArray[np.float64],
    omega_ref_radps: NDArray[np.float64],
    law: LawParams,
    k_along_per_s: float = 0.2,
    omega_n_radps: float = 0.15,
    zeta: float = 0.8,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Speed and turn rate that bring each vehicle ``(q, psi)`` onto its reference
    ``(x, y, psi)`` moving at ``v_ref``, ``omega_ref``: ``v = v_r cos e_psi + k_x e_x``,
    ``omega = omega_r + v_r (k_y e_y + k_psi sin e_psi)``, with ``k_y = (omega_n / v_r)^2`` and
    ``k_psi = 2 zeta omega_n / v_r`` (lateral error dynamics of natural frequency ``omega_n``)."""
    dx = ref_poses[:, 0] - q[:, 0]
    dy = ref_poses[:, 1] - q[:, 1]
    c, s = np.cos(psi), np.sin(psi)
    e_x = c * dx + s * dy
    e_y = -s * dx + c * dy
    e_psi = _wrap(ref_poses[:, 2] - psi)
    vr = np.maximum(v_ref_mps, 1e-3)
    k_y = (omega_n_radps / vr) ** 2
    k_psi = 2.0 * zeta * omega_n_radps / vr
    v = v_ref_mps * np.cos(e_psi) + k_along_per_s * e_x
    w = omega_ref_radps + vr * (k_y * e_y + k_psi * np.sin(e_psi))
    return (
        np.clip(v, law.v_min_mps, law.v_max_mps),
        np.clip(w, -law.omega_max_radps, law.omega_max_radps),
    )


def nearest(
    q: NDArray[np.float64], active: NDArray[np.bool_] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Distance to and index of each vehicle's nearest other (active) vehicle (inf, -1 if none)."""
    n = len(q)
    d_out = np.full(n, math.inf)
    j_out = np.full(n, -1, dtype=np.int64)
    sel = np.arange(n) if active is None else np.flatnonzero(active)
    if len(sel) < 2:
        return d_out, j_out
    d, idx = cKDTree(q[sel]).query(q[sel], k=2)
    d_out[sel] = d[:, 1]
    j_out[sel] = sel[idx[:, 1]]
    return d_out, j_out


def repel(
    q: NDArray[np.float64],
    psi: NDArray[np.float64],
    v_mps: NDArray[np.float64],
    omega_radps: NDArray[np.float64],
    safety_m: float,
    law: LawParams,
    active: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Commands with the separation term blended in for every vehicle whose nearest other is
    closer than ``safety_m``: weight 0 at ``safety_m``, 1 at half of it; away from the intruder
    at the full turn rate, slowest when it is ahead, fastest when behind. Returns the new
    speed, turn rate and which vehicles it changed."""
    d, j = nearest(q, active)
    close = (j >= 0) & (d < safety_m)
    if safety_m <= 0.0 or not close.any():
        return v_mps, omega_radps, close
    k = np.flatnonzero(close)
    rel = q[j[k]] - q[k]
    bearing = _wrap(np.arctan2(rel[:, 1], rel[:, 0]) - psi[k])  # intruder direction, + left
    side = np.where(np.abs(bearing) < 1e-6, np.where(k % 2 == 0, 1.0, -1.0), np.sign(bearing))
    w_away = -side * law.omega_max_radps
    v_away = np.where(np.cos(bearing) > 0.0, law.v_min_mps, law.v_max_mps)
    weight = np.clip((safety_m - d[k]) / (0.5 * safety_m), 0.0, 1.0)
    v = v_mps.copy()
    w = omega_radps.copy()
    v[k] = (1.0 - weight) * v_mps[k] + weight * v_away
    w[k] = (1.0 - weight) * omega_radps[k] + weight * w_away
    return v, w, close
