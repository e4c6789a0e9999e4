"""The paper's method on one screen (`MatchConfig.paper()`, Sahillioglu & Yemez 2010, Sec. 3-5):

    sampled bases -> base geodesics -> spectral embedding -> 2^K sign flips -> Hungarian -> greedy -> orientation

`run` takes two shapes whose bases are sampled (`isojax.pipeline.match` loads and samples) and returns the
`MatchResult`; `isojax.paper.engine` runs the same stages batched over many pairs and finishes each pair with
`finish`. NumPy/SciPy (Dijkstra) meets JAX at one boundary, `pad_pair`.
"""

from __future__ import annotations

import numpy as np

from .._timing import no_timer
from ..config import MatchConfig
from ..geometry.orientation import neighbor_triples, orientation_agreement, tangent_directions
from ..result import MatchResult, PaperDetails
from ..stages.assignment import patch_curvature
from ..stages.batch import Candidates, PaddedPair, SpectralOutput, assign_all, pad_pair, refine_stage, run_stages
from ..stages.signflip import sign_patterns

__all__ = ["run", "curvature_term", "stages", "assign", "finish"]


def run(geo_src, geo_tgt, b_src, b_tgt, config: MatchConfig, timer=no_timer) -> MatchResult:
    """The paper's method on two shapes with sampled `Bases` (no timings set; ``timer`` times the stages)."""
    with timer("base_geodesics"):
        D_src, D_tgt = geo_src.pairwise(b_src.base_idx), geo_tgt.pairwise(b_tgt.base_idx)
    pair = pad_pair(D_src, D_tgt)  # the NumPy/JAX boundary
    kappa = curvature_term(pair, geo_src, geo_tgt, b_src, b_tgt, config)
    spec, cands = stages(pair, kappa, b_src.radius, config, timer)  # Sec. 4-5, from each candidate sign pattern
    with timer("orientation"):  # the mirror-flip check, the choice among the candidates, the result
        return finish(geo_src, geo_tgt, b_src, b_tgt, D_src, D_tgt, spec, cands, config)


def curvature_term(pair: PaddedPair, geo_src, geo_tgt, b_src, b_tgt, config: MatchConfig):
    """``[P, P]`` padded |kappa_i - kappa_j| of patch curvatures for ``assignment_cost="l2+curvature"``, else None."""
    if config.assignment_cost != "l2+curvature":
        return None
    k_src = patch_curvature(geo_src.mesh, b_src, geo_src.diameter)
    k_tgt = patch_curvature(geo_tgt.mesh, b_tgt, geo_tgt.diameter)
    return pair.pad(np.abs(k_src[:, None] - k_tgt[None, :]))


def stages(pair: PaddedPair, kappa, radius: float, config: MatchConfig, timer=no_timer):
    """`isojax.stages.batch.run_stages` with the paper's options: M = 1 candidate for the paper's flips
    (``flip_candidates`` with ``flips="orientation"``), the configured initial matching (`assign`), and with
    ``soft="refine"`` the soft solver after the greedy (`_soft_refined`)."""
    spec, cands = run_stages(pair, kappa, config.neighbor_cutoff(radius), config.spectral_options(),
                             config.greedy_options(), assign=lambda cost, p: assign(cost, p, config), timer=timer)
    if config.soft == "refine":
        with timer("greedy"):
            cands = _soft_refined(pair, cands, radius, config)
    return spec, cands


def assign(cost, pair: PaddedPair, config: MatchConfig) -> np.ndarray:
    """Sec. 5.1: ``[M, P]`` int32 initial maps, one per candidate cost matrix ``[M, P, P]``: SciPy's or optax's
    Hungarian (the same matching), or with ``soft="initial"`` the soft solver's rounded map started from each cost."""
    if config.soft == "initial":
        import jax

        from ..soft import soft_match

        def one(C):
            return soft_match(pair.D_src, pair.D_tgt, pair.mask_src, pair.mask_tgt, C, init_kind="cost").perm

        return np.asarray(jax.vmap(one)(cost))
    return assign_all(cost, pair.mask_src, pair.mask_tgt, config.assignment_solver)


