"""Tests of stages.cost: D_iso (Eq. 1) and v_iso (Eq. 2) against plain double loops, relabelling invariance, padding,
vmap, and the combined measures."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from isojax.stages.cost import d_iso, isometry_measures, v_iso


def loop_v_iso(Ds, Dt, perm, mask=None) -> np.ndarray:
    """Eq. (2) at the current matches: v[i] = sum over matched j of |d(s_i, s_j) - d(t_perm_i, t_perm_j)| / |M|."""
    n = len(perm)
    M = [i for i in range(n) if perm[i] >= 0 and (mask is None or mask[i])]
    v = np.zeros(n)
    for i in M:
        s = 0.0
        for j in M:
            s += abs(Ds[i][j] - Dt[perm[i]][perm[j]])
        v[i] = s / len(M)
    return v


def loop_d_iso(Ds, Dt, perm, mask=None) -> float:
    """Eq. (1): (1/|M|) sum over matched i of (sum over matched j of |...|) / |M|; 0 when nothing is matched."""
    n = len(perm)
    M = [i for i in range(n) if perm[i] >= 0 and (mask is None or mask[i])]
    if not M:
        return 0.0
    outer = 0.0
    for i in M:
        inner = 0.0
        for j in M:
            inner += abs(Ds[i][j] - Dt[perm[i]][perm[j]])
        outer += inner / len(M)
    return outer / len(M)


def random_perm(n: int, m: int, seed: int, unmatched: int = 0, injective: bool = True) -> np.ndarray:
    """``[n]`` map into range(m) with ``unmatched`` (at least the surplus n - m) sources set to -1."""
    rng = np.random.default_rng(seed)
    k = min(n - unmatched, m)
    perm = np.full(n, -1, dtype=np.int32)
    src = rng.choice(n, size=k, replace=False)
    perm[src] = rng.choice(m, size=k, replace=not injective)
    return perm


CASES = [
    # (n, m, unmatched, injective)
    (20, 20, 0, True),
    (20, 20, 5, True),
    (24, 18, 0, True),
    (18, 24, 3, True),
    (20, 20, 2, False),
]


def f32(x):
    return jnp.asarray(x, jnp.float32)


@pytest.mark.parametrize(("n", "m", "unmatched", "injective"), CASES)
def test_d_iso_and_v_iso_equal_double_loops(sphere_dist, n, m, unmatched, injective):
    Ds, Dt = sphere_dist(n, seed=n), sphere_dist(m, seed=100 + m)
    perm = random_perm(n, m, seed=n + m + unmatched, unmatched=unmatched, injective=injective)
    assert (perm >= 0).sum() == min(n - unmatched, m)
    got_d = float(d_iso(f32(Ds), f32(Dt), jnp.asarray(perm)))
    got_v = np.asarray(v_iso(f32(Ds), f32(Dt), jnp.asarray(perm)))
    assert got_d == pytest.approx(loop_d_iso(Ds, Dt, perm), rel=1e-5)
    np.testing.assert_allclose(got_v, loop_v_iso(Ds, Dt, perm), rtol=1e-5, atol=1e-7)
    assert np.all(got_v[perm < 0] == 0.0)


def test_isometric_map_costs_nothing(sphere_dist):
    Ds = sphere_dist(20, seed=1)
    q = np.random.default_rng(0).permutation(20)  # target base a is source base q[a]
    Dt = Ds[np.ix_(q, q)]
    perm = np.argsort(q).astype(np.int32)
    assert float(d_iso(f32(Ds), f32(Dt), jnp.asarray(perm))) == pytest.approx(0.0, abs=1e-7)
    assert float(d_iso(f32(Ds), f32(Dt), jnp.arange(20))) > 0.05


def test_nothing_matched_costs_zero(sphere_dist):
    D = f32(sphere_dist(10, seed=2))
    perm = -jnp.ones(10, jnp.int32)
    assert float(d_iso(D, D, perm)) == 0.0
    np.testing.assert_array_equal(np.asarray(v_iso(D, D, perm)), 0.0)


@pytest.mark.parametrize("seed", range(4))
def test_d_iso_is_invariant_to_relabelling(sphere_dist, noisy, seed):
    n, m = 22, 20
    Ds = sphere_dist(n, seed=seed)
    Dt = noisy(sphere_dist(m, seed=seed + 50), 0.05, seed)
    perm = random_perm(n, m, seed=seed, unmatched=4)
    rng = np.random.default_rng(seed + 7)
    P, Q = rng.permutation(n), rng.permutation(m)  # new source a is old P[a]; new target b is old Q[b]
    Qinv = np.argsort(Q)
    perm2 = np.where(perm[P] >= 0, Qinv[np.maximum(perm[P], 0)], -1).astype(np.int32)
    a = float(d_iso(f32(Ds), f32(Dt), jnp.asarray(perm)))
    b = float(d_iso(f32(Ds[np.ix_(P, P)]), f32(Dt[np.ix_(Q, Q)]), jnp.asarray(perm2)))
    assert b == pytest.approx(a, rel=1e-5)
    v_a = np.asarray(v_iso(f32(Ds), f32(Dt), jnp.asarray(perm)))
    v_b = np.asarray(v_iso(f32(Ds[np.ix_(P, P)]), f32(Dt[np.ix_(Q, Q)]), jnp.asarray(perm2)))
    np.testing.assert_allclose(v_b, v_a[P], rtol=1e-5, atol=1e-7)


def pad_pair(Ds, Dt, perm, size, seed):
    """Both matrices padded with junk to ``[size, size]``; padded sources get junk (valid-looking) targets."""
    rng = np.random.default_rng(seed)
    n, m = len(Ds), len(Dt)
    Sp = rng.uniform(0, 3, (size, size))
    Sp[:n, :n] = Ds
    Tp = rng.uniform(0, 3, (size, size))
    Tp[:m, :m] = Dt
    pp = rng.integers(0, m, size).astype(np.int32)
    pp[:n] = perm
    return Sp, Tp, pp, np.arange(size) < n


@pytest.mark.parametrize(("n", "m", "unmatched", "injective"), CASES[:4])
def test_padded_equals_unpadded(sphere_dist, n, m, unmatched, injective):
    Ds, Dt = sphere_dist(n, seed=n + 1), sphere_dist(m, seed=m + 2)
    perm = random_perm(n, m, seed=3, unmatched=unmatched)
    Sp, Tp, pp, mask = pad_pair(Ds, Dt, perm, 28, seed=n)
    a_d = float(d_iso(f32(Ds), f32(Dt), jnp.asarray(perm)))
    b_d = float(d_iso(f32(Sp), f32(Tp), jnp.asarray(pp), jnp.asarray(mask)))
    assert b_d == pytest.approx(a_d, rel=1e-6)
    b_v = np.asarray(v_iso(f32(Sp), f32(Tp), jnp.asarray(pp), jnp.asarray(mask)))
    np.testing.assert_allclose(b_v[:n], np.asarray(v_iso(f32(Ds), f32(Dt), jnp.asarray(perm))), rtol=1e-6)
    np.testing.assert_array_equal(b_v[n:], 0.0)
    assert b_d == pytest.approx(loop_d_iso(Sp, Tp, pp, mask), rel=1e-5)


def test_vmap_equals_loop(sphere_dist):
    pairs = []
    for s, (n, m) in enumerate([(20, 20), (24, 18), (18, 24)]):
        perm = random_perm(n, m, seed=s, unmatched=s)
        pairs.append(pad_pair(sphere_dist(n, seed=s), sphere_dist(m, seed=s + 9), perm, 28, seed=s))
    Sp, Tp, pp, mask = (jnp.asarray(np.stack(x)) for x in zip(*pairs, strict=True))
    batch_d = np.asarray(jax.vmap(d_iso)(Sp.astype(jnp.float32), Tp.astype(jnp.float32), pp, mask))
    batch_m = jax.vmap(isometry_measures)(Sp.astype(jnp.float32), Tp.astype(jnp.float32), pp, mask)
    for b, (S, T, p, msk) in enumerate(pairs):
        single = float(d_iso(f32(S), f32(T), jnp.asarray(p), jnp.asarray(msk)))
        assert batch_d[b] == pytest.approx(single, rel=1e-6)
        assert float(batch_m.d_iso[b]) == pytest.approx(single, rel=1e-5)
        assert batch_d[b] == pytest.approx(loop_d_iso(S, T, p, msk), rel=1e-5)


@pytest.mark.parametrize(("n", "m", "unmatched", "injective"), CASES)
def test_isometry_measures_are_consistent(sphere_dist, n, m, unmatched, injective):
    Ds, Dt = sphere_dist(n, seed=n + 5), sphere_dist(m, seed=m + 6)
    perm = random_perm(n, m, seed=11, unmatched=unmatched, injective=injective)
    meas = isometry_measures(f32(Ds), f32(Dt), jnp.asarray(perm))
    v = loop_v_iso(Ds, Dt, perm)
    assert float(meas.d_iso) == pytest.approx(loop_d_iso(Ds, Dt, perm), rel=1e-5)
    np.testing.assert_allclose(np.asarray(meas.v_iso), v, rtol=1e-5, atol=1e-7)
    assert float(meas.v_iso_max) == pytest.approx(v.max(), rel=1e-5)
    # Eq. (1) is the mean of Eq. (2) over the matched sources
    assert float(meas.d_iso) == pytest.approx(v[perm >= 0].mean(), rel=1e-5)
