"""The default method, on one screen: symmetric flips resolved by tracking hypotheses coarse to fine, then every
vertex given an image. It goes beyond the paper (whose method stays `MatchConfig.paper()`, in `isojax.pipeline`).

    coarse bases (r)     M hypotheses: lowest-L sign patterns -> Hungarian -> greedy          (isojax.hypotheses)
    fine bases (r / 2)   each hypothesis carried down: predicted map -> Hungarian -> greedy    (isojax.hypotheses)
    prune                fine-level orientation (mirrors), duplicates, the best few by D_iso   (isojax.hypotheses)
    per survivor         vertex-level refinement of its fine matches, dense map by local
                         trilateration, then ZoomOut restricted to local candidates           (isojax.dense)
    choose               at the dense level: spectral residual, functional-map commutativity,
                         local rigidity, WKS and mean-curvature agreement (no ground truth)
    result               the winner's dense map; its images of the coarse bases

Inputs are two `MeshGeodesics`; every Dijkstra row comes from them (scipy, float64, cast once at the JAX boundary).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from . import hypotheses as hyp
from .batch import pad, pad_pair
from .config import MatchConfig
from .cost import isometry_measures
from .dense import (
    anchor_weights,
    candidate_count,
    exact_dense,
    exact_votes,
    local_rigidity,
    refine_vertices,
    spectral_residual,
    target_neighborhoods,
    trilaterate,
    vertex_bucket,
    zoomout_local,
)
from .laplacian import mean_curvature, spectrum, wks, wks_energies
from .orientation import neighbor_triples, orientation_agreement, tangent_directions
from .result import MatchResult
from .sampling import sample_bases
from .signflip import sign_patterns

__all__ = ["track", "WEIGHTS", "score_tracked", "hypothesis_maps"]

#: How the dense-level evidence is combined in the choice (relative excess over the best survivor, weighted).
WEIGHTS = {"spectral": 1.0, "commutativity": 1.0, "rigidity": 1.0, "wks": 1.0, "curvature": 1.0}

# Fixed parameters of the dense stage (normalised distances; unit-area spectra), as measured in docs/results.md.
_SAME_FACTOR = 0.25  # two hypotheses whose fine images are within this many r on average are one
_MIN_ORIENTATION = 0.5  # fine-level orientation agreement below which a hypothesis is a mirror
_REFINE_SCALE = 0.15  # anchor weights exp(-d / scale) of the vertex refinement
_N_EIG, _ZOOMOUT = 80, (10, 80, 5)  # eigenpairs; ZoomOut's (k_init, k_final, step)
_N_NB, _N_SUB = 128, 2000  # local candidates per vertex in ZoomOut; source vertices searched in its iterations
_TRI_K, _TRI_EPS = 12, 0.02  # landmarks per vertex and weight offset of the trilateration
_RIGIDITY_RADIUS, _SPECTRAL_K, _PROBES = 0.1, 40, 2000
_EXACT_TOL = 1e-5  # two normalised distances agree exactly within this (float32 rounding of equal Dijkstra rows)


def track(geo_src, geo_tgt, b_src, b_tgt, config: MatchConfig, tm) -> tuple[MatchResult, dict]:
    """The tracked method on two shapes whose coarse bases are sampled (`isojax.pipeline` does the loading and the
    sampling; ``tm`` is its `StageTimer`).

    Returns:
      ``(result, state)``: the `MatchResult` (``dense_map`` and ``choice`` set) and what scoring reuses (the coarse
      target bases).
    """
    dt = np.dtype(jnp.zeros(()).dtype)  # JAX's default float
    with tm("base_geodesics"):
        coarse = hyp.make_level(geo_src, geo_tgt, b_src, b_tgt)
    with tm("hypotheses"):  # M maps at the coarse level, carried to the fine level
        hc, sign_scores = hyp.build_coarse(coarse, config)
        r1 = coarse.radius / 2
        fine = hyp.make_level(geo_src, geo_tgt,
                              sample_bases(geo_src, r1, rule=config.sampling, seed=config.seed + 100, min_bases=7),
                              sample_bases(geo_tgt, r1, rule=config.sampling, seed=config.seed + 101, min_bases=7))
        hf = hyp.carry_to_fine(geo_src, geo_tgt, coarse, fine, hc, config)
    with tm("orientation"):
        orient = hyp.orientation_of(geo_src, geo_tgt, fine, hf, config)
        surv = hyp.prune(fine, hf, orient, keep=config.survivors, min_orientation=_MIN_ORIENTATION,
                         same_factor=_SAME_FACTOR)
    with tm("spectra"):
        spec_s, spec_t = spectrum(geo_src.mesh, _N_EIG), spectrum(geo_tgt.mesh, _N_EIG)
    nv, nvt = geo_src.n_vertices, geo_tgt.n_vertices
    Vsp, Vtp, Pf, nf = vertex_bucket(nv), vertex_bucket(nvt), fine.pair.size, fine.n
    src_f, tgt_f = fine.b_src.base_idx, fine.b_tgt.base_idx
    S_rows = geo_src.normalized_rows(src_f)
    DS = jnp.asarray(fine.pair.D_src)
    with tm("vertex_refinement"):  # each survivor's fine matches moved to their best-fitting vertices
        lm_T, lm_mask = [], []
        for h in surv:
            p = hf.perm[h]
            ok = pad(p >= 0, (Pf,), bool, False)
            W = anchor_weights(DS, jnp.asarray(ok), _REFINE_SCALE)
            img = tgt_f[np.maximum(p, 0)]
            for _ in range(config.refine_rounds):
                rows = pad(geo_tgt.normalized_rows(img), (Pf, Vtp), dt, 1e3)
                new = np.asarray(refine_vertices(jnp.asarray(rows), DS, W, jnp.asarray(ok)).img, np.int64)[:nf]
                moved = np.where(ok[:nf], new, img)
                if np.array_equal(moved, img):
                    break
                img = moved
            lm_T.append(geo_tgt.normalized_rows(img))
            lm_mask.append(ok)
    with tm("dense"):  # trilateration from the refined matches, then ZoomOut near each image
        n_cand = candidate_count(S_rows, fine.radius, nvt, nv)
        Sp = jnp.asarray(pad(S_rows, (Pf, Vsp), dt, 10.0))
        img0 = [trilaterate(Sp, jnp.asarray(pad(T, (Pf, Vtp), dt, 1e3)),
                            jnp.asarray(m), DS, k=_TRI_K, n_cand=n_cand, eps=_TRI_EPS)[0]
                for T, m in zip(lm_T, lm_mask, strict=True)]
        nb = target_neighborhoods(geo_tgt.mesh.vertices, _N_NB)
        nbrs = jnp.asarray(pad(nb, (Vtp, nb.shape[1])))
        rng = np.random.default_rng(config.seed)
        sub = np.arange(nv) if _N_SUB >= nv else np.sort(rng.choice(nv, _N_SUB, replace=False))
        sub = jnp.asarray(pad(sub, (min(_N_SUB, Vsp),), fill=int(sub[0])))  # a static length; repeats are harmless
        phi_s = jnp.asarray(pad(spec_s.evecs, (Vsp, spec_s.evecs.shape[1]), dt))
        mass_s = jnp.asarray(pad(spec_s.mass, (Vsp,), dt))
        phi_t = jnp.asarray(pad(spec_t.evecs, (Vtp, spec_t.evecs.shape[1]), dt))
        out = [zoomout_local(phi_s, mass_s, phi_t, nbrs, i0, sub, k_init=_ZOOMOUT[0], k_final=_ZOOMOUT[1],
                             step=_ZOOMOUT[2]) for i0 in img0]
        dense_all = [np.asarray(o[0], dtype=np.int64)[:nv] for o in out]
        C_all = [np.asarray(o[1], dtype=np.float64) for o in out]
    with tm("choice"):
        terms = _evidence(geo_src, geo_tgt, spec_s, spec_t, S_rows, phi_s, mass_s, phi_t, dense_all, C_all, config)
        report = hyp.choose({int(h): t for h, t in zip(surv, terms, strict=True)}, WEIGHTS, surv)
        win = int(np.flatnonzero(surv == report.winner)[0])
        dense = dense_all[win]
    with tm("exact"):  # an exact isometry (e.g. a relabelled copy) is detected and the map snapped to it
        dense = _snap_exact(geo_tgt, dense, src_f, Sp, DS, fine.pair.mask_src, Vtp, Pf, nf, n_cand, dt)
    with tm("result"):
        result = _result(geo_src, geo_tgt, coarse, hc, hf, orient, surv, sign_scores, report, dense, config)
    survivors = {}
    for h, d in zip(surv, dense_all, strict=True):  # each survivor's dense map, input files' vertex order
        f = np.full(geo_src.mesh.n_input_vertices, -1, dtype=np.int64)
        f[geo_src.mesh.to_file_index(np.arange(nv))] = geo_tgt.mesh.to_file_index(d)
        survivors[int(h)] = f
    return result, {"coarse_target_bases": coarse.b_tgt.base_idx, "survivor_maps": survivors}


def hypothesis_maps(source, target, config: MatchConfig | None = None) -> tuple[MatchResult, dict]:
    """`isojax.match` with the tracked method, and the dense map of every hypothesis that reached the final choice
    (before the winner's polish): ``(result, {hypothesis: dense_map})``, to see what the choice weighed."""
    from . import pipeline

    config = MatchConfig() if config is None else config
    if config.method != "tracked":
        from .errors import ConfigError

        raise ConfigError("hypothesis_maps needs the tracked method; leave out MatchConfig.paper()")
    from ._timing import StageTimer

    tm = StageTimer()
    geo_src, geo_tgt = pipeline.prepare(source, target, config)
    b_src, b_tgt = pipeline.sample_pair(geo_src, geo_tgt, config)
    result, state = track(geo_src, geo_tgt, b_src, b_tgt, config, tm)
    return dataclasses.replace(result, timings=tm.totals()), state["survivor_maps"]


def _snap_exact(geo_tgt, dense, src_f, Sp, DS, mask, Vtp: int, Pf: int, nf: int, n_cand: int, dt) -> np.ndarray:
    """The winner's dense map snapped to an exact isometry where the pair is one: when at least a quarter of the
    fine bases' image distances agree with the source's to `_EXACT_TOL`, the fine images are moved by `exact_votes`
    (a majority of exactly placed points outvotes a wrongly placed limb) and every vertex by `exact_dense`. On any
    other pair nothing agrees that closely and the map is returned unchanged, at the cost of one row per fine base."""
    img = dense[src_f]
    m = np.asarray(mask)[:nf]
    for _ in range(2):
        rows = geo_tgt.normalized_rows(img)
        agree = np.abs(rows[:, img] - np.asarray(DS)[:nf, :nf]) < _EXACT_TOL
        pairs = m[:, None] & m[None, :] & ~np.eye(nf, dtype=bool)
        if agree[pairs].mean() < 0.25:
            return dense
        R = jnp.asarray(pad(rows, (Pf, Vtp), dt, 1e3))
        best, votes, now = (np.asarray(x) for x in exact_votes(R, DS, jnp.asarray(mask), _EXACT_TOL))
        move = (votes[:nf] >= 0.5 * (m.sum() - 1)) & (votes[:nf] > now[:nf])
        if not move.any():
            break
        img = np.where(move, best[:nf].astype(np.int64), img)
    T_lm = jnp.asarray(pad(geo_tgt.normalized_rows(img), (Pf, Vtp), dt, 1e3))
    out = exact_dense(Sp, T_lm, jnp.asarray(mask), DS, jnp.asarray(pad(dense, (Sp.shape[1],)), jnp.int32),
                      k=_TRI_K, n_cand=n_cand, tol=_EXACT_TOL)
    return np.asarray(out, dtype=np.int64)[: len(dense)]


def _evidence(geo_src, geo_tgt, spec_s, spec_t, S_rows, phi_s, mass_s, phi_t, dense_all, C_all, config) -> list:
    """Per survivor: the dense-level terms the choice weighs (lower is better for each)."""
    nv = geo_src.n_vertices
    Vs, Vt = geo_src.mesh.vertices / geo_src.diameter, geo_tgt.mesh.vertices / geo_tgt.diameter
    probe = np.sort(np.random.default_rng(config.seed + 7).choice(nv, min(nv, _PROBES), replace=False))
    nbr_mask = S_rows[:, probe] < _RIGIDITY_RADIUS
    lam_s, lam_t = spec_s.evals[: _ZOOMOUT[1]], spec_t.evals[: _ZOOMOUT[1]]
    energies, sigma = wks_energies(spec_s, spec_t, 32)
    w_s, w_t = np.log(wks(spec_s, energies, sigma) + 1e-300), np.log(wks(spec_t, energies, sigma) + 1e-300)
    H_s, H_t = mean_curvature(geo_src.mesh), mean_curvature(geo_tgt.mesh)
    a_s = spec_s.mass / spec_s.mass.sum()
    out = []
    for d, C in zip(dense_all, C_all, strict=True):
        img = jnp.asarray(pad(d, (phi_s.shape[0],)), jnp.int32)
        comm = np.linalg.norm(lam_s[:, None] * C - C * lam_t[None, :]) / max(np.linalg.norm(C), 1e-300) / lam_s[-1]
        out.append(dict(spectral=float(spectral_residual(phi_s, mass_s, phi_t, img, k=_SPECTRAL_K)),
                        commutativity=float(comm),
                        rigidity=float(np.mean(local_rigidity(Vs[probe], Vt[d[probe]], nbr_mask))),
                        wks=float(a_s @ np.abs(w_s - w_t[d]).mean(axis=1)),
                        curvature=float(a_s @ np.abs(H_s - H_t[d]))))
    return out


def _result(geo_src, geo_tgt, coarse, hc, hf, orient, surv, sign_scores, report, dense, config) -> MatchResult:
    """The `MatchResult` of the tracked method: the coarse source bases and their images in the winner's dense map
    (``base_idx_tgt[i]`` is the image of source base i, ``perm`` the identity)."""
    w = report.winner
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
    fs, ft = tangent_directions(geo_src, src, r), tangent_directions(geo_tgt, img, r)
    orientation = orientation_agreement(fs, ft, np.arange(n), coarse.D_src, cutoff,
                                        neighbor_triples(coarse.D_src, cutoff))
    signs = sign_patterns(config.k)
    survivors = set(int(s) for s in surv)
    candidates = [dict(pattern=int(hc.pattern[i]), signs=signs[hc.pattern[i]].astype(int).tolist(),
                       score=float(hc.score[i]), d_iso_coarse=float(hc.d_iso[i]), d_iso_fine=float(hf.d_iso[i]),
                       orientation_fine=float(orient[i]), survived=i in survivors,
                       choice_score=report.scores.get(i))
                  for i in range(len(hc.perm))]
    dense_file = np.full(geo_src.mesh.n_input_vertices, -1, dtype=np.int64)
    dense_file[geo_src.mesh.to_file_index(np.arange(geo_src.n_vertices))] = geo_tgt.mesh.to_file_index(dense)
    ident = np.arange(n, dtype=np.int64)
    return MatchResult(
        base_idx_src=geo_src.mesh.to_file_index(src), base_idx_tgt=geo_tgt.mesh.to_file_index(img),
        perm=ident, perm_initial=ident.copy(), radius=r,
        d_iso_initial=float(hc.d_iso[w]), d_iso=float(iso.d_iso),
        v_iso_max_initial=float("nan"), v_iso_max=float(iso.v_iso_max),
        d_iso_trace=np.array([hc.d_iso[w], float(iso.d_iso)]), n_sweeps=0, converged=True,
        signs=signs[hc.pattern[w]], sign_scores=np.asarray(sign_scores, np.float64),
        orientation_initial=float(orient[w]), orientation=float(orientation),
        candidates=candidates, chosen=w, ground_truth=None, timings={}, D_src=coarse.D_src, D_tgt=D_img,
        config=config, dense_map=dense_file, choice=report.to_dict())


def score_tracked(result: MatchResult, geo_src, geo_tgt, ground_truth, state: dict) -> MatchResult:
    """The tracked result scored by the one scorer at its bases (`isojax.eval.metrics.truth_scores`), with the
    base-to-base floor of its coarse target bases beside it (the vertex-level map goes below it) and the dense map's
    Princeton errors (``dense_mean``, ``dense_within_005``, on a seeded sample of 1000 listed vertices)."""
    from .eval.groundtruth import truth_distances
    from .eval.metrics import dense_errors, pair_context, truth_scores

    src = geo_src.mesh.from_file_index(result.base_idx_src)
    img = geo_tgt.mesh.from_file_index(result.base_idx_tgt)
    ctx = pair_context(geo_src, geo_tgt, src, img, result.D_src, result.D_tgt, radius=result.radius,
                       cutoff=result.config.neighbor_cutoff(result.radius), ground_truth=ground_truth)
    # The tracked result has no separate initial map at its bases: no _initial ground-truth keys.
    scores = {k: v for k, v in truth_scores(ctx, result.perm, result.perm_initial).items()
              if not k.endswith("_initial")}
    G = truth_distances(ground_truth, geo_src, geo_tgt, src, state["coarse_target_bases"])[0]
    scores["d_ground_floor"] = float(G.min(axis=1).mean())
    err = dense_errors(result.dense_map, geo_src, geo_tgt, ground_truth)
    scores.update(dense_mean=float(err.mean()), dense_within_005=float(np.mean(err <= 0.05)))
    return dataclasses.replace(result, ground_truth=scores)
