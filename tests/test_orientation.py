"""Tests of geometry.orientation: vertex normals, tangent directions, turn signs and the orientation agreement of a map,
against loops and on a mesh and its mirror image."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from isojax import MeshGeodesics, load_mesh, sample_bases
from isojax.geometry.orientation import (
    neighbor_triples,
    orientation_agreement,
    orientation_signs,
    tangent_directions,
    vertex_normals,
)


def test_vertex_normals_point_outwards_whatever_the_winding(blob):
    V, F = blob.vertices, blob.faces
    N = vertex_normals(V, F)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0)
    outward = np.einsum("ij,ij->i", N, V - V.mean(0)) > 0
    assert outward.mean() > 0.95
    np.testing.assert_allclose(vertex_normals(V, F[:, ::-1]), N, atol=1e-12)


RADIUS = 0.2  # on the 642-vertex blob a smaller r leaves many bases without directions (see the xfail below)


def all_signs(frames):
    """``[n, n, n]`` every turn sign, for the loop references."""
    n = len(frames.N)
    a, b, c = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
    return orientation_signs(frames, a.ravel(), b.ravel(), c.ravel()).reshape(n, n, n)


def signs_of(mesh, base_idx):
    geo = MeshGeodesics(mesh)
    frames = tangent_directions(geo, base_idx, RADIUS)
    return frames.U, frames.N, frames


@pytest.fixture(scope="module")
def blob_setup(blob, geo_blob):
    b = sample_bases(geo_blob, RADIUS, rule="fps", seed=0)
    U, N, S = signs_of(blob, b.base_idx)
    return b.base_idx, geo_blob.pairwise(b.base_idx), 2.0 * RADIUS, U, N, S


def test_tangent_directions_are_unit_tangent_vectors(blob_setup):
    base, _, _, U, N, _ = blob_setup
    n = len(base)
    assert U.shape == (n, n, 3) and N.shape == (n, 3)
    np.testing.assert_array_equal(U[np.arange(n), np.arange(n)], 0.0)
    norms = np.linalg.norm(U, axis=2)
    defined = norms > 0
    assert defined[~np.eye(n, dtype=bool)].mean() > 0.9
    np.testing.assert_allclose(norms[defined], 1.0, rtol=1e-9)
    np.testing.assert_allclose(np.einsum("abx,ax->ab", U, N)[defined], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, rtol=1e-9)


def test_tangent_directions_are_defined_on_a_coarse_mesh(blob, geo_blob):
    b = sample_bases(geo_blob, 0.12, rule="fps", seed=0)
    U = tangent_directions(geo_blob, b.base_idx, 0.12).U
    defined = np.linalg.norm(U, axis=2) > 0
    assert defined[~np.eye(b.n, dtype=bool)].mean() > 0.9


def test_orientation_signs_are_antisymmetric(blob_setup):
    S = all_signs(blob_setup[5])
    np.testing.assert_array_equal(S, -np.swapaxes(S, 1, 2))
    assert set(np.unique(S)) <= {-1.0, 0.0, 1.0}
    assert np.mean(S != 0) > 0.5


def test_orientation_of_a_mesh_matched_to_itself_is_kept(blob_setup):
    base, D, cut, _, _, S = blob_setup
    assert orientation_agreement(S, S, np.arange(len(base)), D, cut) == 1.0


@pytest.mark.parametrize("flip_winding", [True, False])
def test_orientation_of_a_mirrored_copy_is_reversed(blob, blob_setup, flip_winding):
    base, D, cut, _, _, S = blob_setup
    V_mirror = blob.vertices * np.array([-1.0, 1.0, 1.0])
    # flipping the winding keeps the normals outward; left as is, vertex_normals must fix them itself
    F_mirror = blob.faces[:, ::-1] if flip_winding else blob.faces
    mirror = load_mesh((V_mirror, F_mirror), name="mirror")
    N = vertex_normals(V_mirror, F_mirror)
    assert (np.einsum("ij,ij->i", N, V_mirror - V_mirror.mean(0)) > 0).mean() > 0.95
    _, _, S_mirror = signs_of(mirror, base)
    # same vertex indices, so the identity map on the bases is the orientation-reversing mirror isometry
    score = orientation_agreement(S, S_mirror, np.arange(len(base)), D, cut)
    assert score == pytest.approx(0.0, abs=0.02)


def loop_orientation_agreement(S_src, S_tgt, perm, D, cutoff) -> float:
    """Over triples (a, b, c) with b and c base neighbors of a and all three matched: the fraction whose turn sign
    is the same on both sides, among those with a trusted (non-zero) sign on both."""
    n = len(perm)
    agree = total = 0
    for a, b, c in itertools.product(range(n), repeat=3):
        if a in (b, c) or D[a, b] > cutoff or D[a, c] > cutoff or min(perm[a], perm[b], perm[c]) < 0:
            continue
        s, t = S_src[a, b, c], S_tgt[perm[a], perm[b], perm[c]]
        if s != 0 and t != 0:
            total += 1
            agree += s == t
    return agree / total if total else float("nan")


def test_orientation_agreement_equals_a_loop(blob, blob_setup):
    base, D, cut, _, _, S = blob_setup
    rng = np.random.default_rng(0)
    n = len(base)
    perm = np.arange(n)
    for a, b in rng.choice(n, (3, 2), replace=False):  # a few wrong matches
        perm[a], perm[b] = perm[b], perm[a]
    perm[rng.choice(n, 3, replace=False)] = -1
    perm[4] = perm[5]  # and a shared target
    score = orientation_agreement(S, S, perm, D, cut)
    assert 0.3 < score < 1.0
    full = all_signs(S)
    assert score == pytest.approx(loop_orientation_agreement(full, full, perm, D, cut), rel=1e-12)
    tri = neighbor_triples(D, cut)  # the source's signs computed once for several maps: the same score
    assert orientation_agreement(S, S, perm, D, cut, tri, orientation_signs(S, *tri.T)) == score


def test_orientation_skips_unmatched_bases(blob_setup):
    base, D, cut, _, _, S = blob_setup
    perm = np.arange(len(base))
    perm[::3] = -1
    assert orientation_agreement(S, S, perm, D, cut) == 1.0
    assert np.isnan(orientation_agreement(S, S, -np.ones(len(base), int), D, cut))
