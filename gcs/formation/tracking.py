"""Following a planned trajectory, and keeping every pair apart (pure; beyond the paper).

:func:`track` is the Kanayama tracking law: each vehicle follows its own moving reference
pose (feed-forward speed and turn rate of the planned path, feedback on the errors in its own
frame), within the vehicle limits. :func:`avoid` is the last-resort separation for every
pair: a vehicle that, flying its commands for a few seconds, would come within the safety
distance (plus a margin) of any other takes the speed and turn that keep it farthest from
them; nobody predicted that close, nothing changes.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.errors import InputError, expected
from gcs.formation.law import LawParams
from gcs.planning.separation import interval_min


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


GUARD_STEP_S = 0.25  # prediction samples over the horizon (at most; at least 8 samples)
GUARD_MARGIN = 0.1  # act when a pair is predicted within safety (1 + this): the planning's margin


def arcs(
    q: NDArray[np.float64],
    psi: NDArray[np.float64],
    v_mps: NDArray[np.float64],
    omega_radps: NDArray[np.float64],
    tau_s: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Positions after flying ``v``, ``omega`` (held) for ``tau_s`` (K,) from ``q``, ``psi``:
    ``q`` (..., 2) and the rest (...,) broadcast, shape (..., K, 2) (exact arcs: the chord is
    ``v tau sinc(omega tau / 2)`` along the mean heading)."""
    tau = np.asarray(tau_s, dtype=float)
    v, w, p = (np.asarray(a, dtype=float)[..., None] for a in (v_mps, omega_radps, psi))
    half = 0.5 * w * tau
    chord = v * tau * np.sinc(half / np.pi)
    mid = p + half
    step = np.stack([chord * np.cos(mid), chord * np.sin(mid)], axis=-1)
    return np.asarray(q, dtype=float)[..., None, :] + step


def guard_horizon_s(safety_m: float, law: LawParams) -> float:
    """How far ahead :func:`avoid` looks: the time a turn at ``omega_max`` and ``v_min`` takes to
    move a vehicle ``safety (1 + GUARD_MARGIN)`` sideways, ``sqrt(2 guard / (v_min omega_max))``
    (3.8 s at 10 m safety, 10 m/s, 0.15 rad/s; 2.2 s for the paper's six agents at 5 m)."""
    guard = safety_m * (1.0 + GUARD_MARGIN)
    return math.sqrt(2.0 * guard / (law.v_min_mps * law.omega_max_radps))


_KEEP = 7  # the manoeuvre (its own speed, its own turn rate) in avoid's grid of 3 x 5


def guard_times(safety_m: float, law: LawParams, horizon_s: float | None = None) -> NDArray[np.float64]:
    """The times (K,) from now at which :func:`avoid` predicts positions (0 first)."""
    h = guard_horizon_s(safety_m, law) if horizon_s is None else horizon_s
    return np.linspace(0.0, h, max(8, math.ceil(h / GUARD_STEP_S)) + 1)


