"""A constant-turn-rate Kalman filter on each vehicle's planar state (pure, batched over vehicles).

State per vehicle, in the paper's planar frame: ``[x_m, y_m, course_rad, speed_mps,
omega_radps, wind_x_mps, wind_y_mps]``: position, course and speed over the ground, the
course's turn rate and the wind. The model is the exact constant-turn arc over the ground (a
CTRV model: the unicycle of the paper's eq. 1); speed and turn rate follow random walks driven
by white accelerations, the wind a slow random walk. The vehicle points its air velocity
``a = V h(course) - wind``: its heading is ``a``'s direction and, in a steady wind, its yaw rate
``V omega (a . h(course)) / |a|^2``, so in wind the heading and the course part as they do over
the ground (the crab), and the wind is learnt from the two.

Measurements are what a ground station reads of an ArduPilot vehicle: the position and the
ground velocity (``GLOBAL_POSITION_INT`` / ``LOCAL_POSITION_NED``), the heading and the yaw rate
(``ATTITUDE``) and, optionally, the airspeed (``VFR_HUD``). A NaN entry is a measurement not
taken. An extended Kalman filter fuses them; :func:`predict` and :func:`update` act on arrays of
rows, and :meth:`CtrvFilter.step` does both for samples stamped in vehicle seconds (a row
starts, or starts again after a gap, a reboot or an impossible jump, from its sample alone).
Nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.errors import InputError, expected

N_STATE = 7
N_MEAS = 7  # x, y, vx, vy, heading, yaw rate, airspeed
RESTART_GAP_S = 2.0  # a sample this much later than the last (vehicle s) starts the row again
GATE_SIGMAS = 30.0  # a position innovation beyond this many sigmas starts the row again
MOVING_MPS = 0.5  # below this ground speed the course is the heading (no velocity direction)
WIND_START_MPS = 5.0  # the wind's standard deviation per axis when a row starts
STEP_SIGMAS = 4.0  # a yaw-rate innovation beyond this many sigmas is a step in the turn rate


@dataclass(frozen=True)
class FilterNoise:
    """Standard deviations: the measurements' and the model's (per vehicle, all the same)."""

    pos_m: float = 0.5  # GPS horizontal position, per axis
    vel_mps: float = 0.1  # GPS ground velocity, per axis
    yaw_rad: float = math.radians(5.0)  # attitude heading (an aircraft's sideslip included)
    yaw_rate_radps: float = math.radians(1.0)  # gyro yaw rate
    airspeed_mps: float = 1.0  # VFR_HUD airspeed
    accel_mps2: float = 1.0  # along-track acceleration, white
    turn_accel_radps2: float = math.radians(30.0)  # turn-rate change, white (a bank entry)
    wind_mps: float = 0.05  # the wind's drift (m/s per root second, per axis)

    def __post_init__(self) -> None:
        for name in (
            "pos_m", "vel_mps", "yaw_rad", "yaw_rate_radps", "airspeed_mps", "accel_mps2",
            "turn_accel_radps2", "wind_mps",
        ):  # fmt: skip
            x = getattr(self, name)
            if not (math.isfinite(x) and x > 0):
                raise InputError(expected(name, "a standard deviation > 0", x))

    def r_diag(self) -> NDArray[np.float64]:
        p, v = self.pos_m**2, self.vel_mps**2
        return np.array([p, p, v, v, self.yaw_rad**2, self.yaw_rate_radps**2, self.airspeed_mps**2])


def wrap_pi(a: ArrayLike) -> NDArray[np.float64]:
    return np.mod(np.asarray(a, dtype=float) + math.pi, 2.0 * math.pi) - math.pi


def ctrv_move(s: NDArray[np.float64], dt_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """States ``s`` (n, 7) after ``dt_s`` (n,) on their constant-turn arcs over the ground."""
    x, y, c, v, w = s[:, 0], s[:, 1], s[:, 2], s[:, 3], s[:, 4]
    dc = w * dt_s
    half = 0.5 * dc
    small = np.abs(half) < 1e-9
    sinc = np.where(small, 1.0, np.sin(half) / np.where(small, 1.0, half))
    chord = v * dt_s * sinc
    out = s.copy()
    out[:, 0] = x + chord * np.cos(c + half)
    out[:, 1] = y + chord * np.sin(c + half)
    out[:, 2] = c + dc
    return out


def ctrv_jacobian(s: NDArray[np.float64], dt_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """d ctrv_move / d s, (n, 7, 7), in closed form (the arc's chord through ``sinc``, smooth
    through zero turn rate)."""
    n = s.shape[0]
    c, v, w = s[:, 2], s[:, 3], s[:, 4]
    half = 0.5 * w * dt_s
    small = np.abs(half) < 1e-4
    hs = np.where(small, 1.0, half)
    sinc = np.where(small, 1.0 - half * half / 6.0, np.sin(half) / hs)
    dsinc = np.where(small, -half / 3.0, (half * np.cos(half) - np.sin(half)) / (hs * hs))
    chord = v * dt_s * sinc
    ca, sa = np.cos(c + half), np.sin(c + half)
    dchord_dw = v * dt_s * dsinc * 0.5 * dt_s
    jac = np.zeros((n, N_STATE, N_STATE))
    jac[:, np.arange(N_STATE), np.arange(N_STATE)] = 1.0
    jac[:, 0, 2], jac[:, 1, 2] = -chord * sa, chord * ca
    jac[:, 0, 3], jac[:, 1, 3] = dt_s * sinc * ca, dt_s * sinc * sa
    jac[:, 0, 4] = dchord_dw * ca - chord * sa * 0.5 * dt_s
    jac[:, 1, 4] = dchord_dw * sa + chord * ca * 0.5 * dt_s
    jac[:, 2, 4] = dt_s
    return jac


def process_noise(
    s: NDArray[np.float64], dt_s: NDArray[np.float64], noise: FilterNoise
) -> NDArray[np.float64]:
    """Q (n, 7, 7): a piecewise-constant acceleration along the course and turn acceleration
    over each step, and the wind's random walk."""
    n = s.shape[0]
    c = s[:, 2]
    h2 = 0.5 * dt_s * dt_s
    ga = np.zeros((n, N_STATE))
    ga[:, 0], ga[:, 1], ga[:, 3] = h2 * np.cos(c), h2 * np.sin(c), dt_s
    gw = np.zeros((n, N_STATE))
    gw[:, 2], gw[:, 4] = h2, dt_s
    q = noise.accel_mps2**2 * ga[:, :, None] * ga[:, None, :]
    q += noise.turn_accel_radps2**2 * gw[:, :, None] * gw[:, None, :]
    q[:, 5, 5] += noise.wind_mps**2 * np.abs(dt_s)
    q[:, 6, 6] += noise.wind_mps**2 * np.abs(dt_s)
    return q


