"""Honest evaluation over a dataset of pose pairs: isojax (Table 1's settings) and peer methods, same bases.

For each pair the target's vertices are shuffled and it is moved rigidly (the ``honest`` protocol), bases are sampled
on each shape independently, and every method is scored on the same base distance matrices with the same measures:
D_iso, v_iso*, D_ground, v_ground*, the floor, the symmetric-aware D_ground, the Princeton curve and the D_iso of the
ground-truth map itself. ``run_evaluation`` runs the pairs through `isojax.match_many`, chunk by chunk (pairs grouped
by source shape), appends each pair's records to pairs.jsonl as it finishes, and writes summary.md, pairs.md,
princeton.csv and princeton.png at the end (also when stopped by a signal; ``resume=True`` continues).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import threading
import zlib
from pathlib import Path

import numpy as np

from .._files import atomic_write, json_safe
from ..config import MatchConfig
from ..errors import ConfigError, IsojaxError
from ..geodesics import MeshGeodesics
from ..mesh import load_mesh
from ..pipeline import match
from ..result import in_units_of_r
from .datasets import Dataset, Pair, open_dataset
from .groundtruth import identity_map
from .metrics import dense_errors, oracle_perm, pair_context, princeton_curve, score_map
from .protocol import shuffle_and_move

__all__ = ["evaluate_pair", "evaluate_chunk", "chunks_by_source", "run_evaluation", "Interrupted", "write_reports",
           "summary_markdown", "pairs_markdown", "PROTOCOLS"]

PROTOCOLS = {
    # Target shuffled and moved, bases sampled independently on each shape (seeded random rule).
    "honest": dict(shuffle=True, move=True, sampling="random"),
    # The paper's protocol: lowest-index sampling, no shuffle, no motion. On same-connectivity pairs the two base sets
    # then nearly coincide, which is what makes Table 1's low D_ground reachable.
    "paper": dict(shuffle=False, move=False, sampling="lowest"),
}


def _methods(config: MatchConfig):
    """isojax variants evaluated on every pair: with the default (tracked) config, the tracked method and the paper's
    method beside it; and always the paper's Table 1 costs and its orientation-aware sign choice."""
    paper = config if config.method == "paper" else config.replace(method="paper")
    variants = {"isojax": config} if config.method == "tracked" else {}
    names = ("isojax L2", "isojax L2+kappa", "isojax L2 +orientation") if config.method == "paper" else \
        ("paper L2", "paper L2+kappa", "paper L2 +orientation")
    variants.update({names[0]: paper, names[1]: paper.replace(assignment_cost="l2+curvature"),
                     names[2]: paper.replace(flips="orientation")})
    return variants


class _ShapeCache:
    """Geodesics per (shape, protocol): a shape used in many pairs is loaded, shuffled and its rows computed once.
    A shape that cannot be loaded raises its `IsojaxError` each time it is asked for (it is read once)."""

    def __init__(self, seed: int, shuffle: bool, move: bool):
        self.seed, self.shuffle, self.move, self._c = seed, shuffle, move, {}

    def _get(self, key, make):
        if key not in self._c:
            try:
                self._c[key] = make()
            except IsojaxError as e:
                self._c[key] = e
        value = self._c[key]
        if isinstance(value, Exception):
            raise value
        return value

    def source(self, path: Path) -> MeshGeodesics:
        return self._get(("src", path), lambda: MeshGeodesics(load_mesh(path)))

    def target(self, path: Path):
        def make():
            if self.shuffle or self.move:
                st = shuffle_and_move(path, seed=self.seed + zlib.crc32(str(path.name).encode()) % 100_000,
                                      shuffle=self.shuffle, move=self.move)
                return MeshGeodesics(st.mesh), st
            return MeshGeodesics(load_mesh(path)), None

        return self._get(("tgt", path), make)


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
    results = {}
    for method, cfg in _methods(config).items():
        results[method] = match(geo_src, geo_tgt, cfg)
    return _records(pair, geo_src, geo_tgt, moved, results, config, peers)


