"""Tests of isojax.soft: soft D_iso against a brute-force loop and against `d_iso` on 0/1 maps, padding, the surrogates'
limit, gradients against finite differences (the kernels and the solver's envelope gradient), vmap, recompilation,
the slack marginals, and recovery of a shape's shuffled copy.

Cases are random points on a sphere (great-circle distances, no symmetry), the target a perturbed, relabelled copy.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import isojax
from isojax.errors import ConfigError
from isojax.soft.solver import (
    _soft_match,
    soft_d_iso,
    soft_init,
    soft_match,
    soft_refine,
    soft_v_iso,
    spectral_cost,
    tensor_product,
)
from isojax.stages.assignment import linear_assignment

LOSSES = ("l1", "charbonnier", "thresholds", "l2")
WIDTH = 0.05


def reference_loss(loss: str, x: float, width: float = WIDTH) -> float:
    """The per-pair distortion written out: |x|, Charbonnier, the threshold integral's closed form, x^2."""
    if loss == "l1":
        return abs(x)
    if loss == "charbonnier":
        return float(np.sqrt(x * x + width * width) - width)
    if loss == "thresholds":
        # integral over t of (sigmoid((a - t)/w) - sigmoid((b - t)/w))^2 = |x| coth(|x| / 2w) - 2w, x = a - b
        return 0.0 if x == 0 else float(abs(x) / np.tanh(abs(x) / (2 * width)) - 2 * width)
    return x * x


def brute_force(P, Ds, Dt, loss: str) -> float:
    n, m = P.shape
    total = 0.0
    for i, j, k, l in itertools.product(range(n), range(m), range(n), range(m)):
        total += P[i, j] * P[k, l] * reference_loss(loss, Ds[i, k] - Dt[j, l])
    return total / P.sum() ** 2


def case(n: int, m: int, seed: int, sphere_dist, noisy):
    """``(D_src, D_tgt, truth)``: the first min(n, m) of N points are on both shapes, the target's relabelled;
    ``truth[i]`` is the target base of source base i (-1 if it has none)."""
    rng = np.random.default_rng(seed)
    N = max(n, m)
    D = sphere_dist(N, seed)
    p = rng.permutation(m)
    Dt = noisy(D, 0.02, seed + 1)[:m, :m][p][:, p]
    truth = np.full(N, -1)
    truth[p] = np.arange(m)  # source p[a] sits at target a
    return D[:n, :n], Dt, truth[:n]


def as_matrix(perm, m):
    P = np.zeros((len(perm), m))
    ok = perm >= 0
    P[np.flatnonzero(ok), perm[ok]] = 1.0
    return P


# ---------------------------------------------------------------------------------------------------------------------
# soft_d_iso


@pytest.mark.parametrize("loss", LOSSES)
def test_soft_d_iso_equals_a_brute_force_loop(jax_enable_x64, sphere_dist, noisy, loss):
    rng = np.random.default_rng(0)
    Ds, Dt, _ = case(4, 5, 0, sphere_dist, noisy)
    P = rng.uniform(size=(4, 5)) * (rng.uniform(size=(4, 5)) > 0.3)
    got = float(soft_d_iso(jnp.asarray(P), jnp.asarray(Ds), jnp.asarray(Dt), loss=loss, width=WIDTH,
                           n_thresholds=128))
    # the threshold grid stops 6 widths past the distances: its tails are cut at about e^-12 of a width
    assert got == pytest.approx(brute_force(P, Ds, Dt, loss), rel=1e-6 if loss == "thresholds" else 1e-12)


