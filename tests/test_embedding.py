"""Tests of stages.embedding: the scaled leading eigenvectors of the Gaussian affinity against NumPy, the subspace
solver against eigh, padding, vmap, the sign convention and recompilation.

Distance matrices are great-circle distances of random points on a sphere (geodesic-like, no symmetry, so the leading
eigenvalues are simple and the eigenvectors are defined up to sign).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from isojax.stages.embedding import gaussian_affinity, spectral_embedding


def numpy_embedding(D: np.ndarray, k: int, sigma: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(coords [n, k], eigvals [k])``: top-k eigenpairs of exp(-D^2 / 2 sigma^2), vectors scaled by sqrt(lambda)."""
    A = np.exp(-(np.asarray(D, np.float64) ** 2) / (2.0 * sigma**2))
    lam, V = np.linalg.eigh(A)
    lam, V = lam[::-1][:k], V[:, ::-1][:, :k]
    return V * np.sqrt(np.maximum(lam, 0.0)), lam


def assert_equal_up_to_column_sign(got, ref, atol):
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    assert got.shape == ref.shape
    for c in range(ref.shape[1]):
        s = 1.0 if np.dot(got[:, c], ref[:, c]) >= 0 else -1.0
        np.testing.assert_allclose(got[:, c], s * ref[:, c], atol=atol, err_msg=f"column {c}")


