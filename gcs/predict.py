"""Carrying a measured planar state forward in time (pure).

Every place that forms relative positions (the centralised supervisor, each agent, the
distributed supervisor) predicts states from when the vehicle measured them to one common
instant with this function, so the same state gives the same prediction everywhere.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Iterator
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.formation.safety import speed_range_flown

MAX_PREDICT_S = 1.0  # never carry a state further than this (vehicle seconds)

C = TypeVar("C")


class CommandHistory(Generic[C]):
    """The commands sent, ``(t_s, v, omega)`` on the sender's local clock, oldest first, kept as
    far back as a replay can reach: ``2 * MAX_PREDICT_S`` of vehicle time plus one second of
    slack (the replay goes back ``MAX_PREDICT_S`` from a measurement up to ``MAX_PREDICT_S``
    old). ``C`` is a float (one agent) or an array (the fleet, NaN where none was sent)."""

    def __init__(self) -> None:
        self._q: deque[tuple[float, C, C]] = deque()

    def add(self, t_s: float, v_mps: C, omega_radps: C, speedup: float) -> None:
        """Record a command sent at ``t_s`` and forget those no replay reaches at ``speedup``
        (vehicle seconds per local second)."""
        self._q.append((t_s, v_mps, omega_radps))
        oldest = t_s - 2.0 * MAX_PREDICT_S / speedup - 1.0
        while self._q and self._q[0][0] < oldest:
            self._q.popleft()

    def __iter__(self) -> Iterator[tuple[float, C, C]]:
        return iter(self._q)

    def __reversed__(self) -> Iterator[tuple[float, C, C]]:
        return reversed(self._q)

    def __len__(self) -> int:
        return len(self._q)

    def flown_mps(
        self, now_s: float, v_meas_mps: float, v_min_mps: float, v_max_mps: float, speedup: float
    ) -> tuple[float, float]:
        """The speeds one vehicle (float commands) is seen to fly (``speed_range_flown``)."""
        t = np.array([h[0] for h in self._q])
        v = np.array([h[1] for h in self._q], dtype=float).reshape(-1, 1)
        lo, hi = speed_range_flown(t, v, now_s, np.array([v_meas_mps]), v_min_mps, v_max_mps, speedup)[0]
        return float(lo), float(hi)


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


def replay(
    x_m: ArrayLike,
    y_m: ArrayLike,
    course_rad: ArrayLike,
    psi_rad: ArrayLike,
    v_mps: ArrayLike,
    omega_radps: ArrayLike,
    t_s: ArrayLike,
    t_target_s: float,
    cmd_t_s: ArrayLike,
    cmd_v_mps: ArrayLike,
    cmd_omega_radps: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """States measured at ``t_s`` (one per vehicle) carried to ``t_target_s`` through the
    commands known to act in between (a Smith predictor): command ``k`` acts from
    ``cmd_t_s[k]`` (ascending) until the next one; before the first, and wherever a command
    is NaN, the measured speed and turn rate. The position moves along ``course_rad``, and
    ``course_rad`` and ``psi_rad`` turn alike. Times in vehicle seconds on one clock; at most
    ``MAX_PREDICT_S`` of the oldest part is replayed (a state older than that is carried from
    ``t_target_s - MAX_PREDICT_S``). Shapes: states ``(n,)``, ``cmd_t_s (K,)``, commands ``(K, n)``.
    Returns ``(x_m, y_m, psi_rad)``."""
    x = np.array(x_m, dtype=float)
    y = np.array(y_m, dtype=float)
    course = np.array(course_rad, dtype=float)
    psi = np.array(psi_rad, dtype=float)
    v0 = np.nan_to_num(np.asarray(v_mps, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    w0 = np.nan_to_num(np.asarray(omega_radps, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    t = np.nan_to_num(np.asarray(t_s, dtype=float), nan=t_target_s, posinf=t_target_s, neginf=-np.inf)
    ct = np.asarray(cmd_t_s, dtype=float).reshape(-1)
    cv = np.asarray(cmd_v_mps, dtype=float).reshape(len(ct), -1) if len(ct) else np.zeros((0, x.size))
    cw = np.asarray(cmd_omega_radps, dtype=float).reshape(len(ct), -1) if len(ct) else np.zeros((0, x.size))
    ahead = t > t_target_s  # stamped after the target: carry back at the measured rates
    if ahead.any():
        xa, ya, ca = carry(x, y, course, v0, w0, t_target_s - t)
        x, y = np.where(ahead, xa, x), np.where(ahead, ya, y)
        psi = np.where(ahead, psi + w0 * np.clip(t_target_s - t, -MAX_PREDICT_S, 0.0), psi)
        course = np.where(ahead, ca, course)
    t0 = np.maximum(np.minimum(t, t_target_s), t_target_s - MAX_PREDICT_S)
    starts = np.concatenate([[-np.inf], ct])
    ends = np.concatenate([ct, [np.inf]])
    # only the commands acting inside [min t0, t_target) matter: interval k ends at ct[k]
    # (skip those ending by the oldest start) and starts at ct[k - 1] (stop at the target)
    k_first = int(np.searchsorted(ct, float(t0.min()), side="right"))
    k_last = int(np.searchsorted(ct, t_target_s, side="left"))
    for k in range(k_first, k_last + 1):
        dt = np.clip(np.minimum(t_target_s, ends[k]) - np.maximum(t0, starts[k]), 0.0, None)
        if k == 0:
            v, w = v0, w0
        else:
            v = np.where(np.isfinite(cv[k - 1]), cv[k - 1], v0)
            w = np.where(np.isfinite(cw[k - 1]), cw[k - 1], w0)
        x, y, course_new = carry(x, y, course, v, w, dt)
        psi = psi + (course_new - course)
        course = course_new
    return x, y, psi


def replay_one(
    x_m: float,
    y_m: float,
    course_rad: float,
    psi_rad: float,
    v_mps: float,
    omega_radps: float,
    t_s: float,
    t_target_s: float,
    commands: list[tuple[float, float, float]],
) -> tuple[float, float, float]:
    """:func:`replay` for one vehicle in plain floats (an agent predicts only its own vehicle,
    twice a tick, where numpy's per-call cost was a third of its process's time): the same
    arcs, intervals and clipping; ``commands`` are ``(t_s, v_mps, omega_radps)``, ascending."""

    def clean(a: float) -> float:
        return a if math.isfinite(a) else 0.0

    def arc(x: float, y: float, c: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
        dt = min(max(dt, -MAX_PREDICT_S), MAX_PREDICT_S)
        v, w = clean(v), clean(w)
        dpsi = w * dt
        half = 0.5 * dpsi
        chord = v * dt if abs(dpsi) < 1e-9 else 2.0 * v / w * math.sin(half)
        return x + chord * math.cos(c + half), y + chord * math.sin(c + half), c + dpsi

    x, y, course, psi = float(x_m), float(y_m), float(course_rad), float(psi_rad)
    v0, w0 = clean(v_mps), clean(omega_radps)
    t = t_target_s if math.isnan(t_s) or t_s == math.inf else t_s
    if t > t_target_s:  # stamped after the target: carried back at the measured rates
        x, y, c_new = arc(x, y, course, v0, w0, t_target_s - t)
        psi += w0 * min(max(t_target_s - t, -MAX_PREDICT_S), 0.0)
        course = c_new
    t0 = max(min(t, t_target_s), t_target_s - MAX_PREDICT_S)
    ct = [c[0] for c in commands]
    k_first = bisect.bisect_right(ct, t0)
    k_last = bisect.bisect_left(ct, t_target_s)
    for k in range(k_first, k_last + 1):
        start = ct[k - 1] if k > 0 else -math.inf
        end = ct[k] if k < len(ct) else math.inf
        dt = max(min(t_target_s, end) - max(t0, start), 0.0)
        if k == 0:
            v, w = v0, w0
        else:
            cv, cw = commands[k - 1][1], commands[k - 1][2]
            v = cv if math.isfinite(cv) else v0
            w = cw if math.isfinite(cw) else w0
        x, y, c_new = arc(x, y, course, v, w, dt)
        psi += c_new - course
        course = c_new
    return x, y, psi
