"""Tests of tracked.dense against plain NumPy readings of each kernel: vertex refinement, local trilateration, ZoomOut
with its local search, the spectral residual, and local rigidity against a Kabsch loop; plus their properties
(the identity is a fixed point, a rigid motion has zero rigidity residual, a mirror does not)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from isojax import MeshGeodesics, sample_bases
from isojax.geometry.laplacian import spectrum
from isojax.tracked.dense import (
    anchor_weights,
    candidate_count,
    local_rigidity,
    nearest_columns,
    refine_vertices,
    spectral_residual,
    target_neighborhoods,
    trilaterate,
    zoomout_local,
)


@pytest.fixture(scope="module")
def setup(blob):
    geo = MeshGeodesics(blob)
    lm = sample_bases(geo, 0.2, seed=0).base_idx
    return geo, lm


def f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


def test_refine_vertices_equals_a_loop(setup):
    geo, lm = setup
    rng = np.random.default_rng(0)
    n = len(lm)
    D_S = geo.pairwise(lm)
    img = np.array([rng.choice(np.flatnonzero(geo.rows([v])[0] <= 0.1 * geo.diameter)) for v in lm])
    rows = geo.normalized_rows(img)
    mask = rng.random(n) > 0.2
    W = np.asarray(anchor_weights(f32(D_S), jnp.asarray(mask), 0.15))
    got = refine_vertices(f32(rows), f32(D_S), jnp.asarray(W), jnp.asarray(mask), n_cand=32)
    for i in range(n):
        if not mask[i]:
            assert int(got.img[i]) == img[i]
            continue
        # The current image first, then the 31 first of the 32 target vertices nearest it (itself among them).
        cand = np.r_[img[i], np.argsort(rows[i], kind="stable")[:31]]
        cost = [np.sum(W[i] * np.abs(rows[:, v] - D_S[i])) / W[i].sum() for v in cand]
        assert float(got.cost[i]) == pytest.approx(min(cost), rel=1e-4, abs=1e-6)
        assert float(got.cost[i]) <= float(got.cost_old[i]) + 1e-7


def test_nearest_columns_are_top_k_s_on_the_host():
    import jax

    rng = np.random.default_rng(4)
    R = rng.random((12, 300)).astype(np.float32)
    R[:, 7] = R[:, 40] = 1e-3 * R[:, 7]  # the two smallest tie: ordered by column, as top_k orders them
    R[3, :] = 1e3  # a row of one value throughout: which k columns is open, in increasing order
    for k in (2, 16, 299, 300, 512):
        want, got = np.asarray(jax.lax.top_k(-jnp.asarray(R), min(k, 300))[1]), nearest_columns(R, k)
        np.testing.assert_array_equal(np.delete(got, 3, 0), np.delete(want, 3, 0))
        assert np.all(np.diff(got[3]) > 0) and len(got[3]) == min(k, 300)
    got = nearest_columns(R, 8, n_real=5)
    np.testing.assert_array_equal(got[:5], nearest_columns(R[:5], 8))
    np.testing.assert_array_equal(got[5:], np.broadcast_to(np.arange(8), (7, 8)))  # padding rows: any columns
    assert got.dtype == np.int32


def test_refine_and_trilaterate_take_the_host_s_nearest_columns_for_their_own(setup):
    geo, lm = setup
    n = len(lm)
    D = geo.pairwise(lm)
    rng = np.random.default_rng(2)
    img = np.array([rng.choice(np.flatnonzero(geo.rows([v])[0] <= 0.05 * geo.diameter)) for v in lm])
    rows, mask = geo.normalized_rows(img), rng.random(n) > 0.2
    W = anchor_weights(f32(D), jnp.asarray(mask), 0.15)
    own = refine_vertices(f32(rows), f32(D), W, jnp.asarray(mask), n_cand=32)
    given = refine_vertices(f32(rows), f32(D), W, jnp.asarray(mask), jnp.asarray(nearest_columns(f32(rows), 32)),
                            n_cand=32)
    for a, b in zip(own, given, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    S = geo.normalized_rows(lm)
    own = trilaterate(f32(S), f32(rows), jnp.ones(n, bool), f32(D), k=5, n_cand=64)
    given = trilaterate(f32(S), f32(rows), jnp.ones(n, bool), f32(D), jnp.asarray(nearest_columns(f32(rows), 64)),
                        k=5, n_cand=64)
    for a, b in zip(own, given, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_trilaterate_equals_a_loop(setup):
    geo, lm = setup
    n, nv = len(lm), geo.n_vertices
    S = geo.normalized_rows(lm)
    D = geo.pairwise(lm)
    rng = np.random.default_rng(1)
    img_lm = np.array([rng.choice(np.flatnonzero(geo.rows([v])[0] <= 0.05 * geo.diameter)) for v in lm])
    T = geo.normalized_rows(img_lm)  # noisy landmark images on the same shape
    k, n_cand, eps = 5, 64, 0.02
    got, cost = trilaterate(f32(S), f32(T), jnp.ones(n, bool), f32(D), k=k, n_cand=n_cand, eps=eps)
    agree = 0
    for x in range(nv):
        j0 = int(np.argmin(S[:, x]))
        nbl = np.argsort(D[j0], kind="stable")[:k]
        cand = np.argsort(T[j0], kind="stable")[:n_cand]
        w = 1.0 / (S[nbl, x] + eps)
        c = (w[:, None] * np.abs(T[nbl][:, cand] - S[nbl, x][:, None])).sum(0) / w.sum()
        agree += int(cand[np.argmin(c)] == int(got[x]))
        assert float(cost[x]) == pytest.approx(c.min(), rel=1e-4, abs=1e-6)
    assert agree >= 0.99 * nv  # float32 against float64: a near tie may go the other way


def _zoomout_reference(phi_s, phi_t, nbrs, img0, sub, schedule, nearest_sub=None):
    """ZoomOut as isojax.tracked.dense.zoomout_local documents it, in float64 NumPy with plain loops."""
    k_init, k_final, step = schedule

    def fit(A, B):
        G = A.T @ A
        return np.linalg.solve(G + 1e-8 * np.trace(G) / len(G) * np.eye(len(G)), A.T @ B)

    def search(q, emb, cands):
        return np.array([c[np.argmin(((emb[c] - qx) ** 2).sum(1))] for qx, c in zip(q, cands, strict=True)])

    img_sub = img0[sub].copy()
    A = phi_s[sub]
    for k in range(k_init, k_final + 1, step):
        C = fit(A[:, :k], phi_t[img_sub, :k])
        img_sub = search(A[:, :k], phi_t[:, :k] @ C.T, nbrs[img_sub])
    C = fit(A[:, :k_final], phi_t[img_sub, :k_final])
    img = img0.copy()
    img[sub] = img_sub
    if nearest_sub is not None:  # the final search around the image of each vertex's nearest subsampled vertex
        img = np.where(nearest_sub >= 0, img_sub[np.maximum(nearest_sub, 0)], img)
    return search(phi_s[:, :k_final], phi_t[:, :k_final] @ C.T, nbrs[img])


def _relabelled(blob, seed):
    """The blob's spectrum, a seeded generator, and a relabelled copy as the target: ``(spec, rng, order, inv, phi_t,
    nbrs)`` with source vertex v being target vertex ``inv[v]`` and ``nbrs`` the target's 16-vertex neighbourhoods."""
    spec = spectrum(blob, 30)
    rng = np.random.default_rng(seed)
    order = rng.permutation(blob.n_vertices)
    return spec, rng, order, np.argsort(order), spec.evecs[order], target_neighborhoods(blob.vertices[order], 16)


