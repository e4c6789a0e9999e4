"""The whole method on one screen: `match` runs the paper's stages in order and times each.

    mesh -> geodesics -> base vertices -> spectral embedding -> sign flips -> assignment -> greedy -> orientation

With the default ``MatchConfig(method="tracked")`` the stages after the sampling are `isojax.tracked.track` (the
paper's stages for many hypotheses, tracked coarse to fine, then a dense map); `MatchConfig.paper()` runs the
paper's stages below.

NumPy/SciPy (meshes, Dijkstra, sampling) meets JAX (the fused stages of `isojax.batch`) at one boundary, `pad_pair`.
Scoring against a ground truth, when asked for, happens after the method, by the evaluation's one scorer.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._timing import StageTimer
from .assignment import hungarian, linear_assignment, patch_curvature
from .batch import Candidates, PaddedPair, SpectralOutput, pad_pair, refine_stage, spectral_stage
from .config import MatchConfig
from .errors import ConfigError
from .geodesics import MeshGeodesics
from .mesh import load_mesh
from .orientation import neighbor_triples, orientation_agreement, tangent_directions
from .result import MatchResult
from .sampling import Bases, bases_for_count, bases_from_vertices, sample_bases
from .signflip import sign_patterns

__all__ = ["match", "prepare", "sample_pair", "sample_source", "sample_target", "given_bases", "curvature_term",
           "spectral", "assign", "refine", "finish", "score"]


def match(source, target, config: MatchConfig = MatchConfig(), *, ground_truth=None, bases=None) -> MatchResult:
    """Correspondence between the base vertices of two nearly isometric shapes (Sahillioglu & Yemez 2010).

    Args:
      source, target: a mesh file path, a ``trimesh.Trimesh``, ``(V, F)`` arrays, a `Mesh`, or a `MeshGeodesics`
        (whose cached Dijkstra rows are then reused).
      config: `MatchConfig`; the default is the tracked method with a dense map, `MatchConfig.paper()` the paper's.
      ground_truth: optional: ``"identity"``, a MAP.txt path, ``"SRC.vts,TGT.vts"``, a pair of .vts paths or a
        `VertexMap`, in the input files' vertex order. The result is then scored against it
        (`MatchResult.ground_truth`); the method itself never sees it.
      bases: optional ``(source_vertices, target_vertices)`` to use as base vertices instead of sampling them (in
        the input files' vertex order); ``config.radius`` still sets the patches and the base neighbors.

    Returns:
      `MatchResult`.
    """
    _check_config(config)
    tm = StageTimer()
    with tm("load"):
        geo_src, geo_tgt = prepare(source, target, config)
    with tm("diameter"):  # the unit of every distance
        _ = geo_src.diameter, geo_tgt.diameter
    with tm("sampling"):  # Sec. 3
        b_src, b_tgt = sample_pair(geo_src, geo_tgt, config) if bases is None else \
            given_bases(geo_src, geo_tgt, bases, config)
    if config.method == "tracked":  # isojax.tracked: hypotheses coarse to fine, vertex refinement, dense map
        from .tracked import score_tracked, track

        result, state = track(geo_src, geo_tgt, b_src, b_tgt, config, tm)
        if ground_truth is not None:
            with tm("ground_truth"):
                result = score_tracked(result, geo_src, geo_tgt, ground_truth, state)
        return dataclasses.replace(result, timings=tm.totals())
    with tm("base_geodesics"):
        D_src, D_tgt = geo_src.pairwise(b_src.base_idx), geo_tgt.pairwise(b_tgt.base_idx)
    pair = pad_pair(D_src, D_tgt)  # the NumPy/JAX boundary
    kappa = curvature_term(pair, geo_src, geo_tgt, b_src, b_tgt, config)
    with tm("spectral"):  # Sec. 4: embeddings, 2^K sign flips, the matching cost of the best patterns
        spec = spectral(pair, kappa, config)
    with tm("assignment"):  # Sec. 5.1
        perm_initial = assign(spec.cost, pair, config)
    with tm("greedy"):  # Sec. 5.2, from each candidate's initial map
        cands = refine(pair, perm_initial, b_src.radius, config)
    with tm("orientation"):  # the mirror-flip check, the choice among the candidates, the result
        result, frames = finish(geo_src, geo_tgt, b_src, b_tgt, D_src, D_tgt, spec, cands, config)
    if ground_truth is not None:
        with tm("ground_truth"):
            result = score(result, geo_src, geo_tgt, b_src, b_tgt, ground_truth, frames)
    return dataclasses.replace(result, timings=tm.totals())


def prepare(source, target, config: MatchConfig = MatchConfig(), *, workers: int | None = None):
    """Load and check both shapes and build their geodesic solvers; reuse them across many `match` calls.

    Args:
      source, target: anything `match` takes.
      config: its ``largest_component`` and ``allow_nonmanifold`` apply to the loading.
      workers: Dijkstra worker processes for each new `MeshGeodesics` (see there; default none).

    Returns:
      ``(geo_src, geo_tgt)``, `MeshGeodesics` (given ones are passed through).
    """
    _check_config(config)

    def geodesics(x):
        if isinstance(x, MeshGeodesics):
            return x
        mesh = load_mesh(x, largest_component=config.largest_component, allow_nonmanifold=config.allow_nonmanifold)
        return MeshGeodesics(mesh, workers=workers)

    return geodesics(source), geodesics(target)


def _check_config(config) -> None:
    if not isinstance(config, MatchConfig):
        raise ConfigError(f"config={config!r:.80}: not a MatchConfig; pass isojax.MatchConfig(...), e.g. "
                          "MatchConfig(radius=0.1)")


def sample_pair(geo_src, geo_tgt, config: MatchConfig) -> tuple[Bases, Bases]:
    """Base vertices on both shapes (Sec. 3): the source's by ``config.radius`` (or ``n_bases``), the target's with
    the same radius, each shape sampled on its own."""
    b_src = sample_source(geo_src, config)
    return b_src, sample_target(geo_tgt, b_src.radius, config)


def sample_source(geo_src, config: MatchConfig) -> Bases:
    """The source's half of `sample_pair`: bases by ``config.radius`` (or ``n_bases``)."""
    need = config.k + 1  # the embedding needs more bases than eigenvectors
    if config.n_bases is not None:
        return bases_for_count(geo_src, config.n_bases, rule=config.sampling, seed=config.seed, min_bases=need)
    return sample_bases(geo_src, config.radius, rule=config.sampling, seed=config.seed, min_bases=need)


def sample_target(geo_tgt, radius: float, config: MatchConfig) -> Bases:
    """The target's half of `sample_pair`: the source's radius, independent choices (seed + 1), as the paper samples
    each shape on its own."""
    return sample_bases(geo_tgt, radius, rule=config.sampling, seed=config.seed + 1, min_bases=config.k + 1)


def given_bases(geo_src, geo_tgt, bases, config: MatchConfig) -> tuple[Bases, Bases]:
    """`Bases` at given ``(source_vertices, target_vertices)`` (input files' vertex order), checked."""
    if not (isinstance(bases, (tuple, list)) and len(bases) == 2):
        raise ConfigError(f"bases= {type(bases).__name__}: not a pair; pass (source_vertices, target_vertices), two "
                          "1-D integer arrays")
    out = []
    for geo, idx in zip((geo_src, geo_tgt), bases, strict=True):
        try:
            idx = np.asarray(idx)
        except (ValueError, TypeError):
            idx = None
        # Refused, not truncated or flattened: a float or 2-D array is almost always a mistake (coordinates, a pair).
        if idx is None or idx.ndim != 1 or (idx.size and idx.dtype.kind not in "iu"):
            what = "not an array" if idx is None else f"shape {idx.shape}, dtype {idx.dtype}"
            raise ConfigError(f"{geo.mesh.name}: the given base vertices ({what}) are not a 1-D array of integer "
                              "vertex indices; pass e.g. np.array([0, 17, 42]) for each shape")
        out.append(bases_from_vertices(geo, geo.mesh.from_file_index(idx, what="base vertex"), config.radius))
    if min(b.n for b in out) <= config.k:
        raise ConfigError(f"{min(b.n for b in out)} given bases is too few for a {config.k}-dimensional embedding; "
                          f"give at least {config.k + 1} on each shape (or lower k)")
    return out[0], out[1]


def curvature_term(pair: PaddedPair, geo_src, geo_tgt, b_src, b_tgt, config: MatchConfig):
    """``[P, P]`` padded |kappa_i - kappa_j| of patch curvatures for ``assignment_cost="l2+curvature"``, else None."""
    if config.assignment_cost != "l2+curvature":
        return None
    k_src = patch_curvature(geo_src.mesh, b_src, geo_src.diameter)
    k_tgt = patch_curvature(geo_tgt.mesh, b_tgt, geo_tgt.diameter)
    return pair.pad(np.abs(k_src[:, None] - k_tgt[None, :]))


def spectral(pair: PaddedPair, kappa, config: MatchConfig) -> SpectralOutput:
    """`spectral_stage` with ``config``'s options; M = 1 candidate for the paper's flips, ``flip_candidates`` else."""
    return spectral_stage(pair.D_src, pair.D_tgt, pair.mask_src, pair.mask_tgt, kappa,
                          tuple(map(float, config.curvature_weights)), sigma=config.sigma, k=config.k,
                          n_candidates=config.n_candidates, chunk=config.sign_chunk)


def assign(cost, pair: PaddedPair, config: MatchConfig) -> np.ndarray:
    """Sec. 5.1: ``[M, P]`` int32 initial maps, one per candidate cost matrix ``[M, P, P]`` (with ``soft="initial"``:
    the soft solver's rounded map started from each cost)."""
    if config.soft == "initial":
        import jax

        from .soft import soft_match

        def one(C):
            return soft_match(pair.D_src, pair.D_tgt, pair.mask_src, pair.mask_tgt, C, init_kind="cost").perm

        return np.asarray(jax.vmap(one)(cost))
    if config.assignment_solver == "scipy":
        cost = np.asarray(cost)
        return np.stack([linear_assignment(c, pair.mask_src, pair.mask_tgt) for c in cost]).astype(np.int32)
    import jax

    return np.asarray(jax.vmap(hungarian, in_axes=(0, None, None))(cost, pair.mask_src, pair.mask_tgt))


def refine(pair: PaddedPair, perm_initial, radius: float, config: MatchConfig) -> Candidates:
    """Sec. 5.2: `refine_stage` with ``config``'s options, from each candidate's initial map (NumPy out); with
    ``soft="refine"``, then the soft solver and the greedy again (`_soft_refined`)."""
    def greedy_from(perms):
        out = refine_stage(pair.D_src, pair.D_tgt, perms, pair.mask_src, pair.mask_tgt,
                           neighbor_cutoff=config.neighbor_cutoff(radius), tol=config.tol, mode=config.greedy,
                           moves=config.moves, max_sweeps=config.max_sweeps, max_neighbors=config.max_neighbors,
                           max_ties=config.max_ties)
        return Candidates(*(np.asarray(x) for x in out))

    cands = greedy_from(perm_initial)
    return _soft_refined(pair, cands, greedy_from) if config.soft == "refine" else cands


def _soft_refined(pair: PaddedPair, cands: Candidates, greedy_from) -> Candidates:
    """Each candidate's map refined by the soft solver, then polished by the greedy; per candidate, the better of
    that and the greedy's own map by D_iso (the initial map and its measures stay the Hungarian's)."""
    import jax

    from .soft import soft_refine

    soft = np.asarray(jax.vmap(lambda p: soft_refine(pair.D_src, pair.D_tgt, p, pair.mask_src, pair.mask_tgt))(
        cands.perm))
    polished = greedy_from(soft)
    better = polished.d_iso < cands.d_iso
    pick = lambda a, b: np.where(better.reshape(-1, *[1] * (a.ndim - 1)), b, a)  # noqa: E731
    return cands._replace(perm=pick(cands.perm, polished.perm), d_iso=pick(cands.d_iso, polished.d_iso),
                          v_iso_max=pick(cands.v_iso_max, polished.v_iso_max),
                          d_iso_trace=pick(cands.d_iso_trace, polished.d_iso_trace),
                          n_sweeps=pick(cands.n_sweeps, polished.n_sweeps),
                          converged=pick(cands.converged, polished.converged))


def finish(geo_src, geo_tgt, b_src, b_tgt, D_src, D_tgt, spec: SpectralOutput, cands: Candidates,
           config: MatchConfig) -> tuple[MatchResult, tuple]:
    """The orientation check of every candidate, the choice among them, and the `MatchResult` (NumPy, one pair).

    Returns:
      ``(result, frames)``: the result (no timings yet) and the bases' orientation frames (reused by scoring).
    """
    radius = b_src.radius
    cutoff = config.neighbor_cutoff(radius)
    frames = (tangent_directions(geo_src, b_src.base_idx, radius),
              tangent_directions(geo_tgt, b_tgt.base_idx, radius))
    orient_initial, orient = _orientation(frames, cands, len(D_src), D_src, cutoff)
    chosen = _choose(orient, config)
    return _result(geo_src, geo_tgt, b_src, b_tgt, D_src, D_tgt, spec, cands, orient_initial, orient, chosen,
                   config), frames


def _orientation(frames, cands: Candidates, n: int, D_src, cutoff: float):
    """``([M], [M])`` orientation agreement of each candidate's initial and final map."""
    triples = neighbor_triples(D_src, cutoff)

    def agreement(perms):
        return np.array([orientation_agreement(*frames, p[:n], D_src, cutoff, triples) for p in perms])

    return agreement(cands.perm_initial), agreement(cands.perm)


def _choose(orientation: np.ndarray, config: MatchConfig) -> int:
    """Candidates are in increasing L. The paper keeps the first; ``flips="orientation"`` keeps the first whose map
    keeps orientation (a mirror flip reverses it). Choosing by D_iso instead would trade mirror flips for
    orientation-keeping "rotation" flips, which D_iso cannot tell from the truth at this scale."""
    if config.flips == "paper":
        return 0
    keeps = np.flatnonzero(np.nan_to_num(orientation, nan=1.0) >= 0.5)
    return int(keeps[0]) if len(keeps) else 0


def _result(geo_src, geo_tgt, b_src, b_tgt, D_src, D_tgt, spec, cands: Candidates, orient_initial, orient,
            c: int, config: MatchConfig) -> MatchResult:
    patterns = np.asarray(spec.patterns)
    scores = np.asarray(spec.scores, dtype=np.float64)
    signs = sign_patterns(config.k)
    candidates = [
        dict(pattern=int(p), signs=signs[p].astype(int).tolist(), score=float(scores[p]),
             d_iso_initial=float(cands.d_iso_initial[i]), d_iso=float(cands.d_iso[i]),
             orientation_initial=float(orient_initial[i]), orientation=float(orient[i]))
        for i, p in enumerate(patterns)
    ]
    one = cands.take(c)
    n = len(D_src)
    return MatchResult(
        base_idx_src=geo_src.mesh.to_file_index(b_src.base_idx),
        base_idx_tgt=geo_tgt.mesh.to_file_index(b_tgt.base_idx),
        perm=one.perm[:n].astype(np.int64),
        perm_initial=one.perm_initial[:n].astype(np.int64),
        radius=b_src.radius,
        d_iso_initial=float(one.d_iso_initial),
        d_iso=float(one.d_iso),
        v_iso_max_initial=float(one.v_iso_max_initial),
        v_iso_max=float(one.v_iso_max),
        d_iso_trace=np.asarray(one.d_iso_trace[: int(one.n_sweeps) + 1], dtype=np.float64),
        n_sweeps=int(one.n_sweeps),
        converged=bool(one.converged),
        signs=signs[patterns[c]],
        sign_scores=scores,
        orientation_initial=float(orient_initial[c]),
        orientation=float(orient[c]),
        candidates=candidates,
        chosen=c,
        ground_truth=None,
        timings={},
        D_src=D_src,
        D_tgt=D_tgt,
        config=config,
    )


def score(result: MatchResult, geo_src, geo_tgt, b_src, b_tgt, ground_truth, frames=None) -> MatchResult:
    """The result with its ground-truth scores (`isojax.eval.metrics.truth_scores`) in ``ground_truth``."""
    from .eval.metrics import pair_context, truth_scores

    ctx = pair_context(geo_src, geo_tgt, b_src.base_idx, b_tgt.base_idx, result.D_src, result.D_tgt,
                       radius=result.radius, cutoff=result.config.neighbor_cutoff(result.radius),
                       ground_truth=ground_truth, frames=frames)
    return dataclasses.replace(result, ground_truth=truth_scores(ctx, result.perm, result.perm_initial))
