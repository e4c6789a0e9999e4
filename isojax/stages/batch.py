"""Padding and the fused jitted stages: the form in which one pair, or a batch of pairs, enters JAX.

The NumPy/SciPy side (meshes, Dijkstra, sampling) meets JAX here. Both base distance matrices of a pair are padded to
one bucket size (a multiple of 16, so pairs of similar size share compiled kernels), cast once to JAX's default float,
and handed with boolean masks to two fused stages:

    spectral_stage: embeddings -> 2^K sign scores -> matching cost of the M best patterns      (Sec. 4, 5.1)
    refine_stage:   greedy from each of the M initial maps -> D_iso, v_iso* before and after    (Sec. 5.2, Eq. 1-2)

Each is a pure function of ONE padded pair with an explicit candidate axis M (the sign patterns kept); `jax.vmap` over
stacked padded pairs runs a batch. Padded bases carry no weight anywhere (tested). `run_stages` is the paper's stage
sequence on one pair, spectral -> an initial matching of each candidate -> greedy, written once for both methods (the
paper's method, and every hypothesis of the tracked one); `isojax.paper.engine` runs the same three per-pair calls
batched over many pairs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._kernels import kernel, returned
from .._timing import no_timer
from ..config import GreedyOptions, SpectralOptions
from .assignment import combined_cost, hungarian, l2_cost, linear_assignment
from .cost import isometry_measures
from .embedding import spectral_embedding
from .greedy import greedy
from .signflip import sign_flip_scores, sign_patterns

__all__ = ["BUCKET", "bucket_size", "pad", "PaddedPair", "pad_pair", "SpectralOutput", "spectral_stage",
           "Candidates", "refine_stage", "hungarian_all", "assign_all", "run_stages"]

#: Padded sizes are multiples of this.
BUCKET = 16


def bucket_size(n: int, step: int = BUCKET) -> int:
    """The padded size used for ``n`` bases: the next multiple of ``step``."""
    return int(-(-n // step) * step)


def pad(A, shape: tuple[int, ...], dtype=None, fill=0) -> np.ndarray:
    """``A`` in the top-left corner of a new array of ``shape`` filled with ``fill`` (``dtype`` default: A's)."""
    A = np.asarray(A)
    out = np.full(shape, fill, dtype=A.dtype if dtype is None else dtype)
    out[tuple(slice(0, s) for s in A.shape)] = A
    return out


class PaddedPair(NamedTuple):
    """Both base distance matrices of one pair padded to one size ``P``, in JAX's default float, with their masks.

    Attributes:
      D_src, D_tgt: ``[P, P]`` padded normalised base distances (zero outside the real block).
      mask_src, mask_tgt: ``[P]`` bool, True for the ``n`` (``m``) real bases.
      n, m: the real sizes.
    """

    D_src: np.ndarray
    D_tgt: np.ndarray
    mask_src: np.ndarray
    mask_tgt: np.ndarray
    n: int
    m: int

    @property
    def size(self) -> int:
        """The padded size P."""
        return len(self.mask_src)

    def pad(self, A, fill=0) -> np.ndarray:
        """An ``[n, m]``-like array padded to ``[P, P]`` in this pair's float type."""
        return pad(A, (self.size, self.size), self.D_src.dtype, fill)


def pad_pair(D_src, D_tgt, size: int | None = None) -> PaddedPair:
    """A `PaddedPair` of ``[n, n]`` and ``[m, m]`` float64 distances: padded to ``size`` (default: the bucket of
    max(n, m)) and cast once to JAX's default float (float32 unless the user enabled x64)."""
    n, m = len(D_src), len(D_tgt)
    P = bucket_size(max(n, m)) if size is None else int(size)
    if P < max(n, m):
        raise ValueError(f"pad size {P} is smaller than the pair ({n}, {m})")
    dt = jax.dtypes.canonicalize_dtype(np.float64)
    return PaddedPair(pad(D_src, (P, P), dt), pad(D_tgt, (P, P), dt), np.arange(P) < n, np.arange(P) < m, n, m)


@returned
class SpectralOutput(NamedTuple):
    """Output of `spectral_stage` (candidate axis M: the sign patterns kept, in increasing L).

    Attributes:
      patterns: ``[M]`` indices (into `sign_patterns`) of the M patterns with the lowest L.
      scores: ``[2^K]`` L for every pattern.
      cost: ``[M, P, P]`` initial-matching cost of each kept pattern.
      eigvals: ``[2, K]`` the leading eigenvalues of the source and target affinities.
    """

    patterns: jax.Array
    scores: jax.Array
    cost: jax.Array
    eigvals: jax.Array


@kernel(static_argnames=("k", "n_candidates", "chunk"))
def spectral_stage(D_src, D_tgt, mask_src, mask_tgt, kappa=None, weights=(0.5, 0.5), *, sigma=1.0, k=6,
                   n_candidates=1, chunk=8) -> SpectralOutput:
    """Sec. 4 and the cost of Sec. 5.1, fused: both embeddings, all 2^K sign scores, the M best patterns' costs.

    Args:
      D_src, D_tgt: ``[P, P]`` padded normalised base distances; mask_src, mask_tgt: ``[P]`` real bases.
      kappa: optional ``[P, P]`` |kappa_i - kappa_j| patch-curvature differences (``assignment_cost="l2+curvature"``).
      weights: (w1, w2) of L2 and kappa.
      sigma, k: the embedding's width and dimension K (static); n_candidates: M, the patterns kept (static);
        chunk: sign patterns scored at once (static).

    Returns:
      `SpectralOutput`. Recompiles when P, k, n_candidates, chunk, the dtype or whether kappa is given change.
    """
    emb = jax.vmap(lambda D, msk: spectral_embedding(D, msk, sigma=sigma, k=k))(
        jnp.stack([D_src, D_tgt]), jnp.stack([mask_src, mask_tgt]))
    scores = sign_flip_scores(emb.coords[0], emb.coords[1], mask_src, mask_tgt, chunk_size=chunk)
    patterns = jnp.argsort(scores, stable=True)[:n_candidates]
    signs = jnp.asarray(sign_patterns(k), D_src.dtype)[patterns]
    cost = jax.vmap(lambda p: l2_cost(emb.coords[0] * p, emb.coords[1]))(signs)
    if kappa is not None:
        cost = jax.vmap(lambda c: combined_cost(c, kappa, weights[0], weights[1], mask_src, mask_tgt))(cost)
    return SpectralOutput(patterns=patterns, scores=scores, cost=cost, eigvals=emb.eigvals)


@returned
class Candidates(NamedTuple):
    """M candidate maps of one pair, before and after greedy (leading axis: candidate).

    Attributes:
      perm_initial, perm: ``[M, P]`` int32 matched target base per source base (-1: unmatched or padding).
      d_iso_initial, d_iso: ``[M]`` D_iso (Eq. 1), normalised units.
      v_iso_max_initial, v_iso_max: ``[M]`` worst v_iso (Eq. 2).
      d_iso_trace: ``[M, max_sweeps + 1]`` D_iso per sweep (fixed length; repeats the final value).
      n_sweeps: ``[M]`` sweeps run (0 with the greedy off); converged: ``[M]`` whether the last changed nothing.
    """

    perm_initial: jax.Array
    perm: jax.Array
    d_iso_initial: jax.Array
    d_iso: jax.Array
    v_iso_max_initial: jax.Array
    v_iso_max: jax.Array
    d_iso_trace: jax.Array
    n_sweeps: jax.Array
    converged: jax.Array

    def take(self, c: int) -> Candidates:
        """Candidate ``c`` alone (NumPy arrays, no candidate axis)."""
        return Candidates(*(np.asarray(x)[c] for x in self))


@kernel(static_argnames=("mode", "moves", "max_sweeps", "max_neighbors", "max_ties"))
def refine_stage(D_src, D_tgt, perm_initial, mask_src, mask_tgt, *, neighbor_cutoff, tol=1e-7, mode="sequential",
                 moves="paper", max_sweeps=20, max_neighbors=24, max_ties=8) -> Candidates:
    """Sec. 5.2 and Eq. 1-2, fused: the greedy from each of M initial maps, and the isometry measures before and after.

    Args:
      D_src, D_tgt, mask_src, mask_tgt: as `spectral_stage`.
      perm_initial: ``[M, P]`` int initial maps (one per candidate sign pattern).
      neighbor_cutoff, tol, mode, moves, max_sweeps, max_neighbors, max_ties: as `isojax.greedy.greedy`;
        ``mode="off"`` skips the greedy.

    Returns:
      `Candidates`. Recompiles when P, M, the dtype or a static option change.
    """
    perm_initial = jnp.where(mask_src[None, :] & (perm_initial >= 0), perm_initial, -1).astype(jnp.int32)
    iso0 = jax.vmap(isometry_measures, in_axes=(None, None, 0, None))(D_src, D_tgt, perm_initial, mask_src)
    if mode == "off":
        M = perm_initial.shape[0]
        return Candidates(perm_initial, perm_initial, iso0.d_iso, iso0.d_iso, iso0.v_iso_max, iso0.v_iso_max,
                          jnp.repeat(iso0.d_iso[:, None], max_sweeps + 1, axis=1), jnp.zeros(M, jnp.int32),
                          jnp.ones(M, bool))
    # lax.map, not vmap, over the candidates: the same work on a CPU, and it traces the greedy once instead of
    # batching it, which halves the cold-start cost of this stage. (Under an outer vmap over pairs it is batched.)
    g = jax.lax.map(lambda p0: greedy(D_src, D_tgt, p0, mask_src, mask_tgt, neighbor_cutoff=neighbor_cutoff, tol=tol,
                                      mode=mode, moves=moves, max_sweeps=max_sweeps, max_neighbors=max_neighbors,
                                      max_ties=max_ties), perm_initial)
    iso = jax.vmap(isometry_measures, in_axes=(None, None, 0, None))(D_src, D_tgt, g.perm, mask_src)
    return Candidates(perm_initial, g.perm, iso0.d_iso, iso.d_iso, iso0.v_iso_max, iso.v_iso_max, g.d_iso_trace,
                      g.n_sweeps, g.converged)


@kernel
def hungarian_all(cost, mask_src, mask_tgt) -> jax.Array:
    """Sec. 5.1 for each candidate: ``[M, P]`` int32 Hungarian matchings of ``[M, P, P]`` costs (optax's, vmapped)."""
    return jax.vmap(hungarian, in_axes=(0, None, None))(cost, mask_src, mask_tgt)


def assign_all(cost, mask_src, mask_tgt, solver: str = "scipy") -> np.ndarray:
    """Sec. 5.1 for each candidate, ``[M, P]`` int32 NumPy: SciPy's assignment one candidate at a time
    (``solver="scipy"``; on a CPU 4x faster than optax's vmapped Hungarian at 16 candidates of 128 bases) or
    `hungarian_all` (``"jax"``). Both give a minimum-cost matching; where two matchings cost the same to float32
    rounding, they may take different ones."""
    if solver == "scipy":
        cost, mask_src, mask_tgt = np.asarray(cost), np.asarray(mask_src), np.asarray(mask_tgt)
        return np.stack([linear_assignment(c, mask_src, mask_tgt) for c in cost]).astype(np.int32)
    return np.asarray(hungarian_all(cost, mask_src, mask_tgt))


def run_stages(pair: PaddedPair, kappa, cutoff: float, spectral: SpectralOptions, greedy_options: GreedyOptions, *,
               assign=None, timer=no_timer) -> tuple[SpectralOutput, Candidates]:
    """The paper's stage sequence on one padded pair (Sec. 4-5): `spectral_stage`, an initial matching of each of
    its M candidate costs, `refine_stage` from each.

    Args:
      pair: the `PaddedPair`; kappa: its ``[P, P]`` curvature term, or None.
      cutoff: the base-neighbor radius (`MatchConfig.neighbor_cutoff`).
      spectral, greedy_options: the static options (`MatchConfig.spectral_options`, `MatchConfig.greedy_options`).
      assign: ``assign(cost [M, P, P], pair) -> [M, P]`` initial maps; default: `hungarian_all`.
      timer: a `StageTimer` for the ``spectral``, ``assignment`` and ``greedy`` stages (default: none).

    Returns:
      ``(spectral_output, candidates)`` as NumPy arrays.
    """
    with timer("spectral"):
        spec = spectral_stage(pair.D_src, pair.D_tgt, pair.mask_src, pair.mask_tgt, kappa, **spectral._asdict())
        spec = SpectralOutput(*(np.asarray(x) for x in spec))
    with timer("assignment"):
        perm0 = hungarian_all(spec.cost, pair.mask_src, pair.mask_tgt) if assign is None else assign(spec.cost, pair)
        perm0 = np.asarray(perm0)
    with timer("greedy"):
        out = refine_stage(pair.D_src, pair.D_tgt, perm0, pair.mask_src, pair.mask_tgt, neighbor_cutoff=cutoff,
                           **greedy_options._asdict())
    return spec, Candidates(*(np.asarray(x) for x in out))
