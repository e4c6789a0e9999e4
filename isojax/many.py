"""Many pairs at once: `match_many` prepares each shape once, then runs the configured method over the pairs.

    shapes: each loaded once; its diameter, bases and Dijkstra rows computed once (`prepare_shape`; in processes
            over shapes with ``workers=N``; from the disk cache `isojax.geometry.geocache` with ``cache_dir``)
    pairs:  the paper's method batched (`isojax.paper.engine`: one call per stage over pairs padded to one size);
            the tracked method pair by pair on the shared shapes, the pairs spread over the devices, or with
            ``workers=N`` on a CPU over N processes pinned to one core each (`isojax._many_worker`)
    scores: with a ground truth, each result scored as `match` scores it (`isojax.eval.scoring`)

The results equal `match`'s pair by pair (tested); the tracked method's in worker processes equal those of `match`
on one core (XLA on one thread rounds its reductions otherwise than on several: a few vertices of a few maps).
"""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Iterator

from ._timing import StageTimer, merge_timings
from .config import MatchConfig
from .errors import ConfigError, IsojaxError
from .eval.scoring import score_result
from .geometry.geocache import GeodesicCache
from .geometry.geodesics import _check_workers
from .geometry.laplacian import one_blas_thread
from .geometry.shapes import ShapeBook
from .paper.engine import DEFAULT_BATCH, run_pairs
from .pipeline import METHODS, with_repairs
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
      workers: processes that load shapes and run their Dijkstra in parallel, one shape at a time, and on a CPU run
        the tracked method's pairs, each worker pinned to one core and each shape shipped to it once
        (`isojax._many_worker`; opt-in; None or 0: none, the pairs one after the other here). They are started
        with "spawn": guard a script's entry point with ``if __name__ == "__main__":``.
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
            book = ShapeBook(pairs, config, workers, None if cache_dir is None else GeodesicCache(cache_dir))
        shared = {k: v / max(len(pairs), 1) for k, v in tm.totals().items() if k != "total"}
        ready, failed = book.pair_inputs()
        for i, e in failed:
            if errors == "raise":
                raise e
            bar.update()
            yield i, e
        shapes = {i: (g_s, g_t) for i, g_s, g_t, _, _ in ready}
        for i, res, timings in _results(ready, config, devices, int(batch_size), batching, workers,
                                        book.spectrum_k):
            if not isinstance(res, IsojaxError):
                res = with_repairs(res, *shapes[i])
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


def _results(ready, config: MatchConfig, devices, batch_size: int, batching: str, workers: int = 0,
             spectrum_k: int | None = None):
    """``(i, result or IsojaxError, timings)`` of every ready pair: the paper's method batched
    (`isojax.paper.engine.run_pairs`), the tracked method pair by pair, the pairs spread over the devices in turn,
    or with ``workers`` on a CPU over that many processes (`_in_processes`)."""
    import jax

    devices = tuple(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ConfigError("devices= is empty; pass JAX devices (default: jax.local_devices())")
    if config.method == "paper":
        yield from run_pairs(ready, config, devices, batch_size, vectorize=_BATCHING[batching])
        return
    if workers and len(ready) > 1 and all(d.platform == "cpu" for d in devices):
        yield from _in_processes(ready, config, workers, spectrum_k)
        return
    keep = {id(g): g.cached_sources() for _, g_s, g_t, _, _ in ready for g in (g_s, g_t)}
    for j, entry in enumerate(ready):
        try:
            with jax.default_device(devices[j % len(devices)]):
                yield _here(entry, config)
        finally:  # the rows this pair added (its refined images') go: hundreds of pairs would fill the memory
            for g in entry[1:3]:
                g.forget_rows_except(keep[id(g)])


#: Pairs in flight per worker process (one running, one waiting, so a worker never idles for the parent).
_IN_FLIGHT = 2
#: How far down the queue a free worker looks for a pair whose shapes it already holds.
_LOOKAHEAD = 16


def _in_processes(ready, config: MatchConfig, workers: int, spectrum_k):
    """The tracked method's pairs over ``workers`` processes (`isojax._many_worker`), one pool of one process each,
    so that a shape is shipped to a worker once: a free worker takes the first pair among the next few whose shapes it
    holds most of. Yields ``(i, result, timings)`` as pairs finish; a pair whose worker died is matched here."""
    import concurrent.futures as cf
    import multiprocessing

    from . import _many_worker

    ids: dict = {}  # id(MeshGeodesics) -> shape index in this call
    geos: list = []
    for _, g_s, g_t, _, _ in ready:
        for g in (g_s, g_t):
            if id(g) not in ids:
                ids[id(g)] = len(geos)
                geos.append(g)
    ctx = multiprocessing.get_context("spawn")
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [None]
    cache = _many_worker.jax_cache_settings()
    pools = [cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_many_worker.init,
                                    initargs=(config, cache, cores[w % len(cores)]))
             for w in range(min(workers, len(ready)))]
    held: list[set] = [set() for _ in pools]
    flying: dict = {}  # future -> (worker, ready entry)
    queue = list(ready)
    try:
        while queue or flying:
            for w in range(len(pools)):
                while queue and sum(v[0] == w for v in flying.values()) < _IN_FLIGHT:
                    window = queue[:_LOOKAHEAD]
                    pick = max(range(len(window)), key=lambda j: (
                        (ids[id(window[j][1])] in held[w]) + (ids[id(window[j][2])] in held[w]), -j))
                    entry = queue.pop(pick)
                    i, g_s, g_t, b_s, b_t = entry
                    s, t = ids[id(g_s)], ids[id(g_t)]
                    ship = {k: _many_worker.payload_of(geos[k], spectrum_k) for k in {s, t} - held[w]}
                    try:
                        f = pools[w].submit(_many_worker.run_pair, i, ship, s, t, b_s, b_t)
                    except (cf.BrokenExecutor, RuntimeError, OSError):
                        yield _here(entry, config)
                        continue
                    held[w].update(ship)
                    flying[f] = (w, entry)
            done, _ = cf.wait(flying, return_when=cf.FIRST_COMPLETED)
            for f in done:
                w, entry = flying.pop(f)
                try:
                    yield f.result()
                except (cf.BrokenExecutor, OSError, EOFError):  # the worker died: this pair is matched here
                    held[w].clear()
                    yield _here(entry, config)
    finally:
        for p in pools:
            p.shutdown(wait=False, cancel_futures=True)


def _here(entry, config: MatchConfig):
    """One ready pair matched in this process: ``(i, result or IsojaxError, timings)``."""
    i, g_s, g_t, b_s, b_t = entry
    timer = StageTimer()
    try:
        with one_blas_thread():  # BLAS on one thread, as in `isojax.match`
            result = METHODS[config.method](g_s, g_t, b_s, b_t, config, timer)
    except IsojaxError as e:
        result = e
    return i, result, timer.totals()


def _truths(ground_truth, n: int) -> list:
    if ground_truth is None:
        return [None] * n
    if isinstance(ground_truth, str):
        return [ground_truth] * n
    truths = list(ground_truth)
    if len(truths) != n:
        raise ConfigError(f"ground_truth has {len(truths)} entries for {n} pairs; give one per pair (None for none)")
    return truths
