"""Tests of geometry.laplacian: the cotangent Laplacian against a per-triangle loop, the ARPACK spectrum against a
dense generalised eigensolver, the WKS and the mean curvature on shapes whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import trimesh

from isojax import load_mesh
from isojax.geometry.laplacian import cotangent_laplacian, mean_curvature, spectrum, wks, wks_energies


def cot_loop(V, F):
    """The cotangent stiffness matrix by a plain loop over triangles and their corners."""
    n = len(V)
    L = np.zeros((n, n))
    for tri in F:
        for c in range(3):
            i, j, k = tri[c], tri[(c + 1) % 3], tri[(c + 2) % 3]  # the angle at k faces edge (i, j)
            u, w = V[i] - V[k], V[j] - V[k]
            cot = np.dot(u, w) / np.linalg.norm(np.cross(u, w))
            L[i, j] -= cot / 2
            L[j, i] -= cot / 2
            L[i, i] += cot / 2
            L[j, j] += cot / 2
    return L


def test_the_cotangent_laplacian_equals_a_loop(small_blob):
    L = cotangent_laplacian(small_blob.vertices, small_blob.faces).toarray()
    np.testing.assert_allclose(L, cot_loop(small_blob.vertices, small_blob.faces), atol=1e-12)
    np.testing.assert_allclose(L.sum(axis=1), 0.0, atol=1e-12)  # constants are in its kernel
    np.testing.assert_allclose(L, L.T, atol=1e-14)


def test_the_spectrum_equals_a_dense_generalised_eigensolver(small_blob):
    k = 20
    spec = spectrum(small_blob, k)
    s = 1.0 / np.sqrt(small_blob.area)
    L = cot_loop(small_blob.vertices * s, small_blob.faces)
    M = np.diag(small_blob.vertex_areas * s * s)
    evals, evecs = scipy.linalg.eigh(L, M)
    np.testing.assert_allclose(spec.evals, np.maximum(evals[:k], 0.0), rtol=1e-6, atol=1e-8)
    # Eigenvectors: M-orthonormal, and each spans what the dense one spans (up to sign; the blob has no symmetry).
    np.testing.assert_allclose(spec.evecs.T @ M @ spec.evecs, np.eye(k), atol=1e-8)
    overlap = np.abs(np.sum(spec.evecs[:, 1:] * (M @ evecs[:, 1:k]), axis=0))
    np.testing.assert_allclose(overlap, 1.0, atol=1e-6)
    np.testing.assert_allclose(spec.mass.sum(), 1.0)  # the unit-area mesh
    assert spectrum(small_blob, k) is spec  # computed once per mesh and k


def test_the_spectrum_of_a_sphere_has_its_multiplicities():
    sphere = load_mesh(trimesh.creation.icosphere(subdivisions=3), name="sphere")
    evals = spectrum(sphere, 16).evals
    # The unit-area sphere's eigenvalues l(l + 1) 4 pi / area come in groups of 2l + 1: 1, 3, 5, 7.
    assert evals[0] == pytest.approx(0.0, abs=1e-8)
    for group in (evals[1:4], evals[4:9], evals[9:16]):
        assert np.ptp(group) < 0.02 * group.mean()
    np.testing.assert_allclose([evals[1:4].mean(), evals[4:9].mean()], [2 * 4 * np.pi, 6 * 4 * np.pi], rtol=0.03)


def test_wks_is_a_normalised_descriptor_that_ignores_scale(small_blob):
    spec = spectrum(small_blob, 30)
    e, sigma = wks_energies(spec, spec, 8)
    w = wks(spec, e, sigma)
    assert w.shape == (small_blob.n_vertices, 8) and np.all(w >= 0)
    np.testing.assert_allclose(spec.mass @ w, 1.0)  # each energy scaled by its area-weighted mean
    big = load_mesh((small_blob.vertices * 7.0, small_blob.faces), name="big")
    np.testing.assert_allclose(wks(spectrum(big, 30), e, sigma), w, rtol=1e-6, atol=1e-9)


def test_mean_curvature_is_two_over_r_scaled_on_a_sphere():
    sphere = load_mesh(trimesh.creation.icosphere(subdivisions=4, radius=3.0), name="sphere")
    H = mean_curvature(sphere)
    # H = 1/R for a sphere of radius R (the mean of the principal curvatures), times sqrt(area) = 2 sqrt(pi) R.
    np.testing.assert_allclose(np.median(H), 2 * np.sqrt(np.pi), rtol=0.01)
    assert np.all(H > 0)  # convex everywhere, outward normals
    flipped = load_mesh((sphere.vertices, sphere.faces[:, ::-1]), name="flipped")
    np.testing.assert_allclose(mean_curvature(flipped), H, rtol=1e-9)  # the sign follows the outward normal
