"""Gain design for the barycentric term (paper eqs. 7, 13-15; the SDP of its reference [14]).

Agent positions are complex numbers ``z = x + i y``. A gain block
``A_ij = [[a, b], [-b, a]]`` acts on ``q_j - q_i`` as multiplication by ``g_ij = a - i b``,
so the aggregate ``A`` (eq. 13) is the real form of a complex matrix ``-L`` with zero row
sums. We design ``L`` Hermitian positive semidefinite with kernel exactly ``span{1, z*}``:
then ``A`` is symmetric negative semidefinite (the Lyapunov function of eq. 18 needs that),
its four real zero eigenvalues belong to ``1, 1_perp, q*, q*_perp`` (eqs. 14-15), and every
other eigenvalue is ``-lambda_k(L) <= -rate``.

Designs are stored as one complex number per undirected edge ``(i < j)``: ``w_e = L_ij``
(``L_ji = conj(w_e)``, ``L_ii = -sum_j L_ij``). Agent ``i`` uses ``g_ij = -L_ij`` for
neighbour ``j``.

Two designers share one verifier:

* :func:`design_closed_form`: each triangle ``(i, j, k)`` adds ``v v^H / |v|^2`` with
  ``v = conj(z_j - z_k, z_k - z_i, z_i - z_j)``; O(n), any size.
* :func:`design_sdp`: maximise the rate subject to a bound on every gain block's norm
  ``|g_ij| <= gain_max``, over an exact parametrisation of the kernel equations (a null-space
  basis of the linear constraints, so they hold to round-off). Formulation ``dense`` puts
  ``Q^H L Q >= eps I`` on the complement basis ``Q`` (eps is the rate); ``anchored`` puts
  ``L_red >= eps I`` on the principal submatrix without two anchor agents, which keeps the
  graph's sparsity (eps then certifies stability; the true rate is reported after solving).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from gcs.errors import DesignError, InputError, Shown, expected
from gcs.formation.shapes import Formation

DENSE_SPECTRUM_MAX_N = 1500
RESIDUAL_TOL = 1e-9


@dataclass(frozen=True)
class Verification:
    """What the verifier measured on a design."""

    kernel_residual_max: float  # max relative |A v| over v in {1, 1_perp, q*, q*_perp}
    asymmetry: float  # |A - A^T|_max / |A|_max
    rate_per_s: float  # smallest non-zero eigenvalue magnitude of A
    max_real_nonzero_eig: float  # = -rate_per_s
    eig_max_abs: float  # largest eigenvalue magnitude of A
    kernel_dim: int  # real dimension of the numerical kernel (4 when valid)
    spectrum_method: str  # "dense" or "sparse"
    ok: bool
    reason: str

    @property
    def symmetric(self) -> bool:
        return self.asymmetry <= RESIDUAL_TOL


@dataclass(frozen=True, eq=False)
class GainDesign:
    """A verified design: one complex ``L_ij`` per edge of ``formation.edges``."""

    method: str  # "sdp" | "closed-form"
    formulation: str  # "dense" | "anchored" | "triangles"
    edge_gains: NDArray[np.complex128]
    gain_max: float
    design_time_s: float
    verification: Verification
    certificate_eps: float = math.nan
    solver_status: str = ""
    from_cache: bool = False
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def rate_per_s(self) -> float:
        return self.verification.rate_per_s

    def blocks(
        self, formation: Formation
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Directed gain blocks: ``(src, dst, a, b)`` with ``A_src,dst = [[a, b], [-b, a]]``.

        Both directions of every edge, sorted by ``src`` then ``dst``.
        """
        e = formation.edges
        g_fwd = -self.edge_gains  # agent i, neighbour j: g_ij = -L_ij
        g_rev = -np.conj(self.edge_gains)  # agent j, neighbour i: g_ji = -conj(L_ij)
        src = np.concatenate([e[:, 0], e[:, 1]])
        dst = np.concatenate([e[:, 1], e[:, 0]])
        g = np.concatenate([g_fwd, g_rev])
        order = np.lexsort((dst, src))
        return src[order], dst[order], g.real[order].copy(), (-g.imag)[order].copy()


