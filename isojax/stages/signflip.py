"""Stage 5 (Sec. 4), jitted: the 2^K sign-flip alignment of the two embeddings.

Each eigenvector's sign is arbitrary, so every one of the 2^K sign patterns of the source embedding is scored against
the fixed target embedding by L_k = sum_i min_j ||s_hat_i,k - t_hat_j||, all in one vectorised call. Hands the best
pattern (and every score) to the initial matching.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._kernels import kernel

__all__ = ["SignFlipResult", "sign_patterns", "sign_flip_scores", "align_signs"]


class SignFlipResult(NamedTuple):
    """Output of `align_signs`.

    Attributes:
      signs: ``[k]`` +1/-1, the best pattern; the aligned source embedding is ``coords_src * signs``.
      best: index of the best pattern in `sign_patterns` order.
      scores: ``[2^k]`` L for every pattern.
    """

    signs: jax.Array
    best: jax.Array
    scores: jax.Array


def sign_patterns(k: int) -> np.ndarray:
    """``[2^k, k]`` float32 +1/-1 patterns; pattern ``p`` flips axis ``b`` iff bit ``b`` of ``p`` is set."""
    p = np.arange(2**k)[:, None]
    return np.where((p >> np.arange(k)[None, :]) & 1, -1.0, 1.0).astype(np.float32)


@kernel(static_argnames=("chunk_size",))
def sign_flip_scores(
    coords_src: jax.Array,
    coords_tgt: jax.Array,
    mask_src: jax.Array | None = None,
    mask_tgt: jax.Array | None = None,
    *,
    chunk_size: int = 8,
) -> jax.Array:
    """L_k for all 2^K sign patterns (Sec. 4).

    Args:
      coords_src: ``[n, k]`` source embedding.
      coords_tgt: ``[m, k]`` target embedding.
      mask_src, mask_tgt: ``[n]``, ``[m]`` bool, True for real bases; padded source rows add nothing and padded
        target rows are never anyone's nearest.
      chunk_size: patterns scored at once (static): memory is ``chunk_size x n x m`` floats, so n = 2000 fits.

    Returns:
      ``[2^k]`` scores, sum over real source bases of the distance to the nearest real target base.

    Recompiles when n, m, k, chunk_size or the dtype change.
    """
    n, k = coords_src.shape
    ms = jnp.ones(n, bool) if mask_src is None else mask_src
    mt = jnp.ones(coords_tgt.shape[0], bool) if mask_tgt is None else mask_tgt
    patterns = jnp.asarray(sign_patterns(k), dtype=coords_src.dtype)

    # ||p s - t||^2 = |s|^2 + |t|^2 - 2 (p s) . t: one [n, k] x [k, m] product per pattern instead of an [n, m, k]
    # difference, about 8x faster at n = 400. The cancellation costs ~1e-5 of relative accuracy in float32, far below
    # the gaps between patterns' scores.
    s2 = jnp.sum(coords_src * coords_src, axis=1)
    t2 = jnp.where(mt, jnp.sum(coords_tgt * coords_tgt, axis=1), jnp.inf)

    def score(p):
        d2 = s2[:, None] + t2[None, :] - 2.0 * ((coords_src * p) @ coords_tgt.T)
        nearest = jnp.sqrt(jnp.maximum(jnp.min(d2, axis=1), 0.0))
        return jnp.sum(jnp.where(ms, nearest, 0.0))

    return jax.lax.map(score, patterns, batch_size=min(chunk_size, patterns.shape[0]))


@kernel(static_argnames=("chunk_size",))
def align_signs(
    coords_src: jax.Array,
    coords_tgt: jax.Array,
    mask_src: jax.Array | None = None,
    mask_tgt: jax.Array | None = None,
    *,
    chunk_size: int = 8,
) -> SignFlipResult:
    """The sign pattern of the source embedding that best aligns it with the target (min L_k; first on ties).

    Args and recompilation as `sign_flip_scores`.
    """
    scores = sign_flip_scores(coords_src, coords_tgt, mask_src, mask_tgt, chunk_size=chunk_size)
    best = jnp.argmin(scores)
    signs = jnp.asarray(sign_patterns(coords_src.shape[1]), dtype=coords_src.dtype)[best]
    return SignFlipResult(signs=signs, best=best, scores=scores)
