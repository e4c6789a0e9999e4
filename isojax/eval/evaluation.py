"""Honest evaluation over a dataset of pose pairs: isojax (Table 1's settings) and peer methods, same bases.

For each pair the target's vertices are shuffled and it is moved rigidly (the ``honest`` protocol), bases are sampled
on each shape independently, and every method is scored on the same base distance matrices with the same measures:
D_iso, v_iso*, D_ground, v_ground*, the floor, the symmetric-aware D_ground, the Princeton curve and the D_iso of the
ground-truth map itself. ``run_evaluation`` writes pairs.jsonl, summary.md, princeton.csv and princeton.png.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from .._files import atomic_write
from ..config import MatchConfig
from ..errors import ConfigError
from ..geodesics import MeshGeodesics
from ..mesh import load_mesh
from ..pipeline import match
from ..result import in_units_of_r
from .datasets import Dataset, Pair, open_dataset
from .groundtruth import identity_map
from .metrics import oracle_perm, pair_context, princeton_curve, score_map
from .protocol import shuffle_and_move

__all__ = ["evaluate_pair", "run_evaluation", "write_reports", "summary_markdown", "PROTOCOLS"]

PROTOCOLS = {
    # Target shuffled and moved, bases sampled independently on each shape (seeded random rule).
    "honest": dict(shuffle=True, move=True, sampling="random"),
    # The paper's protocol: lowest-index sampling, no shuffle, no motion. On same-connectivity pairs the two base sets
    # then nearly coincide, which is what makes Table 1's low D_ground reachable.
    "paper": dict(shuffle=False, move=False, sampling="lowest"),
}


def _methods(config: MatchConfig):
    """isojax variants evaluated on every pair: Table 1's two costs, and the orientation-aware sign choice."""
    return {
        "isojax L2": config,
        "isojax L2+kappa": config.replace(assignment_cost="l2+curvature"),
        "isojax L2 +orientation": config.replace(flips="orientation"),
    }


class _ShapeCache:
    """Geodesics per (shape, protocol): a shape used in many pairs is loaded, shuffled and its rows computed once."""

    def __init__(self, seed: int, shuffle: bool, move: bool):
        self.seed, self.shuffle, self.move, self._c = seed, shuffle, move, {}

    def source(self, path: Path) -> MeshGeodesics:
        key = ("src", path)
        if key not in self._c:
            self._c[key] = MeshGeodesics(load_mesh(path))
        return self._c[key]

    def target(self, path: Path):
        key = ("tgt", path)
        if key not in self._c:
            if self.shuffle or self.move:
                st = shuffle_and_move(path, seed=self.seed + zlib.crc32(str(path.name).encode()) % 100_000,
                                      shuffle=self.shuffle, move=self.move)
                self._c[key] = (MeshGeodesics(st.mesh), st)
            else:
                self._c[key] = (MeshGeodesics(load_mesh(path)), None)
        return self._c[key]


def _row(base: dict, ctx, perm, perm_initial=None, **extra) -> dict:
    """One pairs.jsonl record: the scores of a map (and of its initial map, as ``*_initial``), in units of r."""
    row = dict(base, **extra)
    if perm_initial is not None:
        row.update({k + "_initial": v for k, v in score_map(ctx, perm_initial).items() if k != "princeton_errors"})
    row.update(score_map(ctx, perm))
    return in_units_of_r(row, ctx.radius)


