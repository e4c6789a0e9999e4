"""The paper's method over many pairs at once: each stage one batched call over pairs padded to one size.

    pairs:  grouped by padded size (the bucket `pad_pair` gives each pair, so a pair is padded exactly as
            `isojax.paper.method.run` pads it) and cut into chunks
    chunk:  ONE batched call each of spectral_stage, the Hungarian (optax's, for ``assignment_solver="jax"``; SciPy's
            is looped) and refine_stage -- the three calls of `isojax.stages.batch.run_stages` -- the pair axis
            sharded over the local devices; the next chunk's calls run while this one is finished
    finish: `isojax.paper.method.finish` per pair (orientation, the choice among candidates, the result)

The kernels stay written for one pair; batching is outside them: `jax.vmap` on accelerators, a `jax.lax.map` inside
one call on a CPU (see `batched_stages`). Each pair's result equals `run`'s (tested).
"""

from __future__ import annotations

import concurrent.futures
import functools

import numpy as np

from .._timing import StageTimer, merge_timings
from ..config import GreedyOptions, MatchConfig, SpectralOptions
from ..errors import IsojaxError
from ..stages.batch import (
    Candidates,
    SpectralOutput,
    bucket_size,
    hungarian_all,
    pad_pair,
    refine_stage,
    spectral_stage,
)
from . import method

__all__ = ["run_pairs", "batched_stages", "stage_batch", "padded_items", "DEFAULT_BATCH"]

#: Pairs per chunk (at most): the unit whose JAX stages run while the previous chunk is finished; its batched calls
#: have a few fixed sizes (see `stage_batch`), so a handful of batch shapes is ever compiled.
DEFAULT_BATCH = 128
# Pairs (per device) of one batched call on a CPU; see `stage_batch`.
_CPU_CALL = 8


def run_pairs(ready, config: MatchConfig, devices: tuple, batch_size: int = DEFAULT_BATCH, *, vectorize=None):
    """The paper's method on many pairs, chunk by chunk.

    Args:
      ready: ``[(i, geo_src, geo_tgt, b_src, b_tgt)]``, pairs whose bases are sampled.
      config: one paper `MatchConfig` for every pair; devices: a tuple of JAX devices.
      batch_size: at most this many pairs per chunk.
      vectorize: `jax.vmap` over pairs (True) or a `jax.lax.map` inside one call (False); None: vmap unless the
        devices are CPUs (`batched_stages`).

    Yields:
      ``(i, result, timings)``: each pair's `MatchResult` and its seconds per stage (its own finish, and its share of
      the chunk's batched stages), pair by pair as each chunk is finished; a pair whose finish raised an
      `IsojaxError` yields the error as ``result``.
    """
    vectorize = devices[0].platform != "cpu" if vectorize is None else bool(vectorize)
    stages = batched_stages(tuple(devices), config.spectral_options(), config.greedy_options(), vectorize)
    groups: dict[int, list] = {}  # pairs grouped by the size `run` pads them to, in input order within a group
    for item in ready:
        groups.setdefault(bucket_size(max(item[3].n, item[4].n)), []).append(item)
    plan = [(P, groups[P][c:c + batch_size]) for P in sorted(groups) for c in range(0, len(groups[P]), batch_size)]

    def staged(P, items):
        timer = StageTimer()
        with timer("base_geodesics"):
            D, padded = padded_items(items, P, config)
        radii = [b_src.radius for _, _, _, b_src, _ in items]
        return items, D, timer, lambda: stage_batch(padded, radii, config, devices, stages, vectorize=vectorize)

    if len(plan) == 1:  # nothing to overlap
        items, D, timer, go = staged(*plan[0])
        future = concurrent.futures.Future()
        future.set_result(go())
        yield from _finish_chunk(items, D, future, timer, config)
        return
    # The JAX stages of the next chunk run in a helper thread while this thread finishes the last one in NumPy: XLA
    # releases the GIL, so both cores work. The helper touches no shape (only padded arrays).
    with concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="isojax-stages") as helper:
        pending = None
        for P, items in plan:
            items, D, timer, go = staged(P, items)
            future = helper.submit(go)
            if pending is not None:
                yield from _finish_chunk(*pending, config)
            pending = (items, D, future, timer)
        if pending is not None:
            yield from _finish_chunk(*pending, config)


