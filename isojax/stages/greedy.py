"""Stage 7 (Sec. 5.2), jitted: the isometry-driven greedy optimisation of the base map.

Each matched source s_i asks its base neighbors' matches to vote for their own neighbors; the most voted target t_c
replaces t_j when that lowers v_iso (Eq. 2), then the previous holder s_i^+ of t_c may take t_j. Every accepted move
lowers D_iso (Eq. 1) by exactly 2/|M| times its v_iso gain, so D_iso never increases. Two traversals: ``sequential``
(the paper's, one pair after the other inside `lax` loops) and ``batched`` (every source's proposal at once, a
conflict-free subset accepted per round). Hands the final ``perm`` and its D_iso trace to the measures.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp

from .._kernels import kernel
from .cost import d_iso as _d_iso
from .cost import matched

__all__ = ["GreedyResult", "base_neighbors", "greedy"]


class GreedyResult(NamedTuple):
    """Output of `greedy`.

    Attributes:
      perm: ``[n]`` int32, matched target base of each source base (-1 unmatched/padding).
      d_iso: final D_iso (normalised units).
      d_iso_trace: ``[max_sweeps + 1]`` D_iso before the first sweep and after each; entries after the last sweep
        repeat the final value, so the trace has a fixed length under jit.
      n_sweeps: sweeps (rounds, in batched mode) run; the last one is the one that found nothing to improve, unless
        the cap was hit.
      converged: True if the last sweep accepted no move.
      n_moves: replacements accepted in total.
    """

    perm: jax.Array
    d_iso: jax.Array
    d_iso_trace: jax.Array
    n_sweeps: jax.Array
    converged: jax.Array
    n_moves: jax.Array


def base_neighbors(D: jax.Array, mask: jax.Array, cutoff, k: int) -> tuple[jax.Array, jax.Array]:
    """Base neighbors eta(b): the other real bases within ``cutoff``, at most the ``k`` nearest.

    Returns:
      ``(idx, valid)``: ``[n, k']`` int32 indices and bool validity, k' = min(k, n - 1).
    """
    n = D.shape[0]
    kk = max(1, min(k, n - 1))
    far = jnp.where(mask[None, :] & mask[:, None] & ~jnp.eye(n, dtype=bool), D, jnp.inf)
    negd, idx = jax.lax.top_k(-far, kk)
    return idx.astype(jnp.int32), (-negd <= cutoff) & mask[:, None]


class _Ctx(NamedTuple):
    D_src: jax.Array
    D_tgt: jax.Array
    valid: jax.Array  # [n] matched real sources (fixed during the greedy)
    count: jax.Array  # |M|
    nbr_s: jax.Array
    nbr_s_ok: jax.Array
    nbr_t: jax.Array
    nbr_t_ok: jax.Array
    tol: jax.Array


def _v_rows(ctx, perm, i, cands, exclude=None):
    """v_iso(s_i | t) for each t in ``cands`` ``[c]`` under the current map ``perm``.

    The self term is dropped (it is zero once s_i is sent to t); ``exclude`` drops one more source (a swap partner).
    """
    n = ctx.D_src.shape[0]
    w = ctx.valid & (jnp.arange(n) != i)
    if exclude is not None:
        w = w & (jnp.arange(n) != exclude)
    # Gathered from D_tgt each time rather than carried as an [n, m] "image rows" matrix: a big loop carry that is
    # read and updated every step makes XLA copy it every step.
    diff = jnp.abs(ctx.D_src[i][None, :] - ctx.D_tgt[cands[:, None], jnp.maximum(perm, 0)[None, :]])  # [c, n]
    return jnp.sum(jnp.where(w[None, :], diff, 0.0), axis=1) / ctx.count


def _candidates(ctx, perm, i, max_ties):
    """Voting (Sec. 5.2): the most voted targets for s_i, up to ``max_ties`` tied ones, and which of them are valid."""
    m = ctx.D_tgt.shape[0]
    nb = ctx.nbr_s[i]
    ok = ctx.nbr_s_ok[i] & ctx.valid[nb]
    tr = jnp.maximum(perm[nb], 0)
    voted = ctx.nbr_t[tr]  # [k, k] neighbors of the neighbors' matches
    vote_ok = ok[:, None] & ctx.nbr_t_ok[tr]
    flat, flat_ok = voted.reshape(-1), vote_ok.reshape(-1)
    votes = jnp.zeros(m, ctx.D_tgt.dtype).at[flat].add(flat_ok.astype(ctx.D_tgt.dtype))
    # The most voted targets, lowest index first among equal votes, by repeated argmax (unrolled; XLA's CPU top_k
    # sorts, which costs far more inside the loop) over whichever is shorter: all m targets, or the k^2 voted entries
    # (only voted targets can win). Votes are small integers, so votes * (m + 1) - index is an exact sort key.
    if flat.shape[0] < m:
        ids, key = flat, jnp.where(flat_ok, votes[flat] * (m + 1) - flat, -1.0)
    else:
        ids = jnp.arange(m, dtype=flat.dtype)
        key = votes * (m + 1) - ids
    cand, top = [], []
    for _ in range(min(max_ties, m)):
        j = jnp.argmax(key)
        cand.append(ids[j])
        top.append(votes[ids[j]])
        key = jnp.where(ids == ids[j], -jnp.inf, key)
    cand, top = jnp.stack(cand).astype(jnp.int32), jnp.stack(top)
    return cand, (top == top[0]) & (top > 0)


def _propose(ctx, perm, holder_of, i, moves, max_ties):
    """The move for s_i in the current state.

    Returns ``(tc, acc1, sp, acc2, gain)``: s_i takes ``tc`` if ``acc1``; s_i^+ = ``sp`` takes s_i's old target if
    ``acc2``; ``gain`` is the exact decrease of |M| D_iso / 2 (sum of the v_iso decreases) of the move.
    """
    tj = perm[i]
    active = ctx.valid[i]
    cand, cand_ok = _candidates(ctx, perm, i, max_ties)
    cand_ok = cand_ok & (cand != tj)
    v_j = _v_rows(ctx, perm, i, tj[None])[0]
    if moves == "paper":
        # Ties among the most voted are resolved by the minimum D_iso, i.e. the minimum v_iso(s_i | t_c).
        v_c = jnp.where(cand_ok, _v_rows(ctx, perm, i, cand), jnp.inf)
        c = jnp.argmin(v_c)
        tc, vc = cand[c], v_c[c]
        acc1 = active & (vc < v_j - ctx.tol)
        # s_i^+: the (first other) source currently matched to t_c, tested after s_i has moved to t_c.
        sp = holder_of(tc, i)
        has_sp = sp >= 0
        sp_safe = jnp.maximum(sp, 0)
        v_sp = _v_rows(ctx, perm.at[i].set(tc), sp_safe, jnp.stack([tj, tc]))  # tested after s_i took t_c
        acc2 = acc1 & has_sp & (v_sp[0] < v_sp[1] - ctx.tol)
        gain = jnp.where(acc1, v_j - vc, 0.0) + jnp.where(acc2, v_sp[1] - v_sp[0], 0.0)
        return tc, acc1, sp, acc2, gain
    # moves == "swap": s_i and the holder exchange targets iff the exchange lowers D_iso. Their mutual term
    # |d(s_i, s^+) - d(t_j, t_c)| is the same before and after (D_tgt is symmetric), so the exact gain is the sum of
    # the two v_iso changes with that term left out of both.
    sps = jax.vmap(lambda t: holder_of(t, i))(cand)
    has = sps >= 0
    sps_safe = jnp.maximum(sps, 0)

    def swap_gain(t, s, h):
        vi = _v_rows(ctx, perm, i, jnp.stack([tj, t]), exclude=jnp.where(h, s, -1))
        vs = _v_rows(ctx, perm, s, jnp.stack([t, tj]), exclude=i)
        return (vi[0] - vi[1]) + jnp.where(h, vs[0] - vs[1], 0.0)

    g = jnp.where(cand_ok, jax.vmap(swap_gain)(cand, sps_safe, has), -jnp.inf)
    c = jnp.argmax(g)
    acc = active & (g[c] > ctx.tol)
    return cand[c], acc, sps[c], acc & has[c], jnp.where(acc, g[c], 0.0)


def _apply(perm, i, tj, tc, acc1, sp, acc2):
    sp_safe = jnp.maximum(sp, 0)
    perm = perm.at[i].set(jnp.where(acc1, tc, perm[i]))
    return perm.at[sp_safe].set(jnp.where(acc2, tj, perm[sp_safe]))


def _holder_fn(ctx, perm):
    n = perm.shape[0]

    def holder_of(t, i):
        h = ctx.valid & (perm == t) & (jnp.arange(n) != i)
        return jnp.where(jnp.any(h), jnp.argmax(h), -1).astype(jnp.int32)

    return holder_of


def _sequential_sweep(ctx, perm, moves, max_ties):
    n = perm.shape[0]

    def step(i, state):
        perm, count = state
        tc, acc1, sp, acc2, _ = _propose(ctx, perm, _holder_fn(ctx, perm), i, moves, max_ties)
        perm = _apply(perm, i, perm[i], tc, acc1, sp, acc2)
        return perm, count + acc1.astype(jnp.int32) + acc2.astype(jnp.int32)

    return jax.lax.fori_loop(0, n, step, (perm, jnp.int32(0)))


def _batched_round(ctx, perm, d_old, moves, max_ties):
    """Every source's proposal at once; the best conflict-free subset whose joint move lowers D_iso is applied.

    Proposals are evaluated independently in the current state; two accepted ones never touch the same source or
    target. Their joint effect also changes the cross terms between moved sources, so the joint D_iso is computed
    exactly and, if it did not drop, the lower-ranked half is discarded until it does. A single proposal's gain is
    exact, so a round with any proposal makes progress.
    """
    n = perm.shape[0]
    m = ctx.D_tgt.shape[0]
    holder_of = _holder_fn(ctx, perm)
    tc, acc1, sp, acc2, gain = jax.vmap(lambda i: _propose(ctx, perm, holder_of, i, moves, max_ties))(
        jnp.arange(n)
    )
    order = jnp.argsort(-jnp.where(acc1, gain, -jnp.inf))

    def pick(state, i):
        used_s, used_t = state
        sp_i = jnp.maximum(sp[i], 0)
        touches_sp = sp[i] >= 0
        free = (
            acc1[i]
            & ~used_s[i]
            & ~used_t[tc[i]]
            & ~used_t[jnp.maximum(perm[i], 0)]
            & ~(touches_sp & used_s[sp_i])
        )
        used_s = used_s.at[i].set(used_s[i] | free)
        used_s = used_s.at[sp_i].set(used_s[sp_i] | (free & touches_sp))
        used_t = used_t.at[tc[i]].set(used_t[tc[i]] | free)
        used_t = used_t.at[jnp.maximum(perm[i], 0)].set(used_t[jnp.maximum(perm[i], 0)] | free)
        return (used_s, used_t), free

    _, chosen_sorted = jax.lax.scan(pick, (jnp.zeros(n, bool), jnp.zeros(m, bool)), order)
    rank = jnp.cumsum(chosen_sorted) - 1  # rank of each chosen proposal by gain
    n_chosen = jnp.sum(chosen_sorted)

    def selected(keep):
        return jnp.zeros(n, bool).at[order].set(chosen_sorted & (rank < keep))

    def joint(keep):
        # Chosen proposals touch disjoint sources and targets, so they can be applied all at once.
        sel = selected(keep)
        sel2 = sel & acc2
        p = jnp.where(sel, tc, perm)
        p = p.at[jnp.where(sel2, jnp.maximum(sp, 0), n)].set(jnp.where(sel2, perm, 0), mode="drop")
        return p, _d_iso(ctx.D_src, ctx.D_tgt, jnp.where(ctx.valid, p, -1))

    def cond(s):
        keep, _, d_new = s
        return (keep > 1) & (d_new >= d_old)

    def body(s):
        keep = (s[0] + 1) // 2
        return (keep, *joint(keep))

    keep, p, d_new = jax.lax.while_loop(cond, body, (n_chosen, *joint(n_chosen)))
    improved = (n_chosen > 0) & (d_new < d_old)
    sel = selected(keep)
    n_moved = jnp.where(improved, jnp.sum(sel) + jnp.sum(sel & acc2), 0).astype(jnp.int32)
    perm = jnp.where(improved, p, perm)
    return perm, n_moved


@kernel(static_argnames=("mode", "moves", "max_sweeps", "max_neighbors", "max_ties"))
def greedy(
    D_src: jax.Array,
    D_tgt: jax.Array,
    perm0: jax.Array,
    mask_src: jax.Array | None = None,
    mask_tgt: jax.Array | None = None,
    *,
    neighbor_cutoff: float | jax.Array = 0.2,
    tol: float | jax.Array = 1e-7,
    mode: Literal["sequential", "batched"] = "sequential",
    moves: Literal["paper", "swap"] = "paper",
    max_sweeps: int = 20,
    max_neighbors: int = 24,
    max_ties: int = 8,
) -> GreedyResult:
    """The isometry-driven greedy optimisation (Sec. 5.2) from an initial map ``perm0``.

    Args:
      D_src: ``[n, n]`` normalised geodesic distances between source bases.
      D_tgt: ``[m, m]`` the same for the target.
      perm0: ``[n]`` int initial map (-1 unmatched). Unmatched sources stay unmatched (they are not in the list).
      mask_src, mask_tgt: ``[n]``, ``[m]`` bool, False for padding.
      neighbor_cutoff: base neighbors eta(b) are the other bases within this normalised distance
        (`MatchConfig.neighbor_cutoff`: 2r by default, the bases whose patches touch).
      tol: a move needs a v_iso gain above this.
      mode: ``"sequential"``: the paper's traversal of the correspondence list in source order, each move applied at
        once. ``"batched"``: all proposals of a round evaluated in one vectorised step (see `_batched_round`).
      moves: ``"paper"`` (the pseudocode, may let two sources share a target) or ``"swap"`` (injective exchanges).
      max_sweeps: sweep (round) cap; the trace has ``max_sweeps + 1`` entries.
      max_neighbors: at most this many nearest neighbors per base (array size).
      max_ties: at most this many tied most-voted candidates are compared.

    Returns:
      `GreedyResult`. D_iso never increases from sweep to sweep.

    Recompiles when n, m, the dtype or a static option (mode, moves, max_sweeps, max_neighbors, max_ties) changes;
    neighbor_cutoff and tol are traced.
    """
    n, m = D_src.shape[0], D_tgt.shape[0]
    ms = jnp.ones(n, bool) if mask_src is None else mask_src
    mt = jnp.ones(m, bool) if mask_tgt is None else mask_tgt
    dt = D_src.dtype
    perm0 = jnp.where(ms & (perm0 >= 0), perm0, -1).astype(jnp.int32)
    valid = matched(perm0, ms)
    cutoff = jnp.asarray(neighbor_cutoff, dt)
    nbr_s, nbr_s_ok = base_neighbors(D_src, ms, cutoff, max_neighbors)
    nbr_t, nbr_t_ok = base_neighbors(D_tgt, mt, cutoff, max_neighbors)
    ctx = _Ctx(D_src, D_tgt, valid, jnp.maximum(jnp.sum(valid), 1).astype(dt), nbr_s, nbr_s_ok, nbr_t, nbr_t_ok,
               jnp.asarray(tol, dt))

    def cost(p):
        return _d_iso(D_src, D_tgt, p, ms)

    d0 = cost(perm0)
    trace0 = jnp.full(max_sweeps + 1, d0)

    def cond(s):
        return (s["sweep"] < max_sweeps) & (s["last_moves"] > 0)

    def body(s):
        if mode == "sequential":
            perm, k = _sequential_sweep(ctx, s["perm"], moves, max_ties)
        elif mode == "batched":
            perm, k = _batched_round(ctx, s["perm"], s["d"], moves, max_ties)
        else:
            raise ValueError(f"mode={mode!r} must be 'sequential' or 'batched'")
        d = cost(perm)
        sweep = s["sweep"] + 1
        trace = jnp.where(jnp.arange(max_sweeps + 1) >= sweep, d, s["trace"])
        return dict(perm=perm, d=d, trace=trace, sweep=sweep, last_moves=k, total=s["total"] + k)

    init = dict(perm=perm0, d=d0, trace=trace0, sweep=jnp.int32(0), last_moves=jnp.int32(1),
                total=jnp.int32(0))
    s = jax.lax.while_loop(cond, body, init)
    return GreedyResult(
        perm=s["perm"],
        d_iso=s["d"],
        d_iso_trace=s["trace"],
        n_sweeps=s["sweep"],
        converged=s["last_moves"] == 0,
        n_moves=s["total"],
    )
