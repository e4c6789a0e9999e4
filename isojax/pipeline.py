"""The whole method in one screen: `match` runs the stages of the paper in order and times each.

    mesh -> geodesics -> base vertices -> spectral embedding -> sign flips -> assignment -> greedy -> measures

NumPy/SciPy (meshes, Dijkstra, sampling) meets JAX (everything after) at one boundary: the float64 base distance
matrices are padded to a bucket size, cast once to JAX's default float, and handed to the jitted kernels.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from contextlib import contextmanager
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._pool import POOL
from .assignment import combined_cost, hungarian, l2_cost, linear_assignment, patch_curvature
from .config import MatchConfig
from .cost import isometry_measures
from .embedding import spectral_embedding
from .errors import ConfigError
from .geodesics import MeshGeodesics
from .greedy import greedy
from .groundtruth import truth_distances
from .mesh import load_mesh
from .metrics import ground_truth_measures, neighbour_triples, orientation_agreement, tangent_directions
from .sampling import Bases, bases_for_count, bases_from_vertices, sample_bases
from .signflip import sign_flip_scores, sign_patterns

__all__ = ["MatchResult", "match", "prepare", "bucket_size", "spectral_stage", "refine_stage"]


@dataclasses.dataclass(frozen=True, eq=False)
class MatchResult:
    """A base-to-base correspondence and its measures. Distances are in units of r unless named ``_norm``.

    Attributes:
      source_bases, target_bases: ``[n]``, ``[m]`` base vertices, indices in each input file's own vertex order.
      perm: ``[n]`` matched target base (index into ``target_bases``) of each source base after greedy, -1 if none.
      perm_initial: ``[n]`` the same for the initial (spectral + Hungarian) matching.
      radius: the patch radius r (normalised by the maximum geodesic distance).
      d_iso_initial, d_iso: D_iso (Eq. 1) before and after greedy, in units of r.
      v_iso_max_initial, v_iso_max: the worst v_iso (Eq. 2), in units of r.
      d_iso_trace: D_iso per sweep (units of r), fixed length ``max_sweeps + 1``.
      n_sweeps: greedy sweeps used; converged: whether the last sweep changed nothing.
      signs: ``[k]`` the chosen sign pattern; sign_scores: ``[2^k]`` L for every pattern.
      orientation_initial, orientation: fraction of base triples whose orientation the map keeps (near 0: a
        whole-body left/right flip).
      candidates: one dict per sign pattern taken through assignment and greedy (one, unless
        ``config.flips == "orientation"``): pattern, score L, D_iso before/after (units of r), orientation.
      ground_truth: None, or a dict with d_ground, v_ground_max, d_ground_floor (units of r) before and after greedy.
      timings: seconds per stage.
      D_src, D_tgt: ``[n, n]``, ``[m, m]`` normalised base distance matrices (float64).
      gt_distances: with ground truth, ``[n, m]`` normalised target distance from source base i's true image to
        target base j (float64), for scoring other maps of the same bases; else None.
      config: the `MatchConfig` used.
    """

    source_bases: np.ndarray
    target_bases: np.ndarray
    perm: np.ndarray
    perm_initial: np.ndarray
    radius: float
    d_iso_initial: float
    d_iso: float
    v_iso_max_initial: float
    v_iso_max: float
    d_iso_trace: np.ndarray
    n_sweeps: int
    converged: bool
    signs: np.ndarray
    sign_scores: np.ndarray
    orientation_initial: float
    orientation: float
    candidates: list
    ground_truth: dict | None
    timings: dict
    D_src: np.ndarray
    D_tgt: np.ndarray
    gt_distances: np.ndarray | None
    config: MatchConfig

    @property
    def matches(self) -> np.ndarray:
        """``[c, 2]`` (source vertex, target vertex) pairs after greedy, in the input files' vertex order."""
        ok = self.perm >= 0
        return np.stack([self.source_bases[ok], self.target_bases[self.perm[ok]]], axis=1)

    @property
    def unmatched_source(self) -> np.ndarray:
        """Source base vertices left without a target (the surplus when there are more source than target bases)."""
        return self.source_bases[self.perm < 0]

    def to_dict(self) -> dict:
        """A JSON-ready summary (what ``isojax match -o OUT.json`` writes)."""
        d = {
            "source_bases": self.source_bases.tolist(),
            "target_bases": self.target_bases.tolist(),
            "matches": self.matches.tolist(),
            "unmatched_source": self.unmatched_source.tolist(),
            "radius": self.radius,
            "n_source_bases": len(self.source_bases),
            "n_target_bases": len(self.target_bases),
            "d_iso_initial": self.d_iso_initial,
            "d_iso": self.d_iso,
            "v_iso_max_initial": self.v_iso_max_initial,
            "v_iso_max": self.v_iso_max,
            "d_iso_trace": self.d_iso_trace.tolist(),
            "n_sweeps": self.n_sweeps,
            "converged": self.converged,
            "signs": self.signs.tolist(),
            "orientation_initial": self.orientation_initial,
            "orientation": self.orientation,
            "candidates": self.candidates,
            "units": "distances in units of the patch radius r; r is a fraction of the maximum geodesic distance",
            "config": dataclasses.asdict(self.config),
            "timings": self.timings,
        }
        if self.ground_truth is not None:
            d.update(self.ground_truth)
        return d


