"""The safety filter (pure; beyond the paper): applied last to every vehicle's (v, omega).

:func:`safety_filter` keeps every pair of vehicles it commands, and each of them from the
things it does not command (:class:`Traffic`: a vehicle that stopped cooperating, an intruder
from ``ADSB_VEHICLE``), at least the safety distance apart. A vehicle predicted to come within
the guard (the safety distance, plus the planning's margin, plus both sides' uncertainty:
their position noise and how far an aircraft could have turned away from its last state
since it was measured) takes the speed and turn, within ``v_min..v_max`` and ``|omega| <=
omega_max`` (a fixed wing cannot stop: it turns), that keeps it farthest from them; nobody
predicted that close, nothing changes. The centralised supervisor filters the whole fleet in
one call; a distributed agent filters its own vehicle with every vehicle near it as
:class:`Traffic`: the same function.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.errors import InputError, expected
from gcs.formation.law import LawParams
from gcs.planning.separation import interval_min

GUARD_STEP_S = 0.25  # prediction samples over the horizon (at most; at least 8 samples)
GUARD_MARGIN = 0.1  # act when a pair is predicted within safety (1 + this): the planning's margin
AGE_CAP_S = 10.0  # a state older than this widens its margin no further
DRIFT_MPS = 0.5  # how fast a prediction of a vehicle not commanded drifts from the truth
SAFETY_SIGMAS = 3.0  # a filtered position counts this many standard deviations of margin
_KEEP = 7  # the manoeuvre (its own speed, its own turn rate) in the filter's grid of 3 x 5
FOLLOW_LAG_S = 0.5  # a vehicle's speed lag: it had this long, ...
FOLLOW_WINDOW_S = 2.0  # ... plus this, to reach a speed it was sent: missed all, it cannot fly it
FOLLOW_TOL_MPS = 1.0  # missed: the measured speed off by more than this


def speed_range_flown(
    t_cmd_s: NDArray[np.float64],
    v_cmd_mps: NDArray[np.float64],
    now_s: float,
    v_meas_mps: NDArray[np.float64],
    v_min_mps: float,
    v_max_mps: float,
    speedup: float = 1.0,
) -> NDArray[np.float64]:
    """The speeds (n, 2) each vehicle is predicted to fly: ``[v_min, v_max]``, narrowed on the
    side it fails to follow. A vehicle slower by more than ``FOLLOW_TOL_MPS`` than every speed
    it was sent over the last ``FOLLOW_LAG_S + FOLLOW_WINDOW_S`` (a speed lag and then some:
    through a lag, the speed stays between the commands of that long) flies at most its
    measured speed plus the tolerance (an airframe slower than its limits say, a headwind it
    cannot beat); one faster than all of them, at least its measured speed less it.
    ``t_cmd_s`` (K,) local send times, oldest first; ``v_cmd_mps`` (K, n), NaN where a vehicle
    was sent nothing (it is then not judged); ``v_meas_mps`` (n,); the windows are vehicle
    seconds, ``speedup`` of them per local second."""
    v_meas = np.asarray(v_meas_mps, dtype=float).reshape(-1)
    n = len(v_meas)
    out = np.tile([v_min_mps, v_max_mps], (n, 1)).astype(float)
    t = np.asarray(t_cmd_s, dtype=float).reshape(-1)
    to = now_s
    start = now_s - (FOLLOW_LAG_S + FOLLOW_WINDOW_S) / speedup
    if len(t) == 0 or t[0] > start:  # not commanded that long: nothing to judge by
        return out
    v = np.asarray(v_cmd_mps, dtype=float).reshape(len(t), n)
    # the command acting at the window's start, and every one sent in the window
    first = int(np.searchsorted(t, start, side="right")) - 1
    last = int(np.searchsorted(t, to, side="right"))
    win = v[max(first, 0) : last]
    if len(win) == 0:
        return out
    judged = np.isfinite(v_meas) & np.isfinite(win).all(axis=0)
    lo_cmd, hi_cmd = np.where(judged, win.min(axis=0), np.nan), np.where(judged, win.max(axis=0), np.nan)
    slow = judged & (v_meas + FOLLOW_TOL_MPS < lo_cmd)
    fast = judged & (v_meas - FOLLOW_TOL_MPS > hi_cmd)
    out[slow, 1] = v_meas[slow] + FOLLOW_TOL_MPS  # below v_min too: a headwind it cannot beat
    out[slow, 0] = np.minimum(out[slow, 0], out[slow, 1])
    out[fast, 0] = v_meas[fast] - FOLLOW_TOL_MPS
    out[fast, 1] = np.maximum(out[fast, 1], out[fast, 0])
    return out


def arcs(
    q: NDArray[np.float64],
    psi: NDArray[np.float64],
    v_mps: NDArray[np.float64],
    omega_radps: NDArray[np.float64],
    tau_s: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Positions after flying ``v``, ``omega`` (held) for ``tau_s`` (K,), or each its own
    (..., K), from ``q``, ``psi``: ``q`` (..., 2) and the rest (...,) broadcast, shape
    (..., K, 2) (exact arcs: the chord is ``v tau sinc(omega tau / 2)`` along the mean
    heading)."""
    tau = np.asarray(tau_s, dtype=float)
    v, w, p = (np.asarray(a, dtype=float)[..., None] for a in (v_mps, omega_radps, psi))
    half = 0.5 * w * tau
    chord = v * tau * np.sinc(half / np.pi)
    mid = p + half
    step = np.stack([chord * np.cos(mid), chord * np.sin(mid)], axis=-1)
    return np.asarray(q, dtype=float)[..., None, :] + step


