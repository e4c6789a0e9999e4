"""Tests of isojax.stages.assignment: optax's Hungarian against SciPy and against brute force, rectangular problems (the
paper's virtual vertices), padding masks, vmap, and the L2 / curvature costs."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.distance import cdist

from isojax import MeshGeodesics, hungarian, sample_bases
from isojax.stages.assignment import combined_cost, curvature_cost, l2_cost, linear_assignment, patch_curvature

SHAPES = [(12, 12), (14, 10), (10, 14)]


def total(C, perm) -> float:
    perm = np.asarray(perm)
    ok = perm >= 0
    return float(np.asarray(C)[np.flatnonzero(ok), perm[ok]].sum())


def brute_force(C: np.ndarray) -> tuple[float, np.ndarray]:
    """The minimum-weight matching of min(n, m) pairs by enumeration, as ``perm`` (-1 unassigned)."""
    n, m = C.shape
    best, best_perm = np.inf, None
    if n <= m:
        for cols in itertools.permutations(range(m), n):
            c = C[np.arange(n), cols].sum()
            if c < best:
                best, best_perm = c, np.array(cols)
    else:
        for rows in itertools.permutations(range(n), m):
            c = C[rows, np.arange(m)].sum()
            if c < best:
                best_perm = np.full(n, -1)
                best_perm[list(rows)] = np.arange(m)
                best = c
    return best, best_perm


def check_injection(perm, n, m):
    perm = np.asarray(perm)
    assert perm.shape == (n,)
    used = perm[perm >= 0]
    assert np.all(used < m) and len(np.unique(used)) == len(used)
    assert np.all(perm >= -1)
    assert len(used) == min(n, m)


@pytest.mark.parametrize(("n", "m"), [(5, 5), (6, 4), (4, 6)])
def test_both_solvers_equal_brute_force(n, m):
    C = np.random.default_rng(n * 10 + m).random((n, m))
    best, perm = brute_force(C)
    np.testing.assert_array_equal(linear_assignment(C), perm)
    np.testing.assert_array_equal(np.asarray(hungarian(jnp.asarray(C, jnp.float32))), perm)
    assert total(C, linear_assignment(C)) == pytest.approx(best)


@pytest.mark.parametrize(("n", "m"), SHAPES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hungarian_equals_scipy(n, m, seed):
    C = np.random.default_rng(seed).random((n, m))
    ref = linear_assignment(C)
    got = np.asarray(hungarian(jnp.asarray(C, jnp.float32)))
    assert got.dtype == np.int32
    check_injection(got, n, m)
    check_injection(ref, n, m)
    np.testing.assert_array_equal(got, ref)
    assert total(C, got) == pytest.approx(total(C, ref), rel=1e-6)


def test_linear_assignment_leaves_the_surplus_unassigned():
    C = np.random.default_rng(5).random((14, 10))
    perm = linear_assignment(C)
    assert perm.dtype == np.int64
    assert np.sum(perm == -1) == 14 - 10
    np.testing.assert_array_equal(np.sort(perm[perm >= 0]), np.arange(10))
    perm_t = linear_assignment(C.T)
    assert np.all(perm_t >= 0)


def pad_cost(C: np.ndarray, size: int, seed: int):
    """``C`` in a ``[size, size]`` matrix whose padding is junk of both signs (it must not matter), and the masks."""
    n, m = C.shape
    P = np.random.default_rng(seed).uniform(-10.0, 10.0, size=(size, size))
    P[:n, :m] = C
    return P, np.arange(size) < n, np.arange(size) < m


@pytest.mark.parametrize(("n", "m"), SHAPES)
def test_padded_equals_unpadded(n, m):
    C = np.random.default_rng(n + 2 * m).random((n, m))
    ref = linear_assignment(C)
    P, ms, mt = pad_cost(C, 16, seed=n)
    got = np.asarray(hungarian(jnp.asarray(P, jnp.float32), jnp.asarray(ms), jnp.asarray(mt)))
    np.testing.assert_array_equal(got[:n], ref)
    np.testing.assert_array_equal(got[n:], -1)
    got_np = linear_assignment(P, ms, mt)
    np.testing.assert_array_equal(got_np[:n], ref)
    np.testing.assert_array_equal(got_np[n:], -1)


def test_padded_with_negative_costs():
    C = np.random.default_rng(9).uniform(-3.0, 1.0, size=(9, 13))
    P, ms, mt = pad_cost(C, 16, seed=1)
    got = np.asarray(hungarian(jnp.asarray(P, jnp.float32), jnp.asarray(ms), jnp.asarray(mt)))
    np.testing.assert_array_equal(got[:9], linear_assignment(C))


def test_vmap_over_padded_problems_equals_single_calls():
    problems = [
        pad_cost(np.random.default_rng(s).random(shape), 16, seed=s) for s, shape in enumerate([(14, 10), (11, 16)])
    ]
    Ps, mss, mts = (jnp.asarray(np.stack(x)) for x in zip(*problems, strict=True))
    batch = np.asarray(jax.vmap(hungarian)(Ps.astype(jnp.float32), mss, mts))
    for b, (P, ms, mt) in enumerate(problems):
        single = np.asarray(hungarian(jnp.asarray(P, jnp.float32), jnp.asarray(ms), jnp.asarray(mt)))
        np.testing.assert_array_equal(batch[b], single)
        np.testing.assert_array_equal(batch[b], linear_assignment(P, ms, mt))


def test_l2_cost_equals_cdist():
    rng = np.random.default_rng(0)
    S, T = rng.normal(size=(12, 6)), rng.normal(size=(9, 6))
    np.testing.assert_allclose(
        np.asarray(l2_cost(jnp.asarray(S, jnp.float32), jnp.asarray(T, jnp.float32))), cdist(S, T), rtol=1e-5, atol=1e-6
    )


def test_combined_cost_puts_both_terms_at_unit_scale():
    rng = np.random.default_rng(1)
    C_l2, k_s, k_t = rng.random((10, 10)) * 7.0, rng.normal(size=10), rng.normal(size=10)
    C_k = np.abs(k_s[:, None] - k_t[None, :])
    np.testing.assert_allclose(np.asarray(curvature_cost(k_s, k_t)), C_k, rtol=1e-5, atol=1e-6)
    ms, mt = np.arange(10) < 8, np.arange(10) < 9
    got = np.asarray(
        combined_cost(
            jnp.asarray(C_l2, jnp.float32), jnp.asarray(C_k, jnp.float32), 0.3, 0.7, jnp.asarray(ms), jnp.asarray(mt)
        )
    )
    real = np.ix_(ms, mt)
    ref = 0.3 * C_l2 / C_l2[real].mean() + 0.7 * C_k / C_k[real].mean()
    np.testing.assert_allclose(got[real], ref[real], rtol=1e-5)


def test_patch_curvature_on_a_box(box):
    geo = MeshGeodesics(box)
    b = sample_bases(geo, 0.12, rule="lowest")
    kappa = patch_curvature(box, b, geo.diameter)
    corners = np.flatnonzero(np.isclose(np.abs(box.vertices), 0.5).all(axis=1))
    assert len(corners) == 8
    for i in range(b.n):
        patch = b.patch(i)
        n_corners = np.isin(corners, patch).sum()
        expected = n_corners * (np.pi / 2) / box.vertex_areas[patch].sum() * geo.diameter**2
        assert kappa[i] == pytest.approx(expected, rel=1e-9, abs=1e-9)
    assert np.any(kappa > 0) and np.any(np.abs(kappa) < 1e-9)


def test_patch_curvature_of_a_sphere_is_scale_free(large_icosphere):
    from isojax import load_mesh

    geo = MeshGeodesics(large_icosphere)
    b = sample_bases(geo, 0.2, rule="lowest")
    kappa = patch_curvature(large_icosphere, b, geo.diameter)
    # K = 1 on the unit sphere, so kappa ~ diameter^2 everywhere.
    np.testing.assert_allclose(kappa, geo.diameter**2, rtol=0.15)
    big = load_mesh((large_icosphere.vertices * 3.0, large_icosphere.faces))
    geo_big = MeshGeodesics(big)
    np.testing.assert_allclose(patch_curvature(big, b, geo_big.diameter), kappa, rtol=1e-9)


def test_both_solvers_of_assign_all_give_minimum_cost_matchings_of_every_candidate():
    from isojax.stages.batch import assign_all

    problems = [pad_cost(np.random.default_rng(s).random((12, 10)), 16, seed=s) for s in range(4)]
    _, ms, mt = problems[0]
    costs = np.stack([P for P, _, _ in problems]).astype(np.float32)
    costs[1] = np.round(costs[1] * 4) / 4  # ties: several minimum-cost matchings
    got = {solver: assign_all(costs, ms, mt, solver) for solver in ("scipy", "jax")}
    for c, s, j in zip(costs, got["scipy"], got["jax"], strict=True):
        assert s.dtype == j.dtype == np.int32
        cost = []
        for p in (s, j):  # a matching of the real bases (the surplus rows and the padding: -1) ...
            rows = np.flatnonzero(p >= 0)
            assert ms[rows].all() and mt[p[rows]].all()
            assert len(set(p[rows])) == len(rows) == min(ms.sum(), mt.sum())
            cost.append(c[rows, p[rows]].astype(np.float64).sum())
        np.testing.assert_allclose(cost[0], cost[1], rtol=1e-6)  # ... of the same, minimum cost
        np.testing.assert_array_equal(s, linear_assignment(c, ms, mt))