def laplacian(formation: Formation, edge_gains: NDArray[np.complex128]) -> sp.csr_matrix:
    """The complex Hermitian ``L`` (n x n, sparse) of a design."""
    n, e = formation.n, formation.edges
    w = np.asarray(edge_gains, dtype=complex)
    off = sp.coo_matrix(
        (np.concatenate([w, np.conj(w)]), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)
    )
    off = off.tocsr()
    diag = -np.asarray(off.sum(axis=1)).ravel()
    return (off + sp.diags(diag)).tocsr()


def real_form(L: sp.spmatrix) -> sp.csr_matrix:
    """The aggregate gain matrix ``A`` (2n x 2n) of eq. 13: the real form of ``-L``.

    Coordinates are interleaved ``[x_0, y_0, x_1, y_1, ...]``; block ``ij`` is
    ``[[Re M, -Im M], [Im M, Re M]]`` for ``M = -L``.
    """
    M = sp.coo_matrix(-L)
    r, c, v = M.row, M.col, M.data
    rows = np.concatenate([2 * r, 2 * r, 2 * r + 1, 2 * r + 1])
    cols = np.concatenate([2 * c, 2 * c + 1, 2 * c, 2 * c + 1])
    data = np.concatenate([v.real, -v.imag, v.imag, v.real])
    n2 = 2 * L.shape[0]
    return sp.coo_matrix((data, (rows, cols)), shape=(n2, n2)).tocsr()


def kernel_vectors(formation: Formation) -> NDArray[np.float64]:
    """The four required kernel vectors of ``A`` as columns: ``1, 1_perp, q*, q*_perp``."""
    n, q = formation.n, formation.positions_m
    one = np.tile([1.0, 0.0], n)
    one_p = np.tile([0.0, 1.0], n)
    qs = q.reshape(-1)
    qs_p = np.stack([-q[:, 1], q[:, 0]], axis=1).reshape(-1)
    return np.stack([one, one_p, qs, qs_p], axis=1)


def _spectrum_dense(L: sp.spmatrix) -> NDArray[np.float64]:
    return sla.eigvalsh(L.toarray())


