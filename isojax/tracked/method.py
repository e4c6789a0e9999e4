"""The default method, on one screen: symmetric flips resolved by tracking hypotheses coarse to fine, then every
vertex given an image. It goes beyond the paper (whose method stays `MatchConfig.paper()`, in `isojax.paper`).

    coarse bases (r)     M hypotheses: lowest-L sign patterns -> Hungarian -> greedy          (hypotheses)
    fine bases (r / 2)   each hypothesis carried down: predicted map -> Hungarian -> greedy    (hypotheses)
    prune                fine-level orientation (mirrors), duplicates, the best few by D_iso   (hypotheses)
    per survivor         vertex-level refinement of its fine matches, dense map by local
                         trilateration                                                         (dense)
    contenders           the survivors whose choice score on those maps is within ``zoomout_gap`` of the
                         best (at most ``zoomout_top``), finished by ZoomOut restricted to
                         local candidates (its final search starts each vertex outside the
                         subsample from its nearest subsampled vertex's image)                (dense, choice)
    choose               among the contenders' finished maps: spectral residual, functional-map
                         commutativity, local rigidity, WKS and mean-curvature agreement
                         (no ground truth)                                                     (choice)
    finish the winner    on a source finer than ``winner_reference`` (5000 vertices), the winner's
                         trilaterated map finished by ZoomOut again in neighbourhoods grown with
                         the mesh (the choice is unchanged)                                    (dense)
    exact isometry       a relabelled copy is detected and the map snapped to it               (dense)
    result               the winner's dense map; its images of the coarse bases

Every knob is in ``config.tracked`` (`isojax.config.TrackedOptions`), every seed in ``config.seeds``. Inputs are two
`MeshGeodesics`; every Dijkstra row comes from them (scipy, float64, cast once at the JAX boundary). Where the process
may use two cores, the two spectra are solved in the helper process (`isojax.geometry.helper`) while the hypotheses
are found, and each survivor's refinement, trilateration and ZoomOut run on two threads (`isojax._threads.each`):
the same maps, bit for bit, as on one core.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._threads import each
from .._timing import no_timer
from ..config import MatchConfig
from ..geometry.helper import spectra_later
from ..geometry.orientation import neighbor_triples, orientation_agreement, tangent_directions
from ..result import MatchResult, TrackedDetails
from ..stages.batch import pad_pair
from ..stages.cost import isometry_measures
from ..stages.signflip import sign_patterns
from .choice import ChoiceReport, ambiguity, choose, evidence, evidence_context
from .dense import (
    candidate_count,
    fine_landmarks,
    map_of,
    mesh_neighborhoods,
    refine_images,
    snap_exact,
    trilaterated_map,
    widened,
    zoomout_inputs,
    zoomout_map,
)
from .hypotheses import (
    FINE_BUCKET,
    Hypotheses,
    Level,
    build_coarse,
    carry_to_fine,
    fine_bases,
    make_level,
    orientation_of,
    prune,
)

__all__ = ["run"]


def run(geo_src, geo_tgt, b_src, b_tgt, config: MatchConfig, timer=no_timer) -> MatchResult:
    """The tracked method on two shapes with sampled coarse `Bases` (no timings set; ``timer`` times the stages)."""
    opts, seeds = config.tracked, config.seeds
    dtype = np.dtype(jnp.zeros(()).dtype)  # JAX's default float
    # the spectra are solved in the helper process (where there is one) while this one finds the hypotheses
    spectra = spectra_later([geo_src.mesh, geo_tgt.mesh], opts.n_eigenpairs)
    with timer("base_geodesics"):
        coarse = make_level(geo_src, geo_tgt, b_src, b_tgt)
    r = coarse.radius
    with timer("hypotheses"):  # M maps at the coarse level, carried to the fine level
        coarse_hyp, sign_scores = build_coarse(coarse, config)
        fine = make_level(geo_src, geo_tgt, *fine_bases(geo_src, geo_tgt, r, config), step=FINE_BUCKET)
        fine_hyp = carry_to_fine(geo_src, geo_tgt, coarse, fine, coarse_hyp, config)
    with timer("orientation"):
        orient = orientation_of(geo_src, geo_tgt, fine, fine_hyp, config)
        clouds = geo_src.mesh.is_point_cloud and geo_tgt.mesh.is_point_cloud
        extra = max(opts.cloud_survivors - opts.survivors, 0) if clouds else 0  # a pair of clouds: more may survive
        survivors = prune(fine, fine_hyp, orient, keep=opts.survivors, min_orientation=opts.min_orientation,
                          same_factor=opts.same_factor, extra=extra, ratio=opts.cloud_survivor_ratio)
    lm = fine_landmarks(geo_src, geo_tgt, fine)
    matched = {int(h): np.pad(fine_hyp.perm[h] >= 0, (0, lm.size - lm.n)) for h in survivors}
    n_src, n_tgt = geo_src.n_vertices, geo_tgt.n_vertices  # counts of target vertices scale with n_tgt / n_src
    with timer("vertex_refinement"):  # each survivor's fine matches moved to their best-fitting vertices
        n_refine = opts.target_count(opts.refine_candidates, n_tgt, n_src)
        images = each(lambda h: refine_images(geo_tgt, lm, fine.b_tgt.base_idx[np.maximum(fine_hyp.perm[h], 0)],
                                              matched[h], rounds=opts.refine_rounds, scale=opts.refine_scale * r,
                                              n_cand=n_refine), matched)
    # early: a first choice on the trilaterated maps picks the contenders ZoomOut finishes
    nv, early = geo_src.n_vertices, opts.zoomout_top < len(survivors) or (
        opts.zoomout_gap is not None and len(survivors) > 1)
    n_nb, n_wide = opts.zoomout_neighbor_count(n_tgt, n_src), opts.winner_neighbor_count(n_tgt, n_src)
    with timer("dense"):  # trilateration from the refined matches, and what else needs no spectra
        n_cand = candidate_count(lm.rows, fine.radius, geo_tgt.n_vertices, geo_src.n_vertices,
                                 factor=opts.candidate_factor)
        tri = each(lambda h: trilaterated_map(lm, geo_tgt, images[h], matched[h],
                                              k=opts.trilateration_k, n_cand=n_cand, eps=opts.trilateration_eps * r),
                   matched)
        for n in sorted({n_nb, n_wide}, reverse=True):  # remembered for zoomout_inputs and widened (one query)
            mesh_neighborhoods(geo_tgt.mesh, n)
    with timer("spectra"):  # what is left of solving them (all of it without a helper)
        spec_src, spec_tgt = spectra()
    with timer("dense"):
        zo = zoomout_inputs(spec_src, spec_tgt, geo_tgt.mesh, n_neighbors=n_nb,
                            n_subsample=opts.zoomout_subsample, seed=seeds.subsample, dtype=dtype,
                            geo_src=geo_src if opts.zoomout_spread else None)
        first = {h: (np.asarray(img, np.int64)[:nv], np.asarray(
            map_of(zo.phi_src, zo.mass_src, zo.phi_tgt, img, k=opts.evidence_k), np.float64))
            for h, img in tri.items()} if early else {}

    def finish(hs) -> None:  # ZoomOut near each image, for the survivors in hs not finished yet
        with timer("zoomout"):
            maps.update(each(lambda h: zoomout_map(tri[h], zo, opts.zoomout, nv), [h for h in hs if h not in maps]))

    with timer("choice"):  # what the evidence needs of the pair, for every set of maps scored below
        context = evidence_context(geo_src, geo_tgt, spec_src, spec_tgt, lm.rows, r, config)

    def terms_of(of: dict) -> dict:
        with timer("choice"):
            return dict(zip(of, evidence(geo_src, geo_tgt, spec_src, spec_tgt, lm.rows, zo, [m for m, _ in of.values()],
                                         [C for _, C in of.values()], r, config, context), strict=True))

    maps: dict = {}
    weights = opts.cloud_weights if clouds else opts.weights
    finish(matched if not early or opts.zoomout_all else ())
    if early:  # the best few on their trilaterated maps are finished by ZoomOut, and the choice made among them
        first_choice = choose(terms_of(first), weights, survivors)
        ranked = sorted(first_choice.scores, key=first_choice.scores.get)
        best = first_choice.scores[ranked[0]]
        contenders = [h for h in ranked[: opts.zoomout_top] if opts.zoomout_gap is None or
                      first_choice.scores[h] - best <= opts.zoomout_gap]
        # a lone contender on a mesh finer than winner_reference is finished below, in the wider neighbourhoods only
        finish(contenders if len(contenders) > 1 or n_wide == n_nb else ())
    else:
        first_choice, contenders = None, [int(s) for s in survivors]
    # Each map's evidence is its own: with zoomout_all the contenders' terms are read from every finished map's. A
    # lone contender (zoomout_top=1, or alone within zoomout_gap) wins by the first choice: its finished map is not
    # scored again.
    alone = len(contenders) == 1 and first_choice is not None
    finished = terms_of(maps) if early and opts.zoomout_all else {} if alone else \
        terms_of({h: maps[h] for h in contenders})
    final = first_choice if alone else choose({h: finished[h] for h in contenders}, weights, contenders)
    report = final._replace(
        survivors=[int(s) for s in survivors], contenders=contenders,
        trilateration_scores=None if first_choice is None else first_choice.scores,
        trilateration_terms=None if first_choice is None else first_choice.terms,
        zoomout_terms=finished if early and opts.zoomout_all else None)
    with timer("choice"):  # a warning for a pick whose curvature disagrees more than right maps' do
        a = ambiguity(report, geo_src.mesh, geo_tgt.mesh)
        report = report._replace(ambiguity=a, ambiguous=bool(a >= opts.ambiguity_threshold))
    if report.ambiguous and opts.ambiguity_repick and len(survivors) > 1:
        # a second look: every survivor finished, and the one whose map agrees best with the curvature wins
        finish(matched)
        looked = terms_of({h: maps[h] for h in matched})
        pick = min(looked, key=lambda h: (looked[h]["curvature_median"], h))
        if pick != report.winner:
            report = report._replace(winner=pick, runner_up=report.winner, rechosen_from=report.winner)
    maps = {h: maps.get(h, first.get(h)) for h in matched}  # a survivor that lost keeps its trilaterated map
    if n_wide > n_nb:  # the winner finished once more, in wider neighbourhoods (winner_reference)
        with timer("zoomout"):
            maps[report.winner] = zoomout_map(tri[report.winner], widened(zo, geo_tgt.mesh, n_wide), opts.zoomout, nv)
    dense, exact = maps[report.winner][0], False
    if opts.exact_isometry:
        with timer("exact"):  # an exact isometry (e.g. a relabelled copy) is detected and the map snapped to it
            dense, exact = snap_exact(geo_tgt, dense, lm, k=opts.trilateration_k, n_cand=n_cand, tol=opts.exact_tol)
    if exact:  # a relabelled copy: nothing to warn of
        report = report._replace(ambiguous=False)
    with timer("result"):
        return _result(geo_src, geo_tgt, coarse, coarse_hyp, fine_hyp, orient, report, sign_scores, dense, exact,
                       {h: m for h, (m, _) in maps.items()}, config)


def _file_order(geo_src, geo_tgt, dense: np.ndarray) -> np.ndarray:
    """A dense map in loaded indices -> the input files' vertex order (-1 for a dropped source vertex)."""
    return geo_src.mesh.to_file_order(geo_tgt.mesh.to_file_index(dense))


