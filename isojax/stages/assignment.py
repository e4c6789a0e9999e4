"""Stage 6 (Sec. 5.1): the initial correspondence by minimum-weight bipartite matching.

The cost is c_ij = ||s_hat_i - t_hat_j|| between aligned embeddings (optionally mixed with a patch-curvature term).
|S| != |T| is a rectangular assignment: the paper's virtual vertices with infinite connector edges leave the surplus
bases of the larger side unassigned. Two solvers give the same matching: SciPy's (one pair, outside jit) and optax's
jit/vmap-able Hungarian. Hands ``perm`` (-1 = unassigned) to the greedy stage.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._kernels import kernel

__all__ = ["l2_cost", "curvature_cost", "combined_cost", "patch_curvature", "linear_assignment", "hungarian"]


@kernel
def l2_cost(coords_src: jax.Array, coords_tgt: jax.Array) -> jax.Array:
    """``[n, m]`` Euclidean distances ||s_hat_i - t_hat_j|| between aligned embeddings (Sec. 5.1)."""
    diff = coords_src[:, None, :] - coords_tgt[None, :, :]
    return jnp.sqrt(jnp.sum(diff * diff, axis=-1))


def patch_curvature(mesh, bases, diameter: float) -> np.ndarray:
    """``[n]`` Gaussian curvature averaged over each base's patch, made dimensionless.

    The patch average of K is its integral (the sum of the vertices' angle defects) over the patch area; multiplied
    by diameter^2, it no longer depends on the shape's scale.
    """
    defect, area = mesh.angle_defects, mesh.vertex_areas
    seg = np.repeat(np.arange(bases.n), np.diff(bases.patch_indptr))
    num = np.bincount(seg, weights=defect[bases.patch_indices], minlength=bases.n)
    den = np.bincount(seg, weights=area[bases.patch_indices], minlength=bases.n)
    return num / np.maximum(den, 1e-300) * diameter**2


def curvature_cost(kappa_src, kappa_tgt) -> jax.Array:
    """``[n, m]`` |kappa_i - kappa_j|."""
    return jnp.abs(jnp.asarray(kappa_src)[:, None] - jnp.asarray(kappa_tgt)[None, :])


@kernel
def combined_cost(C_l2, C_kappa, w1=0.5, w2=0.5, mask_src=None, mask_tgt=None):
    """w1 L2 + w2 kappa, each term divided by its mean over the real (i, j) pairs so both weigh in at unit scale."""
    n, m = C_l2.shape
    ms = jnp.ones(n, bool) if mask_src is None else mask_src
    mt = jnp.ones(m, bool) if mask_tgt is None else mask_tgt
    w = (ms[:, None] & mt[None, :]).astype(C_l2.dtype)

    def unit(C):
        return C / jnp.maximum(jnp.sum(C * w) / jnp.maximum(jnp.sum(w), 1.0), 1e-30)

    return w1 * unit(C_l2) + w2 * unit(C_kappa)


def linear_assignment(C, mask_src=None, mask_tgt=None) -> np.ndarray:
    """Minimum-weight matching of the real rows and columns of ``C`` with SciPy (one pair, NumPy in and out).

    Args:
      C: ``[n, m]`` cost.
      mask_src, mask_tgt: optional ``[n]``, ``[m]`` bool masks of real bases.

    Returns:
      ``[n]`` int64 ``perm``: matched column of each row, -1 where unassigned (surplus rows when n > m, and padding).
    """
    C = np.asarray(C, dtype=np.float64)
    rows = np.flatnonzero(np.ones(C.shape[0], bool) if mask_src is None else np.asarray(mask_src))
    cols = np.flatnonzero(np.ones(C.shape[1], bool) if mask_tgt is None else np.asarray(mask_tgt))
    perm = np.full(C.shape[0], -1, dtype=np.int64)
    import scipy.optimize  # here, not at the top: 0.2 s of a cold start that the default method does not use

    r, c = scipy.optimize.linear_sum_assignment(C[np.ix_(rows, cols)])
    perm[rows[r]] = cols[c]
    return perm


@kernel
def hungarian(C: jax.Array, mask_src: jax.Array | None = None, mask_tgt: jax.Array | None = None) -> jax.Array:
    """The same matching as `linear_assignment`, jit- and vmap-able (optax's Hungarian algorithm).

    Padding is made harmless by costs: real-padding pairs cost 2 max|C| + 1 and padding-padding pairs cost 0. Any
    matching that pairs a real base with padding beyond the unavoidable surplus pays that price at least twice while
    saving at most max|C| per extra pair, so the real rows and columns get exactly the rectangular optimum.

    Args:
      C: ``[n, m]`` cost.
      mask_src, mask_tgt: ``[n]``, ``[m]`` bool, True for real bases.

    Returns:
      ``[n]`` int32 ``perm``, -1 for unassigned or padded rows. Recompiles when n, m or the dtype change.
    """
    from optax.assignment import hungarian_algorithm  # optax is imported only where it is used

    n, m = C.shape
    ms = jnp.ones(n, bool) if mask_src is None else mask_src
    mt = jnp.ones(m, bool) if mask_tgt is None else mask_tgt
    real = ms[:, None] & mt[None, :]
    big = 2.0 * jnp.max(jnp.where(real, jnp.abs(C), 0.0)) + 1.0
    Cp = jnp.where(real, C, jnp.where(~ms[:, None] & ~mt[None, :], 0.0, big))
    i, j = hungarian_algorithm(Cp)
    perm = jnp.full(n, -1, dtype=jnp.int32).at[i].set(j.astype(jnp.int32))
    ok = ms & (perm >= 0) & mt[jnp.maximum(perm, 0)]
    return jnp.where(ok, perm, -1)
