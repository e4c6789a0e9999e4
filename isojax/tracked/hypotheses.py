"""Candidate maps tracked coarse to fine (after Sahillioglu & Yemez, CGF 2013): build, carry, prune.

    coarse bases (r)    M lowest-L sign patterns -> Hungarian -> greedy (one vmapped call per stage)  `build_coarse`
    fine bases (r / 2)  each hypothesis predicts the fine map from its coarse matches,
                        Hungarian + greedy at the fine level (vmapped over hypotheses)               `carry_to_fine`
    prune               orientation at the fine level (mirrors), duplicates, the best few by fine D_iso     `prune`

The choice among the survivors is made at the dense level (`isojax.tracked.choice`).

No ground truth enters anywhere. The jitted kernels are those of `isojax.stages`, written for one pair with masks; the
hypothesis axis is their candidate axis. A `Level` is one sampling of both shapes; `Hypotheses` holds the M candidate
maps of one level with their measures.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._kernels import kernel
from ..config import MatchConfig
from ..geometry.orientation import neighbor_triples, orientation_agreement, orientation_signs, tangent_directions
from ..geometry.sampling import Bases, sample_fine
from ..stages.batch import (
    BUCKET,
    Candidates,
    PaddedPair,
    assign_all,
    bucket_size,
    pad,
    pad_pair,
    refine_stage,
    run_stages,
)

__all__ = ["FINE_BUCKET", "Level", "make_level", "fine_bases", "Hypotheses", "build_coarse", "fine_prediction_cost",
           "carry_to_fine", "orientation_of", "prune"]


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


#: The fine level's bases are padded to a multiple of this (the coarse level's to `isojax.stages.batch.BUCKET`, 16):
#: every fine-level kernel (the prediction cost, Hungarian, greedy, refinement, trilateration) compiles once per padded
#: size, and FAUST's fine levels (90-128 bases) then share two sizes instead of three.
FINE_BUCKET = 32


def make_level(geo_src, geo_tgt, b_src: Bases, b_tgt: Bases, step: int = BUCKET) -> Level:
    """A `Level` from sampled bases: their normalised distances (Dijkstra rows cached in the `MeshGeodesics`), padded
    to a multiple of ``step``."""
    D_src, D_tgt = geo_src.pairwise(b_src.base_idx), geo_tgt.pairwise(b_tgt.base_idx)
    return Level(b_src, b_tgt, D_src, D_tgt, pad_pair(D_src, D_tgt, bucket_size(max(len(D_src), len(D_tgt)), step)))


class Hypotheses(NamedTuple):
    """M candidate base maps of one level.

    Attributes:
      perm: ``[M, n]`` int64 matched target base per source base (-1 none) after greedy.
      perm_initial: ``[M, n]`` the same before greedy.
      d_iso, d_iso_initial: ``[M]`` D_iso (normalised) after and before greedy.
      pattern: ``[M]`` the sign pattern each hypothesis descends from; sign_score: ``[M]`` its alignment cost L.
    """

    perm: np.ndarray
    perm_initial: np.ndarray
    d_iso: np.ndarray
    d_iso_initial: np.ndarray
    pattern: np.ndarray
    sign_score: np.ndarray


def _hypotheses(level: Level, cands: Candidates, pattern, sign_score) -> Hypotheses:
    n = level.n
    return Hypotheses(np.asarray(cands.perm)[:, :n].astype(np.int64),
                      np.asarray(cands.perm_initial)[:, :n].astype(np.int64),
                      np.asarray(cands.d_iso, np.float64), np.asarray(cands.d_iso_initial, np.float64),
                      np.asarray(pattern), np.asarray(sign_score, np.float64))


def build_coarse(level: Level, config: MatchConfig) -> tuple[Hypotheses, np.ndarray]:
    """The M = `MatchConfig.n_hypotheses` lowest-L sign patterns of the spectral embedding (Sec. 4), each through
    Hungarian and greedy (Sec. 5): `isojax.stages.batch.run_stages` with M candidates, one vmapped call per stage.

    Returns:
      ``(hypotheses, sign_scores)``: the hypotheses and L of every one of the 2^k patterns.
    """
    spec, cands = run_stages(level.pair, None, config.neighbor_cutoff(level.radius),
                             config.spectral_options(n_candidates=config.n_hypotheses), config.greedy_options(),
                             assign=lambda cost, p: assign_all(cost, p.mask_src, p.mask_tgt, config.assignment_solver))
    patterns, scores = np.asarray(spec.patterns), np.asarray(spec.scores, np.float64)
    return _hypotheses(level, cands, patterns, scores[patterns]), scores


def fine_bases(geo_src, geo_tgt, radius: float, config: MatchConfig) -> tuple[Bases, Bases]:
    """The fine level's bases: each shape sampled on its own at ``tracked.fine_factor`` times the coarse ``radius``
    (`isojax.geometry.sampling.sample_fine`)."""
    return sample_fine(geo_src, radius, config, "fine_source"), sample_fine(geo_tgt, radius, config, "fine_target")


@kernel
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


@kernel
def fine_prediction_costs(S_fc, T_fc, perm_c, mask_c, mask_ft) -> jax.Array:
    """`fine_prediction_cost` of each hypothesis: ``perm_c`` ``[M, Pc]``, the rest as there; ``[M, Pf_s, Pf_t]``."""
    return jax.vmap(fine_prediction_cost, in_axes=(None, None, 0, None, None))(S_fc, T_fc, perm_c, mask_c, mask_ft)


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
    C = fine_prediction_costs(S_fc, T_fc, perm_c, coarse.pair.mask_src, fine.pair.mask_tgt)
    p = fine.pair
    perm0 = assign_all(C, p.mask_src, p.mask_tgt, config.assignment_solver)
    cands = refine_stage(p.D_src, p.D_tgt, perm0, p.mask_src, p.mask_tgt,
                         neighbor_cutoff=config.neighbor_cutoff(fine.radius), **config.greedy_options()._asdict())
    return _hypotheses(fine, cands, hyp.pattern, hyp.sign_score)


def orientation_of(geo_src, geo_tgt, level: Level, hyp: Hypotheses, config: MatchConfig) -> np.ndarray:
    """``[M]`` fraction of neighboring base triples whose orientation each hypothesis keeps (near 0: a mirror)."""
    r, cutoff = level.radius, config.neighbor_cutoff(level.radius)
    fs = tangent_directions(geo_src, level.b_src.base_idx, r)
    ft = tangent_directions(geo_tgt, level.b_tgt.base_idx, r)
    tri = neighbor_triples(level.D_src, cutoff)
    signs = orientation_signs(fs, tri[:, 0], tri[:, 1], tri[:, 2])  # the source's side, the same for every map
    return np.array([orientation_agreement(fs, ft, p, level.D_src, cutoff, tri, signs) for p in hyp.perm])


def prune(level: Level, hyp: Hypotheses, orientation: np.ndarray, *, keep: int, min_orientation: float = 0.5,
          same_factor: float = 0.25, extra: int = 0, ratio: float | None = None) -> np.ndarray:
    """Indices of the hypotheses kept for the final choice, best fine D_iso first.

    1. orientation: drop those whose fine-level orientation agreement is below ``min_orientation`` (mirror flips; a
       correct map keeps about 0.7-0.8 of the triples at r = 0.05, a mirror 0.2-0.3). If none is left, keep all.
    2. duplicates: a hypothesis whose images lie, on average, within ``same_factor * r`` of a better one's is the
       same map reached from another sign pattern.
    3. at most ``keep`` survive, and up to ``extra`` more whose fine D_iso is at most ``ratio`` x the best's (any,
       if ``ratio`` is None).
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
            if len(kept) >= keep and ratio is not None and hyp.d_iso[i] > ratio * hyp.d_iso[kept[0]]:
                break  # the rest, in increasing D_iso, are further still
            kept.append(i)
        if len(kept) == keep + extra:
            break
    return np.asarray(kept, dtype=np.int64)
