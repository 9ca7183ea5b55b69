"""Where the formation should be at time t while it flies a planned path.

The formation moves as one rigid body (paper Sec. 4.2, eq. 16): after assembly every agent
keeps its offset ``delta_i`` from the formation centre, and the centre travels along the
path at the desired speed ``c``. The reference gives the centre's pose, the desired
direction ``p(t)`` handed to the law (eq. 5), each agent's target point, and - beyond the
paper - an optional saturated path-tracking velocity that pulls each agent toward its
target so waypoint errors shrink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.errors import InputError, expected
from gcs.planning.dubins import Path


@dataclass(frozen=True)
class Reference:
    """A path flown by the formation centre at ``speed_mps``, starting at ``t0_s``."""

    path: Path
    speed_mps: float
    t0_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_mps) and self.speed_mps > 0):
            raise InputError(expected("speed_mps", "a positive finite speed", self.speed_mps))

    @property
    def duration_s(self) -> float:
        return self.path.length_m / self.speed_mps

    def arc_length_m(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Arc length of the reference at times ``t_s`` (clipped to the path)."""
        return np.clip((np.asarray(t_s, dtype=float) - self.t0_s) * self.speed_mps, 0.0, self.path.length_m)

    def pose(self, t_s: float) -> NDArray[np.float64]:
        """Centre pose ``(x_m, y_m, psi_rad)`` at time ``t_s``."""
        return self.path.pose_at(self.arc_length_m(t_s))[0]

    def direction(self, t_s: float) -> NDArray[np.float64]:
        """Unit desired direction ``p(t)`` (eq. 5): the path tangent at the reference point."""
        psi = self.pose(t_s)[2]
        return np.array([math.cos(psi), math.sin(psi)])

    def position_extended(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Centre position at ``t_s`` with the path extended straight (at ``speed_mps``) before
        its start and past its end; shape ``(..., 2)``. Differences of it are how far a rigidly
        translating formation moves between two instants."""
        t = np.asarray(t_s, dtype=float)
        s = (t - self.t0_s) * self.speed_mps
        inside = np.clip(s, 0.0, self.path.length_m)
        pose = self.path.pose_at(np.atleast_1d(inside))
        beyond = np.atleast_1d(s - inside)
        xy = pose[:, :2] + beyond[:, None] * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=-1)
        return xy.reshape(t.shape + (2,))

    def finished(self, t_s: float) -> bool:
        return (t_s - self.t0_s) * self.speed_mps >= self.path.length_m


def waypoints(path: Path, count: int) -> NDArray[np.float64]:
    """``count`` poses equally spaced in arc length, start and end included; shape (count, 3).

    The paper discretises Path 1 by six waypoints and Path 2 by nine (Tables 3-4).
    """
    if not isinstance(count, int) or count < 2:
        raise InputError(expected("count", "an integer >= 2", count))
    return path.pose_at(np.linspace(0.0, path.length_m, count))


@dataclass(frozen=True, eq=False)
class SampledPath:
    """A path sampled densely once, for fast nearest-point queries (path following)."""

    path: Path
    s_m: NDArray[np.float64]
    xy_m: NDArray[np.float64]
    psi_rad: NDArray[np.float64]
    curvature_per_m: NDArray[np.float64]

    @classmethod
    def of(cls, path: Path, spacing_m: float = 0.25) -> SampledPath:
        n = max(2, math.ceil(path.length_m / spacing_m) + 1)
        s = np.linspace(0.0, path.length_m, n)
        poses = path.pose_at(s)
        ends = np.cumsum([seg.length_m for seg in path.segments])
        idx = np.minimum(np.searchsorted(ends, s, side="left"), len(path.segments) - 1)
        kappa = np.array([seg.curvature_per_m for seg in path.segments])[idx]
        return cls(path, s, poses[:, :2], poses[:, 2], kappa)

    def project(
        self,
        points_m: NDArray[np.float64],
        s_prev_m: NDArray[np.float64],
        back_m: float = 20.0,
        ahead_m: float = 60.0,
    ) -> NDArray[np.float64]:
        """Arc length of the nearest path point to each point, searched in
        ``[s_prev - back_m, s_prev + ahead_m]`` so progress is local and never jumps across loops."""
        out = np.empty(len(points_m))
        ds = self.s_m[1] - self.s_m[0]
        for k, (pt, sp) in enumerate(zip(points_m, s_prev_m, strict=True)):
            lo = max(0, int((sp - back_m) / ds))
            hi = min(len(self.s_m), int((sp + ahead_m) / ds) + 2)
            d2 = np.sum((self.xy_m[lo:hi] - pt) ** 2, axis=1)
            out[k] = self.s_m[lo + int(np.argmin(d2))]
        return out

    def index(self, s_m: NDArray[np.float64]) -> NDArray[np.int64]:
        ds = self.s_m[1] - self.s_m[0]
        return np.clip(np.rint(np.asarray(s_m) / ds).astype(np.int64), 0, len(self.s_m) - 1)


class PathFollower:
    """Agents' progress along a path and their guidance directions (:func:`guidance_directions`),
    the one implementation the centralised mission and every distributed agent use. Progress
    is searched locally from where it was; on a new path it starts at the reference's point
    (guidance may be engaged anywhere along the path)."""

    def __init__(self) -> None:
        self._path: Path | None = None
        self._sampled: SampledPath | None = None
        self.s_m: NDArray[np.float64] | None = None  # each agent's arc length along the path

    def resume(self, path: Path, s_m: NDArray[np.float64]) -> None:
        """Go on along ``path`` from arc lengths ``s_m`` (one per agent) instead of starting at
        the reference's point."""
        self._path, self._sampled, self.s_m = path, SampledPath.of(path), np.array(s_m, dtype=float)

    def directions(
        self, ref: Reference, t_s: float, centres_m: NDArray[np.float64], c_mps: float, lookahead_m: float
    ) -> NDArray[np.float64]:
        """Desired directions ``(k, 2)`` for agents whose virtual centres are ``centres_m``."""
        centres = np.asarray(centres_m, dtype=float).reshape(-1, 2)
        if (
            self._path is not ref.path
            or self._sampled is None
            or self.s_m is None
            or len(self.s_m) != len(centres)
        ):
            self._path, self._sampled = ref.path, SampledPath.of(ref.path)
            self.s_m = np.full(len(centres), float(ref.arc_length_m(t_s)))
        self.s_m = self._sampled.project(centres, self.s_m)
        return guidance_directions(self._sampled, centres, self.s_m, c_mps, lookahead_m)


def guidance_directions(
    sampled: SampledPath,
    centres_m: NDArray[np.float64],
    s_m: NDArray[np.float64],
    c_mps: float,
    lookahead_m: float,
) -> NDArray[np.float64]:
    """Per-agent desired directions ``p_i`` that hold each agent's virtual centre on the path.

    Beyond the paper. With a direction-only reference the law's heading loop
    (``omega = c h_p^T p``, eq. 21) settles ``asin(v kappa / c)`` behind the tangent on an
    arc, so the formation drifts outward by about ``v T asin(kappa)`` per arc (metres on the
    paper's 90 m arcs). Each ``p_i`` is the tangent at the agent's own nearest path point,
    rotated by that lead angle (curvature feed-forward) and by a line-of-sight correction
    ``atan(-e_ct / lookahead_m)`` of its signed cross-track error. ``centres_m`` are the agents'
    positions minus their formation offsets, so each agent needs only its own state.
    """
    k = sampled.index(s_m)
    psi = sampled.psi_rad[k]
    tx, ty = np.cos(psi), np.sin(psi)
    d = centres_m - sampled.xy_m[k]
    e_ct = -ty * d[:, 0] + tx * d[:, 1]  # left of the path positive
    lead = np.arcsin(np.clip(sampled.curvature_per_m[k], -1.0, 1.0))  # law's heading gain: 1 rad per m/s
    ang = psi + lead + np.arctan2(-e_ct, lookahead_m)
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)
