"""``isojax evaluate --dask ADDRESS`` / ``--workers N``: the evaluation's chunks of pairs on a Dask cluster.

Two waves of tasks. First one task per shape and role (source, or shuffled and moved target) computes its diameter,
bases and Dijkstra rows and writes them to the geodesic cache (`isojax.geocache`), so each shape is done once,
whichever worker does it. Then one task per chunk (pairs grouped by source shape, `chunks_by_source`) runs
`evaluate_chunk` there, reading those shapes from the cache (a worker keeps the shapes it has read for its later
tasks); it depends on its shapes' tasks. The client appends every chunk's records to the one pairs.jsonl as the
chunks finish. The cache folder must be one that every worker reads and writes (a shared filesystem beyond one
machine); a worker that cannot see it recomputes, with the same results.
"""

from __future__ import annotations

import threading
import zlib

from ..config import MatchConfig
from ..errors import ConfigError, IsojaxError

__all__ = ["run_on_dask", "local_cluster"]

_CACHES: dict = {}  # per worker thread: (thread, seed, shuffle, move) -> the evaluation's shape cache


def _shape_cache(seed: int, proto: dict):
    """The evaluation's shape cache of this worker thread (threads of one worker never share a `MeshGeodesics`)."""
    from .protocol import ShapeCache

    key = (threading.get_ident(), seed, proto["shuffle"], proto["move"])
    if key not in _CACHES or len(_CACHES[key]._c) > 512:  # bounded: a worker holds a few hundred shapes at most
        _CACHES[key] = ShapeCache(seed, proto["shuffle"], proto["move"])
    return _CACHES[key]


def _shape_task(role: str, path, config: MatchConfig, proto: dict, seed: int, cache_dir) -> str:
    """Wave 1: one shape's geodesics into the cache. Returns a one-line error, or "" (the chunk tasks then skip
    the shape's pairs with that reason themselves)."""
    from ..geometry.geocache import GeodesicCache
    from ..geometry.shapes import jobs_of, prepare_shape

    cache = _shape_cache(seed, proto)
    try:
        geo = cache.source(path) if role == "source" else cache.target(path)[0]
        if role == "source":
            jobs = jobs_of(config, "source")
        else:  # with n_bases the target's radius is its source's, found in the chunk task
            jobs = jobs_of(config, "target", float(config.radius)) if config.n_bases is None else []
        k = config.tracked.n_eigenpairs if config.method == "tracked" else None
        prepare_shape(geo, jobs, config, GeodesicCache(cache_dir), spectrum_k=k)
    except IsojaxError as e:
        return " ".join(str(e).split())
    return ""


def _chunk_task(pairs, config: MatchConfig, proto: dict, seed: int, peers, cache_dir, *shapes_done):
    """Wave 2: `evaluate_chunk` on one chunk; a list of ``(pair, records, reason)``."""
    from .records import evaluate_chunk

    return list(evaluate_chunk(pairs, _shape_cache(seed, proto), config, peers, cache_dir))


def local_cluster(n_workers: int):
    """A ``dask.distributed.LocalCluster`` of ``n_workers`` single-threaded worker processes, and its client."""
    distributed = _import()
    cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    return distributed.Client(cluster), cluster


def _import():
    try:
        import distributed
    except ImportError:
        raise ConfigError("Dask is not installed; pip install 'isojax[dask]' for --dask and --workers") from None
    return distributed


def run_on_dask(client, chunks, config: MatchConfig, proto: dict, seed: int, peers=(), cache_dir=None):
    """Run the chunks on a cluster; yields ``(pair, records, reason)`` chunk by chunk as they finish.

    Args:
      client: a ``dask.distributed.Client``, or a scheduler address to connect to.
      chunks: lists of `Pair`, grouped by source shape.
      config, proto, seed, peers: as `evaluate_chunk` and `run_evaluation`.
      cache_dir: the geodesic cache every worker reads and writes (required).
    """
    distributed = _import()
    if cache_dir is None:
        raise ConfigError("a Dask run shares geodesics through the cache: give a cache folder every worker can read "
                          "and write (--cache DIR)")
    own = isinstance(client, str)
    if own:
        try:
            client = distributed.Client(client, timeout="20s")
        except OSError as e:
            raise ConfigError(f"cannot reach the Dask scheduler at {client} ({e}); start one (dask scheduler) or "
                              "use --workers N for a local cluster") from None
    try:
        cache_dir = str(cache_dir)
        run = zlib.crc32(repr((config, sorted(proto.items()), seed, cache_dir)).encode())
        shape_futures = {}
        for chunk in chunks:
            for p in chunk:
                for role, path in (("source", p.source), ("target", p.target)):
                    if (role, path) not in shape_futures:
                        # The key names the shape and the run's options, so a shape used by many chunks is one task.
                        key = f"isojax-shape-{role}-{zlib.crc32(str(path).encode()):08x}-{run:08x}-{path.stem}"
                        shape_futures[role, path] = client.submit(_shape_task, role, path, config, proto, seed,
                                                                  cache_dir, key=key, pure=False)
        futures = []
        for chunk in chunks:
            deps = list(dict.fromkeys(shape_futures[r, x] for p in chunk
                                      for r, x in (("source", p.source), ("target", p.target))))
            futures.append(client.submit(_chunk_task, chunk, config, proto, seed, tuple(peers), cache_dir, *deps,
                                         pure=False))
        for future in distributed.as_completed(futures):
            yield from future.result()
    finally:
        if own:
            client.close()
