"""Vertex-level refinement and the dense map: jitted kernels (JAX, one pair, static shapes) and the NumPy steps of
the tracked method that drive them.

A base-to-base map cannot beat the sampling floor (about 0.47r): each source base's true image lies somewhere between
the independently sampled target bases. Three kernels take a chosen hypothesis from matched bases to every vertex:

    refine_vertices   each matched image moves to the target VERTEX that best fits its distances to the other
                      matched images:  t_i <- argmin_{v near t_i} sum_j w_ij |d_T(v, t_j) - d_S(s_i, s_j)|
    trilaterate       every source vertex x gets the target vertex that best fits its distances to the landmarks
                      nearest it:      T(x) = argmin_{v near t_j0} sum_{j in N_k(x)} w_j(x) |d_T(v, t_j) - d_S(x, s_j)|
    zoomout_local     ZoomOut (Melzi et al. 2019) on Laplace-Beltrami bases, the pointwise search restricted to the
                      3D neighbourhood of each current image (linear in the vertex count, and the map stays near the
                      hypothesis it started from)

and `spectral_residual` / `local_rigidity` score a dense map without ground truth (the choice among hypotheses).
`exact_votes` / `exact_dense` snap a map onto an exact isometry (a relabelled copy). The NumPy side pads once
(`fine_landmarks`, `zoomout_inputs`) and runs the loops: `refine_images`, `dense_map`, `snap_exact`.
Every kernel is written for ONE pair; padded rows carry a mask or a prohibitive distance. Static arguments (candidate
counts, batch sizes, ZoomOut's schedule) and array shapes trigger recompilation: vertex counts are padded to
`vertex_bucket` so meshes of similar size share compiled code.
"""

from __future__ import annotations

import weakref
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from .._kernels import kernel, returned
from ..stages.batch import pad

__all__ = ["VERTEX_BUCKET", "vertex_bucket", "RefineResult", "anchor_weights", "refine_vertices", "trilaterate",
           "exact_votes", "exact_dense", "nearest_columns", "candidate_count", "target_neighborhoods",
           "mesh_neighborhoods",
           "zoomout_local", "functional_map", "map_of", "spectral_residual", "local_rigidity", "Landmarks",
           "fine_landmarks", "refine_images", "ZoomOutInputs", "zoomout_inputs", "widened", "trilaterated_map",
           "zoomout_map", "dense_map", "snap_exact"]

#: Vertex counts are padded to a multiple of this for the dense kernels (FAUST's 4998-5003 vertices share one size).
VERTEX_BUCKET = 512