def evaluate_pair(pair: Pair, cache: _ShapeCache, config: MatchConfig, peers=()) -> list[dict]:
    """All methods on one pair, scored by the one scorer on the same bases: one record per method."""
    geo_src = cache.source(pair.source)
    geo_tgt, moved = cache.target(pair.target)
    gt = identity_map(geo_src.mesh.n_input_vertices) if isinstance(pair.ground_truth, str) else pair.ground_truth
    gt_sym = pair.symmetric
    if moved is not None:
        gt = moved.carry(gt)
        gt_sym = None if gt_sym is None else moved.carry(gt_sym)
    rows, ctx = [], None
    for method, cfg in _methods(config).items():
        t = time.perf_counter()
        res = match(geo_src, geo_tgt, cfg)
        seconds = time.perf_counter() - t
        if ctx is None:  # every variant samples the same bases (same seed), so one context scores them all
            base_idx_src = geo_src.mesh.from_file_index(res.base_idx_src)
            base_idx_tgt = geo_tgt.mesh.from_file_index(res.base_idx_tgt)
            ctx = pair_context(geo_src, geo_tgt, base_idx_src, base_idx_tgt, res.D_src, res.D_tgt, radius=res.radius,
                               cutoff=cfg.neighbor_cutoff(res.radius), ground_truth=gt, symmetric=gt_sym)
            base = dict(pair=pair.name, group=pair.group, source=str(pair.source), target=str(pair.target),
                        radius=res.radius, n_bases=[len(res.base_idx_src), len(res.base_idx_tgt)])
        rows.append(_row(base, ctx, res.perm, res.perm_initial, method=method, seconds=seconds, sweeps=res.n_sweeps))
    rows.append(_row(base, ctx, oracle_perm(ctx.G), method="ground-truth map", seconds=0.0))
    for name in peers:
        from .peers import run_peer

        pr = run_peer(name, D_src=ctx.D_src, D_tgt=ctx.D_tgt, mesh_src=geo_src.mesh, mesh_tgt=geo_tgt.mesh,
                      base_idx_src=base_idx_src, base_idx_tgt=base_idx_tgt,
                      tgt_rows=geo_tgt.normalized_rows(base_idx_tgt))
        rows.append(_row(base, ctx, pr.perm, method=name, seconds=pr.seconds))
    return rows


def run_evaluation(dataset: Dataset | str | os.PathLike, out_dir, *, pairs_file=None, limit=None,
                   protocol: str = "honest", config: MatchConfig | None = None, seed: int = 0, peers=(),
                   progress=sys.stderr) -> list[dict]:
    """Evaluate every pair of a dataset and write the report files.

    Args:
      dataset: a `Dataset` or a folder for `open_dataset`.
      out_dir: created if needed; gets pairs.jsonl, summary.md, princeton.csv and princeton.png (each written
        atomically, after all pairs are done).
      pairs_file, limit: which pairs (see `Dataset.pairs`).
      protocol: ``"honest"`` or ``"paper"`` (see `PROTOCOLS`).
      config: base `MatchConfig` (its radius, k, ...); the protocol sets the sampling rule.
      seed: seeds sampling, shuffles and motions: the same seed gives the same numbers.
      peers: names from `isojax.eval.peers.PEERS`.
      progress: a stream for the progress bar (tqdm), or None.

    Returns:
      the records written to pairs.jsonl (distances in units of r).
    """
    from tqdm import tqdm

    if protocol not in PROTOCOLS:
        raise ConfigError(f"protocol {protocol!r} must be one of {', '.join(PROTOCOLS)}")
    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    if peers:
        from .peers import PEERS

        unknown = [p for p in peers if p not in PEERS]
        if unknown:
            raise ConfigError(f"unknown peer(s) {', '.join(unknown)}; choose from {', '.join(PEERS)}")
    proto = PROTOCOLS[protocol]
    config = (config or MatchConfig()).replace(sampling=proto["sampling"], seed=seed)
    pairs = ds.pairs(pairs_file=pairs_file, limit=limit)
    if not pairs:
        raise ConfigError(f"{ds.root}: no pairs to evaluate")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = _ShapeCache(seed, proto["shuffle"], proto["move"])
    rows = []
    bar = tqdm(pairs, file=progress, disable=progress is None, unit="pair", dynamic_ncols=True)
    for pair in bar:
        bar.set_postfix_str(pair.name[:40])
        for row in evaluate_pair(pair, cache, config, peers):
            row.update(protocol=protocol, dataset=ds.root.name, seed=seed)
            rows.append(row)
    write_reports(rows, out, title=f"{ds.root.name}, protocol {protocol}, seed {seed}")
    return rows


