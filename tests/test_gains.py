"""Gain design: both designers verify on the paper's formations and at scale; bad graphs are refused."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.errors import DesignError
from gcs.formation import gains as G
from gcs.formation.shapes import make_formation, parallelogram_lattice, square_triangle, triangle_lattice

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core

PAPER = {
    "six": triangle_lattice(3, 10.0),
    "sixteen": square_triangle(4, 40.0),
    "ten": triangle_lattice(4, 20.0),
}


def _check_closed_loop(f, d) -> None:
    """Independent check on the real 2n x 2n matrix: residuals, symmetry, block form, spectrum."""
    L = G.laplacian(f, d.edge_gains)
    A = G.real_form(L).toarray()
    K = G.kernel_vectors(f)
    scale = np.abs(A).sum(axis=1).max()
    assert np.max(np.linalg.norm(A @ K, axis=0) / (scale * np.linalg.norm(K, axis=0))) < 1e-9
    assert np.allclose(A, A.T, atol=1e-12 * scale)
    for i, j in f.edges:
        blk = A[2 * i : 2 * i + 2, 2 * j : 2 * j + 2]
        assert blk[0, 0] == pytest.approx(blk[1, 1]) and blk[0, 1] == pytest.approx(-blk[1, 0])
    lam = np.linalg.eigvalsh(A)
    tol = 1e-9 * np.abs(lam).max()
    assert np.sum(np.abs(lam) <= tol) == 4
    assert np.all(lam <= tol)
    assert -lam[-5] == pytest.approx(d.rate_per_s, rel=1e-6)


@pytest.mark.parametrize("name", list(PAPER))
@pytest.mark.parametrize("method", ["sdp", "closed-form"])
def test_paper_formations_design_and_verify(name: str, method: str) -> None:
    f = PAPER[name]
    d = G.design(f, method, 1.0)
    assert d.verification.ok and d.verification.symmetric
    assert d.verification.kernel_residual_max < 1e-9
    assert np.max(np.abs(d.edge_gains)) <= 1.0 + 1e-6
    _check_closed_loop(f, d)


@pytest.mark.parametrize("name", list(PAPER))
def test_sdp_rate_at_least_closed_form_at_equal_bound(name: str) -> None:
    f = PAPER[name]
    sdp = G.design_sdp(f, 1.0, formulation="dense")
    cf = G.design_closed_form(f, 1.0)
    assert sdp.rate_per_s >= cf.rate_per_s * (1 - 1e-6)


def test_anchored_formulation_certifies_and_reports_true_rate() -> None:
    f = PAPER["sixteen"]
    d = G.design_sdp(f, 1.0, formulation="anchored")
    assert d.formulation == "anchored"
    assert 0 < d.certificate_eps <= d.rate_per_s * (1 + 1e-6)  # interlacing: eps bounds the rate
    _check_closed_loop(f, d)


def test_sparse_formulation_reaches_the_anchored_optimum_and_verifies() -> None:
    # the same LMI over the edge gains (kernel equations as constraints, projected after the
    # solve) and over a dense basis of them: the optimum eps is one number; a wrong entry in the
    # sparse map moves it or fails the verifier
    for f in (parallelogram_lattice(5, 5, 10.0), PAPER["sixteen"]):
        s = G.design_sdp(f, 1.0, formulation="sparse")
        a = G.design_sdp(f, 1.0, formulation="anchored")
        assert s.formulation == "sparse" and s.verification.ok, s.verification.reason
        assert s.certificate_eps == pytest.approx(a.certificate_eps, rel=1e-4)
        assert 0 < s.certificate_eps <= s.rate_per_s * (1 + 1e-6)
        assert s.verification.kernel_residual_max < 1e-12  # exact kernel, not the solver's 1e-6
        assert np.max(np.abs(s.edge_gains)) <= 1.0 + 1e-12
        _check_closed_loop(f, s)
    assert G.design_sdp(parallelogram_lattice(5, 5, 10.0), 1.0).formulation == "sparse"  # auto above 24


DATA = Path(__file__).resolve().parent / "data"
DESIGN_FILE = """
import json, sys
from gcs.formation import gains as G
from gcs.formation.shapes import make_formation
doc = json.load(open(sys.argv[1]))
d = G.design_sdp(make_formation(doc["positions_m"], doc["edges"]), 1.0)
print(json.dumps({"formulation": d.formulation, "ok": d.verification.ok, "eps": d.certificate_eps}))
"""


def test_a_formation_whose_clique_merging_never_finished_designs() -> None:
    """An untuned formation (80 random points, Delaunay edges thinned): with Clarabel's default
    clique merging its setup ran for over 10 minutes, so the design runs in its own process with
    a bound a hundred times what it needs (about 1 s) and fails instead of hanging."""
    try:
        out = subprocess.run(
            [sys.executable, "-c", DESIGN_FILE, str(DATA / "thinned_delaunay_80.json")],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("the 80-agent design did not finish within 120 s (the solver's clique merging)")
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["formulation"] == "sparse" and got["ok"] and got["eps"] > 0


def test_a_fast_solve_the_verifier_cannot_use_is_solved_again_refined(monkeypatch) -> None:
    """The sparse design first solves without iterative refinement; when that attempt fails (here:
    one iteration allowed), it solves again with the full settings and says so."""
    monkeypatch.setattr(G, "SPARSE_FAST", {"iterative_refinement_enable": False, "max_iter": 1})
    said: list[str] = []
    f = parallelogram_lattice(5, 5, 10.0)
    d = G.design_sdp(f, 1.0, formulation="sparse", on_status=said.append)
    assert d.verification.ok and d.solver_status.endswith("(refined)")
    assert any("solving again with iterative refinement" in m for m in said)
    ref = G.design_sdp(f, 1.0, formulation="anchored")
    assert d.certificate_eps == pytest.approx(ref.certificate_eps, rel=1e-4)


def test_sparse_map_is_the_real_form_of_the_reduced_laplacian() -> None:
    f = parallelogram_lattice(4, 5, 10.0)
    rng = np.random.default_rng(7)
    w = rng.normal(size=len(f.edges)) + 1j * rng.normal(size=len(f.edges))
    x = np.concatenate([w.real, w.imag])
    Q = G._row_space(G.kernel_constraints(f))
    x = x - Q @ (Q.T @ x)  # onto the kernel equations (they make Im L_ii zero, which the map omits)
    assert np.abs(G.kernel_constraints(f) @ x).max() < 1e-12
    w = x[: len(f.edges)] + 1j * x[len(f.edges) :]
    keep = np.setdiff1d(np.arange(f.n), [0, 7])
    size = 2 * len(keep)
    R = (G._reduced_real_form_map(f, keep) @ x).reshape(size, size, order="F")
    M = G.laplacian(f, w).toarray()[np.ix_(keep, keep)]
    assert np.allclose(R, np.block([[M.real, -M.imag], [M.imag, M.real]]), atol=1e-12)


@pytest.mark.parametrize(("rows", "cols"), [(25, 40), (100, 100)])
def test_closed_form_scales(rows: int, cols: int) -> None:
    f = parallelogram_lattice(rows, cols, 10.0)
    t0 = time.perf_counter()
    d = G.design_closed_form(f, 1.0)
    elapsed = time.perf_counter() - t0
    assert d.verification.ok, d.verification.reason
    assert d.verification.kernel_dim == 4
    assert d.verification.rate_per_s > 0
    print(f"closed form n={f.n}: design+verify {elapsed:.2f} s ({d.verification.spectrum_method} spectrum)")


def _with_pendant():
    q = [[0, 0], [10, 0], [5, 8], [20, 0]]
    return make_formation(q, [[0, 1], [1, 2], [0, 2], [1, 3]])


@pytest.mark.parametrize("method", ["sdp", "closed-form"])
def test_single_neighbour_agent_is_refused(method: str) -> None:
    with pytest.raises(DesignError, match=r"agent 4 has 1 neighbour\(s\) \(\[2\]\), expected at least 2"):
        G.design(_with_pendant(), method, 1.0)


def test_hinged_triangles_are_refused_by_closed_form() -> None:
    # two triangles sharing only agent 2 (a hinge): the kernel would be 3-dimensional
    q = [[0, 0], [10, 0], [5, 8], [15, 8], [10, 16]]
    f = make_formation(q, [[0, 1], [1, 2], [0, 2], [2, 3], [3, 4], [2, 4]])
    with pytest.raises(DesignError, match="groups joined only at single agents"):
        G.design_closed_form(f, 1.0)
    with pytest.raises(DesignError):
        G.design_sdp(f, 1.0)


def test_verifier_rejects_a_corrupted_design() -> None:
    f = PAPER["six"]
    d = G.design_closed_form(f, 1.0)
    bad = d.edge_gains.copy()
    bad[0] += 1e-3
    v = G.verify(f, bad)
    assert not v.ok and "kernel residual" in v.reason
    flipped = -d.edge_gains  # A would be positive semidefinite: unstable
    v2 = G.verify(f, flipped)
    assert not v2.ok and "positive eigenvalue" in v2.reason


def test_design_is_invariant_to_rotation_and_translation() -> None:
    from gcs.formation.shapes import rotated

    f = PAPER["ten"]
    g = rotated(f, 1.1)
    g = make_formation(g.positions_m + [300.0, -50.0], g.edges)
    a, b = G.design_closed_form(f), G.design_closed_form(g)
    np.testing.assert_allclose(a.edge_gains, b.edge_gains, atol=1e-12)


def test_cache_reuses_and_survives_corruption(tmp_path) -> None:
    from gcs.formation.cache import cached_design

    f = PAPER["sixteen"]
    first = cached_design(f, "sdp", 1.0, directory=tmp_path)
    assert not first.from_cache
    second = cached_design(f, "sdp", 1.0, directory=tmp_path)
    assert second.from_cache
    np.testing.assert_array_equal(first.edge_gains, second.edge_gains)
    for npz in tmp_path.glob("*.npz"):
        np.savez(npz, edge_gains=np.ones_like(first.edge_gains))
    messages: list[str] = []
    third = cached_design(f, "sdp", 1.0, directory=tmp_path, on_status=messages.append)
    assert not third.from_cache and any("failed verification" in m for m in messages)
    assert third.verification.ok