def _records(pair: Pair, geo_src, geo_tgt, moved, results: dict, config: MatchConfig, peers=()) -> list[dict]:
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
        rows.append(_row(base, ctx, res.perm, res.perm_initial, method=method, seconds=seconds, sweeps=res.n_sweeps))
    for method, res in tracked.items():
        rows.insert(0, _vertex_row(base, ctx, geo_src, geo_tgt, base_idx_src,
                                   geo_tgt.mesh.from_file_index(res.base_idx_tgt), gt,
                                   gt_sym, res.dense_map, method=method, seconds=res.timings.get("total", 0.0),
                                   **{k: (res.choice or {}).get(k) for k in ("winner", "runner_up", "margin")}))
    rows.append(_row(base, ctx, oracle_perm(ctx.G), method="ground-truth map", seconds=0.0))
    for name in peers:
        from .peers import run_peer

        pr = run_peer(name, D_src=ctx.D_src, D_tgt=ctx.D_tgt, mesh_src=geo_src.mesh, mesh_tgt=geo_tgt.mesh,
                      base_idx_src=base_idx_src, base_idx_tgt=base_idx_tgt,
                      tgt_rows=geo_tgt.normalized_rows(base_idx_tgt))
        if "dense" in pr.info:  # a dense method: scored at its own images (not snapped) and densely, as isojax's
            dense = np.full(geo_src.mesh.n_input_vertices, -1, dtype=np.int64)
            dense[geo_src.mesh.to_file_index(np.arange(geo_src.n_vertices))] = \
                geo_tgt.mesh.to_file_index(pr.info["dense"])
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


def evaluate_chunk(pairs: list[Pair], cache: _ShapeCache, config: MatchConfig, peers=(), cache_dir=None):
    """Every method on a chunk of pairs through `isojax.match_many` (one batched run per method), pair by pair.

    Yields:
      ``(pair, records, None)`` for a pair done, ``(pair, None, reason)`` for one skipped (a mesh that cannot be
      read or matched: only its own pairs are skipped).
    """
    from ..many import match_many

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
               for method, cfg in _methods(config).items()}
    for j, (pair, geo_src, geo_tgt, moved) in enumerate(ready):
        mine = {m: r[j] for m, r in results.items()}
        bad = next((r for r in mine.values() if isinstance(r, Exception)), None)
        if bad is not None:
            yield pair, None, _one_line(bad)
            continue
        try:
            yield pair, _records(pair, geo_src, geo_tgt, moved, mine, config, peers), None
        except IsojaxError as e:
            yield pair, None, _one_line(e)


def chunks_by_source(pairs: list[Pair], size: int = 32) -> list[list[Pair]]:
    """Pairs grouped by source shape (a shape's pairs share its geodesics and go through one batch), in order of
    first appearance, each group cut to at most ``size`` pairs."""
    groups: dict = {}
    for p in pairs:
        groups.setdefault(p.source, []).append(p)
    return [g[i:i + size] for g in groups.values() for i in range(0, len(g), size)]