class _Timer:
    def __init__(self):
        self.t = {}

    @contextmanager
    def __call__(self, name):
        t0 = time.perf_counter()
        yield
        self.t[name] = self.t.get(name, 0.0) + time.perf_counter() - t0


def bucket_size(n: int, step: int = 16) -> int:
    """The padded size used for ``n`` bases: the next multiple of ``step``, so pairs of similar size share kernels."""
    return int(-(-n // step) * step)


def _as_geodesics(x, config: MatchConfig) -> MeshGeodesics:
    if isinstance(x, MeshGeodesics):
        return x
    return MeshGeodesics(load_mesh(x, largest_component=config.largest_component,
                                   allow_nonmanifold=config.allow_nonmanifold))


def prepare(source, target, config: MatchConfig = MatchConfig()):
    """Load both shapes and build their geodesic solvers (`MeshGeodesics`); reuse them across many `match` calls.

    When both are files, a helper process parses the target while this one parses the source (trimesh holds the
    GIL); the checks run here either way, so errors are the same."""
    if not all(isinstance(x, (str, os.PathLike)) for x in (source, target)):
        return _as_geodesics(source, config), _as_geodesics(target, config)
    pending = POOL.read_files([target])
    try:
        geo_src = _as_geodesics(source, config)
    finally:
        (arrays,) = pending()  # always collect the helper's reply, even when the source is bad
    mesh = load_mesh(target, largest_component=config.largest_component,
                     allow_nonmanifold=config.allow_nonmanifold, _arrays=arrays)
    return geo_src, MeshGeodesics(mesh)


def _sample(geo_src, geo_tgt, config: MatchConfig) -> tuple[Bases, Bases]:
    need = config.k + 1  # the embedding needs more bases than eigenvectors
    if config.n_bases is not None:
        b_src = bases_for_count(geo_src, config.n_bases, rule=config.sampling, seed=config.seed, min_bases=need)
    else:
        b_src = sample_bases(geo_src, config.radius, rule=config.sampling, seed=config.seed, min_bases=need)
    # Same radius on both shapes, independent choices (seed + 1), as the paper samples each shape on its own.
    b_tgt = sample_bases(geo_tgt, b_src.radius, rule=config.sampling, seed=config.seed + 1, min_bases=need)
    return b_src, b_tgt


def _given(geo_src, geo_tgt, bases, config: MatchConfig) -> tuple[Bases, Bases]:
    out = []
    for geo, idx in zip((geo_src, geo_tgt), bases, strict=True):
        idx = np.asarray(idx, dtype=np.int64)
        lookup = np.full(geo.mesh.n_input_vertices, -1, dtype=np.int64)
        lookup[geo.mesh.vertex_index] = np.arange(geo.mesh.n_vertices)
        if idx.size and (idx.min() < 0 or idx.max() >= len(lookup) or (lookup[idx] < 0).any()):
            raise ConfigError(f"{geo.mesh.name}: a given base vertex is not on the (kept part of the) mesh")
        out.append(bases_from_vertices(geo, lookup[idx], config.radius))
    if min(b.n for b in out) <= config.k:
        raise ConfigError(f"{min(b.n for b in out)} given bases is too few for a {config.k}-dimensional embedding")
    return out[0], out[1]


def _pad(A: np.ndarray, shape: tuple[int, int], dtype) -> np.ndarray:
    out = np.zeros(shape, dtype=dtype)
    out[: A.shape[0], : A.shape[1]] = A
    return out


_SPECTRAL_STATIC = ("k", "n_cands", "chunk")
_REFINE_STATIC = ("mode", "moves", "max_sweeps", "max_neighbors", "max_ties")
# Up to this padded size the kernels run in milliseconds whatever XLA's optimisation level, while compiling them
# without LLVM's optimisations saves ~0.3-0.4 s of a cold start; from there on the optimised code pays.
_QUICK_COMPILE_SIZE = 128
_QUICK = {"xla_backend_optimization_level": 0}


@functools.partial(jax.jit, static_argnames=_SPECTRAL_STATIC)
def spectral_stage(D_src, D_tgt, mask_src, mask_tgt, kappa=None, weights=(0.5, 0.5), *, sigma=1.0, k=6, n_cands=1,
                   chunk=8):
    """Stages 4-6 before the Hungarian, fused in one jitted call: both embeddings, all 2^K sign scores, and the
    initial-matching cost of the ``n_cands`` best patterns.

    Args:
      D_src, D_tgt: ``[P, P]`` padded normalised base distances; mask_src, mask_tgt: ``[P]`` real bases.
      kappa: optional ``[P, P]`` |kappa_i - kappa_j| patch-curvature differences (cost ``"l2+curvature"``).
      weights: (w1, w2) of L2 and kappa.
      sigma, k: the embedding's width and dimension; n_cands: how many sign patterns to cost (static); chunk: sign
        patterns scored at once (static).

    Returns:
      ``(cands [n_cands], scores [2^k], C [n_cands, P, P], eigvals [2, k])``: the patterns in increasing L, every L,
      and the cost matrices.
    """
    emb = jax.vmap(lambda D, msk: spectral_embedding(D, msk, sigma=sigma, k=k))(
        jnp.stack([D_src, D_tgt]), jnp.stack([mask_src, mask_tgt]))
    scores = sign_flip_scores(emb.coords[0], emb.coords[1], mask_src, mask_tgt, chunk_size=chunk)
    cands = jnp.argsort(scores, stable=True)[:n_cands]
    pats = jnp.asarray(sign_patterns(k), D_src.dtype)[cands]
    C = jax.vmap(lambda p: l2_cost(emb.coords[0] * p, emb.coords[1]))(pats)
    if kappa is not None:
        C = jax.vmap(lambda c: combined_cost(c, kappa, weights[0], weights[1], mask_src, mask_tgt))(C)
    return cands, scores, C, emb.eigvals


@functools.partial(jax.jit, static_argnames=_REFINE_STATIC)
def refine_stage(D_src, D_tgt, perm0, mask_src, mask_tgt, G=None, *, radius, neighbor_factor=2.0, tol=1e-7,
                 mode="sequential", moves="paper", max_sweeps=20, max_neighbors=24, max_ties=8):
    """Stage 7 and the measures, fused in one jitted call, for a batch of initial maps.

    Args:
      D_src, D_tgt, mask_src, mask_tgt: as `spectral_stage`.
      perm0: ``[c, P]`` initial maps (one per sign-pattern candidate).
      G: optional ``[P, P]`` ground-truth distances (`truth_distances`, padded) for D_ground and the floor.
      radius ... max_ties: as `greedy`; ``mode="off"`` skips the greedy.

    Returns:
      ``(greedy, iso, gt)``: `GreedyResult` batched over candidates (None when off), `IsometryMeasures` of the
      ``2c`` maps ``[perm0; perm]``, and `GroundTruthMeasures` of the same maps (None without G).
    """
    if mode == "off":
        g, perm = None, perm0
    else:
        g = jax.vmap(lambda p0: greedy(D_src, D_tgt, p0, mask_src, mask_tgt, radius=radius,
                                       neighbor_factor=neighbor_factor, tol=tol, mode=mode, moves=moves,
                                       max_sweeps=max_sweeps, max_neighbors=max_neighbors, max_ties=max_ties))(perm0)
        perm = g.perm
    both = jnp.concatenate([perm0, perm])
    iso = jax.vmap(isometry_measures, in_axes=(None, None, 0, None))(D_src, D_tgt, both, mask_src)
    gt = None
    if G is not None:
        gt = jax.vmap(ground_truth_measures, in_axes=(None, 0, None, None))(G, both, mask_src, mask_tgt)
    return g, iso, gt


_spectral_quick = jax.jit(spectral_stage.__wrapped__, static_argnames=_SPECTRAL_STATIC, compiler_options=_QUICK)
_refine_quick = jax.jit(refine_stage.__wrapped__, static_argnames=_REFINE_STATIC, compiler_options=_QUICK)


def match(source, target, config: MatchConfig = MatchConfig(), *, ground_truth=None, bases=None) -> MatchResult:
    """Correspondence between the base vertices of two nearly isometric shapes (Sahillioglu & Yemez 2010).

    Args:
      source, target: a mesh file path, a ``trimesh.Trimesh``, ``(V, F)`` arrays, a `Mesh`, or a `MeshGeodesics`
        (whose cached Dijkstra rows are then reused).
      config: `MatchConfig`; the defaults are the paper's.
      ground_truth: optional: ``"identity"``, a MAP.txt path, ``"SRC.vts,TGT.vts"``, a pair of .vts paths or a
        `VertexMap`, in the input files' vertex order. Adds D_ground, v_ground* and the floor to the result.
      bases: optional ``(source_vertices, target_vertices)`` to use as base vertices instead of sampling them (in
        the input files' vertex order); ``config.radius`` still sets the patches and the base neighbours.

    Returns:
      `MatchResult`.
    """
    tm = _Timer()
    with tm("load"):
        geo_src, geo_tgt = prepare(source, target, config)
    with tm("diameter"):
        _ = geo_src.diameter, geo_tgt.diameter
    with tm("sampling"):  # Sec. 3
        b_src, b_tgt = _sample(geo_src, geo_tgt, config) if bases is None else _given(geo_src, geo_tgt, bases, config)
    with tm("base_geodesics"):
        D_src, D_tgt = geo_src.pairwise(b_src.base_idx), geo_tgt.pairwise(b_tgt.base_idx)
    x = _Padded.of(D_src, D_tgt)  # the NumPy/JAX boundary: padded to a bucket, cast once
    with tm("spectral"):  # Sec. 4: embeddings, 2^K sign flips, matching costs
        cands, scores, C = _spectral(x, geo_src, geo_tgt, b_src, b_tgt, config)
    with tm("assignment"):  # Sec. 5.1
        perm0 = _assign(C, x, config)
    truth = None
    if ground_truth is not None:
        with tm("ground_truth"):
            truth = truth_distances(ground_truth, geo_src, geo_tgt, b_src.base_idx, b_tgt.base_idx)
    with tm("greedy"):  # Sec. 5.2, and Eq. 1-4 of every candidate map
        ref = _refine(x, perm0, None if truth is None else truth[0], b_src.radius, config)
    with tm("orientation"):  # flip check, and the choice among sign-pattern candidates
        orient0, orient, c = _orientation(geo_src, geo_tgt, b_src, b_tgt, ref, D_src, config)
    timings = dict(tm.t, total=sum(tm.t.values()))
    # Helper processes only pay off from the next call on (they take a moment to start), so start them now.
    POOL.start()
    return _result(geo_src, geo_tgt, b_src, b_tgt, D_src, D_tgt, cands, scores, ref, orient0, orient, c, truth,
                   timings, config)


class _Padded(NamedTuple):
    """Both base distance matrices padded to one bucket size, in JAX's default float, with their masks."""

    D_src: np.ndarray
    D_tgt: np.ndarray
    mask_src: np.ndarray
    mask_tgt: np.ndarray
    n: int
    m: int

    @classmethod
    def of(cls, D_src, D_tgt):
        n, m = len(D_src), len(D_tgt)
        P = bucket_size(max(n, m))
        dtype = jax.dtypes.canonicalize_dtype(np.float64)  # float32 unless the user enabled x64
        return cls(_pad(D_src, (P, P), dtype), _pad(D_tgt, (P, P), dtype), np.arange(P) < n, np.arange(P) < m, n, m)

    @property
    def quick(self) -> bool:
        return len(self.mask_src) <= _QUICK_COMPILE_SIZE

    def pad(self, A):
        return _pad(A, self.D_src.shape, self.D_src.dtype)


def _spectral(x: _Padded, geo_src, geo_tgt, b_src, b_tgt, config):
    kappa = None
    if config.cost == "l2+curvature":
        k_src = patch_curvature(geo_src.mesh, b_src, geo_src.diameter)
        k_tgt = patch_curvature(geo_tgt.mesh, b_tgt, geo_tgt.diameter)
        kappa = x.pad(np.abs(k_src[:, None] - k_tgt[None, :]))
    n_cands = 1 if config.flips == "paper" else min(config.flip_candidates, 2**config.k)
    stage = _spectral_quick if x.quick else spectral_stage
    cands, scores, C, _ = stage(x.D_src, x.D_tgt, x.mask_src, x.mask_tgt, kappa,
                                tuple(map(float, config.curvature_weights)), sigma=config.sigma, k=config.k,
                                n_cands=n_cands, chunk=config.sign_chunk)
    return np.asarray(cands), np.asarray(scores), np.asarray(C)


def _assign(C, x: _Padded, config) -> np.ndarray:
    if config.assignment == "scipy":
        return np.stack([linear_assignment(c, x.mask_src, x.mask_tgt) for c in C]).astype(np.int32)
    return np.asarray(jax.vmap(hungarian, in_axes=(0, None, None))(C, x.mask_src, x.mask_tgt))


class _Refined(NamedTuple):
    """Greedy results and measures of the c sign-pattern candidates (index i: candidate i)."""

    perm0: np.ndarray  # [c, n]
    perm: np.ndarray  # [c, n]
    trace: np.ndarray  # [c, max_sweeps + 1]
    n_sweeps: np.ndarray
    converged: np.ndarray
    iso: object  # IsometryMeasures of [perm0; perm], 2c entries
    gt: object  # GroundTruthMeasures of the same, or None


def _refine(x: _Padded, perm0, G, radius, config) -> _Refined:
    stage = _refine_quick if x.quick else refine_stage
    g, iso, gtm = stage(x.D_src, x.D_tgt, perm0, x.mask_src, x.mask_tgt, None if G is None else x.pad(G),
                        radius=radius, neighbor_factor=config.neighbor_factor, tol=config.tol, mode=config.greedy,
                        moves=config.moves, max_sweeps=config.max_sweeps, max_neighbors=config.max_neighbors,
                        max_ties=config.max_ties)
    iso, gtm = jax.tree_util.tree_map(np.asarray, (iso, gtm))
    c = len(perm0)
    if g is None:  # greedy="off"
        trace, n_sweeps, converged, perm = np.repeat(iso.d_iso[:c, None], config.max_sweeps + 1, axis=1), \
            np.zeros(c, int), np.ones(c, bool), perm0
    else:
        trace, n_sweeps, converged, perm = (np.asarray(v) for v in (g.d_iso_trace, g.n_sweeps, g.converged, g.perm))
    return _Refined(perm0[:, : x.n].astype(np.int64), perm[:, : x.n].astype(np.int64), trace, n_sweeps, converged,
                    iso, gtm)


def _orientation(geo_src, geo_tgt, b_src, b_tgt, ref: _Refined, D_src, config):
    r = b_src.radius
    cut = config.neighbor_factor * r
    fr_src, fr_tgt = tangent_directions(geo_src, b_src.base_idx, r), tangent_directions(geo_tgt, b_tgt.base_idx, r)
    tri = neighbour_triples(D_src, cut)
    orient0, orient = (np.array([orientation_agreement(fr_src, fr_tgt, p, D_src, cut, tri) for p in ps])
                       for ps in (ref.perm0, ref.perm))
    # Candidates are in increasing L: keep the paper's choice unless its map reverses orientation (a mirror flip),
    # else the next one that keeps it. Choosing by D_iso instead would trade mirror flips for orientation-keeping
    # "rotation" flips, which D_iso cannot tell from the truth at this scale.
    keeps = np.flatnonzero(np.nan_to_num(orient, nan=1.0) >= 0.5)
    return orient0, orient, int(keeps[0]) if len(keeps) else 0


def _result(geo_src, geo_tgt, b_src, b_tgt, D_src, D_tgt, cands, scores, ref: _Refined, orient0, orient, c, truth,
            timings, config) -> MatchResult:
    r, M = b_src.radius, len(cands)
    d0, d = ref.iso.d_iso[:M] / r, ref.iso.d_iso[M:] / r
    gt_out = None
    if truth is not None:
        G, reach, description = truth
        g = ref.gt
        gt_out = {
            "ground_truth": description,
            "gt_extension_max": float(reach.max()) / r,
            "d_ground_initial": float(g.d_ground[c]) / r,
            "v_ground_max_initial": float(g.v_ground_max[c]) / r,
            "d_ground": float(g.d_ground[M + c]) / r,
            "v_ground_max": float(g.v_ground_max[M + c]) / r,
            "d_ground_floor": float(g.floor[M + c]) / r,
            "n_scored": int(g.n_scored[M + c]),
        }
    patterns = sign_patterns(config.k)
    candidates = [
        dict(pattern=int(cands[i]), signs=patterns[cands[i]].astype(int).tolist(), score=float(scores[cands[i]]),
             d_iso_initial=float(d0[i]), d_iso=float(d[i]), orientation_initial=float(orient0[i]),
             orientation=float(orient[i]))
        for i in range(M)
    ]
    return MatchResult(
        source_bases=geo_src.mesh.vertex_index[b_src.base_idx],
        target_bases=geo_tgt.mesh.vertex_index[b_tgt.base_idx],
        perm=ref.perm[c],
        perm_initial=ref.perm0[c],
        radius=r,
        d_iso_initial=float(d0[c]),
        d_iso=float(d[c]),
        v_iso_max_initial=float(ref.iso.v_iso_max[c]) / r,
        v_iso_max=float(ref.iso.v_iso_max[M + c]) / r,
        d_iso_trace=np.asarray(ref.trace[c], dtype=np.float64) / r,
        n_sweeps=int(ref.n_sweeps[c]),
        converged=bool(ref.converged[c]),
        signs=patterns[cands[c]],
        sign_scores=scores,
        orientation_initial=float(orient0[c]),
        orientation=float(orient[c]),
        candidates=candidates,
        ground_truth=gt_out,
        timings=timings,
        D_src=D_src,
        D_tgt=D_tgt,
        gt_distances=None if truth is None else truth[0],
        config=config,
    )
