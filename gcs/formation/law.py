"""The hybrid formation control law with saturation (paper eqs. 5, 6, 21, 22).

For agent ``i`` with position ``q_i``, heading vector ``h_i = (cos psi_i, sin psi_i)`` and
its normal ``h_i^p = (-sin psi_i, cos psi_i)``:

``u_i = sum_j A_ij (q_j - q_i) + sum_j f(d_ij - d*_ij) (q_j - q_i)``, ``f(x) = arctan(x) / m``

``v_i = sbar( s(h_i^T u_i) + c h_i^T p_i )``, ``omega_i = r( r(h_i^pT u_i / L) + c h_i^pT p_i / L )``

with ``s`` clipping to ``+-u_max = (v_max - v_min)/2``, ``sbar`` clipping to
``[v_min, v_max]`` and ``r`` clipping to ``+-omega_max`` (eq. 22). ``L`` (``turn_length_m``)
is the distance over which a vehicle turns onto its desired velocity ``u_i + c p_i``; the
paper's law is ``L = 1 m``, a heading loop of gain ``c / L``. A vehicle whose turn rate follows
its command through a lag ``tau`` (an aircraft's bank) needs ``c / L`` below about ``1 / tau``,
or the saturated turn rate chatters between its limits. An optional extra velocity
(the path-tracking term, beyond the paper) is added to ``u_i`` before projection.

Three forms with identical outputs: :func:`formation_step` for all agents at once (O(edges),
sparse); :func:`agent_step`, which needs only the agent's own heading and its neighbours'
relative positions - what a distributed agent runs; and :func:`agents_step`, the same for
several such agents in one vectorised call (the agents one ``gcs agent`` process runs).
Because every gain block is a scaled rotation, the law is the same in any frame rotated
consistently (paper Sec. 4.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.errors import InputError, Shown, expected
from gcs.formation.gains import GainDesign
from gcs.formation.shapes import Formation, slot_shift_m


@dataclass(frozen=True)
class LawParams:
    """Speeds, limits and the distance-term constant of the law."""

    c_mps: float  # desired speed c (eq. 5)
    m: float  # f(x) = arctan(x) / m (eq. 8)
    v_min_mps: float
    v_max_mps: float
    omega_max_radps: float
    turn_length_m: float = 1.0  # L: omega = normal part of u + c p over L (the paper: 1 m)

    def __post_init__(self) -> None:
        for name in ("c_mps", "m", "v_min_mps", "v_max_mps", "omega_max_radps", "turn_length_m"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise InputError(expected(name, "a positive finite number", v))
        if self.v_min_mps > self.v_max_mps:
            raise InputError(expected("v_min_mps", f"<= v_max_mps ({self.v_max_mps})", self.v_min_mps))

    @property
    def u_max_mps(self) -> float:
        """Inner speed saturation of eq. 22: ``(v_max - v_min) / 2``."""
        return (self.v_max_mps - self.v_min_mps) / 2.0


@dataclass(frozen=True, eq=False)
class LawGraph:
    """Directed edges ``src <- dst`` with their gain block ``(a, b)`` and desired distance."""

    n: int
    src: NDArray[np.int64]
    dst: NDArray[np.int64]
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    d_star_m: NDArray[np.float64]

    @classmethod
    def build(cls, formation: Formation, design: GainDesign) -> LawGraph:
        src, dst, a, b = design.blocks(formation)
        e = formation.edges
        keys = e[:, 0] * formation.n + e[:, 1]
        lo, hi = np.minimum(src, dst), np.maximum(src, dst)
        d = formation.distances_m[np.searchsorted(keys, lo * formation.n + hi)]
        return cls(formation.n, src, dst, a, b, d)

    def row(
        self, i: int
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Agent ``i``'s neighbours and their ``(a, b, d*)``, in the order the sum uses."""
        sel = self.src == i
        return self.dst[sel], self.a[sel], self.b[sel], self.d_star_m[sel]


def distance_term(d_m: NDArray[np.float64], d_star_m: NDArray[np.float64], m: float) -> NDArray[np.float64]:
    """``f(d - d*) = arctan(d - d*) / m`` (eq. 8): bounded, odd, ``x f(x) > 0``."""
    return np.arctan(d_m - d_star_m) / m


