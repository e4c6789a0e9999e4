"""Tests of isojax.soft.paths: fixed-path lengths equal the Dijkstra distances where the trees were grown (against
`MeshGeodesics` and an independent Floyd-Warshall), bound the new shortest distances once the vertices move, are
invariant to rigid motions, and have the gradients finite differences give.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.test_util import check_grads

import isojax
from isojax.soft import soft_d_iso
from isojax.soft.paths import tree_paths


@pytest.fixture(scope="module")
def blob_paths(geo_blob):
    bases = isojax.sample_bases(geo_blob, 0.15, seed=0)
    return bases.base_idx, tree_paths(geo_blob, bases.base_idx)


def test_lengths_at_the_reference_equal_dijkstra(jax_enable_x64, geo_blob, blob_paths, small_blob, all_pairs):
    base_idx, paths = blob_paths
    D = np.asarray(paths.distances(geo_blob.mesh.vertices))
    np.testing.assert_allclose(D, geo_blob.pairwise(base_idx), rtol=1e-12, atol=1e-14)
    # an independent reference on a smaller mesh, in mesh units
    geo = isojax.MeshGeodesics(small_blob)
    idx = np.array([0, 5, 17, 40, 99, 150])
    L = np.asarray(tree_paths(geo, idx).lengths(small_blob.vertices))
    np.testing.assert_allclose(L, all_pairs(small_blob)[np.ix_(idx, idx)], rtol=1e-12)


def test_repeated_bases_are_at_distance_zero(jax_enable_x64, geo_blob):
    L = np.asarray(tree_paths(geo_blob, [3, 3, 200]).lengths(geo_blob.mesh.vertices))
    assert L[0, 1] == 0.0 and L[0, 2] == L[1, 2] > 0


def test_moved_vertices_give_an_upper_bound_and_rigid_motions_change_nothing(jax_enable_x64, geo_blob, blob_paths):
    base_idx, paths = blob_paths
    V = geo_blob.mesh.vertices
    rng = np.random.default_rng(0)
    moved = V + 0.02 * rng.normal(size=V.shape)
    new = isojax.MeshGeodesics(isojax.load_mesh((moved, geo_blob.mesh.faces)))
    L = np.asarray(paths.lengths(moved))
    shortest = new.rows(base_idx)[:, base_idx]
    assert np.all(L >= shortest - 1e-12) and np.any(L > shortest + 1e-6)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    np.testing.assert_allclose(np.asarray(paths.lengths(V @ Q.T + 5.0)), np.asarray(paths.lengths(V)), rtol=1e-12)


def test_gradients_match_finite_differences(jax_enable_x64, geo_blob, blob_paths):
    _, paths = blob_paths
    W = jnp.asarray(np.random.default_rng(1).normal(size=(paths.n, paths.n)))
    check_grads(lambda V: jnp.sum(W * paths.distances(V)), (jnp.asarray(geo_blob.mesh.vertices),), order=2,
                modes=("fwd", "rev"), rtol=1e-4)


def test_soft_d_iso_drives_the_geometry(jax_enable_x64, geo_blob, blob_paths):
    # Adam steps on the vertices lower soft D_iso towards a stretched copy's base distances: the gradient of the
    # isometry cost reaches the geometry through the fixed paths.
    _, paths = blob_paths
    V = jnp.asarray(geo_blob.mesh.vertices)
    target = paths.distances(V * jnp.array([1.3, 1.0, 1.0]))
    P = jnp.eye(paths.n)

    def loss(V):
        return soft_d_iso(P, paths.distances(V), target)

    opt = optax.adam(0.01)

    @jax.jit
    def step(V, state):
        updates, state = opt.update(jax.grad(loss)(V), state)
        return optax.apply_updates(V, updates), state

    before, state = float(loss(V)), opt.init(V)
    for _ in range(20):
        V, state = step(V, state)
    assert float(loss(V)) < 0.2 * before