class Interrupted(KeyboardInterrupt):
    """The run was stopped by SIGINT or SIGTERM; what had finished is in the report files.

    Attributes:
      signum: the signal.
    """

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _stop_on_signals():
    """SIGINT and SIGTERM raise `Interrupted` in the main thread (elsewhere: nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _read_records(path: Path) -> list[dict]:
    """The complete JSON lines of a pairs.jsonl (a torn last line, from a kill mid-write, is dropped)."""
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def run_evaluation(dataset: Dataset | str | os.PathLike, out_dir, *, pairs_file=None, limit=None,
                   protocol: str = "honest", config: MatchConfig | None = None, seed: int = 0, peers=(),
                   progress=sys.stderr, resume: bool = False, cache_dir=None, dask=None) -> list[dict]:
    """Evaluate every pair of a dataset and write the report files.

    Records are appended to pairs.jsonl (and flushed) as each pair finishes; summary.md, pairs.md, princeton.csv
    and princeton.png are written at the end, also when SIGINT or SIGTERM stops the run (`Interrupted` is raised
    after them). A pair whose mesh cannot be read or matched is skipped (one stderr line, and listed with the reason
    in summary.md); the others go on.

    Args:
      dataset: a `Dataset` or a folder for `open_dataset`.
      out_dir: created if needed.
      pairs_file, limit: which pairs (see `Dataset.pairs`; ``"all"``: every ordered pair within each group).
      protocol: ``"honest"`` or ``"paper"`` (see `PROTOCOLS`).
      config: base `MatchConfig` (its radius, k, ...); the protocol sets the sampling rule.
      seed: seeds sampling, shuffles and motions: the same seed gives the same numbers.
      peers: names from `isojax.eval.peers.PEERS`.
      progress: a stream for the progress bar (tqdm) and the skip messages, or None.
      resume: keep the records of pairs.jsonl (a run stopped with the same options) and run only the missing pairs.
      cache_dir: geodesic cache folder (`isojax.geocache`), or None.
      dask: a ``dask.distributed.Client`` or a scheduler address: pairs run there, grouped by shape (see
        `isojax.eval.distributed`); needs ``cache_dir`` on a folder every worker can read and write.

    Returns:
      all the records of pairs.jsonl (distances in units of r).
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
    if not pairs and not ds.unreadable:
        raise ConfigError(f"{ds.root}: no pairs to evaluate")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jsonl = out / "pairs.jsonl"
    stamp = dict(protocol=protocol, dataset=ds.root.name, seed=seed)
    rows = _resumed(jsonl, stamp, len(_methods(config)) + 1 + len(peers)) if resume else []
    atomic_write(jsonl, "".join(json.dumps(json_safe(r)) + "\n" for r in rows))
    done = {r["pair"] for r in rows}
    todo = [p for p in pairs if p.name not in done]
    skipped = {str(p): f"unreadable mesh, not paired: {why}" for p, why in ds.unreadable.items()}
    for p, why in ds.unreadable.items():
        _say(progress, f"isojax: skipped {p.name}: {why}")
    title = f"{ds.root.name}, protocol {protocol}, seed {seed}"
    bar = tqdm(total=len(todo), file=progress, disable=progress is None, unit="pair", dynamic_ncols=True)
    try:
        with _stop_on_signals(), open(jsonl, "a") as f:
            if dask is not None:
                from .distributed import run_on_dask

                stream = run_on_dask(dask, chunks_by_source(todo), config, proto, seed, peers, cache_dir)
            else:
                cache = _ShapeCache(seed, proto["shuffle"], proto["move"])
                stream = (x for chunk in chunks_by_source(todo)
                          for x in evaluate_chunk(chunk, cache, config, peers, cache_dir))
            for pair, records, reason in stream:
                bar.update()
                if records is None:
                    skipped[pair.name] = reason
                    bar.clear()
                    _say(progress, f"isojax: skipped pair {pair.name}: {reason}")
                    continue
                for r in records:
                    r.update(stamp)
                    f.write(json.dumps(json_safe(r)) + "\n")
                    rows.append(r)
                f.flush()
    finally:
        bar.close()
        write_reports(rows, out, title=title, skipped=skipped, jsonl=False)
    return rows


def _say(stream, line: str) -> None:
    if stream is not None:
        print(line, file=stream, flush=True)


def _resumed(jsonl: Path, stamp: dict, per_pair: int) -> list[dict]:
    """The records of the pairs a stopped run finished (every method's record present), checked to be this run's."""
    if not jsonl.is_file():
        return []
    rows = _read_records(jsonl)
    for r in rows:
        theirs = {k: r.get(k) for k in stamp}
        if theirs != stamp:
            raise ConfigError(f"{jsonl}: written by another run ({theirs}, this one: {stamp}); resume with the same "
                              "dataset, --protocol and --seed, or choose another -o folder")
    count: dict = {}
    for r in rows:
        count[r["pair"]] = count.get(r["pair"], 0) + 1
    return [r for r in rows if count[r["pair"]] >= per_pair]


def write_reports(rows: list[dict], out: Path, title: str = "", *, skipped: dict | None = None,
                  jsonl: bool = True) -> None:
    """summary.md, pairs.md (one row per pair), princeton.csv and princeton.png from the records of
    `run_evaluation` (and pairs.jsonl with ``jsonl=True``); ``skipped``: ``{pair or mesh: reason}``."""
    out = Path(out)
    if jsonl:
        atomic_write(out / "pairs.jsonl", "".join(json.dumps(json_safe(r)) + "\n" for r in rows))
    atomic_write(out / "summary.md", summary_markdown(rows, title, skipped))
    atomic_write(out / "pairs.md", pairs_markdown(rows, title))
    if not rows:
        return
    methods = list(dict.fromkeys(r["method"] for r in rows))
    curves = {m: princeton_curve([e for r in rows if r["method"] == m for e in r.get("princeton_errors", [])])
              for m in methods}
    for m in methods:  # dense methods: the Princeton curve of every vertex, beside the one at the bases
        errs = [e for r in rows if r["method"] == m for e in r.get("dense_errors", [])]
        if errs:
            curves[f"{m} dense"] = princeton_curve(errs)
    methods = list(curves)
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
    ax.set_ylabel("fraction of matches")
    ax.set_title(f"Princeton protocol (at the base vertices; 'dense': at every vertex)\n{title}", fontsize=9)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    atomic_write(path, writer=lambda tmp: fig.savefig(tmp, dpi=120, format="png"))