def _spectrum_sparse(L: sp.csr_matrix, anchors: tuple[int, int]) -> tuple[NDArray[np.float64], bool, float]:
    """Three eigenvalues of ``L`` nearest 0 (shift-invert), PD-ness of ``L_red`` by LDL inertia, and |L|."""
    n = L.shape[0]
    lmax = float(spla.eigsh(L, k=1, which="LA", return_eigenvectors=False, tol=1e-6)[0])
    shift = -1e-6 * lmax
    near = np.sort(spla.eigsh(L, k=3, sigma=shift, which="LM", return_eigenvectors=False))
    keep = np.setdiff1d(np.arange(n), np.array(anchors))
    Lr = L[keep][:, keep].tocsc()
    try:
        lu = spla.splu(Lr, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError:
        return near, False, lmax
    symmetric_pivots = bool(np.array_equal(lu.perm_r, lu.perm_c))
    pd = symmetric_pivots and bool(np.all(lu.U.diagonal().real > 0))
    return near, pd, lmax


def _anchors(formation: Formation) -> tuple[int, int]:
    """Two distinct anchor agents far apart (any two distinct positions work in exact arithmetic)."""
    q = formation.positions_m
    c = q.mean(axis=0)
    a0 = int(np.argmax(np.linalg.norm(q - c, axis=1)))
    a1 = int(np.argmax(np.linalg.norm(q - q[a0], axis=1)))
    return a0, a1


def verify(formation: Formation, edge_gains: NDArray[np.complex128]) -> Verification:
    """Check symmetry, the four kernel residuals and the spectrum of a design.

    Residuals are ``|A v| / (|A|_inf |v|)``; the design is valid when they and the asymmetry
    are below 1e-9, exactly four real eigenvalues are numerically zero and all others are
    negative.
    """
    w = np.asarray(edge_gains)
    if w.shape != (len(formation.edges),) or not np.all(np.isfinite(w)):
        raise InputError(
            expected("edge_gains", f"{len(formation.edges)} finite complex gains", Shown(f"shape {w.shape}"))
        )
    L = laplacian(formation, w)
    A = real_form(L)
    a_inf = float(abs(A).sum(axis=1).max()) if A.nnz else 0.0
    if a_inf == 0.0:
        return Verification(
            math.inf, 0.0, 0.0, 0.0, 0.0, 2 * formation.n, "none", False, "all gains are zero"
        )
    K = kernel_vectors(formation)
    resid = np.linalg.norm(A @ K, axis=0) / (a_inf * np.linalg.norm(K, axis=0))
    asym = float(abs(A - A.T).max()) / float(abs(A).max())
    n = formation.n
    if n <= DENSE_SPECTRUM_MAX_N:
        lam = _spectrum_dense(L)
        lmax = float(lam[-1])
        tol = 1e-9 * lmax
        kdim = int(np.sum(np.abs(lam) <= tol))
        negative = bool(lam[0] < -tol)
        rate = float(lam[2]) if n > 2 else 0.0
        pd_red = not negative and kdim == 2
        method = "dense"
    else:
        near, pd_red, lmax = _spectrum_sparse(L, _anchors(formation))
        tol = 1e-9 * lmax
        kdim = int(np.sum(np.abs(near) <= tol))
        negative = bool(near[0] < -tol) or not pd_red
        rate = float(near[2])
        method = "sparse"
    reasons = []
    if resid.max() > RESIDUAL_TOL:
        names = ["1", "1_perp", "q*", "q*_perp"]
        worst = int(np.argmax(resid))
        reasons.append(f"kernel residual |A {names[worst]}| = {resid[worst]:.2e} exceeds {RESIDUAL_TOL:g}")
    if asym > RESIDUAL_TOL:
        reasons.append(f"A is not symmetric (relative asymmetry {asym:.2e})")
    if negative:
        reasons.append("A has a positive eigenvalue (L is not positive semidefinite)")
    if kdim != 2:
        reasons.append(
            f"A has {2 * kdim} zero eigenvalues, expected exactly 4: the graph is not rigid enough "
            "for a barycentric design (each agent needs neighbours that fix it in the plane)"
        )
    ok = not reasons
    return Verification(
        kernel_residual_max=float(resid.max()),
        asymmetry=asym,
        rate_per_s=rate if ok else max(rate, 0.0),
        max_real_nonzero_eig=-rate,
        eig_max_abs=lmax,
        kernel_dim=2 * kdim,
        spectrum_method=method,
        ok=ok,
        reason="; ".join(reasons) if reasons else "ok",
    )


def _check_gain_max(gain_max: float) -> float:
    if not isinstance(gain_max, int | float) or not (math.isfinite(gain_max) and gain_max > 0):
        raise InputError(expected("gain_max", "a positive finite gain bound in 1/s", gain_max))
    return float(gain_max)


def _precheck_degrees(formation: Formation) -> None:
    deg = formation.degrees()
    low = np.flatnonzero(deg < 2)
    if low.size:
        k = int(low[0])
        raise DesignError(
            f"formation: agent {k + 1} has {int(deg[k])} neighbour(s) "
            f"({(formation.neighbours(k) + 1).tolist()}), expected at least 2: an agent with a single "
            "neighbour cannot be fixed in the plane, so no barycentric design exists"
        )


def _finish(formation: Formation, w: NDArray[np.complex128], **kw: object) -> GainDesign:
    ver = verify(formation, w)
    if not ver.ok:
        raise DesignError(f"gain design ({kw.get('method')}) failed verification: {ver.reason}")
    return GainDesign(edge_gains=w, verification=ver, **kw)  # type: ignore[arg-type]


def design_closed_form(
    formation: Formation, gain_max: float = 1.0, timer: Callable[[], float] = time.perf_counter
) -> GainDesign:
    """Closed-form design from the formation's triangles, scaled so ``max |g_ij| = gain_max``.

    Raises :class:`DesignError` when an agent belongs to no triangle or the triangles are not
    connected through shared edges (the kernel would then be larger than ``span{1, z*}``).
    """
    t0 = timer()
    gmax = _check_gain_max(gain_max)
    _precheck_degrees(formation)
    n, e = formation.n, formation.edges
    tri = formation.triangles()
    covered = np.zeros(n, dtype=bool)
    covered[tri.ravel()] = True
    if not covered.all():
        k = int(np.flatnonzero(~covered)[0])
        raise DesignError(
            f"formation: agent {k + 1} belongs to no triangle of the graph (neighbours "
            f"{(formation.neighbours(k) + 1).tolist()}); the closed-form design needs a triangulated "
            "formation - add an edge between two of its neighbours or use --method sdp"
        )
    keys = e[:, 0] * n + e[:, 1]
    pairs = ((0, 1), (0, 2), (1, 2))
    tri_edges = np.stack([np.searchsorted(keys, tri[:, a] * n + tri[:, b]) for a, b in pairs], axis=1)
    _check_triangle_connectivity(tri_edges, len(tri))
    z = normalised_z(formation)
    zi, zj, zk = z[tri[:, 0]], z[tri[:, 1]], z[tri[:, 2]]
    v = np.conj(np.stack([zj - zk, zk - zi, zi - zj], axis=1))
    wt = 1.0 / np.sum(np.abs(v) ** 2, axis=1)
    w = np.zeros(len(e), dtype=complex)
    for col, (a, b) in enumerate(pairs):
        np.add.at(w, tri_edges[:, col], wt * v[:, a] * np.conj(v[:, b]))
    w *= gmax / np.max(np.abs(w))
    return _finish(
        formation,
        w,
        method="closed-form",
        formulation="triangles",
        gain_max=gmax,
        design_time_s=timer() - t0,
        solver_status="closed form",
    )


def _check_triangle_connectivity(tri_edges: NDArray[np.int64], n_tri: int) -> None:
    """Triangles must form one component through shared edges."""
    parent = np.arange(n_tri)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = int(parent[a])
        return a

    first: dict[int, int] = {}
    for t in range(n_tri):
        for ed in tri_edges[t]:
            ed = int(ed)
            if ed in first:
                ra, rb = find(first[ed]), find(t)
                if ra != rb:
                    parent[ra] = rb
            else:
                first[ed] = t
    roots = {find(t) for t in range(n_tri)}
    if len(roots) > 1:
        raise DesignError(
            f"formation: its triangles form {len(roots)} groups joined only at single agents or by "
            "bare edges; the closed-form design needs triangles connected through shared edges "
            "(the formation could hinge) - add edges or use --method sdp"
        )


def normalised_z(formation: Formation) -> NDArray[np.complex128]:
    """Nominal positions as complex numbers, centred and scaled to unit RMS radius.

    ``L 1 = 0`` and ``L z* = 0`` are invariant under translation, rotation and scaling of
    ``z*``, so designs are made on this well-conditioned copy.
    """
    z = formation.positions_m[:, 0] + 1j * formation.positions_m[:, 1]
    z = z - z.mean()
    return z / math.sqrt(float(np.mean(np.abs(z) ** 2)))


def kernel_constraints(formation: Formation) -> sp.csr_matrix:
    """The kernel equations as a sparse matrix ``C`` (3n x 2E) on real edge-gain vectors
    ``x = [Re w; Im w]``: rows ``i`` and ``n + i`` are the real and imaginary parts of
    ``(L z*)_i`` (with ``L 1 = 0`` built in), row ``2n + i`` the imaginary part of ``L_ii``."""
    n, e = formation.n, formation.edges
    E = len(e)
    z = normalised_z(formation)
    i, j = e[:, 0], e[:, 1]
    ar = np.arange(E)
    rows, cols, vals = [], [], []
    # row i: L_ij (z_j - z_i) with L_ij = w ; row j: conj(w) (z_i - z_j)
    for node, other, conj in ((i, j, False), (j, i, True)):
        c = z[other] - z[node]
        s = -1.0 if conj else 1.0
        for r, col, v in (
            (node, ar, c.real),  # real part: cr*alpha - s*ci*beta
            (node, E + ar, -s * c.imag),
            (n + node, ar, c.imag),  # imag part: ci*alpha + s*cr*beta
            (n + node, E + ar, s * c.real),
            (2 * n + node, E + ar, np.full(E, s)),  # Im of the row sum: s*beta
        ):
            rows.append(r)
            cols.append(col)
            vals.append(v)
    return sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 2 * E)
    ).tocsr()