def _soft_refined(pair: PaddedPair, cands: Candidates, radius: float, config: MatchConfig) -> Candidates:
    """Each candidate's map refined by the soft solver, then polished by the greedy; per candidate, the better of
    that and the greedy's own map by D_iso (the initial map and its measures stay the Hungarian's)."""
    import jax

    from ..soft import soft_refine

    soft = np.asarray(jax.vmap(lambda p: soft_refine(pair.D_src, pair.D_tgt, p, pair.mask_src, pair.mask_tgt))(
        cands.perm))
    polished = Candidates(*(np.asarray(x) for x in refine_stage(
        pair.D_src, pair.D_tgt, soft, pair.mask_src, pair.mask_tgt, neighbor_cutoff=config.neighbor_cutoff(radius),
        **config.greedy_options()._asdict())))
    better = polished.d_iso < cands.d_iso
    pick = lambda a, b: np.where(better.reshape(-1, *[1] * (a.ndim - 1)), b, a)  # noqa: E731
    return cands._replace(perm=pick(cands.perm, polished.perm), d_iso=pick(cands.d_iso, polished.d_iso),
                          v_iso_max=pick(cands.v_iso_max, polished.v_iso_max),
                          d_iso_trace=pick(cands.d_iso_trace, polished.d_iso_trace),
                          n_sweeps=pick(cands.n_sweeps, polished.n_sweeps),
                          converged=pick(cands.converged, polished.converged))


def finish(geo_src, geo_tgt, b_src, b_tgt, D_src, D_tgt, spec: SpectralOutput, cands: Candidates,
           config: MatchConfig) -> MatchResult:
    """The orientation check of every candidate, the choice among them, and the `MatchResult` (NumPy, one pair)."""
    radius, n = b_src.radius, len(D_src)
    cutoff = config.neighbor_cutoff(radius)
    frames = (tangent_directions(geo_src, b_src.base_idx, radius),
              tangent_directions(geo_tgt, b_tgt.base_idx, radius))
    triples = neighbor_triples(D_src, cutoff)

    def agreement(perms):
        return np.array([orientation_agreement(*frames, p[:n], D_src, cutoff, triples) for p in perms])

    orient_initial, orient = agreement(cands.perm_initial), agreement(cands.perm)
    c = _choose(orient, config)
    patterns, scores = np.asarray(spec.patterns), np.asarray(spec.scores, dtype=np.float64)
    signs = sign_patterns(config.k)
    candidates = [
        dict(pattern=int(p), signs=signs[p].astype(int).tolist(), sign_score=float(scores[p]),
             d_iso_initial=float(cands.d_iso_initial[i]), d_iso=float(cands.d_iso[i]),
             orientation_initial=float(orient_initial[i]), orientation=float(orient[i]))
        for i, p in enumerate(patterns)
    ]
    one = cands.take(c)
    perm = one.perm[:n].astype(np.int64)
    base_idx_tgt = geo_tgt.mesh.to_file_index(b_tgt.base_idx)
    return MatchResult(
        base_idx_src=geo_src.mesh.to_file_index(b_src.base_idx), base_idx_tgt=base_idx_tgt,
        images=np.where(perm >= 0, base_idx_tgt[np.maximum(perm, 0)], -1), radius=radius,
        d_iso=float(one.d_iso), v_iso_max=float(one.v_iso_max), orientation=float(orient[c]), dense_map=None,
        ground_truth=None, timings={}, config=config, D_src=D_src, D_tgt=D_tgt,
        paper=PaperDetails(
            perm=perm, perm_initial=one.perm_initial[:n].astype(np.int64), d_iso_initial=float(one.d_iso_initial),
            v_iso_max_initial=float(one.v_iso_max_initial), orientation_initial=float(orient_initial[c]),
            d_iso_trace=np.asarray(one.d_iso_trace[: int(one.n_sweeps) + 1], dtype=np.float64),
            n_sweeps=int(one.n_sweeps), converged=bool(one.converged), signs=signs[patterns[c]],
            sign_scores=scores, candidates=candidates, chosen=c))


def _choose(orientation: np.ndarray, config: MatchConfig) -> int:
    """Candidates are in increasing L. The paper keeps the first; ``flips="orientation"`` keeps the first whose map
    keeps orientation (a mirror flip reverses it). Choosing by D_iso instead would trade mirror flips for
    orientation-keeping "rotation" flips, which D_iso cannot tell from the truth at this scale."""
    if config.flips == "paper":
        return 0
    keeps = np.flatnonzero(np.nan_to_num(orientation, nan=1.0) >= 0.5)
    return int(keeps[0]) if len(keeps) else 0
