"""The whole pipeline: self-matching up to a shuffle and a rigid motion, padding and vmap of the fused stages,
determinism, and the result's bookkeeping."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import numpy as np
import pytest

import isojax
from isojax.demo import make_demo_pair
from isojax.pipeline import _pad, refine_stage, spectral_stage
from isojax.protocol import shuffle_and_move

DATA = Path(os.environ.get("ISOJAX_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


@pytest.fixture(scope="module")
def demo():
    p = make_demo_pair(resolution=48)
    return isojax.load_mesh((p.source_vertices, p.faces), name="demo-rest"), \
        isojax.load_mesh((p.target_vertices, p.faces), name="demo-walk")


def self_match(mesh, radius, seed=0):
    """Match ``mesh`` to its shuffled, rigidly moved copy, with the copy's bases at the images of the source's."""
    moved = shuffle_and_move(mesh, seed=seed)
    geo = isojax.MeshGeodesics(mesh)
    src_bases = isojax.sample_bases(geo, radius, seed=seed).base_idx
    inv = np.empty_like(moved.order)
    inv[moved.order] = np.arange(len(inv))
    rng = np.random.default_rng(seed)
    tgt_bases = inv[src_bases][rng.permutation(len(src_bases))]  # target bases listed in another order too
    res = isojax.match(mesh, moved.mesh, isojax.MatchConfig(radius=radius), bases=(src_bases, tgt_bases))
    truth = {int(t): j for j, t in enumerate(tgt_bases)}
    expected = np.array([truth[int(inv[v])] for v in src_bases])
    return res, expected


def test_asymmetric_shape_matched_to_its_shuffled_moved_copy_exactly(demo):
    # The generated creature has no intrinsic symmetry, so the only zero-distortion map is the identity: every base
    # must land on its own copy, already in the initial (spectral + Hungarian) matching.
    res, expected = self_match(demo[0], 0.1)
    np.testing.assert_array_equal(res.perm_initial, expected)
    np.testing.assert_array_equal(res.perm, expected)
    assert res.d_iso == pytest.approx(0.0, abs=1e-5) and res.orientation > 0.99


@pytest.mark.skipif(not (DATA / "jump" / "1.obj").is_file(), reason="../shared/data not found: real-mesh test skipped")
@pytest.mark.parametrize("path", ["jump/1.obj", "tosca_isometric_5k_bcicp/vtx_5k/wolf0.off"])
def test_real_mesh_matched_to_its_shuffled_moved_copy(path):
    # A human or a wolf is only nearly symmetric: the distances of its left/right mirror map are not exactly those of
    # the identity, so the identity (D_iso = 0) is the unique exact isometry, and it must be found. The check "up to
    # intrinsic symmetry" is therefore: D_iso = 0, and then every base is on its own copy.
    res, expected = self_match(isojax.load_mesh(DATA / path), 0.1, seed=1)
    assert res.d_iso == pytest.approx(0.0, abs=1e-5)
    assert np.mean(res.perm == expected) == 1.0


def test_match_is_deterministic_and_independent_of_vertex_order_given_the_bases(demo):
    a = isojax.match(demo[0], demo[1], ground_truth="identity")
    b = isojax.match(demo[0], demo[1], ground_truth="identity")
    np.testing.assert_array_equal(a.perm, b.perm)
    assert a.d_iso == b.d_iso and a.ground_truth == b.ground_truth
    # The same bases on a shuffled, moved target give the same map, vertex for vertex.
    moved = shuffle_and_move(demo[1], seed=5)
    inv = np.empty_like(moved.order)
    inv[moved.order] = np.arange(len(inv))
    c = isojax.match(demo[0], moved.mesh, bases=(a.source_bases, inv[a.target_bases]))
    np.testing.assert_array_equal(c.perm, a.perm)
    assert c.d_iso == pytest.approx(a.d_iso, rel=1e-5)


def test_result_bookkeeping(demo):
    res = isojax.match(demo[0], demo[1], isojax.MatchConfig(radius=0.12), ground_truth="identity")
    m = res.matches
    assert m.shape[1] == 2 and len(m) == np.sum(res.perm >= 0)
    np.testing.assert_array_equal(m[:, 0], res.source_bases[res.perm >= 0])
    assert set(res.unmatched_source.tolist()) == set(res.source_bases[res.perm < 0].tolist())
    assert abs(len(res.source_bases) - len(res.target_bases)) == len(res.unmatched_source) or \
        len(res.source_bases) <= len(res.target_bases)
    assert np.all(np.diff(res.d_iso_trace) <= 1e-6) and res.d_iso_trace[-1] == pytest.approx(res.d_iso, rel=1e-6)
    g = res.ground_truth
    assert g["d_ground_floor"] <= g["d_ground"] + 1e-9 and g["n_scored"] == np.sum(res.perm >= 0)
    d = res.to_dict()
    for key in ("source_bases", "target_bases", "matches", "unmatched_source", "radius", "d_iso_initial", "d_iso",
                "v_iso_max", "timings", "d_ground", "v_ground_max", "d_ground_floor"):
        assert key in d
    assert set(d["timings"]) >= {"load", "sampling", "base_geodesics", "spectral", "assignment", "greedy", "total"}


def test_every_option_runs(demo):
    base = isojax.match(demo[0], demo[1])
    for cfg in (isojax.MatchConfig(greedy="batched"), isojax.MatchConfig(moves="swap"),
                isojax.MatchConfig(greedy="off"), isojax.MatchConfig(cost="l2+curvature"),
                isojax.MatchConfig(assignment="jax"), isojax.MatchConfig(flips="orientation"),
                isojax.MatchConfig(sampling="fps"), isojax.MatchConfig(n_bases=30)):
        r = isojax.match(demo[0], demo[1], cfg)
        assert r.d_iso <= r.d_iso_initial + 1e-6, cfg
        if cfg.moves == "swap":
            p = r.perm[r.perm >= 0]
            assert len(np.unique(p)) == len(p)  # injective
        if cfg.greedy == "off":
            assert r.d_iso == r.d_iso_initial and r.n_sweeps == 0
        if cfg.assignment == "jax":  # optax's Hungarian gives scipy's matching
            np.testing.assert_array_equal(r.perm_initial, base.perm_initial)
        if cfg.flips == "orientation":
            assert len(r.candidates) == 4 and r.candidates[0]["score"] <= r.candidates[1]["score"]
    with pytest.raises(isojax.ConfigError):
        isojax.match(demo[0], demo[1], bases=([0, 1, 2], [0, 1, 2]))  # fewer bases than K + 1


def test_fused_stages_under_vmap_equal_single_calls(demo):
    # Two pairs of different sizes, padded to one size: vmap over the pair axis gives each pair's own results.
    geo = [isojax.MeshGeodesics(m) for m in demo]
    pairs = []
    for r in (0.12, 0.16):
        bs = isojax.sample_bases(geo[0], r, seed=0).base_idx
        bt = isojax.sample_bases(geo[1], r, seed=1).base_idx
        pairs.append((geo[0].pairwise(bs), geo[1].pairwise(bt), r))
    P = 48
    dt = jax.dtypes.canonicalize_dtype(np.float64)
    Ds = np.stack([_pad(p[0], (P, P), dt) for p in pairs])
    Dt = np.stack([_pad(p[1], (P, P), dt) for p in pairs])
    ms = np.stack([np.arange(P) < len(p[0]) for p in pairs])
    mt = np.stack([np.arange(P) < len(p[1]) for p in pairs])
    cands, scores, C, _ = jax.vmap(spectral_stage)(Ds, Dt, ms, mt)
    perm0 = np.stack([isojax.linear_assignment(np.asarray(C[i, 0]), ms[i], mt[i]) for i in range(2)])[:, None]
    perm0 = perm0.astype(np.int32)
    radii = np.array([p[2] for p in pairs], dt)
    g, iso, _ = jax.vmap(lambda a, b, p, x, y, r: refine_stage(a, b, p, x, y, radius=r))(Ds, Dt, perm0, ms, mt, radii)
    for i in range(2):
        c1, s1, C1, _ = spectral_stage(Ds[i], Dt[i], ms[i], mt[i])
        np.testing.assert_array_equal(np.asarray(cands[i]), np.asarray(c1))
        np.testing.assert_allclose(np.asarray(scores[i]), np.asarray(s1), rtol=1e-5)
        g1, iso1, _ = refine_stage(Ds[i], Dt[i], perm0[i], ms[i], mt[i], radius=radii[i])
        np.testing.assert_array_equal(np.asarray(g.perm[i]), np.asarray(g1.perm))
        np.testing.assert_allclose(np.asarray(iso.d_iso[i]), np.asarray(iso1.d_iso), rtol=1e-5)


def test_files_read_by_a_helper_process_equal_direct_loading(tmp_path, demo):
    import time

    from isojax._pool import POOL

    if POOL.n == 0:
        pytest.skip("no helper processes on this machine (one CPU, or ISOJAX_DIJKSTRA_WORKERS=0)")
    a, b = tmp_path / "a.off", tmp_path / "b.obj"
    for path, m in ((a, demo[0]), (b, demo[1])):
        m.to_trimesh().export(path)
    POOL.start()
    deadline = time.perf_counter() + 20
    while not POOL.available() and time.perf_counter() < deadline:
        time.sleep(0.05)
    geo_a, geo_b = isojax.prepare(a, b)  # b parsed by the helper
    direct = isojax.load_mesh(b)
    np.testing.assert_array_equal(geo_b.mesh.vertices, direct.vertices)
    np.testing.assert_array_equal(geo_b.mesh.faces, direct.faces)
    assert geo_b.mesh.name == direct.name
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")  # truncated: the helper declines, the error comes from here
    with pytest.raises(isojax.MeshFileError, match="bad.off"):
        isojax.prepare(a, bad)
