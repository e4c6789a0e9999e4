"""The one scorer: every measure of any base map against ground truth (Eq. 3-4, the floor, flips, Princeton errors).

`pair_context` gathers what scoring needs for one pair's bases (ground-truth distances, orientation frames); `score_map`
scores one map with it. `isojax.match(ground_truth=...)`, ``isojax match --ground-truth`` and ``isojax evaluate``
(isojax and every peer method) all score through these two functions, in normalised distances (fractions of the
target's maximum geodesic distance); `isojax.result.in_units_of_r` turns them into Table 1's units.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..geometry.orientation import Frames, orientation_agreement, tangent_directions
from .groundtruth import in_loaded_indices, parse_ground_truth, truth_distances

__all__ = ["FLIP_THRESHOLD", "PairContext", "pair_context", "oracle_perm", "score_map", "truth_scores",
           "dense_errors", "princeton_curve"]

#: A map whose D_ground exceeds this many r is a whole-body confusion: its bases land, on average, more than a fifth of
#: the maximum geodesic distance from their true images at r = 0.1. See `score_map` for how flips are told apart.
FLIP_THRESHOLD = 2.0


class PairContext(NamedTuple):
    """What scoring any base map of one pair needs (NumPy, float64, normalised distances).

    Attributes:
      D_src, D_tgt: ``[n, n]``, ``[m, m]`` base distances.
      G: ``[n, m]`` distance on the target from source base i's true image to target base j.
      G_sym: the same for the symmetric ground truth (the left/right mirror map), or None.
      floor: mean over the source bases of the distance from the true image to the NEAREST target base: what the
        best base-to-base map reaches. One number per pair (every source base counts, matched or not).
      radius: the patch radius r.
      cutoff: the base-neighbor radius of the orientation check.
      princeton_scale: target maximum geodesic distance / sqrt(target area), to express errors as Princeton's.
      frames_src, frames_tgt: orientation `Frames` of the bases.
      description: the ground truth's description; extension_max: how far (normalised, on the source) a partial map
        was extended to give every base a true image (0 for a complete map).
    """

    D_src: np.ndarray
    D_tgt: np.ndarray
    G: np.ndarray
    G_sym: np.ndarray | None
    floor: float
    radius: float
    cutoff: float
    princeton_scale: float
    frames_src: Frames
    frames_tgt: Frames
    description: str
    extension_max: float


def pair_context(geo_src, geo_tgt, base_idx_src, base_idx_tgt, D_src, D_tgt, *, radius: float, cutoff: float,
                 ground_truth, symmetric=None, frames: tuple[Frames, Frames] | None = None) -> PairContext:
    """A `PairContext` for one pair's bases.

    Args:
      geo_src, geo_tgt: the shapes' `MeshGeodesics`.
      base_idx_src, base_idx_tgt: ``[n]``, ``[m]`` base vertices (indices into the loaded meshes).
      D_src, D_tgt: their normalised distance matrices.
      radius: r; cutoff: the base-neighbor radius (`MatchConfig.neighbor_cutoff`).
      ground_truth: anything `isojax.eval.groundtruth.parse_ground_truth` takes, in the input files' vertex order.
      symmetric: optionally the symmetric ground truth, in the same forms.
      frames: the bases' orientation frames, if already computed (the pipeline's).
    """
    G, reach, description = truth_distances(ground_truth, geo_src, geo_tgt, base_idx_src, base_idx_tgt)
    G_sym = None if symmetric is None else truth_distances(symmetric, geo_src, geo_tgt, base_idx_src,
                                                           base_idx_tgt)[0]
    if frames is None:
        frames = tangent_directions(geo_src, base_idx_src, radius), tangent_directions(geo_tgt, base_idx_tgt, radius)
    return PairContext(
        D_src=np.asarray(D_src, np.float64), D_tgt=np.asarray(D_tgt, np.float64), G=G, G_sym=G_sym,
        floor=float(G.min(axis=1).mean()), radius=float(radius), cutoff=float(cutoff),
        princeton_scale=geo_tgt.diameter / math.sqrt(geo_tgt.mesh.area), frames_src=frames[0],
        frames_tgt=frames[1], description=description, extension_max=float(reach.max()) if len(reach) else 0.0)


def oracle_perm(G) -> np.ndarray:
    """``[n]`` the ground-truth base map: each source base to the target base nearest its true image."""
    return np.argmin(np.asarray(G), axis=1).astype(np.int64)


def _isometry(D_src, D_tgt, perm) -> tuple[float, float]:
    """D_iso and v_iso* (Eq. 1-2) by the jitted kernel the method uses, on the padded pair."""
    from ..stages.batch import pad_pair
    from ..stages.cost import isometry_measures

    x = pad_pair(D_src, D_tgt)
    p = np.full(len(x.mask_src), -1, dtype=np.int32)
    p[: len(perm)] = perm
    iso = isometry_measures(x.D_src, x.D_tgt, p, x.mask_src)
    return float(iso.d_iso), float(iso.v_iso_max)


def score_map(ctx: PairContext, perm) -> dict:
    """Every measure of one base map ``perm`` (``[n]`` target base per source base, -1 for none).

    Returns a dict of normalised distances (Princeton errors in units of sqrt(target area)):
    ``d_iso``, ``v_iso_max`` (Eq. 1-2); ``d_ground``, ``v_ground_max`` (Eq. 3-4, over the matched bases);
    ``d_ground_floor`` (the pair's floor, see `PairContext`); ``orientation`` (fraction of neighboring base triples
    whose orientation the map keeps); ``n_matched``, ``n_distinct_targets``, ``n_shared_targets`` (target bases
    that two or more sources share: the paper's moves allow it); ``confused`` (D_ground > `FLIP_THRESHOLD` r: a
    whole-body confusion; with ``orientation`` < 0.5 it is a mirror flip); with a symmetric ground truth also
    ``d_ground_sym`` (D_ground against the mirror map), ``d_ground_symaware`` (the lower of the two) and
    ``flipped`` (closer to the mirror map than to the truth); and ``princeton_errors``.
    """
    perm = np.asarray(perm, dtype=np.int64)
    ok = perm >= 0
    src, tgt = np.flatnonzero(ok), perm[ok]
    err = ctx.G[src, tgt]
    d_iso, v_iso_max = _isometry(ctx.D_src, ctx.D_tgt, perm)
    counts = np.bincount(tgt, minlength=ctx.G.shape[1])
    nan = float("nan")
    out = {
        "d_iso": d_iso,
        "v_iso_max": v_iso_max,
        "d_ground": float(err.mean()) if len(err) else nan,
        "v_ground_max": float(err.max()) if len(err) else nan,
        "d_ground_floor": ctx.floor,
        "orientation": orientation_agreement(ctx.frames_src, ctx.frames_tgt, perm, ctx.D_src, ctx.cutoff),
        "n_matched": int(ok.sum()),
        "n_distinct_targets": int((counts > 0).sum()),
        "n_shared_targets": int((counts > 1).sum()),
    }
    out["confused"] = bool(out["d_ground"] > FLIP_THRESHOLD * ctx.radius)
    if ctx.G_sym is not None:
        d_sym = float(ctx.G_sym[src, tgt].mean()) if len(err) else nan
        out.update(d_ground_sym=d_sym, d_ground_symaware=min(out["d_ground"], d_sym),
                   flipped=bool(d_sym < out["d_ground"]))
    out["princeton_errors"] = (err * ctx.princeton_scale).tolist()
    return out


# The ground-truth entries of `score_map` (the isometry and orientation entries are the method's own in a result).
_TRUTH_KEYS = ("d_ground", "v_ground_max", "confused", "d_ground_sym", "d_ground_symaware", "flipped")


def truth_scores(ctx: PairContext, perm, perm_initial) -> dict:
    """The ground-truth part of `score_map` for a map and its initial map (``_initial`` keys), as
    `MatchResult.ground_truth` holds it: with ``ground_truth`` (the description), ``gt_extension_max``,
    ``d_ground_floor``, ``n_scored`` and ``princeton_errors`` of the map."""
    final, initial = score_map(ctx, perm), score_map(ctx, perm_initial)
    out = {"ground_truth": ctx.description, "gt_extension_max": ctx.extension_max}
    for k in _TRUTH_KEYS:
        if k in final:
            out[k + "_initial"], out[k] = initial[k], final[k]
    out.update(d_ground_floor=ctx.floor, n_scored=final["n_matched"], princeton_errors=final["princeton_errors"])
    return out


def dense_errors(dense_map, geo_src, geo_tgt, ground_truth, *, sample: int | None = 1000, seed: int = 0,
                 chunk: int = 256) -> np.ndarray:
    """The Princeton errors of a dense map: at (a sample of) the ground truth's listed source vertices, the geodesic
    distance on the target from the map's image to the true image, divided by sqrt(target area).

    Args:
      dense_map: ``[nv_src]`` target vertex of every source vertex, both in the input files' vertex order.
      geo_src, geo_tgt: the shapes' `MeshGeodesics`.
      ground_truth: anything `parse_ground_truth` takes (file order).
      sample: score this many listed vertices, drawn uniformly at random (seeded); None: every listed vertex.
      seed: the sample's seed.
      chunk: Dijkstra sources per call (memory is chunk x target vertices floats; nothing is cached).

    Returns:
      ``[s]`` float64 errors in units of sqrt(target area), in the order of the sampled listed vertices.
    """
    from scipy.sparse import csgraph

    dense_map = np.asarray(dense_map)
    if dense_map.shape != (geo_src.mesh.n_input_vertices,):
        raise ValueError(f"dense_map has shape {dense_map.shape}; expected one target vertex per source vertex "
                         f"({geo_src.mesh.n_input_vertices})")
    gt = parse_ground_truth(ground_truth, geo_src.mesh.n_input_vertices, geo_tgt.mesh.n_input_vertices)
    src_file, first = np.unique(gt.src, return_index=True)
    gt = in_loaded_indices(type(gt)(src_file, gt.tgt[first], gt.description), geo_src.mesh, geo_tgt.mesh)
    keep = np.arange(len(gt.src))
    if sample is not None and sample < len(keep):
        keep = np.sort(np.random.default_rng(seed).choice(len(keep), size=sample, replace=False))
    true_img = gt.tgt[keep]
    found = geo_tgt.mesh.from_file_index(dense_map[geo_src.mesh.to_file_index(gt.src[keep])], what="dense image")
    err = np.empty(len(keep))
    for a in range(0, len(keep), chunk):
        rows = csgraph.dijkstra(geo_tgt.graph, directed=True, indices=true_img[a:a + chunk])
        err[a:a + chunk] = rows[np.arange(len(rows)), found[a:a + chunk]]
    return err / math.sqrt(geo_tgt.mesh.area)


def princeton_curve(errors, thresholds=None) -> tuple[np.ndarray, np.ndarray]:
    """The Princeton protocol (Kim et al. 2011): fraction of matches with error <= each threshold.

    Args:
      errors: ``[s]`` geodesic errors normalised by sqrt(target area).
      thresholds: ``[t]``, default 0, 0.01, ..., 0.25 (units of sqrt(target area)).

    Returns:
      ``(thresholds, fractions)``, the curve; non-decreasing, 1 once the threshold passes the largest error.
    """
    t = np.linspace(0.0, 0.25, 26) if thresholds is None else np.asarray(thresholds, dtype=np.float64)
    e = np.sort(np.asarray(errors, dtype=np.float64))
    if e.size == 0:
        return t, np.zeros_like(t)
    return t, np.searchsorted(e, t, side="right") / e.size