def test_zoomout_local_equals_a_numpy_reading(blob):
    # Source and target: the blob and a relabelled copy, from a map with a tenth of the vertices scrambled nearby.
    spec, rng, order, truth, phi_t, nbrs = _relabelled(blob, 2)
    nv = blob.n_vertices
    img0 = truth.copy()
    wrong = rng.choice(nv, nv // 10, replace=False)
    img0[wrong] = nbrs[truth[wrong], rng.integers(1, 16, len(wrong))]
    sub = np.sort(rng.choice(nv, 300, replace=False))
    schedule = (6, 20, 7)
    want = _zoomout_reference(spec.evecs, phi_t, nbrs, img0, sub, schedule)
    got, C = zoomout_local(f32(spec.evecs), f32(spec.mass), f32(phi_t), jnp.asarray(nbrs), jnp.asarray(img0),
                           jnp.asarray(sub), k_init=6, k_final=20, step=7)
    got = np.asarray(got)
    assert np.mean(got == want) >= 0.99
    assert np.mean(got == truth) > np.mean(img0 == truth)  # it repairs the scrambled tenth
    assert C.shape == (20, 20)


def test_zoomout_s_final_search_from_the_nearest_subsampled_image(blob):
    # The same scrambled map as above, with a coarse scramble: a vertex outside the subsample whose own image is far
    # off cannot be repaired by a search around it, but one around its nearest subsampled vertex's image can.
    spec, rng, order, inv, phi_t, nbrs = _relabelled(blob, 3)
    nv = blob.n_vertices
    far = target_neighborhoods(blob.vertices[order], 64)
    img0 = inv.copy()
    wrong = rng.choice(nv, nv // 5, replace=False)
    img0[wrong] = far[inv[wrong], rng.integers(32, 64, len(wrong))]  # beyond the 16-vertex neighbourhoods
    sub = np.sort(rng.choice(nv, 300, replace=False))
    geo = MeshGeodesics(blob)
    which, _ = geo.nearest(sub)
    assert np.all(which[sub] == np.arange(len(sub)))  # a subsampled vertex is its own nearest
    schedule = (6, 20, 7)
    args = (f32(spec.evecs), f32(spec.mass), f32(phi_t), jnp.asarray(nbrs), jnp.asarray(img0), jnp.asarray(sub))
    plain, _ = zoomout_local(*args, k_init=6, k_final=20, step=7)
    spread, C = zoomout_local(*args, jnp.asarray(which.astype(np.int32)), k_init=6, k_final=20, step=7)
    want = _zoomout_reference(spec.evecs, phi_t, nbrs, img0, sub, schedule, nearest_sub=which)
    spread, plain = np.asarray(spread), np.asarray(plain)
    assert np.mean(spread == want) >= 0.99
    outside = np.setdiff1d(wrong, sub)
    assert np.mean(spread[outside] == inv[outside]) > np.mean(plain[outside] == inv[outside]) + 0.2
    assert C.shape == (20, 20)
    # -1 (no subsampled vertex reached): the vertex's own image, as without nearest_sub
    none, _ = zoomout_local(*args, jnp.full(nv, -1, jnp.int32), k_init=6, k_final=20, step=7)
    np.testing.assert_array_equal(np.asarray(none), plain)


def test_zoomout_inputs_find_each_vertex_s_nearest_subsampled_vertex(blob, small_blob):
    from isojax.tracked.dense import vertex_bucket, zoomout_inputs

    geo = MeshGeodesics(blob)
    spec = spectrum(blob, 20)
    zo = zoomout_inputs(spec, spec, blob, n_neighbors=8, n_subsample=100, seed=0, dtype=np.float32, geo_src=geo)
    sub = np.asarray(zo.subsample)
    near = np.asarray(zo.nearest_sub)
    nv = blob.n_vertices
    assert near.shape == (vertex_bucket(nv),) and np.all(near[nv:] == -1)
    rows = geo.rows(sub)  # [s, nv]
    np.testing.assert_array_equal(rows[near[:nv], np.arange(nv)], rows.min(axis=0))  # the nearest, by Dijkstra
    plain = zoomout_inputs(spec, spec, blob, n_neighbors=8, n_subsample=100, seed=0, dtype=np.float32)
    assert plain.nearest_sub is None
    np.testing.assert_array_equal(np.asarray(plain.subsample), sub)
    # every vertex subsampled: nothing to spread
    s2 = spectrum(small_blob, 10)
    every = zoomout_inputs(s2, s2, small_blob, n_neighbors=8, n_subsample=10_000, seed=0, dtype=np.float32,
                           geo_src=MeshGeodesics(small_blob))
    assert every.nearest_sub is None


def test_the_identity_is_a_fixed_point_of_zoomout(small_blob):
    spec = spectrum(small_blob, 20)
    nv = small_blob.n_vertices
    nbrs = target_neighborhoods(small_blob.vertices, 8)
    ident = np.arange(nv)
    got, C = zoomout_local(f32(spec.evecs), f32(spec.mass), f32(spec.evecs), jnp.asarray(nbrs), jnp.asarray(ident),
                           jnp.asarray(ident), k_init=4, k_final=16, step=4)
    np.testing.assert_array_equal(np.asarray(got), ident)
    np.testing.assert_allclose(np.asarray(C), np.eye(16), atol=1e-4)  # the functional map of the identity
    res = spectral_residual(f32(spec.evecs), f32(spec.mass), f32(spec.evecs), jnp.asarray(ident), k=16)
    assert float(res) == pytest.approx(0.0, abs=1e-6)


def test_spectral_residual_equals_its_formula(small_blob):
    spec = spectrum(small_blob, 20)
    rng = np.random.default_rng(3)
    img = rng.integers(0, small_blob.n_vertices, small_blob.n_vertices)
    k = 12
    phi, m = spec.evecs, spec.mass
    C = (phi[:, :k] * m[:, None]).T @ phi[img, :k]
    want = np.sum(m * np.sum((phi[:, :k] @ C - phi[img, :k]) ** 2, axis=1)) / m.sum() / k
    got = spectral_residual(f32(phi), f32(m), f32(phi), jnp.asarray(img), k=k)
    assert float(got) == pytest.approx(want, rel=1e-4)


def _kabsch_rms(P, Q):
    """RMS residual of the best proper rotation + translation taking P onto Q (a loop reference)."""
    p, q = P - P.mean(0), Q - Q.mean(0)
    U, _, Vt = np.linalg.svd(p.T @ q)
    d = np.sign(np.linalg.det(U @ Vt))
    R = U @ np.diag([1.0, 1.0, d]) @ Vt  # p @ R ~ q
    return np.sqrt(np.mean(np.sum((p @ R - q) ** 2, axis=1)))


def test_local_rigidity_equals_a_kabsch_loop():
    rng = np.random.default_rng(4)
    P = rng.normal(size=(60, 3))
    Q = P @ Rotation.random(random_state=5).as_matrix().T + rng.normal(scale=0.05, size=(60, 3))
    masks = rng.random((7, 60)) < 0.4
    got = local_rigidity(P, Q, masks)
    want = [_kabsch_rms(P[m], Q[m]) for m in masks]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)


def test_local_rigidity_is_zero_for_a_motion_and_not_for_a_mirror():
    rng = np.random.default_rng(6)
    P = rng.normal(size=(40, 3))
    R = Rotation.random(random_state=7).as_matrix()
    masks = np.ones((1, 40), bool)
    assert local_rigidity(P, P @ R.T + 3.0, masks)[0] == pytest.approx(0.0, abs=1e-6)
    mirror = P * np.array([-1.0, 1.0, 1.0])  # no rotation can undo a reflection of a generic point set
    assert local_rigidity(P, mirror, masks)[0] > 0.1


def test_candidate_count_is_a_bounded_power_of_two(setup):
    geo, lm = setup
    S = geo.normalized_rows(lm)
    c = candidate_count(S, 0.1, geo.n_vertices, geo.n_vertices)
    assert c & (c - 1) == 0 and 16 <= c <= geo.n_vertices
    within = int((S <= 0.15).sum(axis=1).max())
    assert c >= within  # it covers every vertex within 1.5 radii of a landmark
    assert candidate_count(S, 0.1, 4 * geo.n_vertices, geo.n_vertices) >= 2 * c  # scaled to the target's count


@pytest.mark.parametrize("spread", [0.05, 0.4])
def test_trilateration_rows_give_trilaterate_what_full_rows_give_it(setup, spread):
    """The cut-off rows read the same entries as full rows; with images scattered far from where the source says
    (spread 0.4 of the diameter) some rows fall short of their cutoff and are computed in full."""
    from isojax.tracked.dense import Landmarks

    geo, lm = setup
    n, nv = len(lm), geo.n_vertices
    rng = np.random.default_rng(3)
    img = np.array([rng.choice(np.flatnonzero(geo.rows([v])[0] <= spread * geo.diameter)) for v in lm])
    matched = rng.random(n) > 0.1
    S, D = geo.normalized_rows(lm), geo.pairwise(lm)
    marks = Landmarks(lm, S, f32(S), f32(D), matched, nv, nv)
    fresh = MeshGeodesics(geo.mesh)  # no cached rows: every image's row is cut off
    rows, nearest = marks.trilateration_rows(fresh, img, matched, k=6, n_cand=48)
    full = f32(geo.normalized_rows(img))
    assert np.isinf(np.asarray(rows)).any()  # cut off somewhere
    want = trilaterate(f32(S), full, jnp.asarray(matched), f32(D), jnp.asarray(nearest_columns(full, 48)), k=6,
                       n_cand=48)
    got = trilaterate(f32(S), rows, jnp.asarray(matched), f32(D), nearest, k=6, n_cand=48)
    for a, b in zip(want, got, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert spread < 0.1 or fresh.n_cached > 0  # far images: rows computed in full (`rows` caches them)