def summary_markdown(rows: list[dict], title: str = "", skipped: dict | None = None) -> str:
    """Table 1's columns, averaged over pairs, one row per method (and per dataset when there are several)."""
    lines = [f"# Evaluation: {title}", "",
             "Units of r (patch radius). Initial = spectral embedding + Hungarian; after = after greedy. Floor = mean "
             "over all source bases of the distance from the true image to the nearest target base (the best any base "
             "map can reach; one number per pair, the same for every method). Confused: D_ground > 2r (whole-body "
             "confusion); mirror: of those, orientation < 0.5; flipped "
             "(with a symmetric ground truth): closer to the symmetric map than to the true one; symmetric-aware "
             "D_ground: the lower of the direct and the symmetric whole-map errors, averaged over the pairs that have "
             "a symmetric ground truth only. isojax (the default, tracked method) and dense peers map each source "
             "base to a target VERTEX, so they can go below the floor; their dense error is the Princeton error of "
             "every vertex's image (geodesic distance to the true image / sqrt(target area), 1000 sampled vertices a "
             "pair).", ""]
    header = ("| dataset | method | pairs | initial D_ground, v_ground* | initial D_iso, v_iso* | D_ground, v_ground* "
              "| D_iso, v_iso* | floor | sym-aware D_ground | confused (mirror) | flipped | dense error, within 0.05 "
              "| s/pair |")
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
            dense = "-" if math.isnan(mean("dense_mean")) else \
                f"{mean('dense_mean'):.4f}, {100 * mean('dense_within_005'):.1f}%"
            lines.append(
                f"| {ds} | {m} | {len(sel)} | {cell('d_ground_initial', 'v_ground_max_initial')} | "
                f"{cell('d_iso_initial', 'v_iso_max_initial')} | {cell('d_ground', 'v_ground_max')} | "
                f"{cell('d_iso', 'v_iso_max')} | {mean('d_ground_floor'):.3f}r | {symaware} | "
                f"{len(conf)}/{len(sel)} ({len(mirror)}) | {n_flipped} | {dense} | {mean('seconds'):.2f} |"
            )
    lines += ["", f"One row per pair: pairs.md ({len({r['pair'] for r in rows})} pairs)."]
    if skipped:
        lines += ["", f"## Skipped ({len(skipped)})", "", "| pair or mesh | reason |", "|---|---|"]
        lines += [f"| {k} | {v.replace('|', '/')} |" for k, v in skipped.items()]
    return "\n".join(lines) + "\n"


def pairs_markdown(rows: list[dict], title: str = "") -> str:
    """One row per pair: D_ground (and D_iso) of each method, units of r, in the order the pairs finished."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    by_pair: dict = {}
    for r in rows:
        by_pair.setdefault(r["pair"], {})[r["method"]] = r

    def cell(r):
        if r is None:
            return "-"
        dg, di = r.get("d_ground"), r.get("d_iso")
        flag = " (confused)" if r.get("confused") else ""
        return f"{dg:.3f}r, {di:.3f}r{flag}" if dg is not None and di is not None else "-"

    lines = [f"# Per pair: {title}", "", "D_ground, D_iso after greedy, units of r; confused: D_ground > 2r.", "",
             "| pair | floor | " + " | ".join(methods) + " |", "|" + "---|" * (len(methods) + 2)]
    for name, ms in by_pair.items():
        floor = next(iter(ms.values())).get("d_ground_floor")
        lines.append(f"| {name} | {'-' if floor is None else f'{floor:.3f}r'} | "
                     + " | ".join(cell(ms.get(m)) for m in methods) + " |")
    return "\n".join(lines) + "\n"
