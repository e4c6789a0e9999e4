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
import tempfile
import time
import zlib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .config import MatchConfig
from .datasets import Dataset, Pair, open_dataset
from .errors import ConfigError
from .geodesics import MeshGeodesics
from .groundtruth import identity_map, truth_distances
from .mesh import load_mesh
from .metrics import Frames, orientation_agreement, princeton_curve, tangent_directions
from .pipeline import match
from .protocol import shuffle_and_move

__all__ = ["PairContext", "pair_context", "score_map", "evaluate_pair", "run_evaluation", "PROTOCOLS",
           "FLIP_THRESHOLD"]

#: A map with D_ground above this many r is a whole-body confusion (bases land, on average, more than a fifth of the
#: maximum geodesic distance from their true images at r = 0.1); see `score_map` for how flips are told apart.
FLIP_THRESHOLD = 2.0

PROTOCOLS = {
    # Target shuffled and moved, bases sampled independently on each shape (seeded random rule).
    "honest": dict(shuffle=True, move=True, sampling="random"),
    # The paper's protocol: lowest-index sampling, no shuffle, no motion. On same-connectivity pairs the two base sets
    # then nearly coincide, which is what makes Table 1's low D_ground reachable.
    "paper": dict(shuffle=False, move=False, sampling="lowest"),
}


class PairContext(NamedTuple):
    """What scoring any base map of one pair needs (numpy, float64)."""

    D_src: np.ndarray
    D_tgt: np.ndarray
    G: np.ndarray  # [n, m] true image of source base i -> target base j (normalised)
    G_sym: np.ndarray | None  # the same for the symmetric ground truth
    radius: float
    princeton_scale: float  # target max geodesic distance / sqrt(target area)
    frames_src: Frames
    frames_tgt: Frames
    cutoff: float


def pair_context(result, geo_src: MeshGeodesics, geo_tgt: MeshGeodesics, gt, gt_sym=None) -> PairContext:
    """A `PairContext` for the bases of a `MatchResult` (loaded-mesh indices equal file indices here)."""
    sb = np.searchsorted(geo_src.mesh.vertex_index, result.source_bases)
    tb = np.searchsorted(geo_tgt.mesh.vertex_index, result.target_bases)
    G = result.gt_distances if result.gt_distances is not None else truth_distances(gt, geo_src, geo_tgt, sb, tb)[0]
    G_sym = None if gt_sym is None else truth_distances(gt_sym, geo_src, geo_tgt, sb, tb)[0]
    r = result.radius
    return PairContext(
        D_src=result.D_src, D_tgt=result.D_tgt, G=G, G_sym=G_sym, radius=r,
        princeton_scale=geo_tgt.diameter / math.sqrt(geo_tgt.mesh.area),
        frames_src=tangent_directions(geo_src, sb, r),
        frames_tgt=tangent_directions(geo_tgt, tb, r),
        cutoff=result.config.neighbor_factor * r,
    )


def _d_iso(D_src, D_tgt, perm):
    ok = perm >= 0
    p = perm[ok]
    E = np.abs(D_src[np.ix_(ok, ok)] - D_tgt[np.ix_(p, p)])
    v = E.sum(1) / max(ok.sum(), 1)
    return float(v.mean()) if ok.any() else float("nan"), float(v.max()) if ok.any() else float("nan")


