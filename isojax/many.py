"""Many pairs at once: `match_many` prepares each shape once, then runs the configured method over the pairs.

    shapes: each loaded once; its diameter, bases and Dijkstra rows computed once (`prepare_shape`; in processes
            over shapes with ``workers=N``; from the disk cache `isojax.geometry.geocache` with ``cache_dir``)
    pairs:  the paper's method batched (`isojax.paper.engine`: one call per stage over pairs padded to one size);
            the tracked method pair by pair on the shared shapes, the pairs spread over the devices
    scores: with a ground truth, each result scored as `match` scores it (`isojax.eval.scoring`)

The results equal `match`'s pair by pair (tested).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import sys
from collections.abc import Iterator

from ._timing import StageTimer, merge_timings
from .config import MatchConfig
from .errors import ConfigError, IsojaxError
from .eval.scoring import score_result
from .geometry.geocache import GeodesicCache
from .geometry.geodesics import MeshGeodesics, _check_workers
from .geometry.mesh import load_mesh
from .geometry.sampling import Bases
from .geometry.shapes import bases_key, prepare_shape
from .paper.engine import DEFAULT_BATCH, run_pairs
from .pipeline import METHODS
from .result import MatchResult

__all__ = ["match_many", "iter_match_many", "DEFAULT_BATCH"]

# A progress bar is shown (progress=None) from this many pairs on.
_BAR_FROM = 32
# match_many's batching -> `isojax.paper.engine.run_pairs`' vectorize.
_BATCHING = {"auto": None, "vmap": True, "map": False}


def match_many(pairs, config: MatchConfig = MatchConfig(), *, ground_truth=None, workers: int | None = None,
               cache_dir=None, devices=None, batch_size: int = DEFAULT_BATCH, progress: bool | None = None,
               errors: str = "raise", batching: str = "auto") -> list[MatchResult]:
    """`isojax.match` on many pairs: shared geodesics, vmapped JAX stages, the same results pair by pair.

    Args:
      pairs: ``(source, target)`` pairs, each anything `match` takes (paths, meshes, ``(V, F)``, `MeshGeodesics`).
        A shape given twice (the same path, or the same object) is loaded once and its geodesics computed once; a
        given `MeshGeodesics` is used, and its row cache filled, in place.
      config: one `MatchConfig` for every pair.
      ground_truth: None, or one entry per pair in the forms `match` takes (None for a pair without one); a single
        string (``"identity"``) applies to every pair.
      workers: processes that load shapes and run their Dijkstra in parallel, one shape at a time (opt-in; None or
        0: none). They are started with "spawn": guard a script's entry point with ``if __name__ == "__main__":``.
      cache_dir: a folder for the geodesic cache (`isojax.geometry.geocache`): shapes found there skip Dijkstra, new
        ones are added. None: no disk cache.
      devices: JAX devices the pair axis is sharded over (default: ``jax.local_devices()``).
      batch_size: at most this many pairs per vmapped call.
      progress: a tqdm bar on stderr; None: only for batches of 32 pairs or more.
      errors: ``"raise"``: the first bad shape or pair raises its `IsojaxError`, as `match` would. ``"return"``: its
        place in the list holds the exception, and every other pair is matched.
      batching: how the paper's batched stages run over the pairs of a call: ``"vmap"`` (vectorized),
        ``"map"`` (one pair after the other inside one compiled call) or ``"auto"``: vmap on accelerators, map on
        CPUs, where vmap costs 2-5x per pair (see `isojax.paper.engine.batched_stages`). The results are the same.

    Returns:
      one `MatchResult` per pair, in input order. Timings of batched stages are the chunk's time divided among its
      pairs; ``shapes`` is the shared loading, sampling and Dijkstra divided among all pairs.
    """
    out: list = [None] * len(pairs)
    for i, r in iter_match_many(pairs, config, ground_truth=ground_truth, workers=workers, cache_dir=cache_dir,
                                devices=devices, batch_size=batch_size, progress=progress, errors=errors,
                                batching=batching):
        out[i] = r
    return out


def iter_match_many(pairs, config: MatchConfig = MatchConfig(), *, ground_truth=None, workers=None, cache_dir=None,
                    devices=None, batch_size: int = DEFAULT_BATCH, progress: bool | None = None,
                    errors: str = "raise", batching: str = "auto") -> Iterator[tuple[int, MatchResult | IsojaxError]]:
    """`match_many` as a generator of ``(index, result)``, each pair as soon as it is finished (chunk by chunk)."""
    if errors not in ("raise", "return"):
        raise ConfigError(f"errors={errors!r} must be 'raise' or 'return'")
    if batching not in _BATCHING:
        raise ConfigError(f"batching={batching!r} must be 'auto', 'vmap' or 'map'")
    if int(batch_size) < 1:
        raise ConfigError(f"batch_size={batch_size} must be at least 1")
    pairs = [tuple(p) for p in pairs]
    if any(len(p) != 2 for p in pairs):
        raise ConfigError("pairs must be (source, target) pairs")
    truths = _truths(ground_truth, len(pairs))
    workers = _check_workers(workers)
    from tqdm import tqdm

    show = len(pairs) >= _BAR_FROM if progress is None else bool(progress)
    bar = tqdm(total=len(pairs), file=sys.stderr, disable=not show, unit="pair", dynamic_ncols=True, leave=False)
    try:
        tm = StageTimer()
        with tm("shapes"):
            book = _Shapes(pairs, config, workers, None if cache_dir is None else GeodesicCache(cache_dir))
        shared = {k: v / max(len(pairs), 1) for k, v in tm.totals().items() if k != "total"}
        ready, failed = book.pair_inputs()
        for i, e in failed:
            if errors == "raise":
                raise e
            bar.update()
            yield i, e
        shapes = {i: (g_s, g_t) for i, g_s, g_t, _, _ in ready}
        for i, res, timings in _results(ready, config, devices, int(batch_size), batching):
            if not isinstance(res, IsojaxError) and truths[i] is not None:
                timer = StageTimer()
                try:
                    with timer("ground_truth"):
                        res = score_result(res, *shapes[i], truths[i])
                except IsojaxError as e:
                    res = e
                timings = merge_timings(timings, timer.totals())
            if isinstance(res, IsojaxError):
                if errors == "raise":
                    raise res
            else:
                res = dataclasses.replace(res, timings=merge_timings(shared, timings))
            bar.update()
            yield i, res
    finally:
        bar.close()


def _results(ready, config: MatchConfig, devices, batch_size: int, batching: str):
    """``(i, result or IsojaxError, timings)`` of every ready pair: the paper's method batched
    (`isojax.paper.engine.run_pairs`), the tracked method pair by pair, the pairs spread over the devices in turn."""
    import jax

    devices = tuple(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ConfigError("devices= is empty; pass JAX devices (default: jax.local_devices())")
    if config.method == "paper":
        yield from run_pairs(ready, config, devices, batch_size, vectorize=_BATCHING[batching])
        return
    run = METHODS[config.method]
    for j, (i, g_s, g_t, b_s, b_t) in enumerate(ready):
        timer = StageTimer()
        try:
            with jax.default_device(devices[j % len(devices)]):
                result = run(g_s, g_t, b_s, b_t, config, timer)
        except IsojaxError as e:
            result = e
        yield i, result, timer.totals()


def _truths(ground_truth, n: int) -> list:
    if ground_truth is None:
        return [None] * n
    if isinstance(ground_truth, str):
        return [ground_truth] * n
    truths = list(ground_truth)
    if len(truths) != n:
        raise ConfigError(f"ground_truth has {len(truths)} entries for {n} pairs; give one per pair (None for none)")
    return truths


# ---------------------------------------------------------------------------------------------------------------------
# Shapes: loaded once, sampled once per role, Dijkstra rows once


def _shape_task(source, load_options: dict, jobs, config: MatchConfig, cache_dir):
    """A worker process's share: load one shape (unless a `Mesh` came), then `prepare_shape`. Returns
    ``(mesh, state)`` or ``(None, error)``."""
    try:
        mesh = load_mesh(source, **load_options)
        cache = None if cache_dir is None else GeodesicCache(cache_dir)
        return mesh, prepare_shape(MeshGeodesics(mesh), jobs, config, cache, with_rows=True)
    except IsojaxError as e:
        return None, e


class _Shape:
    def __init__(self, source):
        self.source, self.geo, self.error, self.bases = source, None, None, {}


def _shape_id(x):
    if isinstance(x, (str, os.PathLike)):
        return ("path", os.path.realpath(os.fspath(x)))
    return ("object", id(x))


class _Shapes:
    """Every distinct shape of the pairs, with its geodesics prepared (two rounds when ``n_bases`` sets the radius:
    the targets' bases take the radius their sources found)."""

    def __init__(self, pairs, config: MatchConfig, workers: int, cache: GeodesicCache | None):
        self.config, self.workers, self.cache = config, workers, cache
        self.index: dict = {}
        self.shapes: list[_Shape] = []
        self.pairs = [(self._add(s), self._add(t)) for s, t in pairs]
        src = sorted({s for s, _ in self.pairs})
        tgt = sorted({t for _, t in self.pairs})
        jobs: dict[int, set] = {}
        for s in src:
            jobs.setdefault(s, set()).add(("source", None))
        if config.n_bases is None:
            for t in tgt:
                jobs.setdefault(t, set()).add(("target", float(config.radius)))
        self._prepare(jobs)
        if config.n_bases is not None:
            more: dict[int, set] = {}
            for s, t in self.pairs:
                b = self.shapes[s].bases.get(bases_key(config, "source"))
                if isinstance(b, Bases):
                    more.setdefault(t, set()).add(("target", b.radius))
            self._prepare(more)

    def _add(self, x) -> int:
        key = _shape_id(x)
        if key not in self.index:
            self.index[key] = len(self.shapes)
            self.shapes.append(_Shape(x))
        return self.index[key]

    def _load_options(self) -> dict:
        c = self.config
        return dict(largest_component=c.largest_component, allow_nonmanifold=c.allow_nonmanifold)

    def _prepare(self, jobs: dict[int, set]) -> None:
        todo = {i: sorted(j, key=str) for i, j in jobs.items() if self.shapes[i].error is None}
        if self.workers and len(todo) > 1:
            self._prepare_in_processes(todo)
        else:
            for i, j in todo.items():
                self._prepare_here(i, j)

    def _prepare_here(self, i: int, jobs) -> None:
        sh = self.shapes[i]
        try:
            if sh.geo is None:
                sh.geo = sh.source if isinstance(sh.source, MeshGeodesics) else MeshGeodesics(
                    load_mesh(sh.source, **self._load_options()))
            state = prepare_shape(sh.geo, jobs, self.config, self.cache)
        except IsojaxError as e:
            sh.error = e
            return
        sh.bases.update(state.bases)

    def _prepare_in_processes(self, todo: dict[int, list]) -> None:
        cache_dir = None if self.cache is None else str(self.cache.folder)
        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(max_workers=min(self.workers, len(todo)), mp_context=ctx) as ex:
            futures = {}
            for i, jobs in todo.items():
                sh = self.shapes[i]
                src = sh.geo.mesh if sh.geo is not None else \
                    sh.source.mesh if isinstance(sh.source, MeshGeodesics) else sh.source
                futures[ex.submit(_shape_task, src, self._load_options(), jobs, self.config, cache_dir)] = i
            for f in concurrent.futures.as_completed(futures):
                i = futures[f]
                sh = self.shapes[i]
                try:
                    mesh, state = f.result()
                except (concurrent.futures.BrokenExecutor, OSError, EOFError):  # a worker died: do it here
                    self._prepare_here(i, todo[i])
                    continue
                if mesh is None:
                    sh.error = state
                    continue
                if sh.geo is None:
                    sh.geo = sh.source if isinstance(sh.source, MeshGeodesics) else MeshGeodesics(mesh)
                sh.geo.restore(state.diameter, state.sources, state.rows)
                for spec, b in state.bases.items():
                    sh.geo.memo.setdefault(spec, b)
                sh.bases.update(state.bases)

    def pair_inputs(self):
        """``(ready, failed)``: ``[(i, geo_src, geo_tgt, b_src, b_tgt)]`` and ``[(i, error)]``."""
        ready, failed = [], []
        for i, (s, t) in enumerate(self.pairs):
            S, T = self.shapes[s], self.shapes[t]
            err = S.error or T.error
            b_src = S.bases.get(bases_key(self.config, "source")) if err is None else None
            if err is None and isinstance(b_src, Exception):
                err = b_src
            b_tgt = T.bases.get(bases_key(self.config, "target", b_src.radius)) if err is None else None
            if err is None and isinstance(b_tgt, Exception):
                err = b_tgt
            if err is None:
                ready.append((i, S.geo, T.geo, b_src, b_tgt))
            else:
                failed.append((i, err))
        return ready, failed