@pytest.mark.parametrize(("n", "m"), [(9, 9), (9, 12), (12, 9)])
def test_zero_one_maps_give_d_iso(jax_enable_x64, sphere_dist, noisy, n, m):
    Ds, Dt, truth = case(n, m, 1, sphere_dist, noisy)
    rng = np.random.default_rng(2)
    maps = [truth, rng.permutation(np.concatenate([np.arange(m), -np.ones(max(n - m, 0), int)]))[:n],
            rng.integers(-1, m, size=n)]  # the last one is many-to-one, as the paper's moves may leave it
    for perm in maps:
        want = float(isojax.d_iso(jnp.asarray(Ds), jnp.asarray(Dt), jnp.asarray(perm)))
        P = as_matrix(perm, m)
        for scale in (1.0, 3.7):
            got = float(soft_d_iso(jnp.asarray(scale * P), jnp.asarray(Ds), jnp.asarray(Dt)))
            assert got == pytest.approx(want, rel=1e-12, abs=1e-14)
        v = soft_v_iso(jnp.asarray(P), jnp.asarray(Ds), jnp.asarray(Dt))
        np.testing.assert_allclose(np.asarray(v), np.asarray(isojax.v_iso(jnp.asarray(Ds), jnp.asarray(Dt),
                                                                             jnp.asarray(perm))), atol=1e-12)


@pytest.mark.parametrize("loss", LOSSES)
def test_padding_gets_no_weight(sphere_dist, noisy, loss):
    Ds, Dt, _ = case(7, 8, 3, sphere_dist, noisy)
    rng = np.random.default_rng(4)
    P = rng.uniform(size=(7, 8))
    Pp, Dsp, Dtp = rng.uniform(size=(10, 11)), rng.uniform(size=(10, 10)), np.full((11, 11), np.nan)
    Pp[:7, :8], Dsp[:7, :7], Dtp[:8, :8] = P, Ds, Dt
    ms, mt = np.arange(10) < 7, np.arange(11) < 8
    f = np.float32
    plain = soft_d_iso(jnp.asarray(P, f), jnp.asarray(Ds, f), jnp.asarray(Dt, f), loss=loss)
    padded = soft_d_iso(jnp.asarray(Pp, f), jnp.asarray(Dsp, f), jnp.asarray(Dtp, f), jnp.asarray(ms),
                        jnp.asarray(mt), loss=loss)
    assert float(padded) == pytest.approx(float(plain), rel=1e-5)


@pytest.mark.parametrize(("loss", "bound"), [("charbonnier", 1.0), ("thresholds", 2.0)])
def test_the_surrogates_tend_to_l1(jax_enable_x64, sphere_dist, noisy, loss, bound):
    Ds, Dt, _ = case(8, 8, 5, sphere_dist, noisy)
    P = jnp.asarray(np.random.default_rng(6).uniform(size=(8, 8)))
    l1 = float(soft_d_iso(P, jnp.asarray(Ds), jnp.asarray(Dt)))
    gaps = []
    for w in (0.1, 0.03, 0.01, 0.003):
        s = float(soft_d_iso(P, jnp.asarray(Ds), jnp.asarray(Dt), loss=loss, width=w, n_thresholds=1024))
        assert l1 - bound * w <= s <= l1 + 1e-12  # both surrogates lie below |x|, within bound * width of it
        gaps.append(l1 - s)
    assert all(a > b for a, b in itertools.pairwise(gaps)) and gaps[-1] < 0.03 * l1


def test_tensor_product_of_a_map_is_the_v_iso_table(jax_enable_x64, sphere_dist, noisy):
    Ds, Dt, truth = case(8, 8, 7, sphere_dist, noisy)
    G = np.asarray(tensor_product(jnp.asarray(as_matrix(truth, 8)), jnp.asarray(Ds), jnp.asarray(Dt)))
    for i, j in itertools.product(range(8), range(8)):
        # Eq. (2): v_iso(s_i | t_j) = (1/|M|) sum over matched (s_k, t_l) of |d(s_i, s_k) - d(t_j, t_l)|
        want = np.mean([abs(Ds[i, k] - Dt[j, truth[k]]) for k in range(8)])
        assert G[i, j] / 8 == pytest.approx(want, abs=1e-12)


# ---------------------------------------------------------------------------------------------------------------------
# Gradients


@pytest.mark.parametrize("loss", LOSSES)
def test_soft_d_iso_gradients_match_finite_differences(jax_enable_x64, sphere_dist, noisy, loss):
    Ds, Dt, _ = case(5, 6, 8, sphere_dist, noisy)
    P = np.random.default_rng(9).uniform(0.1, 1.0, size=(5, 6))

    def f(P, Ds, Dt):
        return soft_d_iso(P, Ds, Dt, loss=loss, width=WIDTH, n_thresholds=128)

    check_grads(f, (jnp.asarray(P), jnp.asarray(Ds), jnp.asarray(Dt)), order=1, modes=("fwd", "rev"), eps=1e-5)