def pad(D: np.ndarray, size: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``D`` padded to ``[size, size]`` with random junk (padding must not matter) and its ``[size]`` mask."""
    n = len(D)
    P = np.random.default_rng(seed).uniform(0.0, 2.0, size=(size, size))
    P[:n, :n] = D
    return P, np.arange(size) < n


@pytest.mark.parametrize("sigma", [1.0, 0.4])
def test_coords_equal_numpy_reference_float32(sphere_dist, sigma):
    D = sphere_dist(40, seed=0)
    emb = spectral_embedding(jnp.asarray(D, jnp.float32), sigma=sigma, k=6)
    ref, lam = numpy_embedding(D, 6, sigma)
    assert emb.coords.shape == (40, 6) and emb.eigvals.shape == (6,)
    np.testing.assert_allclose(np.asarray(emb.eigvals), lam, rtol=1e-4, atol=1e-4)
    assert_equal_up_to_column_sign(emb.coords, ref, atol=2e-3)


@pytest.mark.parametrize("k", [1, 3, 6])
def test_coords_equal_numpy_reference_float64(sphere_dist, jax_enable_x64, k):
    D = sphere_dist(40, seed=1)
    emb = spectral_embedding(jnp.asarray(D, jnp.float64), k=k)
    assert emb.coords.dtype == jnp.float64
    ref, lam = numpy_embedding(D, k)
    np.testing.assert_allclose(np.asarray(emb.eigvals), lam, rtol=1e-10)
    assert_equal_up_to_column_sign(emb.coords, ref, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_subspace_solver_agrees_with_eigh(sphere_dist, jax_enable_x64, seed):
    D = jnp.asarray(sphere_dist(200, seed=10 + seed), jnp.float64)
    mask = jnp.ones(200, bool)  # passed, so the padded test below reuses this compilation
    a = spectral_embedding(D, mask, k=6, solver="eigh")
    b = spectral_embedding(D, mask, k=6, solver="subspace")
    np.testing.assert_allclose(np.asarray(b.eigvals), np.asarray(a.eigvals), rtol=1e-9)
    assert_equal_up_to_column_sign(b.coords, a.coords, atol=1e-7)
    ref, _ = numpy_embedding(np.asarray(D), 6)
    assert_equal_up_to_column_sign(b.coords, ref, atol=1e-7)


def test_auto_solver_is_eigh_below_128(sphere_dist):
    D = jnp.asarray(sphere_dist(30, seed=2), jnp.float32)
    np.testing.assert_array_equal(
        np.asarray(spectral_embedding(D, k=4).coords), np.asarray(spectral_embedding(D, k=4, solver="eigh").coords)
    )


def test_sign_convention(sphere_dist):
    D = sphere_dist(40, seed=3)
    C = np.asarray(spectral_embedding(jnp.asarray(D, jnp.float32), k=6).coords, np.float64)
    assert np.all(C[:, 0] > 0), "the Perron column must be positive"
    assert np.all(np.sum(C[:, 1:] ** 3, axis=0) >= 0), "other columns have a non-negative third moment"


def test_relabelling_permutes_the_rows(sphere_dist):
    D = sphere_dist(40, seed=4)
    P = np.random.default_rng(0).permutation(40)
    a = np.asarray(spectral_embedding(jnp.asarray(D, jnp.float32), k=6).coords)
    b = np.asarray(spectral_embedding(jnp.asarray(D[np.ix_(P, P)], jnp.float32), k=6).coords)
    np.testing.assert_allclose(b, a[P], atol=2e-4)


@pytest.mark.parametrize("n", [25, 40])
def test_padding_changes_nothing_on_real_rows(sphere_dist, n):
    D = sphere_dist(n, seed=5)
    Dp, mask = pad(D, 48)
    a = spectral_embedding(jnp.asarray(D, jnp.float32), k=6)
    b = spectral_embedding(jnp.asarray(Dp, jnp.float32), jnp.asarray(mask), k=6)
    assert b.coords.shape == (48, 6)
    np.testing.assert_allclose(np.asarray(b.coords)[:n], np.asarray(a.coords), atol=2e-4)
    np.testing.assert_array_equal(np.asarray(b.coords)[n:], 0.0)
    np.testing.assert_allclose(np.asarray(b.eigvals), np.asarray(a.eigvals), rtol=1e-4)


def test_padding_with_subspace_solver(sphere_dist, jax_enable_x64):
    D = sphere_dist(150, seed=6)
    Dp, mask = pad(D, 200)
    a = numpy_embedding(D, 6)[0]
    b = spectral_embedding(jnp.asarray(Dp), jnp.asarray(mask), k=6, solver="subspace")
    assert_equal_up_to_column_sign(np.asarray(b.coords)[:150], a, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(b.coords)[150:], 0.0)


def test_vmap_over_padded_problems_equals_single_calls(sphere_dist):
    D1, m1 = pad(sphere_dist(25, seed=7), 48, seed=1)
    D2, m2 = pad(sphere_dist(48, seed=8), 48, seed=2)
    batch = jax.vmap(lambda D, m: spectral_embedding(D, m, k=6))(
        jnp.asarray(np.stack([D1, D2]), jnp.float32), jnp.asarray(np.stack([m1, m2]))
    )
    for b, (D, m) in enumerate([(D1, m1), (D2, m2)]):
        single = spectral_embedding(jnp.asarray(D, jnp.float32), jnp.asarray(m), k=6)
        np.testing.assert_allclose(np.asarray(batch.coords[b]), np.asarray(single.coords), atol=2e-4)
        np.testing.assert_allclose(np.asarray(batch.eigvals[b]), np.asarray(single.eigvals), rtol=1e-4)


def test_gaussian_affinity_against_numpy(sphere_dist):
    Dp, mask = pad(sphere_dist(20, seed=9), 24)
    A = np.asarray(gaussian_affinity(jnp.asarray(Dp, jnp.float32), jnp.asarray(mask), sigma=0.5))
    ref = np.exp(-(Dp**2) / 0.5) * (mask[:, None] & mask[None, :])
    np.testing.assert_allclose(A, ref, rtol=1e-5, atol=1e-7)


def test_second_call_with_same_shapes_does_not_recompile(sphere_dist, count_compiles):
    D1 = jnp.asarray(sphere_dist(36, seed=11), jnp.float32)
    D2 = jnp.asarray(sphere_dist(36, seed=12), jnp.float32)
    mask = jnp.ones(36, bool)
    jax.block_until_ready(spectral_embedding(D1, mask, k=5, sigma=1.0))
    with count_compiles() as same:
        jax.block_until_ready(spectral_embedding(D2, mask, k=5, sigma=0.7))  # new values, sigma is traced
    with count_compiles() as new_k:
        jax.block_until_ready(spectral_embedding(D2, mask, k=4))  # k is static: a new compilation
    assert same.n == 0 and new_k.n == 1


def test_unknown_solver_raises(sphere_dist):
    with pytest.raises(ValueError, match="solver"):
        spectral_embedding(jnp.asarray(sphere_dist(10, seed=0), jnp.float32), k=2, solver="lanczos")
