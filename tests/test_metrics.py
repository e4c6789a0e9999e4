"""Tests of the one scorer, isojax.eval.metrics: every measure of a map against plain loops over an independently
computed ground truth, the floor as a property of the pair, the oracle map, flips, and Princeton curves."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isojax import MeshGeodesics, sample_bases
from isojax.eval.groundtruth import identity_map
from isojax.eval.metrics import FLIP_THRESHOLD, oracle_perm, pair_context, princeton_curve, score_map, truth_scores
from isojax.eval.protocol import shuffle_and_move
from isojax.geometry.mesh import inverse_permutation

R = 0.15


@pytest.fixture(scope="module")
def pair(blob):
    """The blob against its shuffled, moved copy, bases sampled independently; the true image of source vertex v is
    target vertex inv[v]."""
    moved = shuffle_and_move(blob, seed=4)
    geo_s, geo_t = MeshGeodesics(blob), MeshGeodesics(moved.mesh)
    b_s = sample_bases(geo_s, R, seed=0).base_idx
    b_t = sample_bases(geo_t, R, seed=1).base_idx
    inv = inverse_permutation(moved.order)
    ctx = pair_context(geo_s, geo_t, b_s, b_t, geo_s.pairwise(b_s), geo_t.pairwise(b_t), radius=R, cutoff=2 * R,
                       ground_truth=moved.carry(identity_map(blob.n_vertices)))
    # The reference: distances on the target between base j and the true image of source base i, straight from
    # the Dijkstra rows of the target bases (no isojax ground-truth code involved).
    G = geo_t.rows(b_t)[:, inv[b_s]].T / geo_t.diameter
    return ctx, G, geo_t


def random_map(n, m, seed, unmatched=0.2):
    rng = np.random.default_rng(seed)
    perm = rng.integers(0, m, size=n)
    perm[rng.random(n) < unmatched] = -1
    return perm


def loop_d_iso(D_s, D_t, perm):
    M = [i for i in range(len(perm)) if perm[i] >= 0]
    return sum(abs(D_s[i, j] - D_t[perm[i], perm[j]]) for i in M for j in M) / len(M) ** 2


@pytest.mark.parametrize("seed", range(4))
def test_score_map_equals_loops(pair, seed):
    ctx, G, geo_t = pair
    n, m = G.shape
    perm = random_map(n, m, seed)
    s = score_map(ctx, perm)
    matched = [i for i in range(n) if perm[i] >= 0]
    err = [G[i, perm[i]] for i in matched]
    assert s["d_ground"] == pytest.approx(np.mean(err), rel=1e-12)
    assert s["v_ground_max"] == pytest.approx(max(err), rel=1e-12)
    assert s["d_ground_floor"] == pytest.approx(np.mean([min(G[i]) for i in range(n)]), rel=1e-12)
    assert s["n_matched"] == len(matched)
    targets = [perm[i] for i in matched]
    assert s["n_distinct_targets"] == len(set(targets))
    assert s["n_shared_targets"] == sum(targets.count(t) > 1 for t in set(targets))
    assert s["d_iso"] == pytest.approx(loop_d_iso(ctx.D_src, ctx.D_tgt, perm), rel=1e-5)
    assert s["confused"] == (s["d_ground"] > FLIP_THRESHOLD * R)
    scale = geo_t.diameter / np.sqrt(geo_t.mesh.area)
    np.testing.assert_allclose(s["princeton_errors"], np.array(err) * scale, rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_floor_is_reached_by_the_oracle_and_never_beaten(pair, seed):
    ctx, G, _ = pair
    oracle = oracle_perm(ctx.G)
    np.testing.assert_array_equal(oracle, np.argmin(G, axis=1))
    assert score_map(ctx, oracle)["d_ground"] == pytest.approx(ctx.floor, rel=1e-12)
    full = random_map(*G.shape, seed, unmatched=0.0)  # every source matched: the floor is a lower bound
    assert ctx.floor <= score_map(ctx, full)["d_ground"] + 1e-12


def test_the_floor_is_one_number_per_pair(pair):
    # It does not depend on which sources a map leaves unmatched (an earlier version averaged over matched ones).
    ctx, G, _ = pair
    floors = {score_map(ctx, random_map(*G.shape, s, unmatched=0.5))["d_ground_floor"] for s in range(5)}
    assert floors == {ctx.floor}


def test_a_map_onto_the_true_images_scores_zero(blob):
    moved = shuffle_and_move(blob, seed=2)
    geo_s, geo_t = MeshGeodesics(blob), MeshGeodesics(moved.mesh)
    b_s = sample_bases(geo_s, R, seed=0).base_idx
    b_t = inverse_permutation(moved.order)[b_s]  # the target bases ARE the true images
    ctx = pair_context(geo_s, geo_t, b_s, b_t, geo_s.pairwise(b_s), geo_t.pairwise(b_t), radius=R, cutoff=2 * R,
                       ground_truth=moved.carry(identity_map(blob.n_vertices)))
    s = score_map(ctx, np.arange(len(b_s)))
    assert s["d_ground"] == 0.0 and s["v_ground_max"] == 0.0 and ctx.floor == 0.0
    assert s["d_iso"] == pytest.approx(0.0, abs=1e-6) and s["orientation"] > 0.95 and not s["confused"]
    wrong = score_map(ctx, np.roll(np.arange(len(b_s)), 1))
    assert wrong["d_ground"] > 0.1 and wrong["d_ground_floor"] == 0.0


def test_truth_scores_hold_the_initial_and_final_ground_truth_entries(pair):
    ctx, G, _ = pair
    a, b = random_map(*G.shape, 0), random_map(*G.shape, 1)
    t = truth_scores(ctx, a, b)
    assert t["d_ground"] == score_map(ctx, a)["d_ground"]
    assert t["d_ground_initial"] == score_map(ctx, b)["d_ground"]
    assert t["d_ground_floor"] == ctx.floor and t["ground_truth"] == ctx.description
    assert "d_iso" not in t  # the method's own measure, not the scorer's


def test_unmatched_everywhere_scores_nan_not_zero(pair):
    ctx, G, _ = pair
    s = score_map(ctx, -np.ones(G.shape[0], int))
    assert np.isnan(s["d_ground"]) and s["n_matched"] == 0 and not s["confused"]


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


def test_dense_errors_of_the_true_map_are_zero_and_others_equal_dijkstra(blob):
    from scipy.sparse import csgraph

    from isojax.eval.metrics import dense_errors

    moved = shuffle_and_move(blob, seed=6)
    geo_s, geo_t = MeshGeodesics(blob), MeshGeodesics(moved.mesh)
    gt = moved.carry(identity_map(blob.n_vertices))
    truth = inverse_permutation(moved.order)  # source vertex v -> its copy on the target
    assert np.all(dense_errors(truth, geo_s, geo_t, gt, sample=None) == 0.0)
    wrong = np.roll(truth, 7)
    got = dense_errors(wrong, geo_s, geo_t, gt, sample=50, seed=1)
    pick = np.sort(np.random.default_rng(1).choice(blob.n_vertices, 50, replace=False))
    ref = csgraph.dijkstra(geo_t.graph, indices=truth[pick])[np.arange(50), wrong[pick]] / np.sqrt(geo_t.mesh.area)
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    with pytest.raises(ValueError, match="one target vertex per source vertex"):
        dense_errors(truth[:-1], geo_s, geo_t, gt)