@pytest.mark.parametrize("loss", LOSSES)
def test_no_nan_gradients_at_zero_mass_and_equal_distances(jax_enable_x64, sphere_dist, loss):
    D = jnp.asarray(sphere_dist(8, 10))
    P = jnp.eye(8)  # mostly zeros; every matched difference is exactly 0

    grads = jax.grad(lambda P, a, b: soft_d_iso(P, a, b, loss=loss), argnums=(0, 1, 2))(P, D, D)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
    if loss == "l1":  # the solver on an exact copy: its coupling has exact zeros, its differences exact ties
        res = jax.grad(lambda a, b: soft_match(a, b).value, argnums=(0, 1))(D, D)
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in res)


@pytest.mark.parametrize(("loss", "n", "m"), [("l1", 10, 10), ("l2", 9, 12), ("charbonnier", 12, 9)])
def test_soft_match_value_has_the_envelope_gradient(jax_enable_x64, sphere_dist, noisy, loss, n, m):
    # A constant temperature and enough steps to reach the fixed point: then d value / d D, taken with the coupling
    # held fixed, is the derivative of the value function that the finite differences (re-solving) see.
    Ds, Dt, _ = case(n, m, 11, sphere_dist, noisy)
    opts = dict(loss=loss, eps_start=0.05, eps_end=0.05, n_outer=120, n_inner=50)
    res = soft_match(jnp.asarray(Ds), jnp.asarray(Dt), **opts)
    assert float(res.residual) < 1e-10 and float(res.marginal_error) < 1e-10
    check_grads(lambda a, b: soft_match(a, b, **opts).value, (jnp.asarray(Ds), jnp.asarray(Dt)), order=1,
                modes=("fwd", "rev") if loss == "l1" else ("rev",), eps=1e-5)


