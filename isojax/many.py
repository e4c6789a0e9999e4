"""Many pairs at once: `match_many` runs `isojax.match`'s stages over a list of pairs, batched where it pays.

    shapes: each loaded once; its diameter, bases and Dijkstra rows computed once (in processes over shapes with
            ``workers=N``; from the disk cache `isojax.geocache` with ``cache_dir``)
    pairs:  grouped by padded size (the bucket `pad_pair` gives each pair, so a pair is padded exactly as `match`
            pads it) and cut into chunks; per chunk ONE batched call each of spectral_stage, the Hungarian (optax,
            for ``assignment_solver="jax"``; scipy is looped) and refine_stage, the pair axis sharded over the
            local devices; the next chunk's calls run while this one is post-processed
    then:   `pipeline.finish` (and `pipeline.score` for a ground truth) per pair: `match`'s own NumPy post-processing

The kernels stay written for one pair; batching is `jax.vmap` outside them (a `jax.lax.map` inside one call on a
CPU, see `_batched`), and the results equal `match`'s pair by pair (tested).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import json
import multiprocessing
import os
import sys
from collections.abc import Iterator

import numpy as np

from . import pipeline
from ._timing import StageTimer
from .batch import Candidates, SpectralOutput, bucket_size, pad_pair
from .config import MatchConfig
from .errors import ConfigError, IsojaxError
from .geocache import GeodesicCache, ShapeState, mesh_key
from .geodesics import MeshGeodesics, _check_workers
from .mesh import load_mesh
from .result import MatchResult
from .sampling import Bases

__all__ = ["match_many", "iter_match_many", "prepare_shape", "padded_items", "stage_batch", "DEFAULT_BATCH"]

#: Pairs per chunk (at most): the unit whose JAX stages run while the previous chunk is post-processed; its batched
#: calls have a few fixed sizes (see `stage_batch`), so a handful of batch shapes is ever compiled.
DEFAULT_BATCH = 128
# A progress bar is shown (progress=None) from this many pairs on.
_BAR_FROM = 32
# Pairs (per device) of one batched call on a CPU; see `stage_batch`.
_CPU_CALL = 8
# Tests set this to run the accelerators' vmapped form on a CPU.
_VMAP_ON_CPU = False


def match_many(pairs, config: MatchConfig = MatchConfig(), *, ground_truth=None, workers: int | None = None,
               cache_dir=None, devices=None, batch_size: int = DEFAULT_BATCH, progress: bool | None = None,
               errors: str = "raise") -> list[MatchResult]:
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
      cache_dir: a folder for the geodesic cache (`isojax.geocache`): shapes found there skip Dijkstra, new ones are
        added. None: no disk cache.
      devices: JAX devices the pair axis is sharded over (default: ``jax.local_devices()``).
      batch_size: at most this many pairs per vmapped call.
      progress: a tqdm bar on stderr; None: only for batches of 32 pairs or more.
      errors: ``"raise"``: the first bad shape or pair raises its `IsojaxError`, as `match` would. ``"return"``: its
        place in the list holds the exception, and every other pair is matched.

    Returns:
      one `MatchResult` per pair, in input order. Timings of batched stages are the chunk's time divided among its
      pairs; ``shapes`` is the shared loading, sampling and Dijkstra divided among all pairs.
    """
    out: list = [None] * len(pairs)
    for i, r in iter_match_many(pairs, config, ground_truth=ground_truth, workers=workers, cache_dir=cache_dir,
                                devices=devices, batch_size=batch_size, progress=progress, errors=errors):
        out[i] = r
    return out


def iter_match_many(pairs, config: MatchConfig = MatchConfig(), *, ground_truth=None, workers=None, cache_dir=None,
                    devices=None, batch_size: int = DEFAULT_BATCH, progress: bool | None = None,
                    errors: str = "raise") -> Iterator[tuple[int, MatchResult | IsojaxError]]:
    """`match_many` as a generator of ``(index, result)``, each pair as soon as it is finished (chunk by chunk)."""
    if errors not in ("raise", "return"):
        raise ConfigError(f"errors={errors!r} must be 'raise' or 'return'")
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
        for i, res in _run_chunks(ready, config, truths, devices, int(batch_size), shared, errors):
            bar.update()
            yield i, res
    finally:
        bar.close()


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