def kernel_basis(formation: Formation) -> NDArray[np.float64]:
    """Orthonormal basis (2E x K) of real edge-gain vectors ``[Re w; Im w]`` satisfying exactly
    ``L 1 = 0`` with real diagonal and ``L z* = 0``."""
    return sla.null_space(kernel_constraints(formation).toarray(), rcond=1e-10)


def _row_space(C: sp.spmatrix) -> NDArray[np.float64]:
    """Orthonormal basis of the row space of ``C`` (QR with column pivoting of ``C^T``): the
    projection ``x - Q Q^T x`` onto the kernel equations is exact to round-off."""
    Q, R, _ = sla.qr(C.T.toarray(), mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > 1e-10 * d[0])) if d.size else 0
    return Q[:, :rank]


def _reduced_real_form_map(formation: Formation, keep: NDArray[np.int64]) -> sp.csr_matrix:
    """Sparse map from ``x = [Re w; Im w]`` to the real form of ``L[keep][:, keep]``, as a
    column-stacked ``(2m)^2`` vector (symmetric by construction; ``Im L_ii`` is left out: the
    kernel equations make it zero)."""
    n, e = formation.n, formation.edges
    E, m = len(e), len(keep)
    pos = np.full(n, -1)
    pos[keep] = np.arange(m)
    size = 2 * m
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []

    def put(r: int, c: int, var: int, v: float) -> None:
        rows.append(c * size + r)
        cols.append(var)
        vals.append(v)

    for k, (a, b) in enumerate(e):
        pa, pb = int(pos[a]), int(pos[b])
        for p in (pa, pb):  # Re L_pp = -sum of Re w over p's edges
            if p >= 0:
                put(p, p, k, -1.0)
                put(m + p, m + p, k, -1.0)
        if pa >= 0 and pb >= 0:  # M_ab = alpha + i beta, M_ba = alpha - i beta
            for r, c, s in ((pa, pb, 1.0), (pb, pa, -1.0)):
                put(r, c, k, 1.0)
                put(m + r, m + c, k, 1.0)
                put(m + r, c, E + k, s)  # Im M below the diagonal block
                put(r, m + c, E + k, -s)  # -Im M above
    return sp.coo_matrix((vals, (rows, cols)), shape=(size * size, 2 * E)).tocsr()