def saturate(
    psi_rad: NDArray[np.float64], u: NDArray[np.float64], p: NDArray[np.float64], params: LawParams
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Eq. 21-22: project ``u`` and ``c p`` on heading and normal and saturate; ``(v, omega)``."""
    ch, sh = np.cos(psi_rad), np.sin(psi_rad)
    along = ch * u[..., 0] + sh * u[..., 1]
    normal = -sh * u[..., 0] + ch * u[..., 1]
    p_along = ch * p[..., 0] + sh * p[..., 1]
    p_normal = -sh * p[..., 0] + ch * p[..., 1]
    umax, wmax = params.u_max_mps, params.omega_max_radps
    v = np.clip(np.clip(along, -umax, umax) + params.c_mps * p_along, params.v_min_mps, params.v_max_mps)
    length = params.turn_length_m  # 1.0, the paper's law, divides exactly (x / 1.0 == x)
    omega = np.clip(np.clip(normal / length, -wmax, wmax) + params.c_mps * (p_normal / length), -wmax, wmax)
    return v, omega


def _finite(name: str, arr: NDArray[np.float64]) -> None:
    if not np.all(np.isfinite(arr)):
        raise InputError(expected(name, "finite numbers", Shown("NaN or infinity")))


def formation_step(
    positions_m: ArrayLike,
    psi_rad: ArrayLike,
    graph: LawGraph,
    params: LawParams,
    p: ArrayLike,
    extra_mps: ArrayLike | None = None,
    active: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Commands ``(v_mps, omega_radps)`` for all agents in one vectorised step.

    Parameters
    ----------
    positions_m : (n, 2) planar positions.
    psi_rad : (n,) headings, counter-clockwise from +x.
    p : (2,) or (n, 2) unit desired direction(s).
    extra_mps : optional (n, 2) velocity added to ``u`` (path tracking).
    active : optional (n,) mask; an inactive agent is absent for its neighbours and gets
        ``(nan, nan)`` (it receives no command).
    """
    q = np.asarray(positions_m, dtype=float)
    psi = np.asarray(psi_rad, dtype=float)
    n = graph.n
    if q.shape != (n, 2) or psi.shape != (n,):
        raise InputError(expected("positions_m/psi_rad", f"shapes ({n}, 2) and ({n},)", (q.shape, psi.shape)))
    pv = np.broadcast_to(np.asarray(p, dtype=float), (n, 2))
    _finite("positions_m", q)
    _finite("psi_rad", psi)
    _finite("p", pv)
    dq = q[graph.dst] - q[graph.src]
    dx, dy = dq[:, 0], dq[:, 1]
    f = distance_term(np.hypot(dx, dy), graph.d_star_m, params.m)
    ux = (graph.a + f) * dx + graph.b * dy
    uy = (graph.a + f) * dy - graph.b * dx
    mask = None
    if active is not None:
        mask = np.asarray(active, dtype=bool)
        live = mask[graph.src] & mask[graph.dst]
        ux, uy = ux * live, uy * live
    u = np.stack([np.bincount(graph.src, ux, n), np.bincount(graph.src, uy, n)], axis=1)
    if extra_mps is not None:
        extra = np.asarray(extra_mps, dtype=float)
        _finite("extra_mps", extra)
        u = u + extra
    v, omega = saturate(psi, u, pv, params)
    if mask is not None:
        v = np.where(mask, v, np.nan)
        omega = np.where(mask, omega, np.nan)
    return v, omega


def agent_step(
    psi_rad: float,
    rel_m: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    d_star_m: ArrayLike,
    params: LawParams,
    p: ArrayLike,
    extra_mps: ArrayLike | None = None,
) -> tuple[float, float]:
    """One agent's command from its heading and its neighbours' relative positions.

    ``rel_m`` (k, 2) holds ``q_j - q_i`` for each present neighbour ``j`` with gain block
    ``(a_j, b_j)`` and desired distance ``d*_j``. Returns ``(v_mps, omega_radps)``.
    """
    rel = np.asarray(rel_m, dtype=float).reshape(-1, 2)
    av, bv, dv = (np.asarray(x, dtype=float).reshape(-1) for x in (a, b, d_star_m))
    if not (av.size == bv.size == dv.size == rel.shape[0]):
        raise InputError(
            expected("rel_m/a/b/d_star_m", "one row per neighbour", (rel.shape, av.size, bv.size, dv.size))
        )
    if not math.isfinite(psi_rad):
        raise InputError(expected("psi_rad", "a finite heading", psi_rad))
    _finite("rel_m", rel)
    pv = np.asarray(p, dtype=float).reshape(2)
    _finite("p", pv)
    dx, dy = rel[:, 0], rel[:, 1]
    f = distance_term(np.hypot(dx, dy), dv, params.m)
    u = np.zeros((1, 2))
    # sequential sums, in the same order as the vectorised bincount
    for k in range(rel.shape[0]):
        u[0, 0] += (av[k] + f[k]) * dx[k] + bv[k] * dy[k]
        u[0, 1] += (av[k] + f[k]) * dy[k] - bv[k] * dx[k]
    if extra_mps is not None:
        extra = np.asarray(extra_mps, dtype=float).reshape(1, 2)
        _finite("extra_mps", extra)
        u = u + extra
    v, omega = saturate(np.array([psi_rad]), u, pv.reshape(1, 2), params)
    return float(v[0]), float(omega[0])


def agents_step(
    psi_rad: ArrayLike,
    owner: ArrayLike,
    rel_m: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    d_star_m: ArrayLike,
    params: LawParams,
    p: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`agent_step` for ``k`` agents at once: ``(v_mps, omega_radps)``, each ``(k,)``.

    Row ``e`` of ``rel_m`` (e, 2), ``a``, ``b`` and ``d_star_m`` (e,) is one present neighbour
    term of agent ``owner[e]`` (in ``0..k-1``); ``psi_rad`` (k,) and ``p`` (k, 2) are the agents'
    headings and desired directions. An agent's terms are summed in the order of its rows, as
    :func:`agent_step` sums them, so each agent gets exactly what :func:`agent_step` gives it.
    An agent with no row gets the command of no neighbour terms.
    """
    psi = np.asarray(psi_rad, dtype=float).reshape(-1)
    k = psi.size
    own = np.asarray(owner).reshape(-1)
    if own.size == 0:
        own = own.astype(np.int64)
    rel = np.asarray(rel_m, dtype=float).reshape(-1, 2)
    av, bv, dv = (np.asarray(x, dtype=float).reshape(-1) for x in (a, b, d_star_m))
    pv = np.asarray(p, dtype=float)
    if pv.shape != (k, 2):
        raise InputError(expected("p", f"shape ({k}, 2), one direction per agent", pv.shape))
    if not (own.size == av.size == bv.size == dv.size == rel.shape[0]):
        raise InputError(
            expected("owner/rel_m/a/b/d_star_m", "one row per neighbour term", (own.size, rel.shape, av.size))
        )
    if own.size and (own.dtype.kind not in "iu" or own.min() < 0 or own.max() >= k):
        got = Shown(f"{own.dtype} values {own.min()}..{own.max()}")
        raise InputError(expected("owner", f"integer agent indices in 0..{k - 1}", got))
    _finite("psi_rad", psi)
    _finite("rel_m", rel)
    _finite("p", pv)
    dx, dy = rel[:, 0], rel[:, 1]
    f = distance_term(np.hypot(dx, dy), dv, params.m)
    ux = (av + f) * dx + bv * dy
    uy = (av + f) * dy - bv * dx
    u = np.stack([np.bincount(own, ux, k), np.bincount(own, uy, k)], axis=1)
    return saturate(psi, u, pv, params)


def keep_gaps(
    graph: LawGraph,
    q_m: NDArray[np.float64],
    psi_rad: NDArray[np.float64],
    active: NDArray[np.bool_],
    p: ArrayLike,
    params: LawParams,
    slots_m: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`formation_step` with the gaps kept: an inactive agent's terms come from its slot
    where the formation is (``slots_m`` (n, 2), the agents' places; shifted by
    :func:`gcs.formation.shapes.slot_shift_m`), and it gets ``(nan, nan)``. Dropped, the
    others' terms do not balance at the shape: a vehicle cut off on the path left the other
    five some 5 m further behind their reference at every waypoint."""
    shift = slot_shift_m(slots_m, q_m, active)
    q = np.where(active[:, None], q_m, np.asarray(slots_m, dtype=float) + shift)
    v, w = formation_step(q, np.where(active, psi_rad, 0.0), graph, params, p)
    return np.where(active, v, np.nan), np.where(active, w, np.nan)


def loop_gains_per_s(graph: LawGraph, params: LawParams) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per agent, the largest gains (1/s) from a position error to the velocity ``u_i`` the law
    asks for (eq. 5 linearised at the shape; each edge's part at most this, whatever its
    direction), summed over its neighbours: its gain blocks' norms, and the distance term's
    slopes ``f'(0) d* = d* / m``. The loop gain ``K`` is their sum."""
    blocks = np.bincount(graph.src, np.hypot(graph.a, graph.b), graph.n)
    return blocks, np.bincount(graph.src, graph.d_star_m / params.m, graph.n)


def tuned_for_response(
    blocks_per_s: float,
    distance_per_s: float,
    response_s: float,
    c_mps: float,
    m: float,
    gain_max_per_s: float,
) -> tuple[float, float, float]:
    """``(gain_max_per_s, m, turn_length_m)`` that fly a vehicle answering in ``response_s``
    (half a control period, its turn lag and any loop delay not compensated), from one agent's
    loop gains (:func:`loop_gains_per_s`).

    Linearised, a lateral error ``y`` flies ``y' = c psi`` and the turn rate follows ``(-K y -
    c psi) / L`` through a first-order lag ``tau``: ``tau L s^3 + L s^2 + c s + c K = 0``,
    stable (Routh) only while ``K tau < 1``. Its turn loop ``c / L`` stays below ``1 / tau``
    for ``L >= c tau``, and its damping ``sqrt(c / (K L)) / 2`` is at least ``1 / sqrt(2)`` for
    ``L <= c / (2 K)``. At ``K tau = 1/4`` the two leave ``[c tau, 2 c tau]``, and ``L`` is its
    middle on a log scale. Of that ``K``, the gain blocks (which hold the shape) keep up to half
    and the distance term (which holds its size) gets the rest; parts already within it are kept."""
    if not (blocks_per_s >= 0 and distance_per_s > 0 and response_s > 0):
        raise InputError(
            expected("blocks_per_s/distance_per_s/response_s", "positive numbers",
                     (blocks_per_s, distance_per_s, response_s))
        )  # fmt: skip
    budget = 0.25 / response_s
    k_blocks = min(1.0, 0.5 * budget / blocks_per_s) if blocks_per_s > 0 else 1.0
    k_distance = min(1.0, (budget - k_blocks * blocks_per_s) / distance_per_s)
    return gain_max_per_s * k_blocks, m / k_distance, math.sqrt(2.0) * c_mps * response_s