def _spec(config: MatchConfig, role: str, radius: float | None = None) -> str:
    """What chooses a shape's bases (the cache's key for them): the sampling options of `pipeline.sample_source`
    (``role="source"``) or of `pipeline.sample_target` at ``radius``."""
    d = dict(role=role, sampling=config.sampling, seed=config.seed, k=config.k, radius=radius)
    if role == "source":
        d.update(radius=float(config.radius), n_bases=config.n_bases)
    return json.dumps(d, sort_keys=True)


def prepare_shape(geo: MeshGeodesics, jobs, config: MatchConfig, cache: GeodesicCache | None = None, *,
                  with_rows: bool = False) -> ShapeState:
    """A shape's diameter, its bases for each job and the Dijkstra rows from them: from ``geo`` itself (its `memo`
    and row cache) where it has them, else from ``cache``, else computed (and written back to ``cache``).

    Args:
      geo: the shape (its row cache and `memo` are filled).
      jobs: ``("source", None)`` and/or ``("target", radius)``: `pipeline.sample_source` / `sample_target` calls.
      config: the sampling options.
      cache: optional disk cache.
      with_rows: also return the rows from every base in ``sources``/``rows`` (to ship them to another process).

    Returns:
      the `ShapeState` of the jobs' bases; a job whose sampling failed has its `IsojaxError` in place of its `Bases`.
    """
    specs = {_spec(config, role, radius): (role, radius) for role, radius in jobs}

    def known():
        return all(s in geo.memo for s in specs) and "diameter" in geo.__dict__ and all(
            geo.has_rows(b.base_idx) for s in specs if not isinstance(b := geo.memo[s], Exception))

    stored = None
    if cache is not None and not known():
        stored = cache.load(mesh_key(geo.mesh), geo.n_vertices) or ShapeState(mesh_key(geo.mesh), geo.n_vertices)
        geo.restore(stored.diameter, stored.sources, stored.rows)
        for s, b in stored.bases.items():
            geo.memo.setdefault(s, b)
    changed = stored is not None and stored.diameter is None
    for s, (role, radius) in specs.items():
        if s not in geo.memo:
            try:
                geo.memo[s] = pipeline.sample_source(geo, config) if role == "source" else \
                    pipeline.sample_target(geo, radius, config)
                changed = True
            except IsojaxError as e:
                geo.memo[s] = e
    bases = {s: geo.memo[s] for s in specs}
    need = [b.base_idx for b in bases.values() if not isinstance(b, Exception)]
    need = np.unique(np.concatenate(need)) if need else np.zeros(0, np.int64)
    if not geo.has_rows(need):
        geo.rows(need)  # one scipy call for the missing rows, cached in geo
        changed = True
    state = ShapeState("" if stored is None else stored.key, geo.n_vertices, geo.diameter, bases=bases)
    if with_rows or (stored is not None and changed):
        state.sources, state.rows = need, geo.rows(need)
    if stored is not None and changed:
        stored.diameter = state.diameter
        stored.bases.update({s: b for s, b in bases.items() if not isinstance(b, Exception)})
        stored.add_rows(state.sources, state.rows)
        cache.save(stored)
    return state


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
                b = self.shapes[s].bases.get(_spec(config, "source"))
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
            b_src = S.bases.get(_spec(self.config, "source")) if err is None else None
            if err is None and isinstance(b_src, Exception):
                err = b_src
            b_tgt = T.bases.get(_spec(self.config, "target", b_src.radius)) if err is None else None
            if err is None and isinstance(b_tgt, Exception):
                err = b_tgt
            if err is None:
                ready.append((i, S.geo, T.geo, b_src, b_tgt))
            else:
                failed.append((i, err))
        return ready, failed


# ---------------------------------------------------------------------------------------------------------------------
# Batched JAX stages