def vertex_bucket(nv: int, step: int = VERTEX_BUCKET) -> int:
    """``nv`` rounded up to a multiple of ``step``."""
    return int(-(-nv // step) * step)


@returned
class RefineResult(NamedTuple):
    """Output of `refine_vertices`.

    Attributes:
      img: ``[n]`` int32 new target vertex of each point (unchanged where masked out).
      cost: ``[n]`` weighted mean |d_T - d_S| residual at the new image (normalised distances).
      cost_old: ``[n]`` the same at the old image.
    """

    img: jax.Array
    cost: jax.Array
    cost_old: jax.Array


def to_device(a, dtype=None) -> jax.Array:
    """A NumPy array on JAX's default device in ``dtype`` (default: its own), canonical for JAX's config (float32 and
    int32 unless x64 is on). ``jnp.asarray`` traces and compiles a conversion for every new shape (20-35 ms each in a
    new process) and copies through it (1.1 ms for a [128, 5120] float32 array against 0.3 ms here)."""
    a = np.asarray(a)
    return jax.device_put(np.asarray(a, dtype=jax.dtypes.canonicalize_dtype(a.dtype if dtype is None else dtype)))


@kernel
def anchor_weights(D_S: jax.Array, mask: jax.Array, scale: float | jax.Array | None = None) -> jax.Array:
    """``[n, n]`` anchor weights: zero on the diagonal and for masked points; ``exp(-d_S / scale)`` if ``scale`` is
    given (nearer anchors count more: long geodesics carry more non-isometry and Dijkstra error), else uniform."""
    n = D_S.shape[0]
    w = (mask[:, None] & mask[None, :] & ~jnp.eye(n, dtype=bool)).astype(D_S.dtype)
    if scale is not None:
        w = w * jnp.exp(-D_S / scale)
    return w


@kernel(static_argnames=("n_cand", "batch"))
def refine_vertices(rows_T: jax.Array, D_S: jax.Array, W: jax.Array, mask: jax.Array, nearest: jax.Array | None = None,
                    *, n_cand: int = 512, batch: int = 16) -> RefineResult:
    """One Jacobi round of vertex-level refinement (all images move at once, from the same rows; the caller
    recomputes Dijkstra rows from the moved images between rounds).

    Args:
      rows_T: ``[n, V]`` normalised target distances from the current image of point j to every target vertex
        (row j is the current image's own Dijkstra row, so its zero is the current image; padded columns large).
      D_S: ``[n, n]`` normalised source distances between the source points.
      W: ``[n, n]`` anchor weights (`anchor_weights`; row i: how much anchor j counts for point i).
      mask: ``[n]`` bool, real matched points.
      nearest: optional ``[n, n_cand]`` int32, each row's ``n_cand`` smallest columns, nearest first
        (`nearest_columns`, on the host); None: ``jax.lax.top_k`` here (on a CPU 2.5x slower than NumPy's).
      n_cand: candidates per point: the target vertices nearest its current image (static).
      batch: points evaluated at once inside ``lax.map`` (static; bounds memory to batch x n_cand x n floats).

    Returns:
      `RefineResult`. The current image is always a candidate, so for fixed anchors the residual never increases.
    """
    n, V = rows_T.shape
    k = min(n_cand, V)
    cand = jax.lax.top_k(-rows_T, k)[1] if nearest is None else nearest  # [n, k] nearest vertices to each image
    # The current image first, whatever top_k does with ties at distance 0 (coincident vertices).
    cur = jnp.argmin(rows_T, axis=1)
    cand = jnp.concatenate([cur[:, None], cand[:, :-1]], axis=1)
    wsum = jnp.maximum(jnp.sum(W, axis=1), 1e-30)
    by_vertex = rows_T.T  # [V, n]: a candidate's distances to every image are one contiguous row

    def one(i):
        R = by_vertex[cand[i]]  # [k, n_j]: d_T(candidate, t_j)
        c = jnp.sum(W[i][None, :] * jnp.abs(R - D_S[i][None, :]), axis=1) / wsum[i]  # [k]
        b = jnp.argmin(c)  # the first minimum: the current image wins ties
        return cand[i, b], c[b], c[0]

    img, cost, cost_old = jax.lax.map(one, jnp.arange(n), batch_size=min(batch, n))
    img = jnp.where(mask, img, cur)
    return RefineResult(img.astype(jnp.int32), jnp.where(mask, cost, 0.0), jnp.where(mask, cost_old, 0.0))


@kernel(static_argnames=("k", "n_cand", "batch"))
def trilaterate(S: jax.Array, T: jax.Array, lm_mask: jax.Array, D_lm: jax.Array, nearest: jax.Array | None = None, *,
                k: int = 12, n_cand: int = 256, eps: float | jax.Array = 0.02,
                batch: int = 128) -> tuple[jax.Array, jax.Array]:
    """Local trilateration of every source vertex from matched landmarks (s_j -> t_j).

    Vertex x is placed from the k landmarks nearest its geodesically nearest landmark j0 (taken per landmark, so the
    ``[k, n_cand]`` block of target distances is gathered once per landmark), weighted 1 / (d_S(x, s_j) + eps) (near
    landmarks carry the least non-isometry), over the ``n_cand`` target vertices nearest t_j0.

    Args:
      S: ``[n, Vs]`` normalised source distances from each landmark s_j to every source vertex.
      T: ``[n, Vt]`` normalised target distances from each landmark's image t_j to every target vertex.
      lm_mask: ``[n]`` bool, real landmarks (padding rows are never chosen).
      D_lm: ``[n, n]`` normalised source distances between the landmarks.
      nearest: optional ``[n, n_cand]`` int32, the target vertices nearest each image, nearest first
        (`nearest_columns` of ``T``); None: ``jax.lax.top_k`` here.
      k: landmarks per vertex (static); n_cand: candidate target vertices per vertex (static).
      eps: the weights' offset (normalised distance).
      batch: source vertices per ``lax.map`` step (static).

    Returns:
      ``(img [Vs] int32, cost [Vs])``: the target vertex of every source vertex and its weighted mean residual.
    """
    n, Vs = S.shape
    kk, kc = min(k, n), min(n_cand, T.shape[1])
    big = jnp.asarray(1e6, S.dtype)
    Sm = jnp.where(lm_mask[:, None], S, big)
    cand_of = jax.lax.top_k(-T, kc)[1] if nearest is None else nearest  # [n, kc] target vertices nearest each image
    L = jnp.where(lm_mask[:, None] & lm_mask[None, :], D_lm, big)
    _, nbl = jax.lax.top_k(-L, kk)  # [n, kk] nearest landmarks of each landmark (by source distance)
    R_all = T[nbl[:, :, None], cand_of[:, None, :]]  # [n, kk, kc]
    j0 = jnp.argmin(Sm, axis=0)  # [Vs] nearest landmark of every source vertex

    def one(args):
        j, x = args
        d_x = Sm[nbl[j], x]  # [kk]
        w = jnp.where(d_x < big, 1.0 / (d_x + eps), 0.0)
        c = jnp.sum(w[:, None] * jnp.abs(R_all[j] - d_x[:, None]), axis=0) / jnp.maximum(jnp.sum(w), 1e-30)
        b = jnp.argmin(c)
        return cand_of[j, b], c[b]

    img, cost = jax.lax.map(one, (j0, jnp.arange(Vs)), batch_size=min(batch, Vs))
    return img.astype(jnp.int32), cost


@kernel(static_argnames=("batch",))
def exact_votes(rows_T: jax.Array, D_S: jax.Array, mask: jax.Array, tol: float | jax.Array, *,
                batch: int = 8) -> tuple[jax.Array, jax.Array, jax.Array]:
    """For each matched point i, the target vertex whose distances to the other points' images agree EXACTLY (within
    ``tol``) with the source distances for the most points: the votes are #{j: |d_T(v, t_j) - d_S(s_i, s_j)| < tol}.

    On an exact isometry (a shape against a relabelled, moved copy of itself) the true image of s_i collects a vote
    from every correctly placed point, so a minority of wrong points cannot stop it; on a non-isometric pair almost no
    distance agrees to ``tol`` and the votes stay near 0.

    Args:
      rows_T: ``[n, V]`` normalised target rows from the current images (padded columns large).
      D_S: ``[n, n]`` normalised source distances; mask: ``[n]`` real points.
      tol: agreement tolerance (normalised distance).

    Returns:
      ``(best [n] int32, votes [n], votes_current [n])``: the best vertex, its votes, and the current image's.
    """
    n, V = rows_T.shape
    valid = mask[None, :] & mask[:, None] & ~jnp.eye(n, dtype=bool)
    cur = jnp.argmin(rows_T, axis=1)

    def one(i):
        agree = (jnp.abs(rows_T - D_S[i][:, None]) < tol) & valid[i][:, None]  # [n, V]
        votes = jnp.sum(agree, axis=0)
        b = jnp.argmax(votes)
        return b, votes[b], votes[cur[i]]

    best, votes, now = jax.lax.map(one, jnp.arange(n), batch_size=min(batch, n))
    return best.astype(jnp.int32), votes, now


@kernel(static_argnames=("k", "n_cand", "batch"))
def exact_dense(S: jax.Array, T: jax.Array, lm_mask: jax.Array, D_lm: jax.Array, img: jax.Array, *, k: int = 12,
                n_cand: int = 256, tol: float | jax.Array = 1e-5, quorum: float = 0.75,
                batch: int = 256) -> jax.Array:
    """Snap a dense map to exact fits: each source vertex moves to the candidate (near its nearest landmark's image,
    as in `trilaterate`) whose distances to its k nearest landmarks' images agree within ``tol`` with its own for at
    least ``quorum`` of them, and for more of them than at its current image. Where no candidate agrees exactly (any
    pair that is not an exact isometry) the map is unchanged.

    Returns:
      ``[Vs]`` int32 map.
    """
    n, Vs = S.shape
    kk, kc = min(k, n), min(n_cand, T.shape[1])
    big = jnp.asarray(1e6, S.dtype)
    Sm = jnp.where(lm_mask[:, None], S, big)
    _, cand_of = jax.lax.top_k(-T, kc)
    L = jnp.where(lm_mask[:, None] & lm_mask[None, :], D_lm, big)
    _, nbl = jax.lax.top_k(-L, kk)
    j0 = jnp.argmin(Sm, axis=0)

    def one(args):
        j, x, cur = args
        lms = nbl[j]
        d_x = Sm[lms, x]
        ok = d_x < big
        c = jnp.concatenate([cur[None], cand_of[j]])
        agree = (jnp.abs(T[lms[:, None], c[None, :]] - d_x[:, None]) < tol) & ok[:, None]
        votes = jnp.sum(agree, axis=0)
        b = jnp.argmax(votes)
        accept = (votes[b] >= quorum * jnp.sum(ok)) & (votes[b] > votes[0])
        return jnp.where(accept, c[b], cur)

    return jax.lax.map(one, (j0, jnp.arange(Vs), img), batch_size=min(batch, Vs)).astype(jnp.int32)


def nearest_columns(rows: np.ndarray, k: int, n_real: int | None = None) -> np.ndarray:
    """``[P, min(k, V)]`` int32: the columns of each row's ``k`` smallest entries, smallest first (ties by column), as
    ``jax.lax.top_k(-rows, k)`` orders them; which of the entries tied with the k-th smallest are taken may differ.
    NumPy's partition, then a sort of the ``k`` taken: on a [128, 5120] float32 block with k = 512, 7 ms against
    XLA's top_k's 19 ms on this project's 2-core CPU. Rows from ``n_real`` on (padding) get columns 0..k-1."""
    rows = np.asarray(rows)
    P, V = rows.shape
    k = min(k, V)
    n = P if n_real is None else min(n_real, P)
    out = np.broadcast_to(np.arange(k, dtype=np.int32), (P, k)).copy()
    if n:
        real = rows[:n]
        idx = np.sort(np.argpartition(real, k - 1, axis=1)[:, :k] if k < V else
                      np.broadcast_to(np.arange(V), (n, V)), axis=1)
        order = np.argsort(np.take_along_axis(real, idx, 1), axis=1, kind="stable")
        out[:n] = np.take_along_axis(idx, order, 1)
    return out


def candidate_count(S_rows: np.ndarray, radius: float, n_vertices_tgt: int, n_vertices_src: int,
                    factor: float = 1.5) -> int:
    """A static candidate count for `trilaterate`: the most source vertices within ``factor * radius`` of a
    landmark, scaled to the target's vertex count, rounded up to a power of two (pairs of similar size share a
    kernel)."""
    cnt = int((S_rows <= factor * radius).sum(axis=1).max())
    cnt = int(np.ceil(cnt * n_vertices_tgt / max(n_vertices_src, 1)))
    return int(min(2 ** int(np.ceil(np.log2(max(cnt, 16)))), n_vertices_tgt))


def target_neighborhoods(V_tgt: np.ndarray, n_nb: int) -> np.ndarray:
    """``[Vt, n_nb]`` int32: each target vertex's ``n_nb`` nearest vertices in 3D (itself first)."""
    _, idx = cKDTree(V_tgt).query(V_tgt, k=min(n_nb, len(V_tgt)), workers=-1)
    return np.asarray(idx, dtype=np.int32).reshape(len(V_tgt), -1)


_NEIGHBORHOODS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # Mesh -> {n_nb: neighbourhoods}


def mesh_neighborhoods(mesh, n_nb: int) -> np.ndarray:
    """`target_neighborhoods` of a `Mesh`'s vertices, computed once per mesh and ``n_nb`` (read-only). Where a larger
    size was computed first, its first ``n_nb`` columns (the nearest, in order: one 3D query serves both sizes)."""
    try:
        memo = _NEIGHBORHOODS.setdefault(mesh, {})
    except TypeError:
        memo = {}
    if n_nb not in memo:
        larger = [m for m in memo if m > n_nb]
        nb = np.ascontiguousarray(memo[min(larger)][:, :n_nb]) if larger else target_neighborhoods(mesh.vertices,
                                                                                                   n_nb)
        nb.setflags(write=False)
        memo[n_nb] = nb
    return memo[n_nb]


def functional_map(phi_s: jax.Array, mass_s: jax.Array, phi_t: jax.Array, img: jax.Array, k: int) -> jax.Array:
    """``[k, k]`` C = Phi_S^T M_S Phi_T[img] (first k basis functions; mass-orthonormal bases)."""
    return (phi_s[:, :k] * mass_s[:, None]).T @ phi_t[img, :k]


#: `functional_map`, jitted (``k`` static): the functional map of a dense map that did not come out of ZoomOut.
map_of = kernel(functional_map, static_argnames=("k",))


def _lstsq_map(A: jax.Array, B: jax.Array, active=None, k=None, G=None) -> jax.Array:
    """``[w, w]`` least-squares C with A C ~ B, by the normal equations with a small ridge (A is tall).

    With ``active`` (``[w]`` 1 for the first ``k`` columns, 0 after; A and B zero past k) the fit is that of the first
    k columns, zero elsewhere: the inactive block of the normal matrix is the identity. ``G``: A^T A if known (ZoomOut
    computes it once for the iterations that share A's columns, masking it: the same numbers as A^T A of the masked A).
    """
    G = A.T @ A if G is None else G
    if active is None:
        return jnp.linalg.solve(G + 1e-8 * jnp.trace(G) / G.shape[0] * jnp.eye(G.shape[0], dtype=G.dtype), A.T @ B)
    return jnp.linalg.solve(G + jnp.diag(1e-8 * jnp.trace(G) / k * active + (1 - active)), A.T @ B)


def _search(q: jax.Array, emb_t: jax.Array, cand: jax.Array, batch: int) -> jax.Array:
    """For each source row q_x, the candidate y in cand[x] minimising ||q_x - emb_t[y]|| (emb_t = Phi_T C^T carries
    the target's diracs to the source basis, pyFM's convention).

    ||q_x - e_y||^2 = ||e_y||^2 - 2 q_x . e_y + ||q_x||^2, and the last term is the same for every candidate of x, so
    the candidates are ranked by the first two: one matrix-vector product per vertex instead of a difference and a
    sum of squares. The gathers promise in-bounds indices (neighbourhoods and maps hold target vertices): XLA then
    skips clamping every gathered row. Together 1.2-2.5x faster than the plain form on a FAUST 5K pair, the same maps
    (``.scratch`` A/B of the whole `zoomout_local`; the choice among near-equal candidates can differ by rounding)."""
    sq = jnp.sum(emb_t * emb_t, axis=1)

    def one(args):
        qx, cx = args
        d = sq.at[cx].get(mode="promise_in_bounds") - 2.0 * (emb_t.at[cx].get(mode="promise_in_bounds") @ qx)
        return cx[jnp.argmin(d)]

    return jax.lax.map(one, (q, cand), batch_size=batch)


#: ZoomOut's iterations are traced once per group of spectral sizes k within a width of this many basis functions
#: (the iterations of a group: one `lax.fori_loop` at the group's width, the columns past k masked; the same maps).
#: On a FAUST 5K pair (benchmarks/bench_zoomout.py) the 15 unrolled iterations of the default schedule took 11.1 s
#: to trace and compile and groups of 16 take 4.1 s, running 1.01-1.08x as long; wider groups compile faster and run
#: slower (one loop at k_final: 1.3 s, 1.40x).
ZOOMOUT_WIDTH = 16


@kernel(static_argnames=("k_init", "k_final", "step", "batch"))
def zoomout_local(phi_s, mass_s, phi_t, nbrs, img0, sub, nearest_sub=None, *, k_init: int = 10, k_final: int = 80,
                  step: int = 5, batch: int = 64):
    """ZoomOut with the pointwise search restricted to the neighbourhood of each current image.

    During the iterations only the ``sub`` source vertices are searched and the functional map is their least-squares
    fit (as pyFM does with a subsample); at the end every vertex is searched once at ``k_final``. With
    ``nearest_sub``, a vertex outside the subsample is searched there around the image its nearest subsampled vertex
    has reached (the iterations carried that one along; its own image is still the initial map's), else around its
    own initial image.

    Args:
      phi_s: ``[Vs, K]`` source eigenvectors; mass_s: ``[Vs]`` lumped areas (unit-area mesh; zero on padding).
      phi_t: ``[Vt, K]`` target eigenvectors (K >= k_final).
      nbrs: ``[Vt, n_nb]`` int32 target neighbourhoods (`target_neighborhoods`).
      img0: ``[Vs]`` int32 initial map; sub: ``[s]`` int32 source vertices searched during the iterations.
      nearest_sub: optional ``[Vs]`` int32, for every source vertex the position in ``sub`` of its nearest
        subsampled vertex (a subsampled vertex: its own; -1: none, its own image then); `zoomout_inputs` finds them
        geodesically.
      k_init, k_final, step: the spectral upsampling schedule (static).
      batch: source vertices searched per ``lax.map`` step (static). Small batches keep the gathered
        ``[batch, n_nb, k]`` block in cache: on a FAUST 5K pair batch 64 ran in 191 ms and 512 in 343 ms, the same
        map (``.scratch``-style sweep recorded in benchmarks/bench_zoomout.py's docstring).

    Returns:
      ``(img [Vs] int32, C [k_final, k_final])``: the refined map and its final functional map.
    """
    groups: dict[int, list[int]] = {}  # width -> the k of its iterations (increasing)
    for k in range(k_init, k_final + 1, step):
        groups.setdefault(min(-(-k // ZOOMOUT_WIDTH) * ZOOMOUT_WIDTH, k_final), []).append(k)
    img_sub = img0[sub]
    for width, ks in groups.items():
        A, Pt = phi_s[sub, :width], phi_t[:, :width]
        cols = jnp.arange(width)
        G = A.T @ A  # the iterations' normal matrices are its masked blocks

        def iteration(i, img_sub, A=A, Pt=Pt, G=G, cols=cols, k0=ks[0]):
            k = k0 + i * step
            m = (cols < k).astype(A.dtype)  # the first k basis functions; the rest zero in A, B and C
            Am = A * m
            C = _lstsq_map(Am, Pt[img_sub] * m, active=m, k=k, G=G * (m[:, None] * m[None, :]))
            return _search(Am, Pt @ C.T, nbrs[img_sub], batch)

        img_sub = jax.lax.fori_loop(0, len(ks), iteration, img_sub)
    C = _lstsq_map(phi_s[sub, :k_final], phi_t[img_sub, :k_final])
    img = img0.at[sub].set(img_sub)
    if nearest_sub is not None:  # each vertex's search centred where its nearest subsampled vertex has gone
        img = jnp.where(nearest_sub >= 0, img_sub[jnp.maximum(nearest_sub, 0)], img)
    img = _search(phi_s[:, :k_final], phi_t[:, :k_final] @ C.T, nbrs[img], batch)
    return img.astype(jnp.int32), functional_map(phi_s, mass_s, phi_t, img, k_final)


@kernel(static_argnames=("k",))
def spectral_residual(phi_s, mass_s, phi_t, img, *, k: int) -> jax.Array:
    """How isometric a dense map looks at spectral scale k: the mass-weighted mean over source vertices of
    ||Phi_S[x] C - Phi_T[img x]||^2 / k with C the map's own functional map (the ZoomOut energy)."""
    C = functional_map(phi_s, mass_s, phi_t, img, k)
    r = jnp.sum((phi_s[:, :k] @ C - phi_t[img, :k]) ** 2, axis=1)
    return jnp.sum(mass_s * r) / jnp.sum(mass_s) / k


def local_rigidity(P: np.ndarray, Q: np.ndarray, nbr_mask: np.ndarray) -> np.ndarray:
    """``[n]`` RMS residual of the best rotation + translation (no reflection) taking each neighbourhood of points
    ``P`` ``[s, 3]`` onto their images ``Q`` ``[s, 3]``; ``nbr_mask`` ``[n, s]`` says which points form neighbourhood
    i. Articulated shapes move nearly rigidly piece by piece, so a correct map has small residuals everywhere; one that
    swaps front and back (an orientation-keeping confusion) does not, where the shape is not symmetric."""
    w = nbr_mask.astype(np.float64)
    cnt = np.maximum(w.sum(1), 1.0)
    mp, mq = (w @ P) / cnt[:, None], (w @ Q) / cnt[:, None]
    # sum_s w_ns P_sa Q_sb as one matrix product with the [s, 9] outer products (a three-operand einsum loops in C
    # without BLAS: 9.5 ms against 0.4 ms for 110 neighbourhoods of 1000 probes)
    H = (w @ (P[:, :, None] * Q[:, None, :]).reshape(len(P), 9)).reshape(-1, 3, 3) \
        - cnt[:, None, None] * mp[:, :, None] * mq[:, None, :]
    pp = w @ np.sum(P * P, 1) - cnt * np.sum(mp * mp, 1)
    qq = w @ np.sum(Q * Q, 1) - cnt * np.sum(mq * mq, 1)
    U, S, Vt = np.linalg.svd(H)
    S = S.copy()
    S[:, -1] *= np.sign(np.linalg.det(U @ Vt))
    return np.sqrt(np.maximum(pp + qq - 2.0 * S.sum(1), 0.0) / cnt)


# ---------------------------------------------------------------------------------------------------------------------
# The NumPy side: inputs padded once, the loops around the kernels


class Landmarks(NamedTuple):
    """The fine source bases as the dense stage's landmarks, padded once.

    Attributes:
      base_idx: ``[n]`` the fine source bases (loaded-mesh vertices).
      rows: ``[n, nv]`` float64 normalised distances from each to every source vertex.
      rows_padded: ``[P, Vs]`` the same padded (JAX's default float; far, 10, outside the real block).
      D: ``[P, P]`` their normalised distances (the fine level's padded ``D_src``); mask: ``[P]`` real landmarks.
      n_tgt: target vertex count; size_tgt: its padded count (`vertex_bucket`).
    """

    base_idx: np.ndarray
    rows: np.ndarray
    rows_padded: jax.Array
    D: jax.Array
    mask: np.ndarray
    n_tgt: int
    size_tgt: int

    @property
    def n(self) -> int:
        return len(self.base_idx)

    @property
    def size(self) -> int:
        return int(self.D.shape[0])

    def target_rows(self, geo_tgt, images) -> jax.Array:
        """``[P, Vt_padded]`` normalised target rows from ``images`` (``[n]`` vertices; padding far, 1e3)."""
        return to_device(self._padded_rows(geo_tgt, images))

    def target_rows_nearest(self, geo_tgt, images, n_nearest: int) -> tuple[jax.Array, jax.Array]:
        """`target_rows`, and ``[P, n_nearest]`` the target vertices nearest each image, nearest first
        (`nearest_columns`, found on the host before the rows go to the device)."""
        rows = self._padded_rows(geo_tgt, images)
        return to_device(rows), to_device(nearest_columns(rows, n_nearest, self.n))

    def trilateration_rows(self, geo_tgt, images, matched, *, k: int, n_cand: int) -> tuple[jax.Array, jax.Array]:
        """What `trilaterate` reads of `target_rows_nearest`, at a fraction of its Dijkstra cost; the same outputs.

        `trilaterate` places a vertex near landmark j from the target distances between the images of j's ``k``
        nearest landmarks and the ``n_cand`` target vertices nearest t_j: local entries. Each row is computed cut off
        (`MeshGeodesics.rows_within`) at 1.25 x (its source distance to a landmark it serves + the source radius
        holding that landmark's candidates) + 0.02; every entry the kernel reads is then checked, and a row missing
        one is computed in full. What reaches the kernel is what the full rows give it (which of several target
        vertices tied at exactly the ``n_cand``-th distance are candidates may differ, as `nearest_columns` says).

        Returns:
          ``(rows [P, Vt_padded], nearest [P, n_cand])`` as `target_rows_nearest` (entries past a row's cutoff: inf).
        """
        n, m = self.n, np.asarray(matched, dtype=bool)[: self.n]
        images = np.asarray(images, dtype=np.int64)
        kk, kc = min(k, n), min(n_cand, self.n_tgt)
        if m.sum() < kk or n_cand > self.n_tgt:  # trilaterate would read unmatched rows, or padding columns
            return self.target_rows_nearest(geo_tgt, images, n_cand)
        L = np.where(m[:, None] & m[None, :], np.asarray(self.D)[:n, :n], np.inf)
        nbl = np.argsort(L, axis=1, kind="stable")[:, :kk]  # as top_k(-L) orders them: ties by index
        # each landmark's candidates lie about as far from its image as this many source vertices from it
        n_src = self.rows.shape[1]
        q = min(n_src - 1, int(np.ceil(kc * n_src / self.n_tgt)))
        reach = np.partition(self.rows, q, axis=1)[:, q]
        need = np.zeros(n)
        js = np.flatnonzero(m)
        np.maximum.at(need, nbl[js].ravel(), (np.take_along_axis(L[js], nbl[js], 1) + reach[js, None]).ravel())
        limit = np.where(m, 1.25 * need + 0.02, 0.0) * geo_tgt.diameter
        # in the kernel's float, as `target_rows_nearest` ranks them
        rows = (geo_tgt.rows_within(images, limit) / geo_tgt.diameter).astype(self.D.dtype)
        for _ in range(2):
            nearest = nearest_columns(rows, kc)
            read = rows[nbl[js][:, :, None], nearest[js][:, None, :]]  # [j, kk, kc]: every entry trilaterate uses
            short = np.isinf(rows[js[:, None], nearest[js]]).any(1)  # fewer than kc vertices within the cutoff
            bad = np.zeros(n, dtype=bool)
            bad[js[short]] = True
            bad[np.unique(nbl[js][np.isinf(read).any(2)])] = True
            if not bad.any():
                break
            rows[bad] = geo_tgt.normalized_rows(images[bad])
        out = np.broadcast_to(np.arange(kc, dtype=np.int32), (self.size, kc)).copy()  # padding rows as
        out[:n] = nearest  # `nearest_columns` gives them
        return to_device(pad(rows, (self.size, self.size_tgt), self.D.dtype, 1e3)), to_device(out)

    def _padded_rows(self, geo_tgt, images) -> np.ndarray:
        return pad(geo_tgt.normalized_rows(images), (self.size, self.size_tgt), self.D.dtype, 1e3)


def fine_landmarks(geo_src, geo_tgt, fine) -> Landmarks:
    """The `Landmarks` of a fine `isojax.tracked.hypotheses.Level` (Dijkstra rows from its source bases)."""
    dt = fine.pair.D_src.dtype
    rows = geo_src.normalized_rows(fine.b_src.base_idx)
    padded = to_device(pad(rows, (fine.pair.size, vertex_bucket(geo_src.n_vertices)), dt, 10.0))
    return Landmarks(fine.b_src.base_idx, rows, padded, jnp.asarray(fine.pair.D_src), np.asarray(fine.pair.mask_src),
                     geo_tgt.n_vertices, vertex_bucket(geo_tgt.n_vertices))


def refine_images(geo_tgt, lm: Landmarks, images: np.ndarray, matched: np.ndarray, *, rounds: int,
                  scale: float, n_cand: int = 512) -> np.ndarray:
    """Up to ``rounds`` rounds of `refine_vertices` (each with fresh Dijkstra rows from the moved images) of the
    landmarks' ``[n]`` target vertices ``images``; ``matched``: ``[P]`` which landmarks have an image; ``n_cand``:
    `refine_vertices`' candidates. Stops early when a round moves nothing. Returns the refined ``[n]`` images."""
    ok = to_device(matched)
    W = anchor_weights(lm.D, ok, scale)
    img = np.asarray(images, dtype=np.int64)
    for _ in range(rounds):
        rows, nearest = lm.target_rows_nearest(geo_tgt, img, n_cand)
        new = np.asarray(refine_vertices(rows, lm.D, W, ok, nearest, n_cand=n_cand).img, np.int64)[: lm.n]
        moved = np.where(matched[: lm.n], new, img)
        if np.array_equal(moved, img):
            break
        img = moved
    return img


class ZoomOutInputs(NamedTuple):
    """What `zoomout_local` needs of a pair besides the initial map, padded once (JAX's default float).

    Attributes:
      phi_src, mass_src, phi_tgt: padded eigenvectors and lumped areas (`isojax.geometry.laplacian.Spectrum`).
      neighbors: ``[Vt_padded, n_nb]`` target neighbourhoods (`target_neighborhoods`).
      subsample: the source vertices searched during the iterations (a static length; repeats are harmless).
      nearest_sub: ``[Vs_padded]`` int32, each source vertex's geodesically nearest subsampled vertex (its position in
        ``subsample``; -1 for padding and unreachable vertices), or None: `zoomout_local`'s final search then
        starts every vertex outside the subsample from its own initial image.
    """

    phi_src: jax.Array
    mass_src: jax.Array
    phi_tgt: jax.Array
    neighbors: jax.Array
    subsample: jax.Array
    nearest_sub: jax.Array | None = None


def zoomout_inputs(spec_src, spec_tgt, mesh_tgt, *, n_neighbors: int, n_subsample: int, seed: int,
                   dtype, geo_src=None) -> ZoomOutInputs:
    """`ZoomOutInputs` of two spectra: the target mesh's 3D neighbourhoods, a seeded subsample of source vertices,
    and with ``geo_src`` (the source's `isojax.geometry.geodesics.MeshGeodesics`) each source vertex's
    geodesically nearest subsampled vertex (one multi-source Dijkstra; none when every vertex is subsampled)."""
    nv, nvt = len(spec_src.mass), len(spec_tgt.mass)
    Vs, Vt = vertex_bucket(nv), vertex_bucket(nvt)
    rng = np.random.default_rng(seed)
    sub = np.arange(nv) if n_subsample >= nv else np.sort(rng.choice(nv, n_subsample, replace=False))
    near = None
    if geo_src is not None and len(sub) < nv:
        which, _ = geo_src.nearest(sub)  # -1 where no subsampled vertex is reachable
        near = to_device(pad(which.astype(np.int32), (Vs,), fill=-1))
    return ZoomOutInputs(
        phi_src=to_device(pad(spec_src.evecs, (Vs, spec_src.evecs.shape[1]), dtype)),
        mass_src=to_device(pad(spec_src.mass, (Vs,), dtype)),
        phi_tgt=to_device(pad(spec_tgt.evecs, (Vt, spec_tgt.evecs.shape[1]), dtype)),
        neighbors=_device_neighborhoods(mesh_tgt, n_neighbors, Vt),
        subsample=to_device(pad(sub, (min(n_subsample, Vs),), fill=int(sub[0]))), nearest_sub=near)


def widened(zo: ZoomOutInputs, mesh_tgt, n_neighbors: int) -> ZoomOutInputs:
    """``zo`` with the target mesh's ``n_neighbors``-vertex neighbourhoods (`mesh_neighborhoods`), padded alike."""
    return zo._replace(neighbors=_device_neighborhoods(mesh_tgt, n_neighbors, zo.phi_tgt.shape[0]))


def _device_neighborhoods(mesh_tgt, n_neighbors: int, n_rows: int) -> jax.Array:
    """`mesh_neighborhoods` padded to ``n_rows`` rows, on the device."""
    nb = mesh_neighborhoods(mesh_tgt, n_neighbors)
    return to_device(pad(nb, (n_rows, nb.shape[1])))


def trilaterated_map(lm: Landmarks, geo_tgt, images: np.ndarray, matched: np.ndarray, *, k: int, n_cand: int,
                     eps: float) -> jax.Array:
    """A dense map from matched landmarks by `trilaterate`: ``[Vs_padded]`` int32 (padding rows: whatever
    `trilaterate` gives them).

    Args:
      lm: the landmarks; geo_tgt: the target's geodesics; images: ``[n]`` the landmarks' target vertices (their
        rows: `Landmarks.target_rows_nearest`); matched: ``[P]`` which landmarks have an image; k, n_cand, eps: as
        `trilaterate`.
    """
    rows, nearest = lm.trilateration_rows(geo_tgt, images, matched, k=k, n_cand=n_cand)
    return trilaterate(lm.rows_padded, rows, to_device(matched), lm.D, nearest, k=k, n_cand=n_cand, eps=eps)[0]


def zoomout_map(img0: jax.Array, zo: ZoomOutInputs, schedule: tuple[int, int, int],
                n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """`zoomout_local` from a padded map ``img0`` (`trilaterated_map`) with ZoomOut's ``schedule``
    (k_init, k_final, step).

    Returns:
      ``(dense [n_vertices] int64, C [k_final, k_final] float64)``: the map and its functional map.
    """
    img, C = zoomout_local(zo.phi_src, zo.mass_src, zo.phi_tgt, zo.neighbors, img0, zo.subsample, zo.nearest_sub,
                           k_init=schedule[0], k_final=schedule[1], step=schedule[2])
    return np.asarray(img, dtype=np.int64)[:n_vertices], np.asarray(C, dtype=np.float64)


def dense_map(lm: Landmarks, geo_tgt, images: np.ndarray, matched: np.ndarray, zo: ZoomOutInputs, *, k: int,
              n_cand: int, eps: float, schedule: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A dense map from matched landmarks: `trilaterated_map`, then `zoomout_map` (ZoomOut near each image).

    Returns:
      ``(dense [nv] int64, C [k_final, k_final] float64)``: the map and its functional map.
    """
    img0 = trilaterated_map(lm, geo_tgt, images, matched, k=k, n_cand=n_cand, eps=eps)
    return zoomout_map(img0, zo, schedule, lm.rows.shape[1])


def snap_exact(geo_tgt, dense: np.ndarray, lm: Landmarks, *, k: int, n_cand: int,
               tol: float) -> tuple[np.ndarray, bool]:
    """A dense map snapped to an exact isometry where the pair is one.

    When at least a quarter of the landmarks' image distances agree with the source's to ``tol`` (after a probe of 16
    landmarks agreeing on at least 5%), the landmarks' images are moved by `exact_votes` (a majority of exactly placed
    points outvotes a wrongly placed limb) and every vertex by `exact_dense`. On any other pair nothing agrees that
    closely and the map is returned unchanged, at the cost of the probe's 16 Dijkstra rows.

    Returns:
      ``(map, snapped)``: the map, and whether the pair was found to be an exact isometry (and the map snapped).
    """
    img = dense[lm.base_idx]
    n = lm.n
    m = lm.mask[:n]
    D = np.asarray(lm.D)[:n, :n]
    # A probe first: the rows of 16 landmarks' images. A pair that is no exact isometry agrees nowhere (about 0%
    # of the distances, where an exact one agrees on most), so below 5% the other rows (0.25 s of a 16K pair)
    # are not computed; at or above it the test below decides, as without the probe.
    probe = np.flatnonzero(m)[:16]
    if len(probe) >= 4:
        agree = np.abs(geo_tgt.normalized_rows(img[probe])[:, img] - D[probe]) < tol
        if agree[m[None, :] & (np.arange(n)[None, :] != probe[:, None])].mean() < 0.05:
            return dense, False
    for _ in range(2):
        rows = geo_tgt.normalized_rows(img)
        agree = np.abs(rows[:, img] - D) < tol
        pairs = m[:, None] & m[None, :] & ~np.eye(n, dtype=bool)
        if agree[pairs].mean() < 0.25:
            return dense, False
        R = lm.target_rows(geo_tgt, img)
        best, votes, now = (np.asarray(x) for x in exact_votes(R, lm.D, to_device(lm.mask), tol))
        move = (votes[:n] >= 0.5 * (m.sum() - 1)) & (votes[:n] > now[:n])
        if not move.any():
            break
        img = np.where(move, best[:n].astype(np.int64), img)
    out = exact_dense(lm.rows_padded, lm.target_rows(geo_tgt, img), to_device(lm.mask), lm.D,
                      to_device(pad(dense, (lm.rows_padded.shape[1],)), np.int32), k=k, n_cand=n_cand, tol=tol)
    return np.asarray(out, dtype=np.int64)[: len(dense)], True
