"""The hybrid law: vectorised and per-agent forms agree; saturations always hold; equilibrium."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.errors import InputError
from gcs.formation import gains as G
from gcs.formation.law import LawGraph, LawParams, agent_step, agents_step, formation_step
from gcs.formation.shapes import rotated, square_triangle, triangle_lattice
from gcs.model import unicycle_step

pytestmark = pytest.mark.deterministic  # no wall clock: make test runs these on every core

F16 = square_triangle(4, 40.0)
D16 = G.design_sdp(F16, 1.0)
GRAPH = LawGraph.build(F16, D16)
F6 = triangle_lattice(3, 10.0)
PARAMS = LawParams(8.0, 3.0, 8.0, 15.0, math.pi / 35)


def _per_agent(q, psi, p, extra=None, active=None):
    v = np.full(len(q), np.nan)
    w = np.full(len(q), np.nan)
    for i in range(len(q)):
        if active is not None and not active[i]:
            continue
        nb, a, b, d = GRAPH.row(i)
        if active is not None:
            keep = active[nb]
            nb, a, b, d = nb[keep], a[keep], b[keep], d[keep]
        ex = None if extra is None else extra[i]
        v[i], w[i] = agent_step(psi[i], q[nb] - q[i], a, b, d, PARAMS, p[i], ex)
    return v, w


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1.0, 500.0), st.booleans())
def test_vectorised_equals_per_agent(seed: int, spread: float, drop: bool) -> None:
    rng = np.random.default_rng(seed)
    q = rng.uniform(-spread, spread, (16, 2))
    psi = rng.uniform(-math.pi, math.pi, 16)
    ang = rng.uniform(-math.pi, math.pi, 16)
    p = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    active = rng.random(16) > 0.2 if drop else None
    v1, w1 = formation_step(q, psi, GRAPH, PARAMS, p, None, active)
    v2, w2 = _per_agent(q, psi, p, None, active)
    np.testing.assert_allclose(v1, v2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(w1, w2, rtol=0, atol=1e-12)
    live = ~np.isnan(v1)
    assert np.all((v1[live] >= PARAMS.v_min_mps) & (v1[live] <= PARAMS.v_max_mps))
    assert np.all(np.abs(w1[live]) <= PARAMS.omega_max_radps)


WIDE = LawParams(8.0, 3.0, 0.1, 100.0, 10.0)  # limits that rarely bind: the sums show through


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.booleans())
def test_agents_step_gives_each_agent_exactly_its_agent_step(seed: int, k: int, wide: bool) -> None:
    """The vectorised form of a process's agents: bit for bit what each agent computes alone,
    with 0 to 8 neighbour terms each (an agent with none included), saturated or not."""
    params = WIDE if wide else PARAMS
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 9, k)
    owner = np.repeat(np.arange(k), counts)
    e = int(counts.sum())
    rel = rng.uniform(-300.0, 300.0, (e, 2)) * rng.choice([1e-3, 1.0], (e, 1))
    a, b = rng.normal(0.0, 0.05, e), rng.normal(0.0, 0.05, e)
    d = rng.uniform(5.0, 80.0, e)
    psi = rng.uniform(-math.pi, math.pi, k)
    ang = rng.uniform(-math.pi, math.pi, k)
    p = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    v, w = agents_step(psi, owner, rel, a, b, d, params, p)
    assert v.shape == w.shape == (k,)
    for i in range(k):
        sel = owner == i
        one = agent_step(float(psi[i]), rel[sel], a[sel], b[sel], d[sel], params, p[i])
        assert (float(v[i]), float(w[i])) == one, (i, int(counts[i]))


def test_agents_step_refuses_what_it_cannot_use() -> None:
    one = dict(rel_m=[[10.0, 0.0]], a=[0.1], b=[0.0], d_star_m=[10.0], params=PARAMS)
    with pytest.raises(InputError, match=r"owner: expected integer agent indices in 0\.\.1"):
        agents_step([0.0, 0.0], [2], p=[[1.0, 0.0]] * 2, **one)
    with pytest.raises(InputError, match="owner: expected integer"):
        agents_step([0.0], [0.0], p=[[1.0, 0.0]], **one)
    with pytest.raises(InputError, match=r"p: expected shape \(2, 2\)"):
        agents_step([0.0, 0.0], [0], p=[1.0, 0.0], **one)
    with pytest.raises(InputError, match="owner/rel_m/a/b/d_star_m"):
        agents_step([0.0], [0, 0], p=[[1.0, 0.0]], **one)
    with pytest.raises(InputError, match="psi_rad: expected finite"):
        agents_step([np.nan], [0], p=[[1.0, 0.0]], **one)
    v, w = agents_step([0.5], [], [], [], [], [], PARAMS, [[1.0, 0.0]])  # no neighbour present
    assert (float(v[0]), float(w[0])) == agent_step(0.5, [], [], [], [], PARAMS, [1.0, 0.0])


def test_rigid_motion_is_an_equilibrium() -> None:
    """Nominal shape in any rotation/translation, all headings along p: v = c, omega = 0 (eq. 16)."""
    f = rotated(F16, 0.9)
    q = f.positions_m + [123.0, -45.0]
    p = np.array([math.cos(2.0), math.sin(2.0)])
    psi = np.full(16, 2.0)
    v, w = formation_step(q, psi, GRAPH, PARAMS, p)
    np.testing.assert_allclose(v, PARAMS.c_mps, atol=1e-9)
    np.testing.assert_allclose(w, 0.0, atol=1e-9)


def test_distance_term_pushes_toward_desired_scale() -> None:
    f6 = triangle_lattice(3, 10.0)
    d = G.design_closed_form(f6, 1.0)
    g = LawGraph.build(f6, d)
    params = LawParams(4.0, 3.0, 0.1, 100.0, 10.0)
    # the nominal shape scaled up 1.5x is in the barycentric kernel; only the distance term acts
    q = 1.5 * (f6.positions_m - f6.positions_m.mean(axis=0))
    psi = np.arctan2(-q[:, 1], -q[:, 0])  # every agent faces the centre
    v, _ = formation_step(q, psi, g, params, np.zeros(2))
    outer = np.linalg.norm(q, axis=1) > 1.0
    assert np.all(v[outer] > params.v_min_mps)  # they speed toward the centre to shrink


def test_non_finite_inputs_are_refused() -> None:
    q = F16.positions_m.copy()
    q[3, 0] = np.nan
    with pytest.raises(InputError, match="positions_m: expected finite numbers"):
        formation_step(q, np.zeros(16), GRAPH, PARAMS, np.array([1.0, 0.0]))
    with pytest.raises(InputError, match="rel_m"):
        agent_step(0.0, [[np.inf, 0.0]], [1.0], [0.0], [10.0], PARAMS, [1.0, 0.0])


def test_unicycle_step_is_exact_on_a_circle() -> None:
    q = np.zeros((1, 2))
    psi = np.zeros(1)
    v, w = np.array([10.0]), np.array([0.1])  # radius 100, centre (0, 100)
    for _ in range(1000):
        q, psi = unicycle_step(q, psi, v, w, 0.05)
    t = 50.0
    expect = np.array([100 * math.sin(0.1 * t), 100 * (1 - math.cos(0.1 * t))])
    np.testing.assert_allclose(q[0], expect, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1.5, 40.0))
def test_the_turn_length_divides_the_turn_rate_and_leaves_the_speed(seed: int, length_m: float) -> None:
    """``omega = r(r(h_perp^T u / L) + c h_perp^T p / L)``: where no limit binds, ``L`` divides
    the paper's turn rate (``L = 1``) and the speed is unchanged; every output stays saturated."""
    rng = np.random.default_rng(seed)
    q = F6.positions_m + rng.normal(0.0, 3.0, F6.positions_m.shape)
    psi = rng.uniform(-math.pi, math.pi, F6.n)
    p = np.array([math.cos(0.3), math.sin(0.3)])
    g6 = LawGraph.build(F6, G.design_closed_form(F6, 1.0))
    paper = LawParams(8.0, 3.0, 0.1, 100.0, 1e6)  # no turn-rate limit binds
    slow = LawParams(8.0, 3.0, 0.1, 100.0, 1e6, turn_length_m=length_m)
    v1, w1 = formation_step(q, psi, g6, paper, p)
    vl, wl = formation_step(q, psi, g6, slow, p)
    np.testing.assert_array_equal(vl, v1)
    np.testing.assert_allclose(wl, w1 / length_m, rtol=1e-12, atol=1e-15)
    tight = LawParams(8.0, 3.0, 6.0, 10.0, 0.2, turn_length_m=length_m)
    vt, wt = formation_step(q, psi, g6, tight, p)
    assert np.all(np.abs(wt) <= 0.2) and np.all((vt >= 6.0) & (vt <= 10.0))
    one, _ = agent_step(psi[0], (q[g6.row(0)[0]] - q[0]), *g6.row(0)[1:], slow, p)
    assert one == pytest.approx(vl[0], rel=1e-12)


def test_the_paper_law_is_a_turn_length_of_one_metre() -> None:
    assert WIDE.turn_length_m == 1.0
    for bad in (0.0, -3.0, math.nan):
        with pytest.raises(InputError, match="turn_length_m: expected a positive finite number"):
            LawParams(8.0, 3.0, 0.1, 100.0, 10.0, turn_length_m=bad)