@functools.lru_cache(maxsize=64)
def _batched(devices: tuple, k: int, n_candidates: int, chunk: int, sigma: float, weights: tuple, tol: float,
             mode: str, moves: str, max_sweeps: int, max_neighbors: int, max_ties: int):
    """The three jitted, batched stages for one set of static options, sharded over ``devices`` when several.

    On an accelerator each stage is vmapped over the pairs. On a CPU the pair axis is mapped one pair after the
    other inside the same call (`jax.lax.map`): there vmap makes the greedy compute both sides of its data-dependent
    branches and run until the slowest pair of the batch has converged, and the sign-flip search stream B times the
    memory, which costs 2-5x per pair more than the batching saves (measured: benchmarks/bench_many.py). Either way
    each pair's result is the single-pair kernel's. Each traces once per (bucket size, batch size, dtype, kappa or
    not): a second chunk of the same shape compiles nothing.
    """
    import jax

    from .assignment import hungarian
    from .batch import refine_stage, spectral_stage

    if devices[0].platform == "cpu" and not _VMAP_ON_CPU:
        def over_pairs(f):
            return lambda *args: jax.lax.map(lambda a: f(*a), args)
    else:
        over_pairs = jax.vmap

    def spectral_one(D_src, D_tgt, mask_src, mask_tgt, kappa):
        return spectral_stage(D_src, D_tgt, mask_src, mask_tgt, kappa, weights, sigma=sigma, k=k,
                              n_candidates=n_candidates, chunk=chunk)

    def hungarian_one(cost, mask_src, mask_tgt):
        return jax.vmap(hungarian, in_axes=(0, None, None))(cost, mask_src, mask_tgt)

    def refine_one(D_src, D_tgt, perm0, mask_src, mask_tgt, cutoff):
        return refine_stage(D_src, D_tgt, perm0, mask_src, mask_tgt, neighbor_cutoff=cutoff, tol=tol, mode=mode,
                            moves=moves, max_sweeps=max_sweeps, max_neighbors=max_neighbors, max_ties=max_ties)

    spec_fn, hungarian_fn, refine_fn = over_pairs(spectral_one), over_pairs(hungarian_one), over_pairs(refine_one)
    if len(devices) > 1:
        from jax.sharding import Mesh, PartitionSpec

        mesh = Mesh(np.array(devices), ("pairs",))

        def shard(f):
            # Every device runs the batched stage on its own slice of the pairs, with no communication. The kernels'
            # loops start from constants (not varying over the devices), which the vma check would reject.
            return jax.shard_map(f, mesh=mesh, in_specs=PartitionSpec("pairs"), out_specs=PartitionSpec("pairs"),
                                 check_vma=False)

        spec_fn, hungarian_fn, refine_fn = shard(spec_fn), shard(hungarian_fn), shard(refine_fn)
    return jax.jit(spec_fn), jax.jit(hungarian_fn), jax.jit(refine_fn)


def _place(devices: tuple, tree):
    """Host arrays onto the devices: split along the pair axis when there are several."""
    import jax

    if len(devices) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        where = NamedSharding(Mesh(np.array(devices), ("pairs",)), PartitionSpec("pairs"))
    else:
        where = devices[0]
    return jax.device_put(tree, where)


