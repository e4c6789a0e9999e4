"""Tests of stages.signflip: the vectorised 2^K search against a plain loop over itertools.product with cdist, the
argmin, padding masks, chunk sizes, vmap and recompilation."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.distance import cdist

from isojax import align_signs
from isojax.stages.signflip import sign_flip_scores, sign_patterns


def loop_scores(S: np.ndarray, T: np.ndarray) -> dict[tuple, float]:
    """L for every sign tuple: sum over source rows of the distance to the nearest target row (Sec. 4)."""
    S, T = np.asarray(S, np.float64), np.asarray(T, np.float64)
    out = {}
    for signs in itertools.product([1.0, -1.0], repeat=S.shape[1]):
        out[signs] = float(cdist(S * np.array(signs), T).min(axis=1).sum())
    return out


def pattern_index(signs) -> int:
    """Documented order: pattern p flips axis b iff bit b of p is set."""
    return sum(1 << b for b, s in enumerate(signs) if s < 0)


def embeddings(n: int, m: int, k: int, seed: int):
    """A target embedding and a noisy, sign-flipped copy of part of it as the source (a clear best pattern)."""
    rng = np.random.default_rng(seed)
    T = rng.normal(size=(m, k)) * np.linspace(2.0, 0.5, k)
    flips = rng.choice([-1.0, 1.0], size=k)
    S = T[rng.choice(m, size=n, replace=n > m)] * flips + 0.05 * rng.normal(size=(n, k))
    return S, T, flips


def test_sign_patterns_order():
    P = sign_patterns(3)
    assert P.shape == (8, 3) and P.dtype == np.float32
    for p, row in enumerate(P):
        assert pattern_index(row) == p
    assert len({tuple(r) for r in sign_patterns(6)}) == 64


@pytest.mark.parametrize(("n", "m", "k"), [(20, 20, 6), (15, 22, 4), (22, 15, 3)])
def test_scores_equal_a_python_loop(n, m, k):
    S, T, _ = embeddings(n, m, k, seed=n + m + k)
    got = np.asarray(sign_flip_scores(jnp.asarray(S, jnp.float32), jnp.asarray(T, jnp.float32)))
    ref = loop_scores(S, T)
    assert got.shape == (2**k,)
    for signs, L in ref.items():
        # float32, and |s|^2 + |t|^2 - 2 s.t loses ~1e-5 to cancellation; exact in float64 (next test)
        assert got[pattern_index(signs)] == pytest.approx(L, rel=1e-4)


def test_scores_equal_a_python_loop_in_float64(jax_enable_x64):
    S, T, _ = embeddings(22, 15, 3, seed=40)
    got = np.asarray(sign_flip_scores(jnp.asarray(S, jnp.float64), jnp.asarray(T, jnp.float64)))
    for signs, L in loop_scores(S, T).items():
        assert got[pattern_index(signs)] == pytest.approx(L, rel=1e-9)


def test_align_signs_picks_the_argmin():
    S, T, flips = embeddings(20, 20, 6, seed=0)
    res = align_signs(jnp.asarray(S, jnp.float32), jnp.asarray(T, jnp.float32))
    ref = loop_scores(S, T)
    best_signs = min(ref, key=ref.get)
    assert int(res.best) == pattern_index(best_signs)
    np.testing.assert_array_equal(np.asarray(res.signs), best_signs)
    np.testing.assert_array_equal(np.asarray(res.signs), flips)  # the planted flips are recovered
    assert int(res.best) == int(np.argmin(np.asarray(res.scores)))


def test_ties_go_to_the_first_pattern():
    T = np.zeros((5, 3))
    res = align_signs(jnp.asarray(T, jnp.float32), jnp.asarray(T, jnp.float32))
    assert int(res.best) == 0
    np.testing.assert_array_equal(np.asarray(res.signs), 1.0)


def pad_rows(X: np.ndarray, size: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows padded with junk near the origin (a padded target would be the nearest of many sources if unmasked)."""
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(size, X.shape[1])) * 0.01  # junk near the origin, close to everything
    P[: len(X)] = X
    return P, np.arange(size) < len(X)


def test_masks_do_not_change_the_scores():
    S, T, _ = embeddings(17, 21, 6, seed=3)
    Sp, ms = pad_rows(S, 24, seed=1)
    Tp, mt = pad_rows(T, 24, seed=2)
    a = np.asarray(sign_flip_scores(jnp.asarray(S, jnp.float32), jnp.asarray(T, jnp.float32)))
    b = np.asarray(
        sign_flip_scores(jnp.asarray(Sp, jnp.float32), jnp.asarray(Tp, jnp.float32), jnp.asarray(ms), jnp.asarray(mt))
    )
    np.testing.assert_allclose(b, a, rtol=1e-6)
    unmasked = np.asarray(sign_flip_scores(jnp.asarray(Sp, jnp.float32), jnp.asarray(Tp, jnp.float32)))
    assert not np.allclose(unmasked, a, rtol=1e-3)  # the junk would matter without the masks


@pytest.mark.parametrize("chunk_size", [1, 5, 8, 64, 100])
def test_chunk_sizes_give_the_same_scores(chunk_size):
    S, T, _ = embeddings(20, 20, 6, seed=4)
    ref = np.asarray(sign_flip_scores(jnp.asarray(S, jnp.float32), jnp.asarray(T, jnp.float32), chunk_size=8))
    got = np.asarray(sign_flip_scores(jnp.asarray(S, jnp.float32), jnp.asarray(T, jnp.float32), chunk_size=chunk_size))
    np.testing.assert_allclose(got, ref, rtol=1e-6)


def test_vmap_over_padded_pairs_equals_single_calls():
    pairs = []
    for seed, (n, m) in enumerate([(17, 21), (24, 19)]):
        S, T, _ = embeddings(n, m, 6, seed=10 + seed)
        pairs.append((*pad_rows(S, 24, seed), *pad_rows(T, 24, seed + 5)))
    Ss, mss, Ts, mts = (jnp.asarray(np.stack(x)) for x in zip(*pairs, strict=True))
    batch = jax.vmap(align_signs)(Ss.astype(jnp.float32), Ts.astype(jnp.float32), mss, mts)
    for b, (S, ms, T, mt) in enumerate(pairs):
        single = align_signs(jnp.asarray(S, jnp.float32), jnp.asarray(T, jnp.float32), jnp.asarray(ms), jnp.asarray(mt))
        np.testing.assert_allclose(np.asarray(batch.scores[b]), np.asarray(single.scores), rtol=1e-6)
        assert int(batch.best[b]) == int(single.best)
        np.testing.assert_array_equal(np.asarray(batch.signs[b]), np.asarray(single.signs))


def test_second_call_with_same_shapes_does_not_recompile(count_compiles):
    S1, T1, _ = embeddings(20, 20, 6, seed=20)
    S2, T2, _ = embeddings(20, 20, 6, seed=21)
    jax.block_until_ready(align_signs(jnp.asarray(S1, jnp.float32), jnp.asarray(T1, jnp.float32)))
    with count_compiles() as same:
        jax.block_until_ready(align_signs(jnp.asarray(S2, jnp.float32), jnp.asarray(T2, jnp.float32)))
    with count_compiles() as new_chunk:  # chunk_size is static
        jax.block_until_ready(align_signs(jnp.asarray(S2, jnp.float32), jnp.asarray(T2, jnp.float32), chunk_size=4))
    assert same.n == 0 and new_chunk.n == 1
