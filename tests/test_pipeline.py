"""The whole pipeline: self-matching up to a shuffle and a rigid motion, padding and vmap of the fused stages,
determinism, and the result's bookkeeping."""

from __future__ import annotations

import multiprocessing

import jax
import numpy as np
import pytest

import isojax
from isojax.eval.protocol import shuffle_and_move
from isojax.geometry.mesh import inverse_permutation
from isojax.stages.assignment import linear_assignment
from isojax.stages.batch import pad_pair, refine_stage, spectral_stage


@pytest.fixture(scope="module")
def demo(demo48):
    return demo48


PAPER = isojax.MatchConfig.paper()


def self_match(mesh, radius, seed=0):
    """Match ``mesh`` to its shuffled, rigidly moved copy, with the copy's bases at the images of the source's."""
    moved = shuffle_and_move(mesh, seed=seed)
    geo = isojax.MeshGeodesics(mesh)
    src_bases = isojax.sample_bases(geo, radius, seed=seed).base_idx
    inv = inverse_permutation(moved.order)
    rng = np.random.default_rng(seed)
    tgt_bases = inv[src_bases][rng.permutation(len(src_bases))]  # target bases listed in another order too
    res = isojax.match(mesh, moved.mesh, isojax.MatchConfig.paper(radius=radius), bases=(src_bases, tgt_bases))
    truth = {int(t): j for j, t in enumerate(tgt_bases)}
    expected = np.array([truth[int(inv[v])] for v in src_bases])
    return res, expected


def test_asymmetric_shape_matched_to_its_shuffled_moved_copy_exactly(demo):
    # The generated creature has no intrinsic symmetry, so the only zero-distortion map is the identity: every base
    # must land on its own copy, already in the initial (spectral + Hungarian) matching.
    res, expected = self_match(demo[0], 0.1)
    np.testing.assert_array_equal(res.paper.perm_initial, expected)
    np.testing.assert_array_equal(res.paper.perm, expected)
    assert res.d_iso == pytest.approx(0.0, abs=1e-5) and res.orientation > 0.99


@pytest.mark.slow
@pytest.mark.parametrize("path", ["jump/1.obj", "tosca_isometric_5k_bcicp/vtx_5k/wolf0.off"])
def test_real_mesh_matched_to_its_shuffled_moved_copy(data_dir, path):
    # A human or a wolf is only nearly symmetric: the distances of its left/right mirror map are not exactly those of
    # the identity, so the identity (D_iso = 0) is the unique exact isometry, and it must be found. The check "up to
    # intrinsic symmetry" is therefore: D_iso = 0, and then every base is on its own copy.
    res, expected = self_match(isojax.load_mesh(data_dir / path), 0.1, seed=1)
    assert res.d_iso == pytest.approx(0.0, abs=1e-5)
    assert np.mean(res.paper.perm == expected) == 1.0


def test_match_is_deterministic_and_independent_of_vertex_order_given_the_bases(demo):
    a = isojax.match(demo[0], demo[1], PAPER, ground_truth="identity")
    b = isojax.match(demo[0], demo[1], PAPER, ground_truth="identity")
    np.testing.assert_array_equal(a.paper.perm, b.paper.perm)
    assert a.d_iso == b.d_iso and a.ground_truth == b.ground_truth
    # The same bases on a shuffled, moved target give the same map, vertex for vertex.
    moved = shuffle_and_move(demo[1], seed=5)
    inv = inverse_permutation(moved.order)
    c = isojax.match(demo[0], moved.mesh, PAPER, bases=(a.base_idx_src, inv[a.base_idx_tgt]))
    np.testing.assert_array_equal(c.paper.perm, a.paper.perm)
    assert c.d_iso == pytest.approx(a.d_iso, rel=1e-5)