def score_map(ctx: PairContext, perm, prefix: str = "") -> dict:
    """Every measure of one base map, in units of r (Princeton errors in units of sqrt(target area)).

    Flips: with a symmetric ground truth, ``flipped`` says the map is closer to the symmetric map than to the true
    one (``d_ground_sym < d_ground``), and ``d_ground_symaware`` is the lower of the two whole-map errors. Without one,
    ``confused`` (D_ground > `FLIP_THRESHOLD`) marks a whole-body confusion and ``orientation`` < 0.5 says it is a
    mirror (orientation-reversing) flip.
    """
    perm = np.asarray(perm, dtype=np.int64)
    r = ctx.radius
    ok = perm >= 0
    d_iso, v_iso_max = _d_iso(ctx.D_src, ctx.D_tgt, perm)
    err = ctx.G[np.flatnonzero(ok), perm[ok]]
    nearest = ctx.G.min(axis=1)[ok]
    out = {
        "d_iso": d_iso / r,
        "v_iso_max": v_iso_max / r,
        "d_ground": float(err.mean()) / r,
        "v_ground_max": float(err.max()) / r,
        "d_ground_floor": float(nearest.mean()) / r,
        "orientation": orientation_agreement(ctx.frames_src, ctx.frames_tgt, perm, ctx.D_src, ctx.cutoff),
        "n_matched": int(ok.sum()),
        "n_distinct_targets": int(len(np.unique(perm[ok]))),
        "princeton_errors": (err * ctx.princeton_scale).tolist(),
    }
    out["confused"] = out["d_ground"] > FLIP_THRESHOLD
    if ctx.G_sym is not None:
        d_sym = float(ctx.G_sym[np.flatnonzero(ok), perm[ok]].mean()) / r
        out["d_ground_sym"] = d_sym
        out["d_ground_symaware"] = min(out["d_ground"], d_sym)
        out["flipped"] = d_sym < out["d_ground"]
    if prefix:
        out = {(k if k == "princeton_errors" else prefix + k): v for k, v in out.items() if k != "princeton_errors"}
    return out