def _padded_count(b: int, n_devices: int) -> int:
    """Pairs in a chunk of ``b``: the next power of two, at least one per device, a multiple of the device count."""
    p = 1 << max(b - 1, 0).bit_length()
    p = max(p, n_devices)
    return -(-p // n_devices) * n_devices


def _run_chunks(ready, config: MatchConfig, truths, devices, batch_size: int, shared: dict,
                errors: str):
    import jax

    devices = tuple(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ConfigError("devices= is empty; pass JAX devices (default: jax.local_devices())")
    if config.method == "tracked":  # pair by pair (its dense stage has per-pair shapes), on the shared geodesics
        yield from _run_tracked(ready, config, truths, devices, shared, errors)
        return
    stages = _stages_for(config, devices)
    # Pairs grouped by the size `match` pads them to, in input order within a group.
    groups: dict[int, list] = {}
    for item in ready:
        i, geo_src, geo_tgt, b_src, b_tgt = item
        groups.setdefault(bucket_size(max(b_src.n, b_tgt.n)), []).append(item)
    plan = [(P, groups[P][c:c + batch_size]) for P in sorted(groups) for c in range(0, len(groups[P]), batch_size)]
    # The JAX stages of the next chunk run in a helper thread while this thread does the NumPy post-processing of the
    # last one: XLA releases the GIL, so both cores work. The helper touches no shape (only padded arrays).
    if len(plan) == 1:  # nothing to overlap
        P, items = plan[0]
        tm = StageTimer()
        with tm("base_geodesics"):
            D, padded = padded_items(items, P, config)
        staged = concurrent.futures.Future()
        staged.set_result(stage_batch(padded, [b_s.radius for _, _, _, b_s, _ in items], config, devices, stages))
        yield from _finish_chunk(items, D, staged, tm, config, truths, shared, errors)
        return
    with concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="isojax-stages") as helper:
        pending = None
        for P, items in plan:
            tm = StageTimer()
            with tm("base_geodesics"):
                D, padded = padded_items(items, P, config)
            staged = helper.submit(stage_batch, padded, [b_s.radius for _, _, _, b_s, _ in items], config, devices,
                                   stages)
            if pending is not None:
                yield from _finish_chunk(*pending, config, truths, shared, errors)
            pending = (items, D, staged, tm)
        if pending is not None:
            yield from _finish_chunk(*pending, config, truths, shared, errors)


def _merged_timings(*parts: dict) -> dict:
    """Stage times summed over ``parts`` (each part's own ``total`` left out), with their new ``total``."""
    t: dict = {}
    for part in parts:
        for k, v in part.items():
            if k != "total":
                t[k] = t.get(k, 0.0) + v
    t["total"] = sum(t.values())
    return t


def _run_tracked(ready, config: MatchConfig, truths, devices, shared: dict, errors: str):
    """The tracked method (`isojax.tracked`) of each pair, as `match` runs it, pairs spread over the devices in turn.
    The shapes' geodesic rows, bases and Laplacian spectra are computed once per shape and shared."""
    import jax

    for j, (i, g_s, g_t, _, _) in enumerate(ready):
        try:
            with jax.default_device(devices[j % len(devices)]):
                result = pipeline.match(g_s, g_t, config, ground_truth=truths[i])
        except IsojaxError as e:
            if errors == "raise":
                raise
            yield i, e
            continue
        yield i, dataclasses.replace(result, timings=_merged_timings(shared, result.timings))


def stage_batch(padded: list, radii: list, config: MatchConfig, devices, stages=None) -> tuple:
    """The JAX stages of one chunk of pairs padded to one size: spectral_stage, the Hungarian and refine_stage, one
    batched call each (the scipy Hungarian is looped).

    On an accelerator the chunk is padded to a power of two pairs (copies of its last pair, discarded), run at once.
    On a CPU, where the pairs of a call run one after the other, padding would cost its full share of time, so the
    chunk is split instead into calls of 8 pairs and the rest in powers of two (44 = 5 x 8 + 4): four batch sizes
    are ever compiled, and no pair is computed twice. Both are multiples of the device count.

    Args:
      padded: `PaddedPair` of each pair (one size); radii: each pair's patch radius.
      config: the options; devices: a tuple of JAX devices; stages: `_batched`'s functions (default: for config).

    Returns:
      ``(spec, cands, timer)``: NumPy `SpectralOutput` and `Candidates` with a leading pair axis (the chunk's pairs,
      then any batch-padding copies), and the `StageTimer` of the three stages.
    """
    n, nd = len(padded), len(devices)
    if n == 1 and nd == 1:
        return _stage_one(padded[0], radii[0], config, devices[0])
    if config.soft != "off":  # the soft solver runs inside match's own stage calls, pair by pair
        parts = [_stage_one(p, r, config, devices[j % nd]) for j, (p, r) in enumerate(zip(padded, radii,
                                                                                           strict=True))]
        tm = StageTimer()
        for part in parts:
            for k, v in part[2].t.items():
                tm.t[k] = tm.t.get(k, 0.0) + v
        return jax_concat([p[0] for p in parts]), jax_concat([p[1] for p in parts]), tm
    stages = stages or _stages_for(config, devices)
    if devices[0].platform == "cpu" and not _VMAP_ON_CPU:
        per = -(-n // nd)  # pairs per device: calls of _CPU_CALL, then the rest in powers of two
        rest = per % _CPU_CALL
        sizes = [nd * _CPU_CALL] * (per // _CPU_CALL) + [nd << b for b in range(rest.bit_length() - 1, -1, -1)
                                                         if rest >> b & 1]
    else:
        sizes = [_padded_count(n, nd)]
    fill = list(range(n)) + [n - 1] * (sum(sizes) - n)  # batch padding: copies of the last pair, discarded
    tm = StageTimer()
    parts, start = [], 0
    for size in sizes:
        parts.append(_stage_sub([padded[j] for j in fill[start:start + size]],
                                [radii[j] for j in fill[start:start + size]], config, devices, stages, tm))
        start += size
    spec, cands = (jax_concat([p[i] for p in parts]) for i in (0, 1))
    return spec, cands, tm


def jax_concat(outputs):
    """NumPy NamedTuples of arrays concatenated along their leading (pair) axis."""
    return type(outputs[0])(*(np.concatenate(x) for x in zip(*outputs, strict=True))) if len(outputs) > 1 \
        else outputs[0]


def _stage_sub(padded: list, radii: list, config: MatchConfig, devices, stages, tm: StageTimer) -> tuple:
    """One batched call of each stage on ``padded`` (a multiple of the device count)."""
    spec_fn, hungarian_fn, refine_fn = stages
    Ds, Dt = np.stack([p.D_src for p in padded]), np.stack([p.D_tgt for p in padded])
    ms, mt = np.stack([p.mask_src for p in padded]), np.stack([p.mask_tgt for p in padded])
    kappa = None if padded[0].kappa is None else np.stack([p.kappa for p in padded])
    with tm("spectral"):  # Sec. 4
        spec = spec_fn(*_place(devices, (Ds, Dt, ms, mt, kappa)))
        jax_block(spec)
    with tm("assignment"):  # Sec. 5.1
        if config.assignment_solver == "jax":
            perm0 = np.asarray(hungarian_fn(spec.cost, *_place(devices, (ms, mt))))
        else:
            cost = np.asarray(spec.cost)
            perm0 = np.stack([pipeline.assign(cost[j], p.pair, config) for j, p in enumerate(padded)])
    with tm("greedy"):  # Sec. 5.2
        cutoffs = np.array([config.neighbor_cutoff(r) for r in radii], dtype=Ds.dtype)
        cands = refine_fn(*_place(devices, (Ds, Dt, perm0, ms, mt, cutoffs)))
        cands = Candidates(*(np.asarray(x) for x in cands))
    return SpectralOutput(*(np.asarray(x) for x in spec)), cands


def _stage_one(p, radius: float, config: MatchConfig, device) -> tuple:
    """`stage_batch` of a lone pair: `match`'s own stage calls (nothing to batch), with a pair axis added."""
    import jax

    tm = StageTimer()
    with jax.default_device(device):
        with tm("spectral"):
            spec = pipeline.spectral(p.pair, p.kappa, config)
            jax_block(spec)
        with tm("assignment"):
            perm0 = pipeline.assign(spec.cost, p.pair, config)
        with tm("greedy"):
            cands = pipeline.refine(p.pair, perm0, radius, config)
    return (SpectralOutput(*(np.asarray(x)[None] for x in spec)), Candidates(*(np.asarray(x)[None] for x in cands)),
            tm)


class _Padded:
    """A `PaddedPair` and its curvature term."""

    def __init__(self, pair, kappa):
        self.pair, self.kappa = pair, kappa
        self.D_src, self.D_tgt, self.mask_src, self.mask_tgt = pair.D_src, pair.D_tgt, pair.mask_src, pair.mask_tgt


def _stages_for(config: MatchConfig, devices: tuple):
    return _batched(tuple(devices), config.k, config.n_candidates, config.sign_chunk, float(config.sigma),
                    tuple(map(float, config.curvature_weights)), float(config.tol), config.greedy, config.moves,
                    config.max_sweeps, config.max_neighbors, config.max_ties)


def padded_items(items, P: int, config: MatchConfig):
    """``(D, padded)``: each pair's ``(D_src, D_tgt)`` and its padded form for `stage_batch`."""
    D = [(g_s.pairwise(b_s.base_idx), g_t.pairwise(b_t.base_idx)) for _, g_s, g_t, b_s, b_t in items]
    padded = []
    for (Ds, Dt), (_, g_s, g_t, b_s, b_t) in zip(D, items, strict=True):
        pp = pad_pair(Ds, Dt, size=P)
        padded.append(_Padded(pp, pipeline.curvature_term(pp, g_s, g_t, b_s, b_t, config)))
    return D, padded


def _finish_chunk(items, D, staged, tm: StageTimer, config: MatchConfig, truths, shared: dict, errors: str):
    """`pipeline.finish` (and `pipeline.score`) of each pair of a chunk whose JAX stages are ``staged`` (a future)."""
    spec, cands, st = staged.result()
    batch_share = {k: v / len(items) for part in (tm.totals(), st.totals()) for k, v in part.items() if k != "total"}
    for j, (i, g_s, g_t, b_s, b_t) in enumerate(items):
        own = StageTimer()
        try:
            with own("orientation"):
                result, frames = pipeline.finish(g_s, g_t, b_s, b_t, D[j][0], D[j][1],
                                                 SpectralOutput(*(x[j] for x in spec)),
                                                 Candidates(*(x[j] for x in cands)), config)
            if truths[i] is not None:
                with own("ground_truth"):
                    result = pipeline.score(result, g_s, g_t, b_s, b_t, truths[i], frames)
        except IsojaxError as e:
            if errors == "raise":
                raise
            yield i, e
            continue
        yield i, dataclasses.replace(result, timings=_merged_timings(shared, batch_share, own.totals()))


def jax_block(tree) -> None:
    """Wait for a pytree of JAX arrays (so a stage's time is its own, not the next one's)."""
    import jax

    jax.block_until_ready(tree)