def test_result_bookkeeping(demo):
    res = isojax.match(demo[0], demo[1], isojax.MatchConfig.paper(radius=0.12), ground_truth="identity")
    m = res.matches
    assert m.shape[1] == 2 and len(m) == np.sum(res.paper.perm >= 0)
    np.testing.assert_array_equal(m[:, 0], res.base_idx_src[res.paper.perm >= 0])
    assert set(res.unmatched_source.tolist()) == set(res.base_idx_src[res.paper.perm < 0].tolist())
    # The Hungarian leaves exactly the surplus unmatched, and the greedy never matches an unmatched source.
    n, m_ = len(res.base_idx_src), len(res.base_idx_tgt)
    assert len(res.unmatched_source) == max(n - m_, 0)
    trace = res.paper.d_iso_trace
    assert np.all(np.diff(trace) <= 1e-6) and trace[-1] == pytest.approx(res.d_iso, rel=1e-6)
    assert len(res.paper.d_iso_trace) == res.paper.n_sweeps + 1
    g = res.ground_truth
    assert g["d_ground_floor"] > 0 and g["n_scored"] == np.sum(res.paper.perm >= 0)
    targets = res.paper.perm[res.paper.perm >= 0]
    assert res.paper.n_shared_targets == sum(np.sum(targets == t) > 1 for t in np.unique(targets))
    d = res.to_dict()
    for key in ("method", "base_idx_src", "base_idx_tgt", "images", "matches", "unmatched_source", "radius", "d_iso",
                "v_iso_max", "orientation", "paper", "timings", "d_ground", "v_ground_max", "d_ground_floor"):
        assert key in d
    assert {"perm", "perm_initial", "d_iso_initial", "d_iso_trace", "n_shared_targets"} <= set(d["paper"])
    assert d["d_iso"] == pytest.approx(res.d_iso / res.radius)  # the report is in units of r
    assert d["d_ground"] == pytest.approx(g["d_ground"] / res.radius)
    assert set(d["timings"]) >= {"load", "sampling", "base_geodesics", "spectral", "assignment", "greedy", "total"}


