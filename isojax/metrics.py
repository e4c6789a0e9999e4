"""Stage 8: measures of a base map against ground truth (Eq. 3-4), the floor, and orientation (flip) checks.

All distances are normalised by the target's maximum geodesic distance; the pipeline reports them in units of r, as
Table 1 does. The floor is what any base-to-base map could reach: the mean distance from each source base's true image
to the nearest target base. The jnp functions are pure, so they also run under `jax.vmap` over padded pairs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "GroundTruthMeasures",
    "ground_truth_measures",
    "oracle_perm",
    "princeton_curve",
    "vertex_normals",
    "base_triangles",
    "orientation_agreement",
]


class GroundTruthMeasures(NamedTuple):
    """Ground-truth errors of one map (normalised units; divide by r for Table 1's units).

    Attributes:
      d_ground: Eq. (3), mean over scored sources of d(true image of s_i, matched t_j).
      v_ground: ``[n]`` Eq. (4) per source (0 where not scored).
      v_ground_max: v_ground*, the worst match.
      floor: mean over the same sources of the distance from the true image to the NEAREST target base.
      n_scored: sources scored: matched, real, and with a true image.
    """

    d_ground: jax.Array
    v_ground: jax.Array
    v_ground_max: jax.Array
    floor: jax.Array
    n_scored: jax.Array


@jax.jit
def ground_truth_measures(G: jax.Array, perm: jax.Array, scored: jax.Array | None = None,
                          mask_tgt: jax.Array | None = None) -> GroundTruthMeasures:
    """D_ground, v_ground*, and the floor of a map (Eq. 3-4).

    Args:
      G: ``[n, m]`` normalised target geodesic distance from the true image of source base i to target base j.
      perm: ``[n]`` matched target base per source, -1 for none.
      scored: ``[n]`` bool, sources that have a true image (and are not padding); default all.
      mask_tgt: ``[m]`` bool, real target bases.

    Returns:
      `GroundTruthMeasures`. The floor never exceeds D_ground: each matched distance is at least the nearest one.
    """
    n, m = G.shape
    sc = jnp.ones(n, bool) if scored is None else scored
    mt = jnp.ones(m, bool) if mask_tgt is None else mask_tgt
    w = sc & (perm >= 0)
    err = jnp.where(w, G[jnp.arange(n), jnp.maximum(perm, 0)], 0.0)
    nearest = jnp.min(jnp.where(mt[None, :], G, jnp.inf), axis=1)
    c = jnp.maximum(jnp.sum(w), 1).astype(G.dtype)
    return GroundTruthMeasures(
        d_ground=jnp.sum(err) / c,
        v_ground=err,
        v_ground_max=jnp.max(err),
        floor=jnp.sum(jnp.where(w, nearest, 0.0)) / c,
        n_scored=jnp.sum(w),
    )


@jax.jit
def oracle_perm(G: jax.Array, mask_tgt: jax.Array | None = None) -> jax.Array:
    """``[n]`` the ground-truth base map: each source base to the target base nearest its true image."""
    mt = jnp.ones(G.shape[1], bool) if mask_tgt is None else mask_tgt
    return jnp.argmin(jnp.where(mt[None, :], G, jnp.inf), axis=1).astype(jnp.int32)


def princeton_curve(errors, thresholds=None) -> tuple[np.ndarray, np.ndarray]:
    """The Princeton protocol (Kim et al. 2011): fraction of matches with error <= each threshold.

    Args:
      errors: ``[s]`` geodesic errors normalised by sqrt(target area).
      thresholds: ``[t]``, default 0, 0.01, ..., 0.25.

    Returns:
      ``(thresholds, fractions)``, the curve; non-decreasing, 1 once the threshold passes the largest error.
    """
    t = np.linspace(0.0, 0.25, 26) if thresholds is None else np.asarray(thresholds, dtype=np.float64)
    e = np.sort(np.asarray(errors, dtype=np.float64))
    if e.size == 0:
        return t, np.zeros_like(t)
    return t, np.searchsorted(e, t, side="right") / e.size


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``[nv, 3]`` area-weighted unit vertex normals, flipped for a closed mesh whose winding points inwards."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # 2 x area x unit normal
    N = np.zeros_like(V)
    for c in range(3):
        np.add.at(N, F[:, c], fn)
    volume = np.einsum("ij,ij->", V[F[:, 0]], fn) / 6.0  # signed volume (meaningful for closed meshes)
    N *= -1.0 if volume < 0 else 1.0
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)


def base_triangles(D: np.ndarray, cutoff: float) -> np.ndarray:
    """``[t, 3]`` triples (i < j < k) of bases that are pairwise within ``cutoff`` (mutual base neighbours)."""
    A = (np.asarray(D) <= cutoff) & ~np.eye(len(D), dtype=bool)
    out = []
    for i, j in zip(*np.nonzero(np.triu(A, 1)), strict=True):
        ks = np.flatnonzero(A[i] & A[j])
        ks = ks[ks > j]
        out.extend((i, j, k) for k in ks)
    return np.array(out, dtype=np.int64).reshape(-1, 3)


def _orientation(P, N, tri):
    a, b, c = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
    n = N[tri[:, 0]] + N[tri[:, 1]] + N[tri[:, 2]]
    return np.sign(np.einsum("ij,ij->i", np.cross(b - a, c - a), n))


def orientation_agreement(V_src, F_src, base_src, V_tgt, F_tgt, base_tgt, perm, D_src, cutoff) -> float:
    """Fraction of mutually neighbouring source base triples whose orientation the map preserves.

    Each triple's orientation is the sign of its triangle's normal against the mean surface normal of its three
    bases. A correct map keeps nearly all of them (the fraction is near 1); a whole-body left/right flip is an
    orientation-reversing isometry and reverses nearly all (near 0). Triples with an unmatched base or two bases on
    one target are skipped; returns NaN when no triple is left. Needs both meshes consistently wound.
    """
    perm = np.asarray(perm)
    tri = base_triangles(D_src, cutoff)
    if len(tri):
        img = perm[tri]
        ok = np.all(img >= 0, axis=1) & (img[:, 0] != img[:, 1]) & (img[:, 1] != img[:, 2]) & (img[:, 0] != img[:, 2])
        tri, img = tri[ok], img[ok]
    if len(tri) == 0:
        return float("nan")
    s_src = _orientation(np.asarray(V_src)[base_src], vertex_normals(V_src, F_src)[base_src], tri)
    s_tgt = _orientation(np.asarray(V_tgt)[base_tgt], vertex_normals(V_tgt, F_tgt)[base_tgt], img)
    keep = (s_src != 0) & (s_tgt != 0)
    return float(np.mean(s_src[keep] == s_tgt[keep])) if keep.any() else float("nan")