def test_d_iso_outputs_are_differentiable_with_the_map_held(jax_enable_x64, sphere_dist, noisy):
    Ds, Dt, _ = case(8, 8, 12, sphere_dist, noisy)
    res = soft_match(jnp.asarray(Ds), jnp.asarray(Dt))
    g = jax.grad(lambda a: soft_match(a, jnp.asarray(Dt)).d_iso)(jnp.asarray(Ds))
    want = jax.grad(lambda a: soft_d_iso(jnp.asarray(as_matrix(np.asarray(res.perm), 8)), 0.5 * (a + a.T),
                                         jnp.asarray(Dt)))(jnp.asarray(Ds))
    np.testing.assert_allclose(np.asarray(g), np.asarray(want) * (1 - np.eye(8)), atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------------
# The solver


@pytest.mark.parametrize(("n", "m"), [(8, 11), (11, 8)])
def test_couplings_are_doubly_stochastic_with_slack(sphere_dist, noisy, n, m):
    Ds, Dt, _ = case(n, m, 13, sphere_dist, noisy)
    res = soft_match(jnp.asarray(Ds, jnp.float32), jnp.asarray(Dt, jnp.float32), eps_end=0.01)
    P = np.asarray(res.P)
    small, large = (P.sum(1), P.sum(0)) if n <= m else (P.sum(0), P.sum(1))
    np.testing.assert_allclose(small, 1.0, atol=2e-3)
    assert large.max() <= 1.0 + 2e-3 and P.min() >= 0.0
    assert P.sum() == pytest.approx(min(n, m), rel=1e-3)
    perm = np.asarray(res.perm)
    assert np.sum(perm >= 0) == min(n, m) and len(set(perm[perm >= 0])) == min(n, m)


@pytest.mark.parametrize("init", ["uniform", "spectral"])
def test_recovers_a_shuffled_copy(geo_blob, init):
    b = isojax.sample_bases(geo_blob, 0.12, seed=0)
    D = geo_blob.pairwise(b.base_idx)
    p = np.random.default_rng(1).permutation(b.n)
    Dt = D[p][:, p]  # target base a is source base p[a]
    truth = np.argsort(p)
    Ds32, Dt32 = jnp.asarray(D, jnp.float32), jnp.asarray(Dt, jnp.float32)
    res = soft_match(Ds32, Dt32, None, None, None if init == "uniform" else spectral_cost(Ds32, Dt32))
    np.testing.assert_array_equal(np.asarray(res.perm), truth)
    assert float(res.d_iso) == pytest.approx(0.0, abs=1e-6)
    assert float(res.trace[-1]) < float(res.trace[0])


def test_polish_never_loses_to_the_rounding_and_traces_have_fixed_length(sphere_dist, noisy):
    Ds, Dt, _ = case(24, 24, 14, sphere_dist, noisy)
    rng = np.random.default_rng(15)
    Dt = noisy(Dt, 0.15, 16)
    res = soft_match(jnp.asarray(Ds, jnp.float32), jnp.asarray(Dt, jnp.float32), None, None,
                     jnp.asarray(rng.permutation(24), jnp.int32), polish=True, neighbor_cutoff=0.3, n_outer=17)
    assert float(res.d_iso) <= float(res.d_iso_rounded) + 1e-7
    assert res.trace.shape == (18,) and res.d_iso_trace.shape == (18,) and res.epsilon.shape == (17,)
    np.testing.assert_allclose([res.epsilon[0], res.epsilon[-1]], [0.03, 0.001], rtol=1e-5)


def test_spectral_cost_gives_the_pipelines_initial_map(geo_blob):
    result = isojax.match(geo_blob, geo_blob, isojax.MatchConfig.paper(radius=0.15, seed=3))
    C = spectral_cost(jnp.asarray(result.D_src, jnp.float32), jnp.asarray(result.D_tgt, jnp.float32))
    np.testing.assert_array_equal(linear_assignment(np.asarray(C)), result.paper.perm_initial)


def test_bad_inputs_raise_one_line_config_errors(sphere_dist):
    D = jnp.asarray(sphere_dist(6, 0), jnp.float32)
    bad_nan = np.asarray(D).copy()
    bad_nan[1, 2] = np.nan
    cases = [
        (lambda: soft_match(D, D, loss="l3"), "loss='l3' is not one of"),
        (lambda: soft_d_iso(jnp.eye(6), D, D, loss="huber"), "loss='huber' is not one of"),
        (lambda: soft_match(D[:, :5], D), r"D_src: expected a non-empty square \[n, n\] matrix"),
        (lambda: soft_match(D, jnp.zeros((0, 0))), "D_tgt: expected a non-empty square"),
        (lambda: soft_d_iso(jnp.eye(5), D, D), r"P: shape \(5, 5\) does not match \[n, m\] = \[6, 6\]"),
        (lambda: soft_match(D, D, jnp.ones(5, bool)), r"mask_src: shape \(5,\) does not match the 6 rows"),
        (lambda: soft_match(jnp.asarray(bad_nan), D), "D_src: 1 distances between real bases are NaN"),
        (lambda: soft_d_iso(jnp.eye(6), D, jnp.asarray(bad_nan) + np.inf), "D_tgt: 36 distances"),
        (lambda: soft_match(D, D, init_kind="map"), "init_kind='map' needs an init array"),
        (lambda: soft_match(D, D, init_kind="best"), "init_kind='best' is not one of"),
        (lambda: soft_match(D, D, None, None, jnp.zeros(5, jnp.int32)), r"init: shape \(5,\) does not fit"),
        (lambda: soft_refine(D, D, jnp.full((6, 6), np.nan)), "init: the coupling has NaN"),
    ]
    for call, message in cases:
        with pytest.raises(ConfigError, match=message) as err:
            call()
        assert "\n" not in str(err.value)
    # NaN in padding is fine: it carries no weight
    padded = np.zeros((8, 8), np.float32)
    padded[:6, :6], padded[6:, :] = np.asarray(D), np.nan
    ms = jnp.asarray(np.arange(8) < 6)
    assert np.isfinite(float(soft_d_iso(jnp.ones((8, 8)), jnp.asarray(padded), jnp.asarray(padded), ms, ms)))


# ---------------------------------------------------------------------------------------------------------------------
# vmap and recompilation


def padded_pairs(sizes, P_, sphere_dist, noisy):
    out = []
    for s, (n, m) in enumerate(sizes):
        Ds, Dt, _ = case(n, m, 20 + s, sphere_dist, noisy)
        Dsp, Dtp = np.zeros((P_, P_)), np.zeros((P_, P_))
        Dsp[:n, :n], Dtp[:m, :m] = Ds, Dt
        out.append((Ds, Dt, Dsp, Dtp, np.arange(P_) < n, np.arange(P_) < m))
    return out


def test_vmap_over_padded_pairs_equals_single_calls(sphere_dist, noisy):
    loss = "l1"
    pairs = padded_pairs([(10, 12), (12, 9)], 12, sphere_dist, noisy)
    f = np.float32
    Sp, Tp, ms, mt = (jnp.asarray(np.stack([p[i] for p in pairs]), d) for i, d in ((2, f), (3, f), (4, bool),
                                                                                   (5, bool)))
    batch = jax.vmap(lambda a, b, c, d: soft_match(a, b, c, d, loss=loss))(Sp, Tp, ms, mt)
    for b, (Ds, Dt, *_) in enumerate(pairs):
        n, m = len(Ds), len(Dt)
        single = soft_match(jnp.asarray(Ds, f), jnp.asarray(Dt, f), loss=loss)
        np.testing.assert_allclose(np.asarray(batch.P[b])[:n, :m], np.asarray(single.P), atol=1e-4)
        np.testing.assert_array_equal(np.asarray(batch.perm[b])[:n], np.asarray(single.perm))
        np.testing.assert_array_equal(np.asarray(batch.perm[b])[n:], -1)
        assert float(batch.d_iso[b]) == pytest.approx(float(single.d_iso), rel=1e-5)
        np.testing.assert_allclose(np.asarray(batch.trace[b]), np.asarray(single.trace), rtol=1e-4, atol=1e-6)


def test_second_call_with_same_shapes_does_not_recompile(sphere_dist, noisy):
    (a, b, Dsp, Dtp, ms, mt), (_, _, Dsp2, Dtp2, ms2, mt2) = padded_pairs([(10, 12), (12, 9)], 12, sphere_dist,
                                                                        noisy)
    f = np.float32

    def call(Ds, Dt, ms, mt, **traced):
        return soft_match(jnp.asarray(Ds, f), jnp.asarray(Dt, f), jnp.asarray(ms), jnp.asarray(mt), None,
                          loss="l1", n_outer=10, **traced)

    jax.block_until_ready(call(Dsp, Dtp, ms, mt, eps_start=0.03, eps_end=0.001, width=0.02, neighbor_cutoff=0.2))
    size = _soft_match._cache_size()
    # new values, other masks and new temperatures, width and cutoff: all traced
    jax.block_until_ready(call(Dsp2, Dtp2, ms2, mt2, eps_start=0.05, eps_end=0.002, width=0.01, neighbor_cutoff=0.4))
    assert size >= 1 and _soft_match._cache_size() == size


# ---------------------------------------------------------------------------------------------------------------------
# The two uses in the pipeline


def test_soft_init_and_soft_refine(sphere_dist, noisy):
    Ds, Dt, truth = case(10, 12, 30, sphere_dist, noisy)
    Ds32, Dt32 = jnp.asarray(Ds, jnp.float32), jnp.asarray(Dt, jnp.float32)
    init = soft_init(Ds32, Dt32)
    want = soft_match(Ds32, Dt32, None, None, spectral_cost(Ds32, Dt32)).perm
    np.testing.assert_array_equal(np.asarray(init), np.asarray(want))
    np.testing.assert_array_equal(np.asarray(init), truth)  # a mildly perturbed copy: the truth is found
    # refining the truth keeps it; a coupling spread around the truth is sharpened back onto it
    np.testing.assert_array_equal(np.asarray(soft_refine(Ds32, Dt32, jnp.asarray(truth, jnp.int32))), truth)
    blurred = 0.7 * np.eye(12)[truth] + 0.3 / 12
    np.testing.assert_array_equal(np.asarray(soft_refine(Ds32, Dt32, jnp.asarray(blurred, jnp.float32))), truth)