SPARSE_TOL = 1e-6  # the sparse formulation's solver tolerance: the verifier, not the solver, certifies
SPARSE_SETTINGS: dict[str, Any] = {
    "tol_gap_abs": SPARSE_TOL,
    "tol_gap_rel": SPARSE_TOL,
    "tol_feas": SPARSE_TOL,
    # Clarabel's default clique merging ("clique_graph") never finished the setup of some thinned
    # random formations (80 agents: over 10 minutes, tests/test_gains.py); "parent_child"
    # finished every formation tried, 0.1-0.2x slower on lattices
    "chordal_decomposition_merge_method": "parent_child",
}
# tried first: without iterative refinement of each Newton step the solve takes 0.6x the time on
# lattices of 100-200 agents, the same certificate to 4 digits; refused by the verifier (or the
# solver), the design is solved again with it
SPARSE_FAST: dict[str, Any] = {"iterative_refinement_enable": False}


def design_sdp(
    formation: Formation,
    gain_max: float = 1.0,
    formulation: str = "auto",
    verbose: bool = False,
    on_status: Callable[[str], None] | None = None,
    timer: Callable[[], float] = time.perf_counter,
) -> GainDesign:
    """Maximum-rate design by semidefinite programming (cvxpy + CLARABEL).

    ``formulation``:

    * ``dense``: the LMI on the complement of the kernel; its eps is the rate.
    * ``sparse``: the anchored LMI (``L`` without two anchor agents ``>= eps I``; eps certifies
      stability and bounds the rate below) over the edge gains themselves, the kernel equations
      as sparse equality constraints, the solution projected onto them exactly afterwards. Each
      LMI entry is one or a few gains, so the solver's chordal decomposition sees the graph.
    * ``anchored``: the same LMI over an orthonormal (dense) basis of the kernel equations: every
      LMI entry depends on every parameter. Kept to reproduce designs made before ``sparse``.
    * ``auto``: dense up to 24 agents, sparse above.

    ``on_status`` receives short progress messages.
    """
    import cvxpy as cp

    t0 = timer()
    gmax = _check_gain_max(gain_max)
    if formulation not in ("auto", "dense", "sparse", "anchored"):
        raise InputError(expected("formulation", "'auto', 'dense', 'sparse' or 'anchored'", formulation))
    _precheck_degrees(formation)
    form = ("dense" if formation.n <= 24 else "sparse") if formulation == "auto" else formulation
    say = on_status or (lambda _msg: None)
    n, e = formation.n, formation.edges
    E = len(e)
    say(f"kernel parametrisation ({n} agents, {E} edges)")
    Qc: NDArray[np.float64] | None = None
    B: NDArray[np.float64] | None = None
    if form == "sparse":
        C = kernel_constraints(formation)
        Qc = _row_space(C)
        K = 2 * E - Qc.shape[1]
    else:
        B = kernel_basis(formation)
        K = B.shape[1]
    if K == 0:
        raise DesignError(
            "formation: no gains satisfy the kernel equations on this graph (the graph is not rigid "
            "enough for a barycentric design: add edges)"
        )
    x = cp.Variable(2 * E) if form == "sparse" else None
    theta = None if form == "sparse" else cp.Variable(K)
    if x is not None:
        keep = np.setdiff1d(np.arange(n), list(_anchors(formation)))
        T = _reduced_real_form_map(formation, keep)
        size = 2 * len(keep)
        lmi = cp.reshape(T @ x, (size, size), order="F")
        gains = cp.vstack([x[:E], x[E:]])
        constraints = [C @ x == 0]
        opts: dict[str, Any] = dict(SPARSE_SETTINGS)
    else:
        assert theta is not None and B is not None
        T, size = _basis_map(formation, B, form)
        lmi = cp.reshape(T @ theta, (size, size), order="F")
        gains = cp.vstack([B[:E] @ theta, B[E:] @ theta])
        constraints = []
        opts = {}
    eps = cp.Variable()
    lmi = (lmi + lmi.T) / 2
    eye = sp.eye(size) if form == "sparse" else np.eye(size)
    constraints += [lmi - eps * eye >> 0, cp.norm(gains, 2, axis=0) <= gmax]
    prob = cp.Problem(cp.Maximize(eps), constraints)
    say(f"solving {form} SDP: {K} parameters, LMI {size}x{size}")

    def attempt(settings: dict[str, Any], note: str) -> GainDesign:
        """Solve with CLARABEL ``settings`` and verify; :class:`DesignError` when either refuses."""
        try:
            with warnings.catch_warnings():
                # "optimal_inaccurate" is reported in solver_status; the verifier decides
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                prob.solve(solver=cp.CLARABEL, verbose=verbose, **settings)
        except cp.error.SolverError as exc:
            raise DesignError(f"gain design (sdp): solver CLARABEL failed: {exc}") from exc
        status = str(prob.status)
        solved = (x if x is not None else theta).value  # type: ignore[union-attr]
        if status not in ("optimal", "optimal_inaccurate") or solved is None:
            raise DesignError(f"gain design (sdp): solver status {status!r}, expected 'optimal'")
        cert = float(eps.value)
        if cert <= 0:
            raise DesignError(
                f"gain design (sdp): best certificate eps = {cert:.3e} <= 0: no gains make every "
                "non-kernel eigenvalue negative on this graph (not rigid enough: add edges)"
            )
        if Qc is not None:
            # exact kernel, then the gain bound (a scale keeps the kernel); the verifier certifies
            xv = np.asarray(solved, dtype=float)
            xv = xv - Qc @ (Qc.T @ xv)
            top = float(np.max(np.hypot(xv[:E], xv[E:])))
            if top > gmax:
                xv *= gmax / top
            w = xv[:E] + 1j * xv[E:]
        else:
            assert B is not None
            th = np.asarray(solved)
            w = B[:E] @ th + 1j * (B[E:] @ th)
        say("verifying")
        return _finish(
            formation,
            w,
            method="sdp",
            formulation=form,
            gain_max=gmax,
            design_time_s=timer() - t0,
            certificate_eps=cert,
            solver_status=status + note,
        )

    if form != "sparse":
        return attempt(opts, "")
    try:
        return attempt(opts | SPARSE_FAST, "")
    except DesignError as exc:
        say(f"{exc}; solving again with iterative refinement")
        return attempt(opts, " (refined)")


