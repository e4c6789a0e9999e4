"""Stage 4 (Sec. 4), jitted: the spectral embedding of the bases.

The Gaussian geodesic affinity A_ij = exp(-d_ij^2 / (2 sigma^2)) of the normalised base distances, and its K leading
eigenvectors scaled by sqrt(eigenvalue) (Jain & Zhang). Hands ``[n, K]`` coordinates to the sign-flip search.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp

from .._kernels import kernel

__all__ = ["Embedding", "gaussian_affinity", "spectral_embedding"]


class Embedding(NamedTuple):
    """Output of `spectral_embedding`.

    Attributes:
      coords: ``[n, k]`` embedded bases, column ``c`` = sqrt(lambda_c) * v_c; zero on padded rows.
      eigvals: ``[k]`` the k leading eigenvalues, in decreasing order.
    """

    coords: jax.Array
    eigvals: jax.Array


def _mask(D, mask):
    return jnp.ones(D.shape[0], dtype=bool) if mask is None else mask


def gaussian_affinity(D: jax.Array, mask: jax.Array | None = None, sigma: float = 1.0) -> jax.Array:
    """``[n, n]`` affinity exp(-D^2 / (2 sigma^2)); rows and columns of padded bases are zero.

    sigma = 1 is the paper's exp(-d^2 / 2) on distances normalised by the maximum geodesic distance, which is also
    Jain & Zhang's default of sigma = the maximum distance.
    """
    m = _mask(D, mask)
    A = jnp.exp(-(D**2) / (2.0 * sigma**2))
    return jnp.where(m[:, None] & m[None, :], A, 0.0)


def _canonical_signs(V, m):
    # Eigenvector signs are arbitrary; fixing them makes the output a function of the input alone (so a padded copy
    # gives the same embedding). The leading (Perron) vector of a positive matrix has one sign everywhere: make it
    # positive. Any other vector: make its third moment non-negative.
    w = m[:, None].astype(V.dtype)
    s = jnp.sign(jnp.sum(w * V**3, axis=0))
    s = s.at[0].set(jnp.sign(jnp.sum(w[:, 0] * V[:, 0])))
    return V * jnp.where(s == 0, 1.0, s)[None, :]


def _leading_eigh(A, k):
    lam, V = jnp.linalg.eigh(A)
    return lam[::-1][:k], V[:, ::-1][:, :k]


def _leading_subspace(A, k, iters, oversample):
    # Block power (subspace) iteration with a Rayleigh-Ritz step: only matrix products and a thin QR, so it runs under
    # jit and vmap and costs O(iters n^2 (k + p)) instead of eigh's O(n^3). The Gaussian affinity's spectrum decays
    # fast, so a few tens of iterations converge.
    n = A.shape[0]
    p = min(n, k + oversample)
    X = jax.random.normal(jax.random.PRNGKey(0), (n, p), dtype=A.dtype)

    def body(_, X):
        Q, _ = jnp.linalg.qr(A @ X)
        return Q

    Q = jax.lax.fori_loop(0, iters, body, jnp.linalg.qr(A @ X)[0])
    lam, W = jnp.linalg.eigh(Q.T @ A @ Q)
    return lam[::-1][:k], (Q @ W)[:, ::-1][:, :k]


@kernel(static_argnames=("k", "solver", "iters", "oversample"))
def spectral_embedding(
    D: jax.Array,
    mask: jax.Array | None = None,
    *,
    sigma: float = 1.0,
    k: int = 6,
    solver: Literal["auto", "eigh", "subspace"] = "auto",
    iters: int = 40,
    oversample: int = 10,
) -> Embedding:
    """K leading scaled eigenvectors of the Gaussian geodesic affinity (Sec. 4).

    Args:
      D: ``[n, n]`` normalised geodesic distances between bases (padded rows/columns arbitrary).
      mask: ``[n]`` bool, True for real bases; padded bases get zero affinity, so they neither move the real
        eigenvectors nor get coordinates (their rows are zero).
      sigma: Gaussian width on normalised distances (the paper: 1).
      k: number of eigenvectors K (static).
      solver: ``"eigh"`` (full dense eigendecomposition), ``"subspace"`` (block power iteration, for large n) or
        ``"auto"``: eigh below 128 bases, subspace iteration from there on (static). On the meshes of
        ../shared/data the two agree to 1e-5 (relative), and eigh costs seconds from a few hundred bases on.
      iters, oversample: iterations and extra vectors of the subspace solver (static).

    Returns:
      `Embedding` with ``coords`` ``[n, k]`` and ``eigvals`` ``[k]``. Column 0 is the leading (Perron) vector: all its
      entries share one sign, which is fixed positive on every shape, so the 2^(K-1) sign patterns that flip it are
      scored by the search but cannot win. The other columns get the sign that makes their third moment non-negative;
      the search over signs undoes any choice.

    Recompiles when n, k, the solver settings or the dtype change (sigma is traced).
    """
    m = _mask(D, mask)
    A = gaussian_affinity(D, m, sigma)
    if solver == "auto":
        solver = "eigh" if D.shape[0] < 128 else "subspace"
    if solver == "eigh":
        lam, V = _leading_eigh(A, k)
    elif solver == "subspace":
        lam, V = _leading_subspace(A, k, iters, oversample)
    else:
        raise ValueError(f"solver={solver!r} must be 'auto', 'eigh' or 'subspace'")
    V = _canonical_signs(V, m) * m[:, None]
    return Embedding(coords=V * jnp.sqrt(jnp.maximum(lam, 0.0))[None, :], eigvals=lam)
