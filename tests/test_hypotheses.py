"""Tests of tracked.hypotheses and tracked.choice: the fine-level prediction cost against a loop, pruning and the
choice against brute-force readings of their rules, and the hypotheses' own properties on the built-in pair."""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np
import pytest

import isojax
from isojax.config import ChoiceWeights
from isojax.tracked.choice import choose, weighted_median
from isojax.tracked.hypotheses import Hypotheses, build_coarse, fine_prediction_cost, make_level, prune


def test_fine_prediction_cost_equals_a_loop():
    rng = np.random.default_rng(0)
    Pf, Pc, nc, nf = 12, 8, 6, 10
    S, T = rng.random((Pf, Pc)), rng.random((Pf, Pc))
    perm = np.array([2, -1, 0, 5, 3, 1, -1, -1])
    mask_c = np.arange(Pc) < nc
    mask_ft = np.arange(Pf) < nf
    got = np.asarray(fine_prediction_cost(jnp.asarray(S, jnp.float32), jnp.asarray(T, jnp.float32),
                                          jnp.asarray(perm), jnp.asarray(mask_c), jnp.asarray(mask_ft)))
    matched = [j for j in range(Pc) if mask_c[j] and perm[j] >= 0]
    for x, b in itertools.product(range(Pf), range(Pf)):
        want = np.mean([abs(S[x, j] - T[b, perm[j]]) for j in matched]) if mask_ft[b] else 1e3
        assert got[x, b] == pytest.approx(want, rel=1e-5, abs=1e-6)


def _level(D_tgt, radius):
    """A stand-in `Level` with what `prune` reads: the fine target distances and the radius."""
    class L:
        pass

    level = L()
    level.D_tgt, level.radius = D_tgt, radius
    return level


@pytest.mark.parametrize("seed", range(6))
def test_prune_follows_its_rules(seed):
    rng = np.random.default_rng(seed)
    M, n, m = 10, 15, 20
    pts = rng.random((m, 2))
    D_tgt = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    base = rng.permutation(m)[:n]
    perms = []
    for _ in range(M):  # some hypotheses near-copies of others, some different
        p = base.copy() if rng.random() < 0.5 else rng.permutation(m)[:n]
        p[rng.random(n) < 0.2] = rng.integers(0, m, 1)
        p[rng.random(n) < 0.1] = -1
        perms.append(p)
    hyp = Hypotheses(np.array(perms), np.array(perms), rng.random(M), rng.random(M), np.arange(M), rng.random(M))
    orient = rng.random(M)
    radius, same, keep, min_o = 0.3, 0.25, 4, 0.5
    kept = list(prune(_level(D_tgt, radius), hyp, orient, keep=keep, min_orientation=min_o, same_factor=same))

    def dup(i, j):
        ok = (hyp.perm[i] >= 0) & (hyp.perm[j] >= 0)
        return ok.any() and np.mean(D_tgt[hyp.perm[i][ok], hyp.perm[j][ok]]) < same * radius

    allowed = [i for i in range(M) if orient[i] >= min_o] or list(range(M))
    assert set(kept) <= set(allowed) and 1 <= len(kept) <= keep
    assert [hyp.d_iso[i] for i in kept] == sorted(hyp.d_iso[i] for i in kept)  # best fine D_iso first
    assert not any(dup(b, a) for a, b in itertools.combinations(kept, 2))  # no two survivors are one map
    # Every allowed hypothesis better than the last survivor is kept, or is a duplicate of a better survivor.
    for i in allowed:
        if i not in kept and hyp.d_iso[i] < hyp.d_iso[kept[-1]]:
            assert any(dup(i, j) for j in kept if hyp.d_iso[j] <= hyp.d_iso[i])
    if len(kept) < keep:  # stopped early only because nothing else was left
        assert all(i in kept or any(dup(i, j) for j in kept) for i in allowed)


