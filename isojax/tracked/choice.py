"""The tracked method's choice among its surviving hypotheses, made at the dense level without ground truth.

    evidence   per survivor's dense map: spectral residual, functional-map commutativity, local rigidity, and the
               WKS and mean-curvature disagreement of each vertex with its image, each of the last three as a mean
               and as a median (the typical vertex's: what a few parts that differ between the shapes cannot
               outweigh); lower is better for each
    choose     each term made relative to the best survivor, weighted (`isojax.config.ChoiceWeights`), summed;
               the lowest wins, the runner-up and the margin are reported
    ambiguity  the winner's curvature disagreement on the shapes' own scale: a pick to check when it is high
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config import ChoiceWeights, MatchConfig
from ..geometry.laplacian import curvature_spread, mean_curvature, wks, wks_energies
from .dense import ZoomOutInputs, local_rigidity, spectral_residual, to_device

__all__ = ["EvidenceContext", "evidence_context", "evidence", "weighted_median", "ChoiceReport", "choose",
           "ambiguity"]


class EvidenceContext(NamedTuple):
    """What `evidence` needs of a pair besides the maps, computed once per pair (`evidence_context`): the scaled
    vertices, the rigidity's probes and neighbourhoods, the eigenvalues, both shapes' log-WKS and mean curvature,
    and the source's vertex areas."""

    Vs: np.ndarray
    Vt: np.ndarray
    probe: np.ndarray
    nbr_mask: np.ndarray
    lam_s: np.ndarray
    lam_t: np.ndarray
    w_s: np.ndarray
    w_t: np.ndarray
    H_s: np.ndarray
    H_t: np.ndarray
    area: np.ndarray


def evidence_context(geo_src, geo_tgt, spec_src, spec_tgt, landmark_rows: np.ndarray, radius: float,
                     config: MatchConfig) -> EvidenceContext:
    """The `EvidenceContext` of a pair (arguments as `evidence`)."""
    opts = config.tracked
    nv = geo_src.n_vertices
    probe = np.sort(np.random.default_rng(config.seeds.probes).choice(nv, min(nv, opts.probes), replace=False))
    k = opts.evidence_k  # the WKS and the commutativity read the spectra the choice's weights were fitted with
    spec_src, spec_tgt = spec_src.first(k), spec_tgt.first(k)
    energies, sigma = wks_energies(spec_src, spec_tgt, opts.wks_energies)
    return EvidenceContext(
        Vs=geo_src.mesh.vertices / geo_src.diameter, Vt=geo_tgt.mesh.vertices / geo_tgt.diameter, probe=probe,
        nbr_mask=landmark_rows[:, probe] < opts.rigidity_radius * radius,
        lam_s=spec_src.evals, lam_t=spec_tgt.evals,
        w_s=np.log(wks(spec_src, energies, sigma) + 1e-300), w_t=np.log(wks(spec_tgt, energies, sigma) + 1e-300),
        H_s=mean_curvature(geo_src.mesh), H_t=mean_curvature(geo_tgt.mesh), area=spec_src.mass / spec_src.mass.sum())


def evidence(geo_src, geo_tgt, spec_src, spec_tgt, landmark_rows: np.ndarray, zo: ZoomOutInputs, dense_maps,
             functional_maps, radius: float, config: MatchConfig,
             context: EvidenceContext | None = None) -> list[dict]:
    """Per survivor: the dense-level terms the choice weighs (lower is better for each).

    Args:
      geo_src, geo_tgt: the shapes; spec_src, spec_tgt: their `Spectrum`.
      landmark_rows: ``[n, nv]`` normalised distances from the fine source bases to every source vertex (the
        rigidity's neighbourhoods: the probes within ``tracked.rigidity_radius`` r of each base).
      zo: the padded spectra (`ZoomOutInputs`); dense_maps: ``[nv]`` maps (loaded indices) and functional_maps:
        their ``[k, k]`` functional maps, one per survivor.
      radius: the coarse patch radius r.
      config: its ``tracked`` options and seed (`Seeds.probes`).
      context: the pair's `evidence_context` when the caller keeps it (the method scores two sets of maps of one
        pair); None: computed here.
    """
    c = context if context is not None else evidence_context(geo_src, geo_tgt, spec_src, spec_tgt, landmark_rows,
                                                             radius, config)
    out = []
    for d, C in zip(dense_maps, functional_maps, strict=True):
        rig = local_rigidity(c.Vs[c.probe], c.Vt[d[c.probe]], c.nbr_mask)
        w_dis, H_dis = np.abs(c.w_s - c.w_t[d]).mean(axis=1), np.abs(c.H_s - c.H_t[d])
        img = np.zeros(zo.phi_src.shape[0], dtype=np.int64)
        img[: len(d)] = d
        k = len(c.lam_s)
        C = np.asarray(C)[:k, :k]  # a functional map of more eigenfunctions: its block of the evidence's
        comm = np.linalg.norm(c.lam_s[:, None] * C - C * c.lam_t[None, :]) / max(np.linalg.norm(C), 1e-300) \
            / c.lam_s[-1]
        out.append(dict(
            spectral_residual=float(spectral_residual(zo.phi_src, zo.mass_src, zo.phi_tgt, to_device(img, np.int32),
                                                      k=config.tracked.spectral_k)),
            commutativity=float(comm),
            rigidity=float(np.mean(rig)), rigidity_median=float(np.median(rig)),
            wks=float(c.area @ w_dis), wks_median=weighted_median(w_dis, c.area),
            curvature=float(c.area @ H_dis), curvature_median=weighted_median(H_dis, c.area)))
    return out


def weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """The median of ``x`` with weights ``w`` (the vertices' areas: a median over the surface, not the sampling)."""
    order = np.argsort(x, kind="stable")
    cum = np.cumsum(w[order])
    return float(x[order][min(int(np.searchsorted(cum, 0.5 * cum[-1])), len(x) - 1)])


class ChoiceReport(NamedTuple):
    """Which hypothesis won, against which runner-up, by how much (no ground truth).

    Attributes:
      winner, runner_up: hypothesis indices (runner_up -1 when only one survived pruning).
      margin: the runner-up's score minus the winner's among the contenders (0 when alone).
      scores: ``{hypothesis: score}`` of the survivors (lower is better).
      terms: ``{hypothesis: {term: value}}``, the evidence each score was built from.
      survivors: hypotheses that reached the dense stage.
      contenders: those finished by ZoomOut and weighed in the final choice (``scores`` and ``terms`` are theirs).
      trilateration_scores: ``{hypothesis: score}`` of every survivor on its trilaterated map, which picked the
        contenders (None when every survivor was finished: `isojax.config.TrackedOptions.zoomout_top`).
      trilateration_terms: ``{hypothesis: {term: value}}``, the evidence those scores were built from (None with them).
      zoomout_terms: with ``TrackedOptions(zoomout_all=True)``, the evidence of every survivor's finished map; else
        None.
      ambiguity: the winner's median curvature disagreement over the shapes' `curvature_spread` (`ambiguity`; the
        first winner's where the second look changed the pick); None where not read.
      ambiguous: whether it reaches ``TrackedOptions.ambiguity_threshold``: a pick to check (None where not read).
      rechosen_from: on an ambiguous pick, the winner before the second look (``TrackedOptions.ambiguity_repick``:
        every survivor finished, the one with the lowest median curvature disagreement wins), if that changed it;
        ``winner`` is then that survivor and ``runner_up`` the first winner (``scores`` and ``margin`` are the
        first choice's).
    """

    winner: int
    runner_up: int
    margin: float
    scores: dict
    terms: dict
    survivors: list
    contenders: list | None = None
    trilateration_scores: dict | None = None
    trilateration_terms: dict | None = None
    zoomout_terms: dict | None = None
    ambiguity: float | None = None
    ambiguous: bool | None = None
    rechosen_from: int | None = None

    def to_dict(self) -> dict:
        out = dict(winner=self.winner, runner_up=self.runner_up, margin=self.margin,
                   scores={str(k): v for k, v in self.scores.items()},
                   terms={str(k): v for k, v in self.terms.items()}, survivors=list(self.survivors),
                   contenders=list(self.survivors if self.contenders is None else self.contenders))
        for name in ("trilateration_scores", "trilateration_terms", "zoomout_terms"):
            if getattr(self, name) is not None:
                out[name] = {str(k): v for k, v in getattr(self, name).items()}
        for name in ("ambiguity", "ambiguous", "rechosen_from"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out


def ambiguity(report: ChoiceReport, mesh_src, mesh_tgt) -> float:
    """How far the winner's map is from agreeing with the shapes' curvature: its median mean-curvature disagreement
    (the ``curvature_median`` evidence term, on the map the choice scored) over the mean of the two shapes'
    `isojax.geometry.laplacian.curvature_spread` (the disagreement of a map right up to 0.05 sqrt(area)). On the
    492 recorded runs of docs/results/choice right picks read 0.12-1.19 (1st-99th percentile; 0.3-0.9 outside
    FAUST), wrong ones 1.06-1.44 (all of them across FAUST's subjects but one); the scale is the shapes' own."""
    spread = 0.5 * (curvature_spread(mesh_src) + curvature_spread(mesh_tgt))
    return float(report.terms[report.winner]["curvature_median"] / max(spread, 1e-300))


def choose(terms: dict, weights: ChoiceWeights | dict, survivors) -> ChoiceReport:
    """Each survivor's evidence combined into one score; the lowest wins.

    Each term is made relative to its best value among the survivors (``t / min t - 1``: 0 for the best, 0.1 for 10%
    worse), so terms of different units combine; the score is the weighted sum of those relative excesses.

    Args:
      terms: ``{hypothesis: {term: value}}`` (lower is better for every term).
      weights: `ChoiceWeights` or ``{term: weight}``; terms missing from it (or weighted 0) are reported but not
        scored.
      survivors: the hypotheses scored.
    """
    if isinstance(weights, ChoiceWeights):
        weights = weights.as_dict()
    weights = {t: w for t, w in weights.items() if w}
    survivors = [int(s) for s in survivors]
    if len(survivors) == 1:
        s = survivors[0]
        return ChoiceReport(s, -1, 0.0, {s: 0.0}, {s: terms[s]}, survivors)
    best = {t: min(terms[s][t] for s in survivors) for t in weights}
    scores = {s: float(sum(w * (terms[s][t] / max(best[t], 1e-12) - 1.0) for t, w in weights.items()))
              for s in survivors}
    ranked = sorted(survivors, key=lambda s: scores[s])
    return ChoiceReport(ranked[0], ranked[1], float(scores[ranked[1]] - scores[ranked[0]]), scores,
                        {s: terms[s] for s in survivors}, survivors)
