"""What the mission's phases share (pure): their names, the command a tick gives, angles and
distance errors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

ASSEMBLE, PATH, DONE, RENDEZVOUS = "assemble", "path", "done", "rendezvous"
PHASES = (ASSEMBLE, PATH, DONE, RENDEZVOUS)  # recorded as indices: new phases go last


def wrap_rad(a: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Angle wrapped to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def distance_errors_m(
    formation_edges: NDArray[np.int64], d_star_m: NDArray[np.float64], q: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``e_ij = |q_j - q_i| - d*_ij`` per edge (paper Fig. 12a)."""
    return np.linalg.norm(q[formation_edges[:, 1]] - q[formation_edges[:, 0]], axis=1) - d_star_m


@dataclass(frozen=True)
class Command:
    """One tick's output: per-agent commands, the phase and the reference."""

    v_mps: NDArray[np.float64]
    omega_radps: NDArray[np.float64]
    phase: str
    p: NDArray[np.float64]  # desired direction (2,)
    ref_pose: NDArray[np.float64] | None  # formation-centre reference (x, y, psi) in the path phase