@functools.lru_cache(maxsize=64)
def batched_stages(devices: tuple, spectral: SpectralOptions, greedy_options: GreedyOptions, vectorize: bool):
    """The three jitted stages of `run_stages`, batched over pairs for one set of static options, sharded over
    ``devices`` when several.

    With ``vectorize`` (accelerators) each stage is vmapped over the pairs. Without it (CPUs) the pair axis is mapped
    one pair after the other inside the same call (`jax.lax.map`): on a CPU vmap makes the greedy compute both sides
    of its data-dependent branches and run until the slowest pair of the batch has converged, and the sign-flip
    search stream B times the memory, which costs 2-5x per pair more than the batching saves (measured:
    benchmarks/bench_many.py). Either way each pair's result is the single-pair kernel's. Each traces once per
    (bucket size, batch size, dtype, kappa or not): a second chunk of the same shape compiles nothing.
    """
    import jax

    if vectorize:
        over_pairs = jax.vmap
    else:
        def over_pairs(f):
            return lambda *args: jax.lax.map(lambda a: f(*a), args)

    def spectral_one(D_src, D_tgt, mask_src, mask_tgt, kappa):
        return spectral_stage(D_src, D_tgt, mask_src, mask_tgt, kappa, **spectral._asdict())

    def refine_one(D_src, D_tgt, perm0, mask_src, mask_tgt, cutoff):
        return refine_stage(D_src, D_tgt, perm0, mask_src, mask_tgt, neighbor_cutoff=cutoff,
                            **greedy_options._asdict())

    fns = [over_pairs(spectral_one), over_pairs(hungarian_all), over_pairs(refine_one)]
    if len(devices) > 1:
        from jax.sharding import Mesh, PartitionSpec

        mesh = Mesh(np.array(devices), ("pairs",))

        def shard(f):
            # Every device runs the batched stage on its own slice of the pairs, with no communication. The kernels'
            # loops start from constants (not varying over the devices), which the vma check would reject.
            return jax.shard_map(f, mesh=mesh, in_specs=PartitionSpec("pairs"), out_specs=PartitionSpec("pairs"),
                                 check_vma=False)

        fns = [shard(f) for f in fns]
    return tuple(jax.jit(f) for f in fns)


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


