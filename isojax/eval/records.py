"""The evaluation's records: every method on one pair (or a chunk of pairs through `isojax.match_many`), each map
scored by the one scorer on the same bases, one pairs.jsonl record per method (distances in units of r).

isojax's methods are run on the protocol's shapes (`isojax.eval.protocol.ShapeCache`); the paper's variants share one
scoring context (they sample the same bases), the tracked method's vertex images are scored with the paper bases'
floor beside them, and the peers (`isojax.eval.peers`) are scored on the same bases.
"""

from __future__ import annotations

import numpy as np

from ..config import MatchConfig, TrackedOptions
from ..errors import IsojaxError
from ..many import match_many
from ..pipeline import match
from ..result import in_units_of_r
from .datasets import Pair
from .groundtruth import identity_map
from .metrics import dense_errors, oracle_perm, pair_context, score_map
from .protocol import ShapeCache

__all__ = ["methods", "evaluate_pair", "evaluate_chunk", "chunks_by_source", "records"]


def methods(config: MatchConfig) -> dict:
    """isojax variants evaluated on every pair: with the default (tracked) config, the tracked method and the paper's
    method beside it; and always the paper's Table 1 costs and its orientation-aware sign choice."""
    # the paper's method beside a tracked config takes its shared options, not its tracked ones (a variant's)
    paper = config if config.method == "paper" else config.replace(method="paper", tracked=TrackedOptions())
    variants = {"isojax": config} if config.method == "tracked" else {}
    names = ("isojax L2", "isojax L2+kappa", "isojax L2 +orientation") if config.method == "paper" else \
        ("paper L2", "paper L2+kappa", "paper L2 +orientation")
    variants.update({names[0]: paper, names[1]: paper.replace(assignment_cost="l2+curvature"),
                     names[2]: paper.replace(flips="orientation")})
    return variants


def _row(base: dict, ctx, perm, perm_initial=None, **extra) -> dict:
    """One pairs.jsonl record: the scores of a map (and of its initial map, as ``*_initial``), in units of r."""
    row = dict(base, **extra)
    if perm_initial is not None:
        row.update({k + "_initial": v for k, v in score_map(ctx, perm_initial).items() if k != "princeton_errors"})
    row.update(score_map(ctx, perm))
    return in_units_of_r(row, ctx.radius)


def evaluate_pair(pair: Pair, cache: ShapeCache, config: MatchConfig, peers=()) -> list[dict]:
    """All methods on one pair, scored by the one scorer on the same bases: one record per method."""
    geo_src = cache.source(pair.source)
    geo_tgt, moved = cache.target(pair.target)
    results = {}
    for method, cfg in methods(config).items():
        results[method] = match(geo_src, geo_tgt, cfg)
    return records(pair, geo_src, geo_tgt, moved, results, config, peers)


def records(pair: Pair, geo_src, geo_tgt, moved, results: dict, config: MatchConfig, peers=()) -> list[dict]:
    """The records of one pair from each method's `MatchResult` (every variant has the same bases), the ground-truth
    map and the peers."""
    gt = identity_map(geo_src.mesh.n_input_vertices) if isinstance(pair.ground_truth, str) else pair.ground_truth
    gt_sym = pair.symmetric
    if moved is not None:
        gt = moved.carry(gt)
        gt_sym = None if gt_sym is None else moved.carry(gt_sym)
    rows, ctx = [], None
    # Every paper variant samples the same bases (same seed), so one context scores them all; the tracked method's
    # images are target vertices, scored by a context of their own (with the paper bases' floor beside them).
    paper = {m: r for m, r in results.items() if r.config.method == "paper"}
    tracked = {m: r for m, r in results.items() if r.config.method == "tracked"}
    for method, res in paper.items():
        if ctx is None:
            base_idx_src = geo_src.mesh.from_file_index(res.base_idx_src)
            base_idx_tgt = geo_tgt.mesh.from_file_index(res.base_idx_tgt)
            ctx = pair_context(geo_src, geo_tgt, base_idx_src, base_idx_tgt, res.D_src, res.D_tgt, radius=res.radius,
                               cutoff=config.neighbor_cutoff(res.radius), ground_truth=gt, symmetric=gt_sym)
            base = dict(pair=pair.name, group=pair.group, source=str(pair.source), target=str(pair.target),
                        radius=res.radius, n_bases=[len(res.base_idx_src), len(res.base_idx_tgt)])
        seconds = res.timings.get("total", 0.0)
        rows.append(_row(base, ctx, res.paper.perm, res.paper.perm_initial, method=method, seconds=seconds,
                         sweeps=res.paper.n_sweeps))
    for method, res in tracked.items():
        rows.insert(0, _vertex_row(base, ctx, geo_src, geo_tgt, base_idx_src, geo_tgt.mesh.from_file_index(res.images),
                                   gt, gt_sym, res.dense_map, method=method, seconds=res.timings.get("total", 0.0),
                                   **{k: res.tracked.choice[k] for k in ("winner", "runner_up", "margin")},
                                   **{k: res.tracked.choice.get(k) for k in ("ambiguity", "ambiguous")}))
    rows.append(_row(base, ctx, oracle_perm(ctx.G), method="ground-truth map", seconds=0.0))
    repairs = [dict(mesh=role, file=str(path), **r.to_dict()) for role, geo, path in
               (("source", geo_src, pair.source), ("target", geo_tgt, pair.target)) for r in geo.mesh.repairs]
    if repairs:
        rows[0]["repairs"] = repairs
    for name in peers:
        from .peers import run_peer

        pr = run_peer(name, D_src=ctx.D_src, D_tgt=ctx.D_tgt, mesh_src=geo_src.mesh, mesh_tgt=geo_tgt.mesh,
                      base_idx_src=base_idx_src, base_idx_tgt=base_idx_tgt,
                      tgt_rows=geo_tgt.normalized_rows(base_idx_tgt))
        if "dense" in pr.info:  # a dense method: scored at its own images (not snapped) and densely, as isojax's
            dense = geo_src.mesh.to_file_order(geo_tgt.mesh.to_file_index(pr.info["dense"]))
            rows.append(_vertex_row(base, ctx, geo_src, geo_tgt, base_idx_src, pr.info["images"], gt, gt_sym, dense,
                                    method=name,
                                    seconds=pr.seconds))
        else:
            rows.append(_row(base, ctx, pr.perm, method=name, seconds=pr.seconds))
    return rows