@dataclass(frozen=True)
class Response:
    """How each commanded vehicle answers a new command, per vehicle (n,): its speed and turn
    rate now (measured), its turn lag (a fixed wing rolls into a turn: ArduPlane's roll time
    constant ``RLL2SRV_TCONST``) and how fast its speed may rise and fall (ArduPlane's TECS
    rate-limits its speed demand to half the energy rates of ``TECS_CLMB_MAX`` and
    ``TECS_SINK_MIN``: ``g CLMB_MAX / 2V`` up, ``g SINK_MIN / 2V`` down).

    The filter predicts a manoeuvre ``(v, omega)`` by :func:`lagged_arcs`: the turn rate now
    held for the turn lag, then ``omega`` (a first-order lag falls behind by exactly that much
    heading); the speed ramping to ``v`` at ``a`` as a staircase that falls behind by the same
    distance."""

    v_now_mps: NDArray[np.float64]
    omega_now_radps: NDArray[np.float64]
    turn_lag_s: NDArray[np.float64]
    accel_up_mps2: NDArray[np.float64]
    accel_down_mps2: NDArray[np.float64]

    def __len__(self) -> int:
        return len(np.asarray(self.v_now_mps).reshape(-1))

    def __post_init__(self) -> None:
        n = len(self)
        for name in ("omega_now_radps", "turn_lag_s", "accel_up_mps2", "accel_down_mps2"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (n,):
                raise InputError(expected(f"Response.{name}", f"an array of shape {(n,)}", a.shape))
        for name in ("turn_lag_s", "accel_up_mps2", "accel_down_mps2"):
            a = np.asarray(getattr(self, name), dtype=float)
            bad = ~(a >= 0.0) if name == "turn_lag_s" else ~(a > 0.0)
            if bad.any():
                what = "lags >= 0" if name == "turn_lag_s" else "accelerations > 0"
                raise InputError(expected(f"Response.{name}", what, float(a[bad][0])))

    @property
    def lag_s(self) -> float:
        """The longest turn lag (0 with no vehicles)."""
        lag = np.asarray(self.turn_lag_s, dtype=float)
        return float(lag.max()) if lag.size else 0.0

    def take(self, idx: NDArray[np.int64] | int) -> Response:
        """The rows ``idx`` (an index or an array of them, kept as arrays)."""
        k = np.atleast_1d(np.asarray(idx))
        return Response(
            *(np.asarray(getattr(self, f.name), dtype=float)[k] for f in dataclasses.fields(self))
        )

    def arcs(
        self,
        q: NDArray[np.float64],
        psi: NDArray[np.float64],
        v_mps: NDArray[np.float64],
        omega_radps: NDArray[np.float64],
        tau_s: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """:func:`arcs` of the manoeuvres ``v``, ``omega`` (O, n) or (n,) as these vehicles fly
        them from now: shape (..., n, K, 2)."""
        v1, w1 = np.asarray(v_mps, dtype=float), np.asarray(omega_radps, dtype=float)
        v_now = np.asarray(self.v_now_mps, dtype=float)
        v0 = np.where(np.isfinite(v_now), v_now, v1)  # not measured yet: at its command
        w0 = np.nan_to_num(np.asarray(self.omega_now_radps, dtype=float))
        a = np.where(v1 >= v0, self.accel_up_mps2, self.accel_down_mps2)
        ramp = np.abs(v1 - v0) / a
        t_w = np.broadcast_to(np.asarray(self.turn_lag_s, dtype=float), np.shape(ramp))
        return lagged_arcs(q, psi, v0, w0, v1, w1, tau_s, ramp, t_w)


def lagged_arcs(
    q: NDArray[np.float64],
    psi: NDArray[np.float64],
    v0_mps: NDArray[np.float64],
    omega0_radps: NDArray[np.float64],
    v1_mps: NDArray[np.float64],
    omega1_radps: NDArray[np.float64],
    tau_s: NDArray[np.float64],
    ramp_s: NDArray[np.float64],
    t_w_s: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Positions (..., K, 2) at ``tau_s`` (K,) from ``q`` (..., 2), ``psi``: the turn rate
    ``omega0`` until ``t_w``, then ``omega1``; the speed ramping from ``v0`` to ``v1`` over
    ``ramp_s`` as a staircase of the same distance (``v0`` for a quarter of it, the mean speed
    for half, then ``v1``: within ``|v1 - v0| ramp / 16`` of the ramp). All (...,), broadcast;
    four phases of exact arcs."""
    xs = (psi, v0_mps, omega0_radps, v1_mps, omega1_radps, ramp_s, t_w_s)
    shape = np.broadcast_shapes(*(np.shape(x) for x in xs))
    psi, v0, w0, v1, w1, ramp, tw = (np.broadcast_to(np.asarray(x, dtype=float), shape) for x in xs)
    s1, s2 = 0.25 * ramp, 0.75 * ramp
    cuts = np.sort(np.stack([tw, s1, s2], axis=-1), axis=-1)  # (..., 3)
    starts = np.concatenate([np.zeros((*shape, 1)), cuts], axis=-1)
    ends = np.concatenate([cuts, np.full((*shape, 1), np.inf)], axis=-1)
    t = np.asarray(tau_s, dtype=float)
    step = np.zeros((*shape, len(t), 2))
    head = psi
    for k in range(4):
        a, b = starts[..., k], ends[..., k]
        mid = np.where(np.isfinite(b), 0.5 * (a + b), a + 1.0)
        v = np.where(mid < s1, v0, np.where(mid < s2, 0.5 * (v0 + v1), v1))
        w = np.where(mid < tw, w0, w1)
        d = np.clip(t - a[..., None], 0.0, (b - a)[..., None])
        step = step + arcs(np.zeros(2), head, v, w, d)
        head = head + w * np.where(np.isfinite(b), b - a, 0.0)
    return np.asarray(q, dtype=float)[..., None, :] + step


def guard_horizon_s(safety_m: float, law: LawParams, lag_s: float = 0.0) -> float:
    """How far ahead the filter looks: the time a turn at ``omega_max`` and ``v_min`` takes to
    move a vehicle ``safety (1 + GUARD_MARGIN)`` sideways, ``sqrt(2 guard / (v_min omega_max))``
    (3.8 s at 10 m safety, 10 m/s, 0.15 rad/s; 2.2 s for the paper's six agents at 5 m), plus
    the longest turn lag ``lag_s`` before a turn starts (:class:`Response`)."""
    guard = safety_m * (1.0 + GUARD_MARGIN)
    return math.sqrt(2.0 * guard / (law.v_min_mps * law.omega_max_radps)) + max(lag_s, 0.0)


def guard_times(
    safety_m: float, law: LawParams, horizon_s: float | None = None, lag_s: float = 0.0
) -> NDArray[np.float64]:
    """The times (K,) from now at which the filter predicts positions (0 first)."""
    h = guard_horizon_s(safety_m, law, lag_s) if horizon_s is None else horizon_s
    return np.linspace(0.0, h, max(8, math.ceil(h / GUARD_STEP_S)) + 1)


def drift_margin_m(age_s: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """How far a vehicle can be from where its model of ``age_s`` ago predicts it:
    ``DRIFT_MPS`` per second of age (a model's speed and wind errors), age capped at
    ``AGE_CAP_S``."""
    return DRIFT_MPS * np.clip(np.asarray(age_s, dtype=float), 0.0, AGE_CAP_S)


@dataclass(frozen=True)
class Traffic:
    """What the filter keeps clear of but does not command, carried to the instant the
    commands act: positions (m, 2), courses (m,), each one's margin (m,), and how each is
    predicted, a schedule of phases flown one after the other: speeds and turn rates (m, P)
    held until ``until_s`` (m, P; seconds from now, the last inf; None: one phase for good),
    the phases after the first flown through the air, drifting with ``wind_xy_mps`` (m, 2). A
    vehicle that stopped hearing its ground station flies its last command until its
    autopilot's timeout, holds its heading, then loiters
    (:func:`gcs.formation.lost.lost_traffic`)."""

    q_m: NDArray[np.float64]
    psi_rad: NDArray[np.float64]
    v_mps: NDArray[np.float64]
    omega_radps: NDArray[np.float64]
    margin_m: NDArray[np.float64]
    ids: tuple[str, ...] = ()  # who each is ("vehicle 7", "ICAO A1B2C3"), for the report
    until_s: NDArray[np.float64] | None = None
    wind_xy_mps: NDArray[np.float64] | None = None

    @staticmethod
    def none() -> Traffic:
        z = np.zeros(0)
        return Traffic(np.zeros((0, 2)), z, z, z, z)

    def __len__(self) -> int:
        return len(self.q_m)

    def schedule(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Speeds, turn rates and phase ends, each (m, P)."""
        m = len(self)
        v, w = np.asarray(self.v_mps, dtype=float), np.asarray(self.omega_radps, dtype=float)
        p = 1 if v.ndim < 2 else v.shape[1]
        end = np.full((m, 1), np.inf) if self.until_s is None else np.asarray(self.until_s, dtype=float)
        return v.reshape(m, p), w.reshape(m, p), end.reshape(m, p)

    def positions(self, t_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each one's predicted position (m, K, 2) and course (m, K) ``t_s`` from now: (K,)
        shared, or (m, K) each its own."""
        v, w, end = self.schedule()
        m = len(self)
        t = np.broadcast_to(np.asarray(t_s, dtype=float), (m, np.shape(t_s)[-1]))
        wind = np.zeros((m, 2)) if self.wind_xy_mps is None else np.asarray(self.wind_xy_mps, dtype=float)
        pos = np.broadcast_to(np.asarray(self.q_m, dtype=float).reshape(m, 1, 2), (m, t.shape[1], 2)).copy()
        course = np.broadcast_to(np.asarray(self.psi_rad, dtype=float)[:, None], t.shape).copy()
        psi0, start = np.asarray(self.psi_rad, dtype=float), np.zeros(m)
        for k in range(v.shape[1]):
            stop = np.maximum(end[:, k], start)  # a phase that ended before now lasts nothing
            reached = np.isfinite(start)  # after a phase held for good, nothing follows
            s0 = np.where(reached, start, 0.0)
            span = np.where(reached, stop - s0, 0.0)
            tk = np.clip(t - s0[:, None], 0.0, span[:, None])  # (m, K) spent in phase k
            drift = wind if k >= 1 else np.zeros((m, 2))  # the autopilot's own phases: in the air
            pos += arcs(np.zeros((m, 2)), psi0, v[:, k], w[:, k], tk) + drift[:, None, :] * tk[..., None]
            inside = reached[:, None] & (t >= s0[:, None]) & (t <= stop[:, None])
            course = np.where(inside, psi0[:, None] + w[:, k, None] * tk, course)
            psi0 = psi0 + w[:, k] * np.where(np.isfinite(span), span, 0.0)
            start = stop
        return pos, course

    def paths(self, tau_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Their predicted positions (m, K, 2) at ``tau_s`` (K,)."""
        return self.positions(tau_s)[0]

    def advanced(self, dt_s: NDArray[np.float64]) -> Traffic:
        """Each carried ``dt_s`` (m,) on along its prediction (a state measured that long
        ago, brought to now): the phases that ended meanwhile are flown."""
        dt = np.asarray(dt_s, dtype=float).reshape(-1)
        pos, course = self.positions(dt[:, None])
        end = self.schedule()[2]
        return dataclasses.replace(self, q_m=pos[:, 0], psi_rad=course[:, 0], until_s=end - dt[:, None])

    def plus(self, other: Traffic) -> Traffic:
        """Both sets as one (phases padded with the last one held)."""
        if not len(other):
            return self
        if not len(self):
            return other
        a, b = self.schedule(), other.schedule()
        p = max(a[0].shape[1], b[0].shape[1])

        def pad(x: NDArray[np.float64]) -> NDArray[np.float64]:
            """The last phase (held for good: it ends at inf) repeated to ``p`` phases."""
            return np.concatenate([x, np.repeat(x[:, -1:], p - x.shape[1], axis=1)], axis=1)

        cat = np.concatenate
        wa = np.zeros((len(self), 2)) if self.wind_xy_mps is None else self.wind_xy_mps
        wb = np.zeros((len(other), 2)) if other.wind_xy_mps is None else other.wind_xy_mps
        return Traffic(
            cat([self.q_m.reshape(-1, 2), other.q_m.reshape(-1, 2)]),
            cat([self.psi_rad, other.psi_rad]),
            cat([pad(a[0]), pad(b[0])]),
            cat([pad(a[1]), pad(b[1])]),
            cat([self.margin_m, other.margin_m]),
            self.ids + other.ids,
            cat([pad(a[2]), pad(b[2])]),
            cat([np.asarray(wa, dtype=float).reshape(-1, 2), np.asarray(wb, dtype=float).reshape(-1, 2)]),
        )


def safety_filter(
    q: NDArray[np.float64],
    psi: NDArray[np.float64],
    v_mps: NDArray[np.float64],
    omega_radps: NDArray[np.float64],
    safety_m: float,
    law: LawParams,
    active: NDArray[np.bool_] | None = None,
    horizon_s: float | None = None,
    predicted_m: NDArray[np.float64] | None = None,
    traffic: Traffic | None = None,
    margin_m: NDArray[np.float64] | float = 0.0,
    v_range_mps: NDArray[np.float64] | None = None,
    response: Response | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Commands changed only for the active vehicles that, flying their commands for
    ``horizon_s``, would come within their guard of another active vehicle or of ``traffic``:
    ``safety (1 + GUARD_MARGIN)`` plus both sides' margins (``margin_m``, scalar or (n,): each
    vehicle's position uncertainty; inactive vehicles are not commanded and count only as the
    caller's ``traffic``).

    Each such vehicle takes, of the manoeuvres ``v`` in ``{v_min, v, v_max}`` x ``omega`` in
    ``{-omega_max, -omega_max / 2, omega, omega_max / 2, omega_max}`` held over the horizon, the
    one whose closest predicted approach (less the margins) to those near it is largest, up to
    the guard; among those reaching it, the least change. The vehicles decide in index order,
    each against the choices already made (deciding at once from the same predictions, two
    mirror-image vehicles crossing would both slow down and still meet). Decided again every
    tick: as soon as the commands alone keep the guard over the horizon, they are flown
    unchanged. The horizon (None: :func:`guard_horizon_s`) is as long as a full-rate turn takes
    to move a vehicle sideways by the guard.

    ``predicted_m`` (n, K, 2) at :func:`guard_times`: where the vehicles will be without the
    filter, when the caller knows better than held commands (a planned rendezvous: each
    vehicle's reference ahead, plus its tracking error now); a vehicle whose velocity now is
    not its prediction's is predicted by its commands instead.

    ``v_range_mps`` (n, 2): the speeds each vehicle is seen to fly
    (:func:`speed_range_flown`); one narrower than the limits is predicted, and chooses, within
    it: a vehicle that cannot fly its command is predicted from what it does.

    ``response`` (n vehicles): how each answers a new command (:class:`Response`: it keeps
    its turn for its turn lag and changes speed at its acceleration limits), and the horizon
    grows by the longest turn lag; None: every manoeuvre is flown from now, as the paper's
    unicycle does.
    Returns the speed, turn rate and which vehicles it changed."""
    n = len(q)
    changed = np.zeros(n, dtype=bool)
    sel = np.arange(n) if active is None else np.flatnonzero(active)
    tr = Traffic.none() if traffic is None else traffic
    if safety_m <= 0.0 or len(sel) == 0 or (len(sel) < 2 and len(tr) == 0):
        return v_mps, omega_radps, changed
    guard = safety_m * (1.0 + GUARD_MARGIN)
    marg = np.broadcast_to(np.nan_to_num(np.asarray(margin_m, dtype=float)), (n,))
    tm = np.nan_to_num(np.asarray(tr.margin_m, dtype=float))
    if response is not None and len(response) != n:
        raise InputError(expected("response", f"{n} vehicles", len(response)))
    tau = guard_times(safety_m, law, horizon_s, 0.0 if response is None else response.lag_s)

    def fly(
        k: NDArray[np.int64] | slice, v: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        if response is None:
            return arcs(q[k], psi[k], v, w, tau)
        return response.take(np.arange(n)[k]).arcs(q[k], psi[k], v, w, tau)

    rng = np.tile([law.v_min_mps, law.v_max_mps], (n, 1)) if v_range_mps is None else np.asarray(v_range_mps)
    if rng.shape != (n, 2):
        raise InputError(expected("v_range_mps", f"speed ranges of shape {(n, 2)}", rng.shape))
    held = (rng[:, 0] != law.v_min_mps) | (rng[:, 1] != law.v_max_mps)  # not what it is asked
    v_flown = np.clip(v_mps, rng[:, 0], rng[:, 1])
    if predicted_m is None:
        path = fly(slice(None), v_flown, omega_radps)  # (n, K, 2): everyone flying its commands
    else:
        path = np.array(predicted_m, dtype=float)
        if path.shape != (n, len(tau), 2):
            raise InputError(expected("predicted_m", f"positions of shape {(n, len(tau), 2)}", path.shape))
        # a vehicle flying off its plan (its velocity now not its prediction's, by enough to
        # stray GUARD_MARGIN of the safety distance over the horizon: a start, a turn it is
        # late into) or not at its speeds is predicted by its commands, as it flies them
        v_now = v_flown if response is None else np.asarray(response.v_now_mps, dtype=float)
        v_now = np.where(np.isfinite(v_now), v_now, v_flown)
        vel_now = v_now[:, None] * np.column_stack([np.cos(psi), np.sin(psi)])
        vel_plan = (path[:, 1] - path[:, 0]) / float(tau[1] - tau[0])
        astray = np.linalg.norm(vel_now - vel_plan, axis=1) * float(tau[-1]) > GUARD_MARGIN * safety_m
        astray |= held
        if astray.any():
            path[astray] = fly(np.flatnonzero(astray), v_flown[astray], omega_radps[astray])
    tpath = tr.paths(tau)  # (m, K, 2)
    reach = guard + law.v_max_mps * float(tau[1] - tau[0])
    who = _conflicts(q, path, sel, marg, guard, reach)
    if len(tr):  # who the traffic comes near: every active vehicle against every one of them
        d, _ = interval_min(path[sel][:, None] - tpath[None])  # (s, m)
        near_t = (d - marg[sel][:, None] - tm[None] < guard).any(axis=1)
        who = np.union1d(who, sel[near_t])
    if len(who) == 0:
        return v_mps, omega_radps, changed
    v_opts = np.array([law.v_min_mps, math.nan, law.v_max_mps])
    w_opts = np.array([-1.0, -0.5, math.nan, 0.5, 1.0]) * law.omega_max_radps
    v_out, w_out = v_mps.copy(), omega_radps.copy()
    for i in who:  # in index order, each against the choices already made
        vs = np.where(np.isnan(v_opts), v_mps[i], v_opts)
        ws = np.where(np.isnan(w_opts), omega_radps[i], w_opts)
        vv, ww = (x.ravel() for x in np.meshgrid(vs, ws, indexing="ij"))  # (O,)
        flown = np.clip(vv, rng[i, 0], rng[i, 1])  # what each manoeuvre makes it fly
        mine = fly(np.full(len(vv), i), flown, ww)  # (O, K, 2): each manoeuvre as it flies it
        if predicted_m is not None and not astray[i]:  # its own commands: where the caller says
            mine[_KEEP] = path[i]
        # who could come within guard of some manoeuvre: nearer than guard + its largest change
        dev = float(np.linalg.norm(mine - path[i], axis=-1).max())
        near = np.linalg.norm(path[sel] - path[i], axis=-1).min(axis=1) < reach + dev + marg[i] + marg[sel]
        others = sel[near & (sel != i)]
        gap = np.full(len(vv), math.inf)
        if len(others):  # from the next sample on
            g, _ = interval_min(mine[:, None, 1:] - path[others][None, :, 1:])
            gap = np.minimum(gap, (g - marg[others][None]).min(axis=1))
        if len(tr):
            g, _ = interval_min(mine[:, None, 1:] - tpath[None, :, 1:])
            gap = np.minimum(gap, (g - tm[None]).min(axis=1))
        gap = gap - marg[i]
        change = np.abs(vv - v_mps[i]) / max(law.v_max_mps - law.v_min_mps, 1e-9) + np.abs(
            ww - omega_radps[i]
        ) / (2.0 * law.omega_max_radps)
        k = int(np.lexsort((change, -np.minimum(gap, guard)))[0])
        v_out[i], w_out[i] = vv[k], ww[k]
        path[i] = mine[k]  # who decides later sees this choice
        changed[i] = change[k] > 0.0
    return v_out, w_out, changed


def _conflicts(
    q: NDArray[np.float64],
    path: NDArray[np.float64],
    sel: NDArray[np.int64],
    marg: NDArray[np.float64],
    guard: float,
    reach: float,
) -> NDArray[np.int64]:
    """The active vehicles (indices into ``path``) of some pair predicted within its guard.
    A pair can come within it only if its start distance is within guard plus how far both
    stray from the common motion (at the samples), plus half the most a relative position
    moves between two samples: one k-d tree on the current positions."""
    if len(sel) < 2:
        return np.zeros(0, dtype=np.int64)
    common = np.median(path[sel] - path[sel, :1], axis=0)  # (K, 2)
    stray = np.linalg.norm(path - path[:, :1] - common, axis=-1).max(axis=1) + marg  # (n,)
    pairs = sel[cKDTree(q[sel]).query_pairs(reach + 2.0 * float(stray[sel].max()), output_type="ndarray")]
    if len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        pairs = pairs[np.linalg.norm(q[a] - q[b], axis=1) < reach + stray[a] + stray[b]]
    if len(pairs) == 0:
        return np.zeros(0, dtype=np.int64)
    d, _ = interval_min(path[pairs[:, 1]] - path[pairs[:, 0]])
    return np.unique(pairs[d - marg[pairs[:, 0]] - marg[pairs[:, 1]] < guard])