def stage_batch(padded: list, radii: list, config: MatchConfig, devices, stages=None, *,
                vectorize: bool | None = None) -> tuple:
    """The JAX stages of one chunk of pairs padded to one size: spectral_stage, the Hungarian and refine_stage, one
    batched call each (the SciPy Hungarian is looped).

    Vectorized (on an accelerator) the chunk is padded to a power of two pairs (copies of its last pair, discarded),
    run at once. Mapped (on a CPU), where the pairs of a call run one after the other, padding would cost its full
    share of time, so the chunk is split instead into calls of 8 pairs and the rest in powers of two (44 = 5 x 8 + 4):
    four batch sizes are ever compiled, and no pair is computed twice. Both are multiples of the device count.

    Args:
      padded: `_Padded` of each pair (one size); radii: each pair's patch radius.
      config: the options; devices: a tuple of JAX devices; stages: `batched_stages`' functions (default: for config).
      vectorize: as `run_pairs`.

    Returns:
      ``(spec, cands, timer)``: NumPy `SpectralOutput` and `Candidates` with a leading pair axis (the chunk's pairs,
      then any batch-padding copies), and the `StageTimer` of the three stages.
    """
    n, nd = len(padded), len(devices)
    vectorize = devices[0].platform != "cpu" if vectorize is None else bool(vectorize)
    if (n == 1 and nd == 1) or config.soft != "off":  # nothing to batch, or the soft solver: `run`'s own calls
        parts = [_stage_one(p, r, config, devices[j % nd]) for j, (p, r) in enumerate(zip(padded, radii, strict=True))]
        timer = StageTimer()
        for part in parts:
            for k, v in part[2].t.items():
                timer.t[k] = timer.t.get(k, 0.0) + v
        return concat([p[0] for p in parts]), concat([p[1] for p in parts]), timer
    stages = stages or batched_stages(tuple(devices), config.spectral_options(), config.greedy_options(), vectorize)
    if vectorize:
        sizes = [_padded_count(n, nd)]
    else:
        per = -(-n // nd)  # pairs per device: calls of _CPU_CALL, then the rest in powers of two
        rest = per % _CPU_CALL
        sizes = [nd * _CPU_CALL] * (per // _CPU_CALL) + [nd << b for b in range(rest.bit_length() - 1, -1, -1)
                                                         if rest >> b & 1]
    fill = list(range(n)) + [n - 1] * (sum(sizes) - n)  # batch padding: copies of the last pair, discarded
    timer = StageTimer()
    parts, start = [], 0
    for size in sizes:
        parts.append(_stage_sub([padded[j] for j in fill[start:start + size]],
                                [radii[j] for j in fill[start:start + size]], config, devices, stages, timer))
        start += size
    spec, cands = (concat([p[i] for p in parts]) for i in (0, 1))
    return spec, cands, timer


def concat(outputs):
    """NumPy NamedTuples of arrays concatenated along their leading (pair) axis."""
    return type(outputs[0])(*(np.concatenate(x) for x in zip(*outputs, strict=True))) if len(outputs) > 1 \
        else outputs[0]


def _stage_sub(padded: list, radii: list, config: MatchConfig, devices, stages, timer: StageTimer) -> tuple:
    """One batched call of each stage on ``padded`` (a multiple of the device count)."""
    import jax

    spec_fn, hungarian_fn, refine_fn = stages
    Ds, Dt = np.stack([p.pair.D_src for p in padded]), np.stack([p.pair.D_tgt for p in padded])
    ms, mt = np.stack([p.pair.mask_src for p in padded]), np.stack([p.pair.mask_tgt for p in padded])
    kappa = None if padded[0].kappa is None else np.stack([p.kappa for p in padded])
    with timer("spectral"):  # Sec. 4
        spec = spec_fn(*_place(devices, (Ds, Dt, ms, mt, kappa)))
        jax.block_until_ready(spec)
    with timer("assignment"):  # Sec. 5.1
        if config.assignment_solver == "jax":
            perm0 = np.asarray(hungarian_fn(spec.cost, *_place(devices, (ms, mt))))
        else:
            cost = np.asarray(spec.cost)
            perm0 = np.stack([method.assign(cost[j], p.pair, config) for j, p in enumerate(padded)])
    with timer("greedy"):  # Sec. 5.2
        cutoffs = np.array([config.neighbor_cutoff(r) for r in radii], dtype=Ds.dtype)
        cands = Candidates(*(np.asarray(x) for x in refine_fn(*_place(devices, (Ds, Dt, perm0, ms, mt, cutoffs)))))
    return SpectralOutput(*(np.asarray(x) for x in spec)), cands


def _stage_one(p, radius: float, config: MatchConfig, device) -> tuple:
    """`stage_batch` of one pair: `isojax.paper.method.stages` (nothing to batch), with a pair axis added."""
    import jax

    timer = StageTimer()
    with jax.default_device(device):
        spec, cands = method.stages(p.pair, p.kappa, radius, config, timer)
    return (SpectralOutput(*(np.asarray(x)[None] for x in spec)), Candidates(*(np.asarray(x)[None] for x in cands)),
            timer)


class _Padded:
    """A `PaddedPair` and its curvature term."""

    def __init__(self, pair, kappa):
        self.pair, self.kappa = pair, kappa


def padded_items(items, P: int, config: MatchConfig):
    """``(D, padded)``: each pair's ``(D_src, D_tgt)`` and its padded form for `stage_batch`."""
    D = [(g_s.pairwise(b_s.base_idx), g_t.pairwise(b_t.base_idx)) for _, g_s, g_t, b_s, b_t in items]
    padded = []
    for (Ds, Dt), (_, g_s, g_t, b_s, b_t) in zip(D, items, strict=True):
        pp = pad_pair(Ds, Dt, size=P)
        padded.append(_Padded(pp, method.curvature_term(pp, g_s, g_t, b_s, b_t, config)))
    return D, padded


def _finish_chunk(items, D, staged, timer: StageTimer, config: MatchConfig):
    """`isojax.paper.method.finish` of each pair of a chunk whose JAX stages are ``staged`` (a future)."""
    spec, cands, stage_timer = staged.result()
    share = {k: v / len(items) for part in (timer.totals(), stage_timer.totals()) for k, v in part.items()
             if k != "total"}
    for j, (i, g_s, g_t, b_s, b_t) in enumerate(items):
        own = StageTimer()
        try:
            with own("orientation"):
                result = method.finish(g_s, g_t, b_s, b_t, D[j][0], D[j][1], SpectralOutput(*(x[j] for x in spec)),
                                       Candidates(*(x[j] for x in cands)), config)
        except IsojaxError as e:
            yield i, e, merge_timings(share)
            continue
        yield i, result, merge_timings(share, own.totals())
