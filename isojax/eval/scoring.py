"""Scoring any `MatchResult` against a ground truth: what ``match(ground_truth=...)`` and ``--ground-truth`` report.

The same measures for both methods (Eq. 3-4 at the source bases' images, the floor of the sampled target bases, the
whole-body confusion flag, the Princeton errors), plus the initial map's where the method has one (the paper's) and
the dense map's where there is one (the tracked method's). The method never sees any of it: scoring runs after it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..result import MatchResult
from .groundtruth import in_loaded_indices, parse_ground_truth, true_images
from .metrics import FLIP_THRESHOLD, dense_errors

__all__ = ["score_result"]


def score_result(result: MatchResult, geo_src, geo_tgt, ground_truth) -> MatchResult:
    """``result`` with ``ground_truth`` set to its scores against ``ground_truth``.

    Args:
      result: a `MatchResult` of ``geo_src`` -> ``geo_tgt`` (either method).
      geo_src, geo_tgt: the shapes' `MeshGeodesics` (the ones the result was matched on).
      ground_truth: anything `isojax.eval.groundtruth.parse_ground_truth` takes, in the input files' vertex order.

    Returns:
      the result with ``ground_truth``: ``ground_truth`` (the map's description), ``gt_extension_max`` (how far a
      partial map was extended to give every base a true image; 0 for a complete map), ``d_ground`` and
      ``v_ground_max`` (Eq. 3-4: the mean and worst distance on the target from each matched source base's true image
      to its image), ``confused`` (D_ground above `FLIP_THRESHOLD` r: a whole-body confusion), the same with
      ``_initial`` for the paper's initial map, ``d_ground_floor`` (mean over all source bases of the distance from the
      true image to the NEAREST sampled target base: the best a base-to-base map reaches), ``n_scored``,
      ``princeton_errors`` (each matched base's error in units of sqrt(target area)) and, with a dense map,
      ``dense_mean`` and ``dense_within_005`` (its Princeton errors on a seeded sample of 1000 listed vertices).
    """
    gt_file = parse_ground_truth(ground_truth, geo_src.mesh.n_input_vertices, geo_tgt.mesh.n_input_vertices)
    gt = in_loaded_indices(gt_file, geo_src.mesh, geo_tgt.mesh)
    true, reach = true_images(gt, geo_src, geo_src.mesh.from_file_index(result.base_idx_src))
    diameter = geo_tgt.diameter

    def errors(images) -> np.ndarray:
        """``[c]`` normalised target distance from each matched base's true image to its image (file order)."""
        ok = np.asarray(images) >= 0
        img = geo_tgt.mesh.from_file_index(np.asarray(images)[ok], what="image")
        return geo_tgt.rows(img)[np.arange(len(img)), true[ok]] / diameter

    maps = {"": result.images}
    if result.paper is not None:
        maps["_initial"] = result.base_idx_tgt[result.paper.perm_initial]
        maps["_initial"][result.paper.perm_initial < 0] = -1
    err = {suffix: errors(images) for suffix, images in maps.items()}
    nan = float("nan")
    scores = {"ground_truth": gt.description, "gt_extension_max": float(reach.max()) if len(reach) else 0.0}
    for key, of in (("d_ground", np.mean), ("v_ground_max", np.max)):
        for suffix in sorted(err, reverse=True):  # "_initial" before the final map
            e = err[suffix]
            scores[key + suffix] = float(of(e)) if len(e) else nan
    for suffix in sorted(err, reverse=True):
        scores["confused" + suffix] = bool(scores["d_ground" + suffix] > FLIP_THRESHOLD * result.radius)
    bases_tgt = geo_tgt.mesh.from_file_index(result.base_idx_tgt, what="target base")
    scores["d_ground_floor"] = float((geo_tgt.rows(bases_tgt)[:, true].T / diameter).min(axis=1).mean())
    scores["n_scored"] = int(len(err[""]))
    scores["princeton_errors"] = (err[""] * (diameter / math.sqrt(geo_tgt.mesh.area))).tolist()
    if result.dense_map is not None:
        dense = dense_errors(result.dense_map, geo_src, geo_tgt, gt_file)
        scores.update(dense_mean=float(dense.mean()), dense_within_005=float(np.mean(dense <= 0.05)))
    return dataclasses.replace(result, ground_truth=scores)