def test_a_report_reads_back_into_the_same_result(tmp_path, demo):
    res = isojax.match(demo[0], demo[1], isojax.MatchConfig.paper(flips="orientation"), ground_truth="identity")
    path = tmp_path / "out.json"
    from isojax._files import json_text

    path.write_text(json_text(res.to_dict()))
    back = isojax.load_result(path)
    for name in ("base_idx_src", "base_idx_tgt", "images"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    for name in ("perm", "perm_initial", "d_iso_trace", "signs"):
        np.testing.assert_allclose(getattr(back.paper, name), getattr(res.paper, name), rtol=1e-12)
    for name in ("radius", "d_iso", "v_iso_max", "orientation"):
        assert getattr(back, name) == pytest.approx(getattr(res, name), rel=1e-12)
    for name in ("d_iso_initial", "n_sweeps", "chosen"):
        assert getattr(back.paper, name) == pytest.approx(getattr(res.paper, name), rel=1e-12)
    assert back.config == res.config and back.ground_truth["d_ground"] == pytest.approx(res.ground_truth["d_ground"])
    np.testing.assert_array_equal(back.matches, res.matches)
    # Written again, the report is the same file, digit for digit (tests/test_result.py checks many more values).
    assert json_text(back.to_dict()) == path.read_text()
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(isojax.IsojaxError, match="not an isojax match report"):
        isojax.load_result(tmp_path / "bad.json")


def test_a_second_call_of_the_same_shapes_compiles_nothing(demo, demo48_tracked):
    again = isojax.match(demo[0], demo[1], ground_truth="identity")  # the fixture's call was the first
    assert "compile" not in again.timings  # compilation is booked apart, and none happened


def test_match_starts_no_process(demo):
    before = set(multiprocessing.active_children())
    isojax.match(demo[0], demo[1])
    assert set(multiprocessing.active_children()) == before


def test_every_option_runs(demo):
    base = isojax.match(demo[0], demo[1], PAPER)
    for cfg in (isojax.MatchConfig.paper(greedy="batched"), isojax.MatchConfig.paper(moves="swap"),
                isojax.MatchConfig.paper(greedy="off"), isojax.MatchConfig.paper(assignment_cost="l2+curvature"),
                isojax.MatchConfig.paper(assignment_solver="jax"), isojax.MatchConfig.paper(flips="orientation"),
                isojax.MatchConfig.paper(sampling="fps"), isojax.MatchConfig.paper(n_bases=30)):
        r = isojax.match(demo[0], demo[1], cfg)
        assert r.d_iso <= r.paper.d_iso_initial + 1e-6, cfg
        if cfg.moves == "swap":
            p = r.paper.perm[r.paper.perm >= 0]
            assert len(np.unique(p)) == len(p)  # injective
        if cfg.greedy == "off":
            assert r.d_iso == r.paper.d_iso_initial and r.paper.n_sweeps == 0
        if cfg.assignment_solver == "jax":  # optax's Hungarian gives scipy's matching
            np.testing.assert_array_equal(r.paper.perm_initial, base.paper.perm_initial)
        if cfg.flips == "orientation":
            c = r.paper.candidates
            assert len(c) == 4 and c[0]["sign_score"] <= c[1]["sign_score"]
    with pytest.raises(isojax.ConfigError):
        isojax.match(demo[0], demo[1], bases=([0, 1, 2], [0, 1, 2]))  # fewer bases than K + 1


def test_config_must_be_a_match_config(demo):
    for bad in ({"radius": 0.1}, "paper", None):
        with pytest.raises(isojax.ConfigError, match="not a MatchConfig"):
            isojax.match(demo[0], demo[1], bad)
        with pytest.raises(isojax.ConfigError, match="not a MatchConfig"):
            isojax.prepare(demo[0], demo[1], bad)


@pytest.mark.parametrize(
    ("bases", "fragment"),
    [((np.arange(10) + 0.5, np.arange(10)), "dtype float64"), ((np.arange(20).reshape(2, 10),) * 2, "shape (2, 10)"),
     ((np.arange(20).reshape(1, 20),) * 2, "shape (1, 20)"), (([0, [1, 2]], np.arange(10)), "not an array"),
     (np.arange(10), "not a pair"), ((np.arange(10),), "not a pair")],
    ids=["float", "2-d", "row", "ragged", "one-array", "one-tuple"],
)
def test_given_bases_are_refused_not_truncated_or_flattened(demo, bases, fragment):
    with pytest.raises(isojax.ConfigError) as info:
        isojax.match(demo[0], demo[1], bases=bases)
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_fused_stages_under_vmap_equal_single_calls(demo):
    # Two pairs of different sizes, padded to one size: vmap over the pair axis gives each pair's own results.
    geo = [isojax.MeshGeodesics(m) for m in demo]
    pairs, radii = [], []
    for r in (0.12, 0.16):
        bs = isojax.sample_bases(geo[0], r, seed=0).base_idx
        bt = isojax.sample_bases(geo[1], r, seed=1).base_idx
        pairs.append(pad_pair(geo[0].pairwise(bs), geo[1].pairwise(bt), size=48))
        radii.append(2 * r)
    batch = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *[p[:4] for p in pairs])
    spec = jax.vmap(spectral_stage)(*batch)
    perm0 = np.stack([linear_assignment(np.asarray(spec.cost[i, 0]), p.mask_src, p.mask_tgt)
                      for i, p in enumerate(pairs)])[:, None].astype(np.int32)
    cutoffs = np.array(radii, pairs[0].D_src.dtype)
    Ds, Dt, ms, mt = batch
    out = jax.vmap(lambda a, b, p, x, y, c: refine_stage(a, b, p, x, y, neighbor_cutoff=c))(Ds, Dt, perm0, ms, mt,
                                                                                           cutoffs)
    for i, p in enumerate(pairs):
        one = spectral_stage(*p[:4])
        np.testing.assert_array_equal(np.asarray(spec.patterns[i]), np.asarray(one.patterns))
        np.testing.assert_allclose(np.asarray(spec.scores[i]), np.asarray(one.scores), rtol=1e-5)
        single = refine_stage(p.D_src, p.D_tgt, perm0[i], p.mask_src, p.mask_tgt, neighbor_cutoff=cutoffs[i])
        np.testing.assert_array_equal(np.asarray(out.perm[i]), np.asarray(single.perm))
        np.testing.assert_allclose(np.asarray(out.d_iso[i]), np.asarray(single.d_iso), rtol=1e-5)
        assert out.perm.shape == (2, 1, 48)  # pair axis, candidate axis, padded bases


@pytest.mark.parametrize("soft", ["initial", "refine"])
def test_the_soft_solver_in_the_pipeline(demo, soft):
    from isojax.soft import soft_match

    paper = isojax.match(demo[0], demo[1], isojax.MatchConfig.paper(radius=0.15))
    res = isojax.match(demo[0], demo[1], isojax.MatchConfig.paper(radius=0.15, soft=soft))
    assert res.d_iso <= res.paper.d_iso_initial + 1e-6
    if soft == "refine":  # the refiner keeps the better map: never worse than the paper's greedy
        assert res.d_iso <= paper.d_iso + 1e-7
        np.testing.assert_array_equal(res.paper.perm_initial, paper.paper.perm_initial)
    else:  # the initial map is the soft solver's, started from the spectral cost
        p = pad_pair(res.D_src, res.D_tgt)
        cost = spectral_stage(*p[:4]).cost[0]
        expected = np.asarray(soft_match(p.D_src, p.D_tgt, p.mask_src, p.mask_tgt, cost, init_kind="cost").perm)
        np.testing.assert_array_equal(res.paper.perm_initial, expected[: p.n])
