"""Following a planned trajectory (pure; beyond the paper).

:func:`track` is the Kanayama tracking law: each vehicle follows its own moving reference
pose (feed-forward speed and turn rate of the planned path, feedback on the errors in its own
frame), within the vehicle limits. Keeping every pair apart is :mod:`gcs.formation.safety`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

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
