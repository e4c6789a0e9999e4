"""Tests of isojax.metrics: D_ground / v_ground / the floor (Eq. 3-4) against NumPy and as a property, the oracle map,
Princeton curves, vertex normals, tangent directions and the orientation check on a mesh and its mirror image."""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isojax import (
    MeshGeodesics,
    ground_truth_measures,
    load_mesh,
    oracle_perm,
    orientation_agreement,
    princeton_curve,
    sample_bases,
)
from isojax.metrics import orientation_signs, tangent_directions, vertex_normals

N, M = 12, 10


def random_problem(seed: int):
    """``(G, perm, scored, mask_tgt)`` of fixed shapes: perm maps into real targets or is -1."""
    rng = np.random.default_rng(seed)
    G = rng.uniform(0.0, 1.0, (N, M))
    mt = rng.random(M) < 0.8
    mt[rng.integers(M)] = True
    real = np.flatnonzero(mt)
    perm = rng.choice(real, N).astype(np.int32)
    perm[rng.random(N) < 0.25] = -1
    scored = rng.random(N) < 0.85
    return G, perm, scored, mt


def numpy_measures(G, perm, scored, mt):
    w = scored & (perm >= 0)
    err = np.where(w, G[np.arange(len(G)), np.maximum(perm, 0)], 0.0)
    nearest = np.where(mt[None, :], G, np.inf).min(axis=1)
    c = max(w.sum(), 1)
    return err.sum() / c, err, err.max(), nearest[w].sum() / c, w.sum()


def measures(G, perm, scored=None, mt=None):
    scored = None if scored is None else jnp.asarray(scored)
    mt = None if mt is None else jnp.asarray(mt)
    return ground_truth_measures(jnp.asarray(G, jnp.float32), jnp.asarray(perm, jnp.int32), scored, mt)


@pytest.mark.parametrize("seed", range(5))
def test_measures_equal_numpy(seed):
    G, perm, scored, mt = random_problem(seed)
    got = measures(G, perm, scored, mt)
    d, err, vmax, floor, n_scored = numpy_measures(G, perm, scored, mt)
    assert float(got.d_ground) == pytest.approx(d, rel=1e-5)
    np.testing.assert_allclose(np.asarray(got.v_ground), err, rtol=1e-5)
    assert float(got.v_ground_max) == pytest.approx(vmax, rel=1e-5)
    assert float(got.floor) == pytest.approx(floor, rel=1e-5)
    assert int(got.n_scored) == n_scored


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_floor_never_exceeds_d_ground(seed):
    G, perm, scored, mt = random_problem(seed)
    got = measures(G, perm, scored, mt)
    assert float(got.floor) <= float(got.d_ground) + 1e-7
    # ... and the oracle map reaches the floor exactly
    oracle = np.asarray(oracle_perm(jnp.asarray(G, jnp.float32), jnp.asarray(mt)))
    assert np.all(mt[oracle])
    best = measures(G, oracle, scored, mt)
    assert float(best.d_ground) == pytest.approx(float(best.floor), rel=1e-6, abs=1e-7)


def test_oracle_perm_is_the_nearest_real_target():
    G, _, _, mt = random_problem(3)
    oracle = np.asarray(oracle_perm(jnp.asarray(G, jnp.float32), jnp.asarray(mt)))
    np.testing.assert_array_equal(oracle, np.argmin(np.where(mt[None, :], G, np.inf), axis=1))
    np.testing.assert_array_equal(np.asarray(oracle_perm(jnp.asarray(G, jnp.float32))), np.argmin(G, axis=1))


def test_a_perfect_map_scores_zero():
    rng = np.random.default_rng(0)
    truth = rng.permutation(M)[:N] if N <= M else rng.choice(M, N)
    G = rng.uniform(0.1, 1.0, (N, M))
    G[np.arange(N), truth] = 0.0  # each source's true image is a target base
    got = measures(G, truth)
    assert float(got.d_ground) == 0.0 and float(got.floor) == 0.0 and float(got.v_ground_max) == 0.0
    assert int(got.n_scored) == N
    wrong = measures(G, np.roll(truth, 1))
    assert float(wrong.d_ground) > 0.1 and float(wrong.floor) == 0.0


def test_nothing_scored():
    G, perm, _, _ = random_problem(1)
    got = measures(G, -np.ones(N, np.int32))
    assert float(got.d_ground) == 0.0 and float(got.floor) == 0.0 and int(got.n_scored) == 0


def test_princeton_curve_against_counting():
    errors = np.random.default_rng(0).uniform(0.0, 0.2, 200)
    t, frac = princeton_curve(errors)
    np.testing.assert_allclose(t, np.linspace(0.0, 0.25, 26))
    np.testing.assert_allclose(frac, [(errors <= x).mean() for x in t])
    assert np.all(np.diff(frac) >= 0)
    assert frac[-1] == 1.0
    t2, frac2 = princeton_curve([0.0, 0.5, 0.5, 1.0], thresholds=[0.0, 0.5, 0.99, 1.0, 2.0])
    np.testing.assert_array_equal(frac2, [0.25, 0.75, 0.75, 1.0, 1.0])
    _, empty = princeton_curve([])
    np.testing.assert_array_equal(empty, 0.0)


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
    """Over triples (a, b, c) with b and c base neighbours of a and all three matched: the fraction whose turn sign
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


def test_orientation_skips_unmatched_bases(blob_setup):
    base, D, cut, _, _, S = blob_setup
    perm = np.arange(len(base))
    perm[::3] = -1
    assert orientation_agreement(S, S, perm, D, cut) == 1.0
    assert np.isnan(orientation_agreement(S, S, -np.ones(len(base), int), D, cut))