def air_velocity(s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The air velocity ``V h(course) - wind`` of each row (planar components)."""
    return s[:, 3] * np.cos(s[:, 2]) - s[:, 5], s[:, 3] * np.sin(s[:, 2]) - s[:, 6]


def measure(s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``h(s)`` (n, 7) and its Jacobian (n, 7, 7), in closed form."""
    n = s.shape[0]
    c, v, w, wx, wy = s[:, 2], s[:, 3], s[:, 4], s[:, 5], s[:, 6]
    cc, sc = np.cos(c), np.sin(c)
    ax, ay = v * cc - wx, v * sc - wy
    a2 = np.maximum(ax * ax + ay * ay, 1e-6)
    a1 = np.sqrt(a2)
    d = ax * cc + ay * sc  # the air velocity along the course: v - wind along it
    rate = v * w * d / a2
    z = np.stack([s[:, 0], s[:, 1], v * cc, v * sc, np.arctan2(ay, ax), rate, a1], axis=1)
    jac = np.zeros((n, N_MEAS, N_STATE))
    jac[:, 0, 0] = jac[:, 1, 1] = 1.0
    jac[:, 2, 2], jac[:, 2, 3] = -v * sc, cc
    jac[:, 3, 2], jac[:, 3, 3] = v * cc, sc
    # d(ax, ay) and d(d) by (c, v, wx, wy), one column each, all rows at once
    one, zero = np.ones(n), np.zeros(n)
    dax = np.stack([-v * sc, cc, -one, zero], axis=1)
    day = np.stack([v * cc, sc, zero, -one], axis=1)
    dd = np.stack([wx * sc - wy * cc, one, -cc, -sc], axis=1)
    ax1, ay1, a21 = ax[:, None], ay[:, None], a2[:, None]
    da2 = 2.0 * (ax1 * dax + ay1 * day)
    cols = [2, 3, 5, 6]
    jac[:, 4, cols] = (ax1 * day - ay1 * dax) / a21
    jac[:, 6, cols] = 0.5 * da2 / a1[:, None]
    dv = np.array([0.0, 1.0, 0.0, 0.0])
    jac[:, 5, cols] = (w[:, None] * (dv * d[:, None] + v[:, None] * dd) - rate[:, None] * da2) / a21
    jac[:, 5, 4] = v * d / a2
    return z, jac


def predict(
    s: NDArray[np.float64], p: NDArray[np.float64], dt_s: NDArray[np.float64], noise: FilterNoise
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The prior ``(s, P)`` ``dt_s`` later."""
    f = ctrv_jacobian(s, dt_s)
    return ctrv_move(s, dt_s), f @ p @ f.transpose(0, 2, 1) + process_noise(s, dt_s, noise)


def open_turn_steps(
    p: NDArray[np.float64],
    z: NDArray[np.float64],
    zh: NDArray[np.float64],
    hj: NDArray[np.float64],
    r_diag: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The prior covariance ``p`` with the turn rate's variance widened to cover a yaw-rate
    innovation of more than ``STEP_SIGMAS`` (``zh``, ``hj``: the prior's :func:`measure`): a
    commanded turn-rate step (a unicycle's, or a reversal) is a change of the turn rate, not
    of the wind the yaw rate also depends on."""
    y = z[:, 5] - zh[:, 5]
    h = hj[:, 5, :]
    var = np.einsum("ni,nij,nj->n", h, p, h) + r_diag[5]
    with np.errstate(invalid="ignore"):
        step = np.isfinite(y) & (y * y > STEP_SIGMAS**2 * var)
    if not step.any():
        return p
    dw = np.where(np.abs(h[:, 4]) > 1e-3, h[:, 4], 1.0)  # d(yaw rate) / d(turn rate)
    out = p.copy()
    out[step, 4, 4] += (y[step] / dw[step]) ** 2
    return out


def update(
    s: NDArray[np.float64], p: NDArray[np.float64], z: NDArray[np.float64], r_diag: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The posterior ``(s, P)`` after measurements ``z`` (n, 7) with variances ``r_diag`` (7,);
    NaN entries are not taken. Also returns each row's normalised position innovation
    (its Mahalanobis distance, NaN where no position was measured). A turn-rate step is
    taken into the turn rate first (:func:`open_turn_steps`)."""
    zh, hj = measure(s)
    p = open_turn_steps(p, z, zh, hj, r_diag)
    taken = np.isfinite(z)
    y = np.where(taken, z - zh, 0.0)
    y[:, 4] = np.where(taken[:, 4], wrap_pi(y[:, 4]), 0.0)
    rr = np.where(taken, r_diag, 1e12)
    hj = hj * taken[:, :, None]
    sm = hj @ p @ hj.transpose(0, 2, 1)
    sm[:, np.arange(N_MEAS), np.arange(N_MEAS)] += rr
    pht = p @ hj.transpose(0, 2, 1)
    k = pht @ np.linalg.inv(sm)
    s_new = s + (k @ y[:, :, None])[:, :, 0]
    p_new = p - k @ pht.transpose(0, 2, 1)
    # the position innovation's Mahalanobis distance, through the 2 x 2 inverse in closed form
    a, b, d = sm[:, 0, 0], sm[:, 0, 1], sm[:, 1, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        d2 = (d * y[:, 0] ** 2 - 2.0 * b * y[:, 0] * y[:, 1] + a * y[:, 1] ** 2) / (a * d - b * b)
    return s_new, 0.5 * (p_new + p_new.transpose(0, 2, 1)), np.where(taken[:, 0], np.sqrt(d2), np.nan)


class CtrvFilter:
    """The filter's state for ``n`` vehicles: ``s`` (n, 6), ``P`` (n, 6, 6) and the vehicle time
    of each row's estimate (NaN: not started). Counts restarts (after the first start)."""

    def __init__(self, n: int, noise: FilterNoise | None = None) -> None:
        self.n = n
        self.noise = noise or FilterNoise()
        self.s = np.zeros((n, N_STATE))
        self.p = np.tile(np.eye(N_STATE), (n, 1, 1))
        self.t_s = np.full(n, math.nan)
        self.restarts = np.zeros(n, dtype=np.int64)

    def start(self, z: NDArray[np.float64], t_s: NDArray[np.float64], rows: NDArray[np.bool_]) -> None:
        """Rows ``rows`` from their measurements alone: position and ground velocity, and the
        wind from the airspeed along the heading where one came."""
        nz = self.noise
        vx, vy = np.nan_to_num(z[:, 2]), np.nan_to_num(z[:, 3])
        speed = np.hypot(vx, vy)
        heading = np.nan_to_num(z[:, 4])
        moving = speed > MOVING_MPS
        course = np.where(moving, np.arctan2(vy, vx), heading)
        # the wind: ground velocity minus the air velocity where an airspeed came, else still air
        air = np.isfinite(z[:, 6])
        a = np.nan_to_num(z[:, 6])
        wx = np.where(air, vx - a * np.cos(heading), 0.0)
        wy = np.where(air, vy - a * np.sin(heading), 0.0)
        s0 = np.stack([z[:, 0], z[:, 1], course, speed, np.zeros(self.n), wx, wy], axis=1)
        c_var = np.where(moving, (nz.vel_mps / np.maximum(speed, MOVING_MPS)) ** 2, nz.yaw_rad**2 + 0.1)
        w_var = np.where(air, nz.airspeed_mps**2 + (a * nz.yaw_rad) ** 2, WIND_START_MPS**2)
        p0 = np.zeros((self.n, N_STATE, N_STATE))
        diag = np.stack(
            [
                np.full(self.n, nz.pos_m**2),
                np.full(self.n, nz.pos_m**2),
                c_var,
                np.full(self.n, nz.vel_mps**2),
                np.full(self.n, 0.1**2),  # turn rate: up to a rate-one turn
                w_var,
                w_var,
            ],
            axis=1,
        )
        p0[:, np.arange(N_STATE), np.arange(N_STATE)] = diag
        self.restarts += rows & np.isfinite(self.t_s)
        self.s = np.where(rows[:, None], s0, self.s)
        self.p = np.where(rows[:, None, None], p0, self.p)
        self.t_s = np.where(rows, t_s, self.t_s)

    def step(self, z: ArrayLike, t_s: ArrayLike, rows: ArrayLike | None = None) -> None:
        """Fuse each asked row's sample ``z`` (n, 6) measured at vehicle time ``t_s`` (n,):
        predict to ``t_s``, then update. A row not started, or whose sample is older than its
        estimate, more than ``RESTART_GAP_S`` later, or an impossible jump away, starts again
        from the sample. Rows without a position sample are left alone."""
        zz = np.asarray(z, dtype=float).reshape(self.n, N_MEAS)
        tt = np.asarray(t_s, dtype=float).reshape(self.n)
        ask = np.ones(self.n, dtype=bool) if rows is None else np.asarray(rows, dtype=bool).reshape(self.n)
        ask &= np.isfinite(zz[:, 0]) & np.isfinite(zz[:, 1]) & np.isfinite(tt)
        if not ask.any():
            return
        with np.errstate(invalid="ignore"):
            dt = tt - self.t_s
            fresh = ask & (~np.isfinite(self.t_s) | (dt < 0) | (dt > RESTART_GAP_S))
        if fresh.any():
            self.start(zz, tt, fresh)
        go = ask & ~fresh & (dt > 0)
        if not go.any():
            return
        idx = np.flatnonzero(go)
        s, p = predict(self.s[idx], self.p[idx], dt[idx], self.noise)
        s, p, d = update(s, p, zz[idx], self.noise.r_diag())
        jump = d > GATE_SIGMAS
        if jump.any():
            bad = np.zeros(self.n, dtype=bool)
            bad[idx[jump]] = True
            self.start(zz, tt, bad)
            keep = ~jump
            idx, s, p = idx[keep], s[keep], p[keep]
        s[:, 2] = wrap_pi(s[:, 2])
        self.s[idx], self.p[idx], self.t_s[idx] = s, p, tt[idx]

    @property
    def heading_rad(self) -> NDArray[np.float64]:
        """The direction of each row's air velocity."""
        ax, ay = air_velocity(self.s)
        return np.arctan2(ay, ax)

    @property
    def pos_sigma_m(self) -> NDArray[np.float64]:
        """Per row, the position's standard deviation along its worst axis."""
        pp = self.p[:, :2, :2]
        tr, det = pp[:, 0, 0] + pp[:, 1, 1], np.linalg.det(pp)
        return np.sqrt(0.5 * tr + np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0)))

    @property
    def course_sigma_rad(self) -> NDArray[np.float64]:
        return np.sqrt(self.p[:, 2, 2])

    @property
    def heading_sigma_rad(self) -> NDArray[np.float64]:
        """The heading's standard deviation, through its gradient in (course, speed, wind)."""
        st = self.s
        c, v = st[:, 2], st[:, 3]
        cc, sc = np.cos(c), np.sin(c)
        ax, ay = air_velocity(st)
        a2 = np.maximum(ax * ax + ay * ay, 1e-6)
        g = np.zeros((self.n, N_STATE))
        g[:, 2] = v * (ax * cc + ay * sc) / a2
        g[:, 3] = (ax * sc - ay * cc) / a2
        g[:, 5], g[:, 6] = ay / a2, -ax / a2
        return np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", g, self.p, g), 0.0))


@dataclass(frozen=True)
class Estimate:
    """Per vehicle at its latest sample's time: position, course, ground speed, the course's turn
    rate, heading and wind, with standard deviations (position: its worst axis). Rows never
    sampled are NaN."""

    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    course_rad: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    omega_radps: NDArray[np.float64]
    heading_rad: NDArray[np.float64]
    wind_x_mps: NDArray[np.float64]
    wind_y_mps: NDArray[np.float64]
    pos_sigma_m: NDArray[np.float64]
    course_sigma_rad: NDArray[np.float64]
    heading_sigma_rad: NDArray[np.float64]


class SampleFilter:
    """A :class:`CtrvFilter` fed the latest telemetry sample of each vehicle as often as asked:
    a sample is fused once, when its time (the vehicle's ``time_boot_ms``, in seconds) is new."""

    def __init__(self, n: int, noise: FilterNoise | None = None) -> None:
        self.f = CtrvFilter(n, noise)
        self._fused_s = np.full(n, math.nan)
        self._air_fused = np.full(n, math.nan)  # the stamp of each row's last airspeed fused
        self.samples = 0
        self.airspeeds = 0

    def observe(
        self,
        x_m: ArrayLike,
        y_m: ArrayLike,
        vx_mps: ArrayLike,
        vy_mps: ArrayLike,
        heading_rad: ArrayLike,
        omega_radps: ArrayLike,
        sample_t_s: ArrayLike,
        airspeed_mps: ArrayLike | None = None,
        airspeed_stamp: ArrayLike | None = None,
    ) -> Estimate:
        """The estimate after fusing each row's sample measured at ``sample_t_s`` (vehicle s);
        ``omega_radps`` is the yaw rate, ``airspeed_mps`` NaN (or None) where none came with it.
        With ``airspeed_stamp`` (each airspeed's arrival), an airspeed is fused once, with the
        first new sample it comes with; without, every time it is given."""
        self.fuse(
            x_m, y_m, vx_mps, vy_mps, heading_rad, omega_radps, sample_t_s, airspeed_mps, airspeed_stamp
        )
        return self.estimate()

    def fuse(
        self,
        x_m: ArrayLike,
        y_m: ArrayLike,
        vx_mps: ArrayLike,
        vy_mps: ArrayLike,
        heading_rad: ArrayLike,
        omega_radps: ArrayLike,
        sample_t_s: ArrayLike,
        airspeed_mps: ArrayLike | None = None,
        airspeed_stamp: ArrayLike | None = None,
    ) -> None:
        """:meth:`observe` without building the estimate (the filter's rows are in ``self.f``)."""
        t = np.asarray(sample_t_s, dtype=float)
        air = np.full(t.shape, np.nan) if airspeed_mps is None else np.asarray(airspeed_mps, dtype=float)
        stamp = None if airspeed_stamp is None else np.asarray(airspeed_stamp, dtype=float)
        if stamp is not None:
            air = np.where(stamp != self._air_fused, air, np.nan)  # each airspeed once
        z = np.column_stack(
            [np.asarray(a, dtype=float) for a in (x_m, y_m, vx_mps, vy_mps, heading_rad, omega_radps, air)]
        )
        new = np.isfinite(t) & (t != self._fused_s)
        if new.any():
            self.f.step(z, t, new)
            self._fused_s = np.where(new, t, self._fused_s)
            self.samples += int(np.count_nonzero(new))
            if stamp is not None:
                used = new & np.isfinite(air)
                self._air_fused = np.where(used, stamp, self._air_fused)
                self.airspeeds += int(np.count_nonzero(used))

    def estimate(self) -> Estimate:
        """Every row's estimate at its last fused sample (NaN rows never sampled)."""
        f, ok = self.f, np.isfinite(self.f.t_s)
        s = np.where(ok[:, None], f.s, np.nan)
        return Estimate(
            s[:, 0], s[:, 1], s[:, 2], s[:, 3], s[:, 4], np.where(ok, f.heading_rad, np.nan),
            s[:, 5], s[:, 6],
            np.where(ok, f.pos_sigma_m, np.nan), np.where(ok, f.course_sigma_rad, np.nan),
            np.where(ok, f.heading_sigma_rad, np.nan),
        )  # fmt: skip
