"""Candidate maps tracked coarse to fine (after Sahillioglu & Yemez, CGF 2013): build, carry, prune, choose.

    coarse bases (r)    M lowest-L sign patterns -> Hungarian -> greedy (one vmapped call per stage)  `build_coarse`
    fine bases (r / 2)  each hypothesis predicts the fine map from its coarse matches,
                        Hungarian + greedy at the fine level (vmapped over hypotheses)               `carry_to_fine`
    prune               orientation at the fine level (mirrors), duplicates, the best few by fine D_iso     `prune`
    choose              at the dense level, from the survivors' dense maps (`isojax.tracked`)             `choose`

No ground truth enters anywhere. The jitted kernels are those of `isojax.batch`, written for one pair with masks; the
hypothesis axis is their candidate axis. A `Level` is one sampling of both shapes; `Hypotheses` holds the M candidate
maps of one level with their measures.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .assignment import hungarian
from .batch import PaddedPair, pad, pad_pair, refine_stage, spectral_stage
from .config import MatchConfig
from .orientation import neighbor_triples, orientation_agreement, tangent_directions
from .sampling import Bases

__all__ = ["Level", "make_level", "Hypotheses", "build_coarse", "fine_prediction_cost", "carry_to_fine",
           "orientation_of", "prune", "ChoiceReport", "choose"]


class Level(NamedTuple):
    """Both shapes sampled at one radius.

    Attributes:
      b_src, b_tgt: `isojax.sampling.Bases` of the two shapes.
      D_src, D_tgt: ``[n, n]``, ``[m, m]`` float64 normalised base distances.
      pair: their `PaddedPair` (JAX's default float, masks).
    """

    b_src: Bases
    b_tgt: Bases
    D_src: np.ndarray
    D_tgt: np.ndarray
    pair: PaddedPair

    @property
    def radius(self) -> float:
        return float(self.b_src.radius)

    @property
    def n(self) -> int:
        return len(self.D_src)

    @property
    def m(self) -> int:
        return len(self.D_tgt)


def make_level(geo_src, geo_tgt, b_src: Bases, b_tgt: Bases) -> Level:
    """A `Level` from sampled bases: their normalised distances (Dijkstra rows cached in the `MeshGeodesics`)."""
    D_src, D_tgt = geo_src.pairwise(b_src.base_idx), geo_tgt.pairwise(b_tgt.base_idx)
    return Level(b_src, b_tgt, D_src, D_tgt, pad_pair(D_src, D_tgt))


class Hypotheses(NamedTuple):
    """M candidate base maps of one level.

    Attributes:
      perm: ``[M, n]`` int64 matched target base per source base (-1 none) after greedy.
      perm_initial: ``[M, n]`` the same before greedy.
      d_iso, d_iso_initial: ``[M]`` D_iso (normalised) after and before greedy.
      pattern: ``[M]`` the sign pattern each hypothesis descends from; score: ``[M]`` its alignment cost L.
    """

    perm: np.ndarray
    perm_initial: np.ndarray
    d_iso: np.ndarray
    d_iso_initial: np.ndarray
    pattern: np.ndarray
    score: np.ndarray


def _greedy(level: Level, perm0, config: MatchConfig, pattern, score) -> Hypotheses:
    p = level.pair
    out = refine_stage(p.D_src, p.D_tgt, jnp.asarray(perm0, jnp.int32), p.mask_src, p.mask_tgt,
                       neighbor_cutoff=config.neighbor_cutoff(level.radius), tol=config.tol, mode=config.greedy,
                       moves=config.moves, max_sweeps=config.max_sweeps, max_neighbors=config.max_neighbors,
                       max_ties=config.max_ties)
    n = level.n
    return Hypotheses(np.asarray(out.perm)[:, :n].astype(np.int64),
                      np.asarray(out.perm_initial)[:, :n].astype(np.int64),
                      np.asarray(out.d_iso, np.float64), np.asarray(out.d_iso_initial, np.float64),
                      np.asarray(pattern), np.asarray(score, np.float64))


def build_coarse(level: Level, config: MatchConfig) -> tuple[Hypotheses, np.ndarray]:
    """The ``config.hypotheses`` lowest-L sign patterns of the spectral embedding (Sec. 4), each through Hungarian
    and greedy (Sec. 5), all in one vmapped call per stage.

    Returns:
      ``(hypotheses, sign_scores)``: the hypotheses and L of every one of the 2^k patterns.
    """
    p = level.pair
    spec = spectral_stage(p.D_src, p.D_tgt, p.mask_src, p.mask_tgt, None, tuple(map(float, config.curvature_weights)),
                          sigma=config.sigma, k=config.k, n_candidates=min(config.hypotheses, 2**config.k),
                          chunk=config.sign_chunk)
    perm0 = jax.vmap(hungarian, in_axes=(0, None, None))(spec.cost, p.mask_src, p.mask_tgt)
    patterns, scores = np.asarray(spec.patterns), np.asarray(spec.scores, np.float64)
    return _greedy(level, perm0, config, patterns, scores[patterns]), scores


@jax.jit
def fine_prediction_cost(S_fc: jax.Array, T_fc: jax.Array, perm_c: jax.Array, mask_c: jax.Array,
                         mask_ft: jax.Array) -> jax.Array:
    """``[Pf, Pf]`` cost of matching fine source base x to fine target base b under one coarse hypothesis: the mean
    over the coarse matches (s_j -> t_perm(j)) of |d_S(x, s_j) - d_T(b, t_perm(j))|.

    Args:
      S_fc: ``[Pf, Pc]`` normalised distances from fine source bases to coarse source bases (padded).
      T_fc: ``[Pf, Pc]`` the same on the target.
      perm_c: ``[Pc]`` the coarse hypothesis (-1: unmatched or padding); mask_c: ``[Pc]`` real coarse sources.
      mask_ft: ``[Pf]`` real fine target bases (padded columns get a prohibitive cost).
    """
    w = (mask_c & (perm_c >= 0)).astype(S_fc.dtype)
    Ti = T_fc[:, jnp.maximum(perm_c, 0)]  # [Pf_t, Pc]: distance from fine target base b to the image of s_j
    C = jnp.einsum("xbj,j->xb", jnp.abs(S_fc[:, None, :] - Ti[None, :, :]), w) / jnp.maximum(jnp.sum(w), 1.0)
    return jnp.where(mask_ft[None, :], C, 1e3)


def carry_to_fine(geo_src, geo_tgt, coarse: Level, fine: Level, hyp: Hypotheses, config: MatchConfig) -> Hypotheses:
    """Every coarse hypothesis carried to the fine level: its fine map predicted from its coarse matches
    (`fine_prediction_cost` + Hungarian, vmapped over hypotheses), then the greedy at the fine level."""
    Pf, Pc = fine.pair.size, coarse.pair.size
    dt = fine.pair.D_src.dtype
    S_fc = geo_src.normalized_rows(coarse.b_src.base_idx)[:, fine.b_src.base_idx].T  # cached rows
    T_fc = geo_tgt.normalized_rows(coarse.b_tgt.base_idx)[:, fine.b_tgt.base_idx].T
    S_fc, T_fc = pad(S_fc, (Pf, Pc), dt), pad(T_fc, (Pf, Pc), dt)
    perm_c = np.full((len(hyp.perm), Pc), -1, dtype=np.int32)
    perm_c[:, : coarse.n] = hyp.perm
    C = jax.vmap(fine_prediction_cost, in_axes=(None, None, 0, None, None))(
        S_fc, T_fc, jnp.asarray(perm_c), coarse.pair.mask_src, fine.pair.mask_tgt)
    perm0 = jax.vmap(hungarian, in_axes=(0, None, None))(C, fine.pair.mask_src, fine.pair.mask_tgt)
    return _greedy(fine, perm0, config, hyp.pattern, hyp.score)


def orientation_of(geo_src, geo_tgt, level: Level, hyp: Hypotheses, config: MatchConfig) -> np.ndarray:
    """``[M]`` fraction of neighboring base triples whose orientation each hypothesis keeps (near 0: a mirror)."""
    r, cutoff = level.radius, config.neighbor_cutoff(level.radius)
    fs = tangent_directions(geo_src, level.b_src.base_idx, r)
    ft = tangent_directions(geo_tgt, level.b_tgt.base_idx, r)
    tri = neighbor_triples(level.D_src, cutoff)
    return np.array([orientation_agreement(fs, ft, p, level.D_src, cutoff, tri) for p in hyp.perm])


def prune(level: Level, hyp: Hypotheses, orientation: np.ndarray, *, keep: int, min_orientation: float = 0.5,
          same_factor: float = 0.25) -> np.ndarray:
    """Indices of the hypotheses kept for the final choice, best fine D_iso first.

    1. orientation: drop those whose fine-level orientation agreement is below ``min_orientation`` (mirror flips; a
       correct map keeps about 0.7-0.8 of the triples at r = 0.05, a mirror 0.2-0.3). If none is left, keep all.
    2. duplicates: a hypothesis whose images lie, on average, within ``same_factor * r`` of a better one's is the
       same map reached from another sign pattern.
    3. at most ``keep`` survive.
    """
    o = np.nan_to_num(orientation, nan=0.0)
    order = [int(i) for i in np.argsort(hyp.d_iso, kind="stable")]
    kept: list[int] = []
    for i in [i for i in order if o[i] >= min_orientation] or order:
        p = hyp.perm[i]
        dup = False
        for j in kept:
            q = hyp.perm[j]
            ok = (p >= 0) & (q >= 0)
            if ok.any() and np.mean(level.D_tgt[p[ok], q[ok]]) < same_factor * level.radius:
                dup = True
                break
        if not dup:
            kept.append(i)
        if len(kept) == keep:
            break
    return np.asarray(kept, dtype=np.int64)


class ChoiceReport(NamedTuple):
    """Which hypothesis won, against which runner-up, by how much (no ground truth).

    Attributes:
      winner, runner_up: hypothesis indices (runner_up -1 when only one survived pruning).
      margin: the runner-up's score minus the winner's (0 when alone); below about 0.05 the pair is ambiguous.
      scores: ``{hypothesis: score}`` of the survivors (lower is better).
      terms: ``{hypothesis: {term: value}}``, the evidence each score was built from.
      survivors: hypotheses that reached the choice.
    """

    winner: int
    runner_up: int
    margin: float
    scores: dict
    terms: dict
    survivors: list

    def to_dict(self) -> dict:
        return dict(winner=self.winner, runner_up=self.runner_up, margin=self.margin,
                    scores={str(k): v for k, v in self.scores.items()},
                    terms={str(k): v for k, v in self.terms.items()}, survivors=list(self.survivors))


def choose(terms: dict, weights: dict, survivors) -> ChoiceReport:
    """Each survivor's evidence combined into one score; the lowest wins.

    Each term is made relative to its best value among the survivors (``t / min t - 1``: 0 for the best, 0.1 for 10%
    worse), so terms of different units combine; the score is the weighted sum of those relative excesses.

    Args:
      terms: ``{hypothesis: {term: value}}`` (lower is better for every term).
      weights: ``{term: weight}``; terms missing from it are reported but not scored.
      survivors: the hypotheses scored.
    """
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