def write_reports(rows: list[dict], out: Path, title: str = "") -> None:
    """pairs.jsonl, summary.md, princeton.csv and princeton.png from the records of `run_evaluation`."""
    from .._files import json_safe

    out = Path(out)
    atomic_write(out / "pairs.jsonl", "".join(json.dumps(json_safe(r)) + "\n" for r in rows))
    atomic_write(out / "summary.md", summary_markdown(rows, title))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    curves = {m: princeton_curve([e for r in rows if r["method"] == m for e in r.get("princeton_errors", [])])
              for m in methods}
    t = next(iter(curves.values()))[0]
    lines = ["threshold_sqrt_area," + ",".join(f'"{m}"' for m in methods)]
    lines += [f"{t[i]:.3f}," + ",".join(f"{curves[m][1][i]:.4f}" for m in methods) for i in range(len(t))]
    atomic_write(out / "princeton.csv", "\n".join(lines) + "\n")
    _plot_princeton(curves, out / "princeton.png", title)


def _plot_princeton(curves, path: Path, title: str) -> None:
    # A bare Figure (no pyplot) draws with Agg and leaves the user's matplotlib backend alone.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4.5))
    ax = fig.add_subplot()
    for m, (t, f) in curves.items():
        ax.plot(t, f, label=m, lw=1.5, ls="--" if m == "ground-truth map" else "-")
    ax.set_xlabel("geodesic error / sqrt(target area)")
    ax.set_ylabel("fraction of base matches")
    ax.set_title(f"Princeton protocol (base vertices)\n{title}", fontsize=9)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    atomic_write(path, writer=lambda tmp: fig.savefig(tmp, dpi=120, format="png"))


def summary_markdown(rows: list[dict], title: str = "") -> str:
    """Table 1's columns, averaged over pairs, one row per method (and per dataset when there are several)."""
    lines = [f"# Evaluation: {title}", "",
             "Units of r (patch radius). Initial = spectral embedding + Hungarian; after = after greedy. Floor = mean "
             "over all source bases of the distance from the true image to the nearest target base (the best any base "
             "map can reach; one number per pair, the same for every method). Confused: D_ground > 2r (whole-body "
             "confusion); mirror: of those, orientation < 0.5; flipped "
             "(with a symmetric ground truth): closer to the symmetric map than to the true one; symmetric-aware "
             "D_ground: the lower of the direct and the symmetric whole-map errors, averaged over the pairs that have "
             "a symmetric ground truth only.", ""]
    header = ("| dataset | method | pairs | initial D_ground, v_ground* | initial D_iso, v_iso* | D_ground, v_ground* "
              "| D_iso, v_iso* | floor | sym-aware D_ground | confused (mirror) | flipped | s/pair |")
    lines += [header, "|" + "---|" * (header.count("|") - 1)]
    datasets = list(dict.fromkeys(r.get("dataset", "") for r in rows))
    for ds in datasets:
        for m in dict.fromkeys(r["method"] for r in rows):
            sel = [r for r in rows if r["method"] == m and r.get("dataset", "") == ds]
            if not sel:
                continue

            def mean(key, sel=sel):
                vals = [r[key] for r in sel if key in r and r[key] is not None]
                return float(np.mean(vals)) if vals else float("nan")

            def cell(a, b, fmt="{:.3f}"):
                x, y = mean(a), mean(b)
                return "-" if math.isnan(x) else f"{fmt.format(x)}r, {fmt.format(y)}r"

            conf = [r for r in sel if r.get("confused")]
            mirror = [r for r in conf if (r.get("orientation") or 1.0) < 0.5]
            flipped = [r for r in sel if r.get("flipped")]
            has_sym = any("flipped" in r for r in sel)
            symaware = f"{mean('d_ground_symaware'):.3f}r" if has_sym else "-"
            n_flipped = f"{len(flipped)}/{len(sel)}" if has_sym else "-"
            lines.append(
                f"| {ds} | {m} | {len(sel)} | {cell('d_ground_initial', 'v_ground_max_initial')} | "
                f"{cell('d_iso_initial', 'v_iso_max_initial')} | {cell('d_ground', 'v_ground_max')} | "
                f"{cell('d_iso', 'v_iso_max')} | {mean('d_ground_floor'):.3f}r | {symaware} | "
                f"{len(conf)}/{len(sel)} ({len(mirror)}) | {n_flipped} | {mean('seconds'):.2f} |"
            )
    return "\n".join(lines) + "\n"