def _methods(config: MatchConfig):
    """isojax variants evaluated on every pair: Table 1's two costs, and the orientation-aware sign choice."""
    return {
        "isojax L2": config,
        "isojax L2+kappa": config.replace(cost="l2+curvature"),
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


def evaluate_pair(pair: Pair, cache: _ShapeCache, config: MatchConfig, peers=()) -> list[dict]:
    """All methods on one pair: one dict per method (isojax variants with their before-greedy measures)."""
    geo_src = cache.source(pair.source)
    geo_tgt, moved = cache.target(pair.target)
    gt = identity_map(geo_src.mesh.n_input_vertices) if isinstance(pair.ground_truth, str) else pair.ground_truth
    gt_sym = pair.symmetric
    if moved is not None:
        gt = moved.carry(gt)
        gt_sym = None if gt_sym is None else moved.carry(gt_sym)
    rows, ctx, first = [], None, None
    base = dict(pair=pair.name, group=pair.group, source=str(pair.source), target=str(pair.target))
    for method, cfg in _methods(config).items():
        t = time.perf_counter()
        res = match(geo_src, geo_tgt, cfg, ground_truth=gt)
        seconds = time.perf_counter() - t
        if ctx is None:
            ctx, first = pair_context(res, geo_src, geo_tgt, gt, gt_sym), res
        row = dict(base, method=method, seconds=seconds, radius=res.radius,
                   n_bases=[len(res.source_bases), len(res.target_bases)], sweeps=res.n_sweeps)
        row.update(score_map(ctx, res.perm_initial, prefix="initial_"))
        row.update(score_map(ctx, res.perm))
        rows.append(row)
    oracle = ctx.G.argmin(axis=1)
    truth = score_map(ctx, oracle)
    rows.append(dict(base, method="ground-truth map", seconds=0.0, radius=first.radius,
                     n_bases=[len(first.source_bases), len(first.target_bases)], **truth))
    for name in peers:
        from .peers import run_peer

        sb = np.searchsorted(geo_src.mesh.vertex_index, first.source_bases)
        tb = np.searchsorted(geo_tgt.mesh.vertex_index, first.target_bases)
        pr = run_peer(name, D_src=first.D_src, D_tgt=first.D_tgt, mesh_src=geo_src.mesh, mesh_tgt=geo_tgt.mesh,
                      base_src=sb, base_tgt=tb, tgt_rows=geo_tgt.normalized_rows(tb))
        rows.append(dict(base, method=name, seconds=pr.seconds, radius=first.radius,
                         n_bases=[len(first.source_bases), len(first.target_bases)], **score_map(ctx, pr.perm)))
    return rows


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _progress(i: int, n: int, name: str, t0: float, stream) -> None:
    if stream is None:
        return
    width = 30
    done = int(width * i / max(n, 1))
    eta = (time.perf_counter() - t0) / max(i, 1) * (n - i)
    stream.write(f"\r[{'#' * done}{'.' * (width - done)}] {i}/{n} pairs, eta {eta:5.0f} s  {name[:40]:40s}")
    stream.flush()
    if i == n:
        stream.write("\n")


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
      peers: names from `isojax.peers.PEERS`.
      progress: a stream for the progress bar, or None.

    Returns:
      the rows written to pairs.jsonl.
    """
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
    rows, t0 = [], time.perf_counter()
    for i, pair in enumerate(pairs):
        _progress(i, len(pairs), pair.name, t0, progress)
        for row in evaluate_pair(pair, cache, config, peers):
            row.update(protocol=protocol, dataset=ds.root.name, seed=seed)
            rows.append(row)
    _progress(len(pairs), len(pairs), "done", t0, progress)
    write_reports(rows, out, title=f"{ds.root.name}, protocol {protocol}, seed {seed}")
    return rows


def _json_default(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.bool_):
        return bool(x)
    raise TypeError(type(x))


def write_reports(rows: list[dict], out: Path, title: str = "") -> None:
    """pairs.jsonl, summary.md, princeton.csv and princeton.png from the rows of `run_evaluation`."""
    out = Path(out)
    _atomic_write(out / "pairs.jsonl", "".join(json.dumps(r, default=_json_default) + "\n" for r in rows))
    _atomic_write(out / "summary.md", summary_markdown(rows, title))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    curves = {m: princeton_curve([e for r in rows if r["method"] == m for e in r.get("princeton_errors", [])])
              for m in methods}
    t = next(iter(curves.values()))[0]
    lines = ["threshold," + ",".join(f'"{m}"' for m in methods)]
    lines += [f"{t[i]:.3f}," + ",".join(f"{curves[m][1][i]:.4f}" for m in methods) for i in range(len(t))]
    _atomic_write(out / "princeton.csv", "\n".join(lines) + "\n")
    _plot_princeton(curves, out / "princeton.png", title)


def _plot_princeton(curves, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for m, (t, f) in curves.items():
        ax.plot(t, f, label=m, lw=1.5, ls="--" if m == "ground-truth map" else "-")
    ax.set_xlabel("geodesic error / sqrt(target area)")
    ax.set_ylabel("fraction of base matches")
    ax.set_title(f"Princeton protocol (base vertices)\n{title}", fontsize=9)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)


def summary_markdown(rows: list[dict], title: str = "") -> str:
    """Table 1's columns, averaged over pairs, one row per method (and per dataset when there are several)."""
    lines = [f"# Evaluation: {title}", "",
             "Units of r (patch radius). Initial = spectral embedding + Hungarian; after = after greedy. Floor = mean "
             "distance from each source base's true image to the nearest target base (the best any base map can "
             "reach). Confused: D_ground > 2r (whole-body confusion); mirror: of those, orientation < 0.5; flipped "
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
                f"| {ds} | {m} | {len(sel)} | {cell('initial_d_ground', 'initial_v_ground_max')} | "
                f"{cell('initial_d_iso', 'initial_v_iso_max')} | {cell('d_ground', 'v_ground_max')} | "
                f"{cell('d_iso', 'v_iso_max')} | {mean('d_ground_floor'):.3f}r | {symaware} | "
                f"{len(conf)}/{len(sel)} ({len(mirror)}) | {n_flipped} | {mean('seconds'):.2f} |"
            )
    return "\n".join(lines) + "\n"