def _result(geo_src, geo_tgt, coarse: Level, coarse_hyp: Hypotheses, fine_hyp: Hypotheses, orient,
            report: ChoiceReport, sign_scores, dense, exact: bool, survivor_maps: dict,
            config: MatchConfig) -> MatchResult:
    """The `MatchResult`: the coarse bases of both shapes, and each source base's image in the winner's dense map."""
    src = coarse.b_src.base_idx
    img = dense[src]
    n = len(src)
    D_img = geo_tgt.pairwise(img)
    y = pad_pair(coarse.D_src, D_img)
    p = np.full(y.size, -1, dtype=np.int32)
    p[:n] = np.arange(n)
    iso = isometry_measures(y.D_src, y.D_tgt, p, y.mask_src)
    r = coarse.radius
    cutoff = config.neighbor_cutoff(r)
    frames_src, frames_img = tangent_directions(geo_src, src, r), tangent_directions(geo_tgt, img, r)
    orientation = orientation_agreement(frames_src, frames_img, np.arange(n), coarse.D_src, cutoff,
                                        neighbor_triples(coarse.D_src, cutoff))
    signs = sign_patterns(config.k)
    survived = set(report.survivors)
    hypotheses = [dict(pattern=int(coarse_hyp.pattern[i]), signs=signs[coarse_hyp.pattern[i]].astype(int).tolist(),
                       sign_score=float(coarse_hyp.sign_score[i]), d_iso_coarse=float(coarse_hyp.d_iso[i]),
                       d_iso_fine=float(fine_hyp.d_iso[i]), orientation_fine=float(orient[i]), survived=i in survived,
                       choice_score=report.scores.get(i))
                  for i in range(len(coarse_hyp.perm))]
    return MatchResult(
        base_idx_src=geo_src.mesh.to_file_index(src), base_idx_tgt=geo_tgt.mesh.to_file_index(coarse.b_tgt.base_idx),
        images=geo_tgt.mesh.to_file_index(img), radius=r, d_iso=float(iso.d_iso), v_iso_max=float(iso.v_iso_max),
        orientation=float(orientation), dense_map=_file_order(geo_src, geo_tgt, dense), ground_truth=None,
        timings={}, config=config, D_src=coarse.D_src, D_tgt=coarse.D_tgt,
        tracked=TrackedDetails(hypotheses=hypotheses, choice=report.to_dict(),
                               sign_scores=np.asarray(sign_scores, np.float64), exact_isometry=exact,
                               survivor_maps={h: _file_order(geo_src, geo_tgt, m) for h, m in survivor_maps.items()}))
