"""What a `isojax.match_many` worker process does for the tracked method (``workers=N`` on a CPU).

Each worker is one process pinned to one core (`init`, before JAX starts in it, so XLA's CPU thread pools are sized for
that core): unpinned, every process's XLA threads spread over every core and two workers on the 2-core development
machine matched pairs 1.2x as fast as one process; pinned, 2.1x once compiled (0.93 s a FAUST pair against 1.93 s;
`python benchmarks/bench_many.py --tracked --shapes 8`, compiling included: 1.46 s against 2.20 s). A shape arrives once
per worker (`ShapePayload`: its mesh, diameter, base rows, bases and spectrum) and is kept for the worker's later pairs;
after each pair the rows that pair added are dropped, so a worker's memory stays what its shapes brought.
"""

from __future__ import annotations

import os
from typing import NamedTuple

__all__ = ["ShapePayload", "payload_of", "init", "run_pair"]

_SHAPES: dict = {}  # shape index -> (MeshGeodesics, the row sources it arrived with)
_STATE: dict = {}


class ShapePayload(NamedTuple):
    """One prepared shape, as shipped to a worker."""

    mesh: object
    diameter: float
    sources: object  # [s] int64
    rows: object  # [s, nv] float64
    memo: dict  # MeshGeodesics.memo: the sampled bases
    spectra: dict  # {k: Spectrum}


def payload_of(geo, spectrum_k: int | None) -> ShapePayload:
    """The `ShapePayload` of a prepared `MeshGeodesics` (its cached rows, memo and known spectrum)."""
    import numpy as np

    from .geometry.laplacian import known_spectrum

    sources = np.array(sorted(geo.cached_sources()), dtype=np.int64)
    spec = None if spectrum_k is None else known_spectrum(geo.mesh, spectrum_k)
    return ShapePayload(geo.mesh, geo.diameter, sources, geo.rows(sources), dict(geo.memo),
                        {} if spec is None else {spectrum_k: spec})


def jax_cache_settings() -> dict:
    """The parent's persistent compilation cache settings (empty when it has none) and its folder of traced kernels
    (`isojax._kernels`), for `init`: workers then load the kernels one of them (or an earlier run) traced and
    compiled instead of each tracing and compiling its own."""
    import jax

    from . import _kernels

    if not jax.config.jax_compilation_cache_dir:
        return {}
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    return {n: getattr(jax.config, n) for n in names} | {"kernels": _kernels.folder()}


def init(config, cache: dict | None = None, core: int | None = None) -> None:
    """Pool initializer: this process pinned to ``core`` (before JAX starts here, so that XLA's CPU thread pools are
    sized for one core), the parent's compilation cache settings (`jax_cache_settings`), the config of every pair."""
    if core is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {core})
        except OSError:  # a core this process may not use: run unpinned
            pass
    if cache:
        import jax

        from . import _kernels

        cache = dict(cache)
        _kernels.enable_kernel_cache(cache.pop("kernels", None))
        for name, value in cache.items():
            jax.config.update(name, value)
    _STATE["config"] = config


def _restore(p: ShapePayload):
    from .geometry.geodesics import MeshGeodesics
    from .geometry.laplacian import remember_spectrum

    geo = MeshGeodesics(p.mesh)
    geo.restore(p.diameter, p.sources, p.rows)
    geo.memo.update(p.memo)
    for k, spec in p.spectra.items():
        remember_spectrum(geo.mesh, k, spec)
    return geo, geo.cached_sources()


def run_pair(i: int, shapes: dict, s: int, t: int, b_src, b_tgt):
    """Match pair ``i`` (shapes ``s`` -> ``t``; ``shapes``: the payloads of those this worker has not had yet) with
    the method of the config. Returns ``(i, result or IsojaxError, timings)``."""
    from ._timing import StageTimer
    from .errors import IsojaxError
    from .geometry.laplacian import one_blas_thread
    from .pipeline import METHODS

    for k, p in shapes.items():
        _SHAPES[k] = _restore(p)
    (g_s, keep_s), (g_t, keep_t) = _SHAPES[s], _SHAPES[t]
    config = _STATE["config"]
    timer = StageTimer()
    try:
        with one_blas_thread():  # BLAS on one thread, as in `isojax.match`
            result = METHODS[config.method](g_s, g_t, b_src, b_tgt, config, timer)
    except IsojaxError as e:
        result = e
    finally:
        g_s.forget_rows_except(keep_s)
        g_t.forget_rows_except(keep_t)
    return i, result, timer.totals()