def _vertex_row(base: dict, ctx, geo_src, geo_tgt, base_idx_src, images, gt, gt_sym, dense_map=None,
                **extra) -> dict:
    """One record of a map from the source bases to target VERTICES (``images``, loaded indices), scored by the one
    scorer with the images as the target points, the paper bases' floor beside it, and the dense map's Princeton
    errors (``dense_mean``, ``dense_within_005``, ``dense_errors`` on a seeded sample of 1000 listed vertices)."""
    images = np.asarray(images, dtype=np.int64)
    src = np.arange(len(images))
    c = pair_context(geo_src, geo_tgt, base_idx_src, images, ctx.D_src, geo_tgt.pairwise(images),
                     radius=ctx.radius, cutoff=ctx.cutoff, ground_truth=gt, symmetric=gt_sym)
    row = dict(base, **extra)
    row.update(score_map(c._replace(floor=ctx.floor), src))
    if dense_map is not None:
        err = dense_errors(dense_map, geo_src, geo_tgt, gt)
        row.update(dense_mean=float(err.mean()), dense_within_005=float(np.mean(err <= 0.05)),
                   dense_errors=err.tolist())
    return in_units_of_r(row, ctx.radius)


def _one_line(e) -> str:
    return " ".join(str(e).split())


def evaluate_chunk(pairs: list[Pair], cache: ShapeCache, config: MatchConfig, peers=(), cache_dir=None):
    """Every method on a chunk of pairs through `isojax.match_many` (one batched run per method), pair by pair.

    Yields:
      ``(pair, records, None)`` for a pair done, ``(pair, None, reason)`` for one skipped (a mesh that cannot be
      read or matched: only its own pairs are skipped).
    """
    ready = []
    for pair in pairs:
        try:
            geo_src = cache.source(pair.source)
            geo_tgt, moved = cache.target(pair.target)
        except IsojaxError as e:
            yield pair, None, _one_line(e)
            continue
        ready.append((pair, geo_src, geo_tgt, moved))
    if not ready:
        return
    geos = [(g_s, g_t) for _, g_s, g_t, _ in ready]
    results = {method: match_many(geos, cfg, cache_dir=cache_dir, progress=False, errors="return")
               for method, cfg in methods(config).items()}
    for j, (pair, geo_src, geo_tgt, moved) in enumerate(ready):
        mine = {m: r[j] for m, r in results.items()}
        bad = next((r for r in mine.values() if isinstance(r, Exception)), None)
        if bad is not None:
            yield pair, None, _one_line(bad)
            continue
        try:
            yield pair, records(pair, geo_src, geo_tgt, moved, mine, config, peers), None
        except IsojaxError as e:
            yield pair, None, _one_line(e)


def chunks_by_source(pairs: list[Pair], size: int = 32) -> list[list[Pair]]:
    """Pairs grouped by source shape (a shape's pairs share its geodesics and go through one batch), in order of
    first appearance, each group cut to at most ``size`` pairs."""
    groups: dict = {}
    for p in pairs:
        groups.setdefault(p.source, []).append(p)
    return [g[i:i + size] for g in groups.values() for i in range(0, len(g), size)]