def avoid(
    q: NDArray[np.float64],
    psi: NDArray[np.float64],
    v_mps: NDArray[np.float64],
    omega_radps: NDArray[np.float64],
    safety_m: float,
    law: LawParams,
    active: NDArray[np.bool_] | None = None,
    horizon_s: float | None = None,
    predicted_m: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """The last-resort separation term: commands changed only for the vehicles that, flying
    their commands for ``horizon_s``, would come within ``guard = safety (1 + GUARD_MARGIN)``
    of another (all pairs, not only neighbours; inactive vehicles neither move nor count).

    Each such vehicle takes, of the manoeuvres ``v`` in ``{v_min, v, v_max}`` x ``omega`` in
    ``{-omega_max, -omega_max / 2, omega, omega_max / 2, omega_max}`` held over the horizon, the
    one whose closest predicted approach to the vehicles near it (flying their own commands) is
    largest, up to ``guard``; among those reaching it, the least change. The vehicles decide in
    index order, each against the choices already made (deciding at once from the same
    predictions, two mirror-image vehicles crossing would both slow down and still meet).
    Decided again every tick: as soon as the commands alone keep ``guard`` over the horizon,
    they are flown unchanged. The horizon (None: :func:`guard_horizon_s`) is as long as a
    full-rate turn takes to move a vehicle sideways by ``guard``: long enough to act in time,
    short enough that holding a law's turn rate is still a fair prediction.

    ``predicted_m`` (n, K, 2) at :func:`guard_times`: where the vehicles will be without the
    term, when the caller knows better than held commands (a planned rendezvous: each vehicle's
    reference ahead, plus its tracking error now). Held commands would see conflicts in close
    but planned passes on curving legs, and push vehicles off legs that keep the distance.
    Returns the speed, turn rate and which vehicles it changed."""
    n = len(q)
    changed = np.zeros(n, dtype=bool)
    sel = np.arange(n) if active is None else np.flatnonzero(active)
    if safety_m <= 0.0 or len(sel) < 2:
        return v_mps, omega_radps, changed
    guard = safety_m * (1.0 + GUARD_MARGIN)
    tau = guard_times(safety_m, law, horizon_s)
    if predicted_m is None:
        path = arcs(q, psi, v_mps, omega_radps, tau)  # (n, K, 2): everyone flying its commands
    else:
        path = np.array(predicted_m, dtype=float)
        if path.shape != (n, len(tau), 2):
            raise InputError(expected("predicted_m", f"positions of shape {(n, len(tau), 2)}", path.shape))
    # a pair can come within guard only if its start distance is within guard plus how far
    # both stray from the common motion (at the samples), plus half the most a relative
    # position moves between two samples (between them): one k-d tree on the current positions
    common = np.median(path[sel] - path[sel, :1], axis=0)  # (K, 2)
    stray = np.linalg.norm(path - path[:, :1] - common, axis=-1).max(axis=1)  # (n,)
    reach = guard + law.v_max_mps * float(tau[1] - tau[0])
    pairs = sel[cKDTree(q[sel]).query_pairs(reach + 2.0 * float(stray[sel].max()), output_type="ndarray")]
    if len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        pairs = pairs[np.linalg.norm(q[a] - q[b], axis=1) < reach + stray[a] + stray[b]]
    if len(pairs) == 0:
        return v_mps, omega_radps, changed
    d, _ = interval_min(path[pairs[:, 1]] - path[pairs[:, 0]])
    who = np.unique(pairs[d < guard])
    if len(who) == 0:
        return v_mps, omega_radps, changed
    v_opts = np.array([law.v_min_mps, math.nan, law.v_max_mps])
    w_opts = np.array([-1.0, -0.5, math.nan, 0.5, 1.0]) * law.omega_max_radps
    v_out, w_out = v_mps.copy(), omega_radps.copy()
    for i in who:  # in index order, each against the choices already made
        vs = np.where(np.isnan(v_opts), v_mps[i], v_opts)
        ws = np.where(np.isnan(w_opts), omega_radps[i], w_opts)
        vv, ww = (x.ravel() for x in np.meshgrid(vs, ws, indexing="ij"))  # (O,)
        mine = arcs(np.broadcast_to(q[i], (len(vv), 2)), np.full(len(vv), psi[i]), vv, ww, tau)  # (O, K, 2)
        if predicted_m is not None:  # its own commands: where the caller says they take it
            mine[_KEEP] = path[i]
        # who could come within guard of some manoeuvre: nearer than guard + its largest change
        dev = float(np.linalg.norm(mine - path[i], axis=-1).max())
        others = sel[(np.linalg.norm(path[sel] - path[i], axis=-1).min(axis=1) < reach + dev) & (sel != i)]
        gap, _ = interval_min(mine[:, None, 1:] - path[others][None, :, 1:])  # from the next sample on
        gap = gap.min(axis=1) if len(others) else np.full(len(vv), math.inf)
        change = np.abs(vv - v_mps[i]) / max(law.v_max_mps - law.v_min_mps, 1e-9) + np.abs(
            ww - omega_radps[i]
        ) / (2.0 * law.omega_max_radps)
        k = int(np.lexsort((change, -np.minimum(gap, guard)))[0])
        v_out[i], w_out[i] = vv[k], ww[k]
        path[i] = mine[k]  # who decides later sees this choice
        changed[i] = change[k] > 0.0
    return v_out, w_out, changed
