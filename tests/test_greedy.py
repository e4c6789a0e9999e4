"""Tests of isojax.stages.greedy (Sec. 5.2): D_iso never increases (a seeded property over many random cases, both modes
and both move rules), the sequential traversal against a NumPy transcription of the paper's pseudocode, repairs of
scrambled isometric maps, no-ops, padding, vmap and recompilation.

Cases are nearly isometric pairs: random points on a sphere, the source and target bases two overlapping random
subsets of them, the target's distances perturbed by noise. Every greedy call goes through `run`, which always passes
both masks, so padded and unpadded calls of one shape share a compilation.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from isojax.stages.cost import d_iso
from isojax.stages.greedy import base_neighbors, greedy

RADIUS = 0.18
MAX_SWEEPS = 20


OPTIONS = dict(
    neighbor_cutoff=2.0 * RADIUS,
    tol=1e-7,
    mode="sequential",
    moves="paper",
    max_sweeps=MAX_SWEEPS,
    max_neighbors=24,
    max_ties=8,
)


def run(Ds, Dt, perm0, ms=None, mt=None, dtype=jnp.float32, **kw):
    """`greedy` with both masks and every option passed explicitly: jit keys its cache on the arguments as passed,
    so a call that leaves an option at its default and one that spells it out would not share a compilation."""
    n, m = len(Ds), len(Dt)
    ms = np.ones(n, bool) if ms is None else ms
    mt = np.ones(m, bool) if mt is None else mt
    return greedy(
        jnp.asarray(Ds, dtype),
        jnp.asarray(Dt, dtype),
        jnp.asarray(perm0, jnp.int32),
        jnp.asarray(ms),
        jnp.asarray(mt),
        **{**OPTIONS, **kw},
    )


def sphere_points(N: int, rng) -> np.ndarray:
    X = rng.normal(size=(N, 3))
    return X / np.linalg.norm(X, axis=1, keepdims=True)


def great_circle(X: np.ndarray) -> np.ndarray:
    D = np.arccos(np.clip(X @ X.T, -1.0, 1.0)) / np.pi
    D = 0.5 * (D + D.T)
    np.fill_diagonal(D, 0.0)
    return D


def make_case(n: int, m: int, seed: int, noise: float = 0.03):
    """``(D_src, D_tgt, perm0, truth)``: a nearly isometric pair and a scrambled, partial initial map.

    ``truth[i]`` is the target base at the same point as source base i (-1 if that point is not a target base).
    Every fourth seed starts from a uniformly random partial injection instead of a scrambled truth.
    """
    rng = np.random.default_rng(seed)
    N = max(n, m) + 4
    X = sphere_points(N, rng)
    src, tgt = rng.choice(N, n, replace=False), rng.choice(N, m, replace=False)
    Ds = great_circle(X[src])
    E = rng.normal(size=(m, m))
    Dt = great_circle(X[tgt]) * (1.0 + noise * 0.5 * (E + E.T))
    Dt = np.abs(Dt)
    np.fill_diagonal(Dt, 0.0)
    where = {int(v): b for b, v in enumerate(tgt)}
    truth = np.array([where.get(int(v), -1) for v in src])
    if seed % 4 == 0:
        perm = np.full(n, -1)
        k = min(n, m) - int(rng.integers(0, 4))
        perm[rng.choice(n, k, replace=False)] = rng.choice(m, k, replace=False)
    else:
        perm = truth.copy()
        free = [t for t in rng.permutation(m) if t not in set(perm.tolist())]
        for i in np.flatnonzero(perm < 0):
            if free:
                perm[i] = free.pop()
        matched = np.flatnonzero(perm >= 0)
        for _ in range(int(rng.integers(2, 8))):
            a, b = rng.choice(matched, 2, replace=False)
            perm[a], perm[b] = perm[b], perm[a]
        perm[rng.choice(matched, int(rng.integers(0, 3)), replace=False)] = -1
    return Ds, Dt, perm.astype(np.int32), truth


def pad_case(Ds, Dt, perm0, size, seed):
    """``(D_src, D_tgt, perm0, mask_src, mask_tgt)`` padded to ``size`` with junk the masks must hide."""
    rng = np.random.default_rng(seed)
    n, m = len(Ds), len(Dt)
    Sp = rng.uniform(0.0, 0.05, (size, size))  # junk: close to everything, so it would get votes if unmasked
    Sp[:n, :n] = Ds
    Tp = rng.uniform(0.0, 0.05, (size, size))
    Tp[:m, :m] = Dt
    pp = rng.integers(0, size, size).astype(np.int32)  # junk targets on padded sources
    pp[:n] = perm0
    return Sp, Tp, pp, np.arange(size) < n, np.arange(size) < m


def np_d_iso(Ds, Dt, perm) -> float:
    perm = np.asarray(perm)
    M = np.flatnonzero(perm >= 0)
    if len(M) == 0:
        return 0.0
    p = perm[M]
    return float(np.abs(Ds[np.ix_(M, M)] - Dt[np.ix_(p, p)]).sum() / len(M) ** 2)


def is_injective(perm) -> bool:
    used = np.asarray(perm)[np.asarray(perm) >= 0]
    return len(np.unique(used)) == len(used)


# ---------------------------------------------------------------------------------------------------------------------
# A NumPy transcription of Sec. 5.2 (with greedy.py's documented conventions), for the sequential traversal


def ref_neighbors(D, cutoff, k) -> list[list[int]]:
    """eta(b): of the k nearest other bases (distance, then index), those within ``cutoff``."""
    n = len(D)
    kk = max(1, min(k, n - 1))
    out = []
    for b in range(n):
        order = sorted((c for c in range(n) if c != b), key=lambda c: (D[b, c], c))
        out.append([c for c in order[:kk] if D[b, c] <= cutoff])
    return out


def ref_greedy(
    Ds,
    Dt,
    perm0,
    *,
    radius=RADIUS,
    factor=2.0,
    tol=1e-7,
    moves="paper",
    max_sweeps=MAX_SWEEPS,
    max_neighbors=24,
    max_ties=8,
):
    """Returns ``(perm, trace, n_sweeps, n_moves, converged)``, traversing sources in index order, moves at once."""
    n = len(Ds)
    perm = [int(p) for p in perm0]
    M = [i for i in range(n) if perm[i] >= 0]  # the correspondence list; unmatched sources never join it
    count = len(M)
    eta_s = ref_neighbors(Ds, radius * factor, max_neighbors)
    eta_t = ref_neighbors(Dt, radius * factor, max_neighbors)

    def v(i, t):
        """Eq. (2): v_iso(s_i | t) with every other listed source at its current target."""
        return sum(abs(Ds[i, j] - Dt[t, perm[j]]) for j in M if j != i) / count

    def voting(i):
        """The most voted targets: each listed base neighbour s_p of s_i votes for every neighbour of its match."""
        votes: dict[int, int] = {}
        for p in eta_s[i]:
            if perm[p] < 0:
                continue
            for t in eta_t[perm[p]]:
                votes[t] = votes.get(t, 0) + 1
        if not votes:
            return []
        ranked = sorted(votes, key=lambda t: (-votes[t], t))[:max_ties]
        return [t for t in ranked if votes[t] == votes[ranked[0]]]

    def holder(t, i):
        held = [j for j in M if j != i and perm[j] == t]
        return held[0] if held else None

    def step_paper(i):
        tj = perm[i]
        cands = [t for t in voting(i) if t != tj]
        if not cands:
            return 0
        vs = [v(i, t) for t in cands]
        tc = cands[int(np.argmin(vs))]  # ties among the most voted: the lowest v_iso (first on exact ties)
        if not v(i, tc) < v(i, tj) - tol:
            return 0
        sp = holder(tc, i)  # s_i^+, found before s_i moves
        perm[i] = tc
        if sp is not None and v(sp, tj) < v(sp, tc) - tol:
            perm[sp] = tj
            return 2
        return 1

    def step_swap(i):
        # An exchange with the holder (or a move to a free target) is worth |M| / 2 times the drop of D_iso.
        tj = perm[i]
        best_gain, best = -np.inf, None
        d_now = np_d_iso(Ds, Dt, perm)
        for t in voting(i):
            if t == tj:
                continue
            sp = holder(t, i)
            trial = list(perm)
            trial[i] = t
            if sp is not None:
                trial[sp] = tj
            gain = 0.5 * count * (d_now - np_d_iso(Ds, Dt, trial))
            if gain > best_gain:
                best_gain, best = gain, (t, sp)
        if best is None or not best_gain > tol:
            return 0
        t, sp = best
        perm[i] = t
        if sp is not None:
            perm[sp] = tj
            return 2
        return 1

    step = step_paper if moves == "paper" else step_swap
    trace = [np_d_iso(Ds, Dt, perm)]
    sweeps = total = 0
    k = 1
    while sweeps < max_sweeps and k > 0:
        k = sum(step(i) for i in range(n) if perm[i] >= 0)
        sweeps += 1
        total += k
        trace.append(np_d_iso(Ds, Dt, perm))
    trace += [trace[-1]] * (max_sweeps + 1 - len(trace))
    return np.array(perm), np.array(trace), sweeps, total, k == 0


def test_base_neighbors_match_the_reference(sphere_dist):
    D = sphere_dist(24, seed=0)
    mask = np.ones(24, bool)
    for k in (3, 24):
        idx, valid = base_neighbors(jnp.asarray(D, jnp.float32), jnp.asarray(mask), 0.4, k)
        assert idx.shape == (24, min(k, 23))
        ref = ref_neighbors(D, 0.4, k)
        for b in range(24):
            assert list(np.asarray(idx[b])[np.asarray(valid[b])]) == ref[b]


def test_base_neighbors_skip_padding(sphere_dist):
    D = np.full((24, 24), 0.01)  # padding that would be everyone's nearest neighbour if it were not masked
    D[:20, :20] = sphere_dist(20, seed=1)
    mask = np.arange(24) < 20
    idx, valid = base_neighbors(jnp.asarray(D, jnp.float32), jnp.asarray(mask), 0.4, 6)
    idx, valid = np.asarray(idx), np.asarray(valid)
    assert np.all(idx[valid] < 20) and not valid[20:].any()
    ref = ref_neighbors(D[:20, :20], 0.4, 6)
    for b in range(20):
        assert list(idx[b][valid[b]]) == ref[b]


# ---------------------------------------------------------------------------------------------------------------------
# The property: D_iso never increases

# Every mode and move rule on 24 x 24 arrays, the real parts 24 x 24, 24 x 20 (surplus sources) or 20 x 24 (padding
# masks), and two of them also on true 20 x 24 arrays (the shapes the vmap test needs anyway).
COMBOS = [
    ("sequential", "paper", 24),
    ("sequential", "swap", 24),
    ("batched", "paper", 24),
    ("batched", "swap", 24),
    ("sequential", "paper", 20),
    ("batched", "swap", 20),
]
REAL_SIZES = [(24, 24), (24, 20), (20, 24)]


@pytest.mark.parametrize(("mode", "moves", "rows"), COMBOS)
def test_d_iso_never_increases(mode, moves, rows):
    n_moved = 0
    for seed in range(9):
        if rows == 24:
            n, m = REAL_SIZES[seed % 3]
            Ds, Dt, perm0, _ = make_case(n, m, seed=100 * seed + n + m)
            args = pad_case(Ds, Dt, perm0, 24, seed=seed)
        else:
            n, m = 20, 24
            Ds, Dt, perm0, _ = make_case(n, m, seed=100 * seed + 1)
            args = (Ds, Dt, perm0, None, None)
        res = run(*args, mode=mode, moves=moves)
        perm, trace = np.asarray(res.perm), np.asarray(res.d_iso_trace, np.float64)
        d0 = np_d_iso(Ds, Dt, perm0)
        where = f"seed {seed} ({n} x {m}): trace {trace[: int(res.n_sweeps) + 1]}"
        assert trace.shape == (MAX_SWEEPS + 1,)
        assert trace[0] == pytest.approx(d0, rel=1e-5, abs=1e-6), where
        assert np.all(np.diff(trace) <= 1e-6), where
        assert float(res.d_iso) <= d0 + 1e-6, where
        lib = d_iso(
            jnp.asarray(args[0], jnp.float32),
            jnp.asarray(args[1], jnp.float32),
            res.perm,
            None if args[3] is None else jnp.asarray(args[3]),
        )
        assert float(res.d_iso) == pytest.approx(float(lib), rel=1e-5, abs=1e-7), where
        np.testing.assert_array_equal(perm[n:], -1)  # padded sources end unmatched
        perm = perm[:n]
        assert float(res.d_iso) == pytest.approx(np_d_iso(Ds, Dt, perm), rel=1e-4, abs=1e-6), where
        sweeps = int(res.n_sweeps)
        assert 1 <= sweeps <= MAX_SWEEPS
        np.testing.assert_allclose(trace[sweeps:], float(res.d_iso), rtol=1e-6)
        # unmatched sources stay unmatched, matched ones stay on real targets
        np.testing.assert_array_equal(perm >= 0, perm0 >= 0)
        assert np.all(perm < m)
        if moves == "swap":
            assert is_injective(perm), where
        if sweeps < MAX_SWEEPS:
            assert bool(res.converged), where
        if bool(res.converged):  # a converged map is a fixed point
            again = run(args[0], args[1], res.perm, *args[3:], mode=mode, moves=moves)
            assert int(again.n_moves) == 0
            np.testing.assert_array_equal(np.asarray(again.perm), np.asarray(res.perm))
        n_moved += int(res.n_moves)
    assert n_moved > 0  # the cases exercise moves, not only no-ops


@pytest.mark.parametrize(("mode", "moves"), list(itertools.product(["sequential", "batched"], ["paper", "swap"])))
def test_identity_on_an_isometric_pair_does_nothing(sphere_dist, mode, moves):
    D = sphere_dist(24, seed=5)
    res = run(D, D, np.arange(24), mode=mode, moves=moves)
    np.testing.assert_array_equal(np.asarray(res.perm), np.arange(24))
    assert int(res.n_moves) == 0 and bool(res.converged) and int(res.n_sweeps) == 1
    assert float(res.d_iso) == 0.0
    np.testing.assert_array_equal(np.asarray(res.d_iso_trace), 0.0)


@pytest.fixture(scope="module")
def blob_base_distances(geo_blob):
    """``[24, 24]`` distances between 24 well-spread bases of the blob (the first farthest-point samples)."""
    from isojax import sample_bases

    b = sample_bases(geo_blob, 0.1, rule="fps", seed=0)
    return geo_blob.pairwise(b.base_idx[:24])


@pytest.mark.parametrize(("mode", "moves"), list(itertools.product(["sequential", "batched"], ["paper", "swap"])))
def test_a_few_swapped_pairs_on_an_isometric_pair_are_repaired(blob_base_distances, mode, moves):
    Ds = blob_base_distances
    q = np.random.default_rng(0).permutation(24)  # target base a is source base q[a]
    Dt = Ds[np.ix_(q, q)]
    truth = np.argsort(q).astype(np.int32)
    perm0 = truth.copy()
    for a, b in [(0, 7), (3, 15), (11, 20)]:
        perm0[a], perm0[b] = perm0[b], perm0[a]
    d0 = np_d_iso(Ds, Dt, perm0)
    res = run(Ds, Dt, perm0, neighbor_cutoff=0.36, mode=mode, moves=moves)
    assert float(res.d_iso) < d0
    np.testing.assert_array_equal(np.asarray(res.perm), truth)
    assert float(res.d_iso) == pytest.approx(0.0, abs=1e-6)


# ---------------------------------------------------------------------------------------------------------------------
# The sequential traversal against the transcription of the pseudocode


REF_CASES = [
    # (n, m, moves, max_neighbors, max_ties): few neighbours and ties on one case, to check the truncations
    (24, 24, "paper", 24, 8),
    (20, 24, "paper", 5, 2),
    (24, 20, "swap", 24, 8),
]


@pytest.mark.parametrize(("n", "m", "moves", "max_neighbors", "max_ties"), REF_CASES)
def test_sequential_equals_the_pseudocode(jax_enable_x64, n, m, moves, max_neighbors, max_ties):
    n_moved = 0
    for seed in range(6):
        Ds, Dt, perm0, _ = make_case(n, m, seed=7 * seed + n + m, noise=0.05)
        res = run(
            Ds,
            Dt,
            perm0,
            dtype=jnp.float64,
            mode="sequential",
            moves=moves,
            max_neighbors=max_neighbors,
            max_ties=max_ties,
            max_sweeps=MAX_SWEEPS,
        )
        perm, trace, sweeps, total, converged = ref_greedy(
            Ds, Dt, perm0, moves=moves, max_neighbors=max_neighbors, max_ties=max_ties
        )
        np.testing.assert_array_equal(np.asarray(res.perm), perm, err_msg=f"seed {seed}")
        np.testing.assert_allclose(np.asarray(res.d_iso_trace), trace, rtol=1e-10, atol=1e-12)
        assert int(res.n_sweeps) == sweeps and int(res.n_moves) == total and bool(res.converged) == converged
        n_moved += total
    assert n_moved > 0


# ---------------------------------------------------------------------------------------------------------------------
# Padding, vmap, recompilation


@pytest.mark.parametrize(("mode", "moves"), [("sequential", "paper"), ("batched", "swap")])
def test_vmap_over_padded_pairs_equals_single_calls(mode, moves):
    cases = [make_case(20, 24, seed=1), make_case(24, 24, seed=2)]
    padded = [pad_case(Ds, Dt, p0, 24, seed=s) for s, (Ds, Dt, p0, _) in enumerate(cases)]
    Sp, Tp, pp, ms, mt = (jnp.asarray(np.stack(x)) for x in zip(*padded, strict=True))

    def one(Ds, Dt, p, ms, mt):
        return greedy(Ds, Dt, p, ms, mt, **{**OPTIONS, "mode": mode, "moves": moves})

    batch = jax.vmap(one)(Sp.astype(jnp.float32), Tp.astype(jnp.float32), pp, ms, mt)
    for b, (Ds, Dt, p0, _) in enumerate(cases):
        n = len(Ds)
        single = run(Ds, Dt, p0, mode=mode, moves=moves, max_sweeps=MAX_SWEEPS)
        assert int(single.n_moves) > 0
        np.testing.assert_array_equal(np.asarray(batch.perm[b])[:n], np.asarray(single.perm))
        np.testing.assert_array_equal(np.asarray(batch.perm[b])[n:], -1)
        assert float(batch.d_iso[b]) == pytest.approx(float(single.d_iso), rel=1e-5, abs=1e-7)
        np.testing.assert_allclose(
            np.asarray(batch.d_iso_trace[b]), np.asarray(single.d_iso_trace), rtol=1e-5, atol=1e-7
        )
        assert int(batch.n_sweeps[b]) == int(single.n_sweeps)
        padded_single = run(*padded[b][:3], padded[b][3], padded[b][4], mode=mode, moves=moves, max_sweeps=MAX_SWEEPS)
        np.testing.assert_array_equal(np.asarray(padded_single.perm), np.asarray(batch.perm[b]))


def test_second_call_with_same_shapes_does_not_recompile(count_compiles):
    Ds, Dt, p0, _ = make_case(24, 24, seed=3)
    with count_compiles() as first:
        jax.block_until_ready(run(Ds, Dt, p0, mode="sequential", moves="paper", tol=1e-7))
    Ds2, Dt2, p02, _ = make_case(24, 24, seed=4)
    # new values, and a new cutoff and tol: those are traced
    with count_compiles() as second:
        jax.block_until_ready(run(Ds2, Dt2, p02, mode="sequential", moves="paper", neighbor_cutoff=0.4, tol=1e-6))
    with count_compiles() as third:  # a static option changed: this one compiles
        jax.block_until_ready(run(Ds2, Dt2, p02, mode="sequential", moves="paper", max_ties=4))
    assert second.n == 0 and third.n >= 1 and first.n >= 0