def _basis_map(formation: Formation, B: NDArray[np.float64], form: str) -> tuple[sp.csr_matrix, int]:
    """The ``dense`` and ``anchored`` LMIs as a column-stacked linear map of the coefficients on
    the kernel basis ``B``, and the LMI's size."""
    n, E = formation.n, len(formation.edges)
    if form == "dense":
        V = np.stack([np.ones(n), normalised_z(formation)], axis=1)
        Q = sla.null_space(V.conj().T)  # n x (n-2), orthonormal complement of span{1, z*}
        keep = None
    else:
        Q = None
        keep = np.setdiff1d(np.arange(n), list(_anchors(formation)))
    cols = []
    for k in range(B.shape[1]):
        Lk = laplacian(formation, B[:E, k] + 1j * B[E:, k])
        M = (Q.conj().T @ (Lk @ Q)) if Q is not None else Lk[keep][:, keep].toarray()
        R = np.block([[M.real, -M.imag], [M.imag, M.real]])
        cols.append(sp.csr_matrix(R.reshape(-1, 1, order="F")))
    size = round(math.sqrt(cols[0].shape[0]))
    T = sp.hstack(cols).tocsr()
    T.data[np.abs(T.data) < 1e-14 * np.abs(T.data).max()] = 0.0
    T.eliminate_zeros()
    return T, size


def design(
    formation: Formation,
    method: str = "sdp",
    gain_max: float = 1.0,
    formulation: str = "auto",
    on_status: Callable[[str], None] | None = None,
) -> GainDesign:
    """Dispatch to :func:`design_sdp` or :func:`design_closed_form` by ``method``
    (``formulation`` and ``on_status`` matter to the SDP only)."""
    if method == "sdp":
        return design_sdp(formation, gain_max, formulation=formulation, on_status=on_status)
    if method == "closed-form":
        return design_closed_form(formation, gain_max)
    raise InputError(expected("method", "'sdp' or 'closed-form'", method))
