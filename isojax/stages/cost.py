"""The isometry costs, jitted: D_iso (Eq. 1) and v_iso (Eq. 2) of a base-to-base map.

A map is ``perm``: ``perm[i]`` is the target base matched to source base ``i``, or -1 if ``i`` is unmatched (a
virtual vertex) or padding. Only matched real sources enter the correspondence set; its size |M| is the normaliser.
These are the costs the greedy stage minimises and the measures reported in units of r.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._kernels import kernel, returned

__all__ = ["IsometryMeasures", "matched", "isometry_error_matrix", "d_iso", "v_iso", "isometry_measures"]


@returned
class IsometryMeasures(NamedTuple):
    """D_iso, the per-source v_iso and the worst v_iso* of one map, in normalised distance units (divide by r)."""

    d_iso: jax.Array
    v_iso: jax.Array
    v_iso_max: jax.Array


def matched(perm: jax.Array, mask_src: jax.Array | None = None) -> jax.Array:
    """``[n]`` bool: source bases in the correspondence set (matched and not padding)."""
    ok = perm >= 0
    return ok if mask_src is None else ok & mask_src


def isometry_error_matrix(D_src, D_tgt, perm, mask_src=None):
    """``[n, n]`` |d(s_i, s_j) - d(perm_i, perm_j)| over matched pairs, zero elsewhere, and the ``[n]`` matched mask."""
    w = matched(perm, mask_src)
    p = jnp.where(w, perm, 0)
    E = jnp.abs(D_src - D_tgt[p][:, p])
    return jnp.where(w[:, None] & w[None, :], E, 0.0), w


@kernel
def d_iso(D_src: jax.Array, D_tgt: jax.Array, perm: jax.Array, mask_src: jax.Array | None = None) -> jax.Array:
    """Eq. (1): the mean over matched pairs (i, j) of |d(s_i, s_j) - d(t_perm_i, t_perm_j)|.

    Args:
      D_src: ``[n, n]`` normalised geodesic distances between source bases.
      D_tgt: ``[m, m]`` the same between target bases.
      perm: ``[n]`` int, matched target base of each source base, -1 for none.
      mask_src: ``[n]`` bool, False for padding.

    Returns:
      scalar D_iso in normalised units (0 if nothing is matched).
    """
    E, w = isometry_error_matrix(D_src, D_tgt, perm, mask_src)
    c = jnp.maximum(jnp.sum(w), 1).astype(E.dtype)
    return jnp.sum(E) / c**2


@kernel
def v_iso(D_src: jax.Array, D_tgt: jax.Array, perm: jax.Array, mask_src: jax.Array | None = None) -> jax.Array:
    """Eq. (2) at the current matches: ``[n]`` v_iso(s_i | perm_i), zero for unmatched or padded sources.

    The self term |d(s_i, s_i) - d(t, t)| is zero, so v_iso(s_i | t) is the cost of s_i's row with s_i sent to t.
    """
    E, w = isometry_error_matrix(D_src, D_tgt, perm, mask_src)
    c = jnp.maximum(jnp.sum(w), 1).astype(E.dtype)
    return jnp.sum(E, axis=1) / c


@kernel
def isometry_measures(D_src, D_tgt, perm, mask_src=None) -> IsometryMeasures:
    """D_iso, v_iso and v_iso* = max_i v_iso(s_i | perm_i) of one map, in one call."""
    v = v_iso(D_src, D_tgt, perm, mask_src)
    w = matched(perm, mask_src)
    c = jnp.maximum(jnp.sum(w), 1).astype(v.dtype)
    return IsometryMeasures(d_iso=jnp.sum(v) / c, v_iso=v, v_iso_max=jnp.max(jnp.where(w, v, 0.0)))