@pytest.mark.parametrize("ratio", [None, 1.0, 1.3, 2.0])
def test_prune_extra_survivors_within_a_ratio(ratio):
    """``extra`` survivors beyond ``keep``: the next distinct hypotheses in increasing fine D_iso, only those within
    ``ratio`` x the best's (any with None); the first ``keep`` are those of the plain rule."""
    M, n = 12, 6
    D_tgt = 10.0 * (1 - np.eye(M * n))  # hypotheses on disjoint target points: none is a duplicate of another
    perms = np.arange(M * n).reshape(M, n)
    d_iso = np.array([1.0, 1.05, 1.1, 1.2, 1.25, 1.35, 1.5, 2.5, 2.6, 2.7, 2.8, 3.0])
    d_iso = d_iso[np.random.default_rng(0).permutation(M)]
    hyp = Hypotheses(perms, perms, d_iso, d_iso, np.arange(M), d_iso)
    level, orient = _level(D_tgt, 0.3), np.ones(M)
    plain = list(prune(level, hyp, orient, keep=3))
    kept = list(prune(level, hyp, orient, keep=3, extra=4, ratio=ratio))
    by_d = [int(i) for i in np.argsort(d_iso)]
    assert plain == by_d[:3]
    want = by_d[:3] + [i for i in by_d[3:7] if ratio is None or d_iso[i] <= ratio * d_iso[by_d[0]]]
    assert kept == want
    assert len(kept) == {None: 7, 1.0: 3, 1.3: 5, 2.0: 7}[ratio]


def test_choose_equals_a_brute_force_score():
    rng = np.random.default_rng(7)
    names = tuple(ChoiceWeights().as_dict())
    survivors = [3, 0, 5, 9]
    terms = {s: {t: float(rng.uniform(0.5, 2.0)) for t in names} for s in survivors}
    weights = ChoiceWeights(spectral_residual=1.0, commutativity=0.5, rigidity=2.0, wks=0.0, curvature=1.0,
                            rigidity_median=0.5, wks_median=0.0, curvature_median=3.0)
    rep = choose(terms, weights, survivors)
    w = weights.as_dict()
    score = {s: sum(w[t] * (terms[s][t] / min(terms[q][t] for q in survivors) - 1) for t in names)
             for s in survivors}
    ranked = sorted(survivors, key=score.get)
    assert (rep.winner, rep.runner_up) == (ranked[0], ranked[1])
    assert rep.margin == pytest.approx(score[ranked[1]] - score[ranked[0]])
    assert rep.scores == pytest.approx(score) and rep.survivors == survivors
    # A term weighted 0 changes nothing, whatever its values.
    for s in survivors:
        terms[s]["wks"] *= float(rng.uniform(0.1, 10.0))
    assert choose(terms, weights, survivors).scores == pytest.approx(rep.scores)
    alone = choose(terms, weights, [5])
    assert (alone.winner, alone.runner_up, alone.margin) == (5, -1, 0.0)


def test_weighted_median_equals_the_median_of_repeated_values():
    # Integer weights: the weighted median is the lower median of each value repeated its weight's times.
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        x, w = rng.normal(size=n).round(1), rng.integers(1, 6, size=n)
        rep = np.sort(np.repeat(x, w))
        assert weighted_median(x, w.astype(float)) == rep[(len(rep) + 1) // 2 - 1]
    # Scale-free in the weights, and one value far out moves it no further than the next value.
    x, w = np.array([1.0, 2.0, 3.0, 4.0, 5.0]), np.array([0.1, 0.2, 0.4, 0.2, 0.1])
    assert weighted_median(x, w) == weighted_median(x, 7.0 * w) == 3.0
    assert weighted_median(np.array([1.0, 2.0, 3.0, 4.0, 1e9]), w) == 3.0


def test_coarse_hypotheses_are_the_lowest_l_patterns_through_the_papers_stages(demo48):
    geo_s, geo_t = isojax.MeshGeodesics(demo48[0]), isojax.MeshGeodesics(demo48[1])
    config = isojax.MatchConfig()
    b_s, b_t = isojax.geometry.sampling.sample_pair(geo_s, geo_t, config)
    level = make_level(geo_s, geo_t, b_s, b_t)
    hyp, scores = build_coarse(level, config)
    assert len(hyp.perm) == config.n_hypotheses == 16 and len(scores) == 2**config.k
    np.testing.assert_array_equal(hyp.pattern, np.argsort(scores, kind="stable")[:16])
    assert np.all(hyp.d_iso <= hyp.d_iso_initial + 1e-6)  # the greedy never raises D_iso
    # The first hypothesis is the paper's own map: the paper's method with the same bases.
    paper = isojax.match(demo48[0], demo48[1], isojax.MatchConfig.paper())
    np.testing.assert_array_equal(hyp.perm[0], paper.paper.perm)
