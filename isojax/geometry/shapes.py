"""Per-shape state shared by every pair a shape is in: its diameter, its bases for each role and the Dijkstra rows
from them, kept in its `MeshGeodesics` and, optionally, in the disk cache (`isojax.geometry.geocache`).

`prepare_shape` prepares one shape (the evaluation's Dask tasks call it); `ShapeBook` loads and prepares every
distinct shape of many pairs once, in processes if asked (`isojax.match_many`); `bases_key` is what names a shape's
bases in its memo and in the cache.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os

import numpy as np

from ..config import MatchConfig
from ..errors import IsojaxError
from .geocache import GeodesicCache, ShapeState, mesh_key
from .geodesics import MeshGeodesics
from .laplacian import known_spectrum, remember_spectrum, spectrum
from .mesh import load_mesh
from .sampling import Bases, bases_key, sample_fine, sample_source, sample_target

__all__ = ["bases_key", "prepare_shape", "ShapeBook", "jobs_of"]


def jobs_of(config: MatchConfig, role: str, radius: float | None = None) -> list:
    """The `prepare_shape` jobs of a shape in ``role`` (``"source"`` or ``"target"`` at ``radius``): its coarse
    bases, and for the tracked method with a known radius its fine bases too."""
    jobs = [(role, None if role == "source" else radius)]
    if config.method == "tracked" and config.n_bases is None:
        jobs.append((f"fine_{role}", float(config.radius)))
    return jobs


def _sample(geo, role: str, radius, config: MatchConfig) -> Bases:
    if role == "source":
        return sample_source(geo, config)
    if role == "target":
        return sample_target(geo, radius, config)
    return sample_fine(geo, radius, config, role)


def prepare_shape(geo: MeshGeodesics, jobs, config: MatchConfig, cache: GeodesicCache | None = None, *,
                  with_rows: bool = False, spectrum_k: int | None = None) -> ShapeState:
    """A shape's diameter, its bases for each job, the Dijkstra rows from them and (for the tracked method) its
    Laplace-Beltrami spectrum: from ``geo`` itself (its `memo`, row cache and mesh) where it has them, else from
    ``cache``, else computed (and written back to ``cache``).

    Args:
      geo: the shape (its row cache and `memo` are filled).
      jobs: ``(role, radius)`` pairs: ``("source", None)``, ``("target", radius)`` (`sample_source`,
        `sample_target`), ``("fine_source", radius)``, ``("fine_target", radius)`` (`sample_fine`; see `jobs_of`).
      config: the sampling options.
      cache: optional disk cache.
      with_rows: also return the rows from every base in ``sources``/``rows`` (to ship them to another process).
      spectrum_k: also the `spectrum` of this many eigenpairs (in ``spectra``; remembered for the mesh).

    Returns:
      the `ShapeState` of the jobs' bases; a job whose sampling failed has its `IsojaxError` in place of its `Bases`.
    """
    specs = {bases_key(config, role, radius): (role, radius) for role, radius in jobs}

    def known():
        return all(s in geo.memo for s in specs) and "diameter" in geo.__dict__ and all(
            geo.has_rows(b.base_idx) for s in specs if not isinstance(b := geo.memo[s], Exception)) and (
            spectrum_k is None or known_spectrum(geo.mesh, spectrum_k) is not None)

    stored = None
    if cache is not None and not known():
        stored = cache.load(mesh_key(geo.mesh), geo.n_vertices) or ShapeState(mesh_key(geo.mesh), geo.n_vertices)
        geo.restore(stored.diameter, stored.sources, stored.rows)
        for s, b in stored.bases.items():
            geo.memo.setdefault(s, b)
        for k, sp in stored.spectra.items():
            if known_spectrum(geo.mesh, k) is None:
                remember_spectrum(geo.mesh, k, sp)
    changed = stored is not None and stored.diameter is None
    for s, (role, radius) in specs.items():
        if s not in geo.memo:
            try:
                geo.memo[s] = _sample(geo, role, radius, config)
                changed = True
            except IsojaxError as e:
                geo.memo[s] = e
    bases = {s: geo.memo[s] for s in specs}
    spectra = {}
    if spectrum_k is not None:
        changed |= stored is not None and spectrum_k not in stored.spectra
        spectra[spectrum_k] = spectrum(geo.mesh, spectrum_k)
    need = [b.base_idx for b in bases.values() if not isinstance(b, Exception)]
    need = np.unique(np.concatenate(need)) if need else np.zeros(0, np.int64)
    if not geo.has_rows(need):
        geo.rows(need)  # one scipy call for the missing rows, cached in geo
        changed = True
    state = ShapeState("" if stored is None else stored.key, geo.n_vertices, geo.diameter, bases=bases,
                       spectra=spectra)
    if with_rows or (stored is not None and changed):
        state.sources, state.rows = need, geo.rows(need)
    if stored is not None and changed:
        stored.diameter = state.diameter
        stored.bases.update({s: b for s, b in bases.items() if not isinstance(b, Exception)})
        stored.add_rows(state.sources, state.rows)
        stored.spectra.update(spectra)
        cache.save(stored)
    return state


def _shape_task(source, load_options: dict, jobs, config: MatchConfig, cache_dir, spectrum_k=None):
    """A worker process's share: load one shape (unless a `Mesh` came), then `prepare_shape`. Returns
    ``(mesh, state)`` or ``(None, error)``."""
    try:
        mesh = load_mesh(source, **load_options)
        cache = None if cache_dir is None else GeodesicCache(cache_dir)
        return mesh, prepare_shape(MeshGeodesics(mesh), jobs, config, cache, with_rows=True, spectrum_k=spectrum_k)
    except IsojaxError as e:
        return None, e


class _Shape:
    def __init__(self, source):
        self.source, self.geo, self.error, self.bases = source, None, None, {}


def _shape_id(x):
    if isinstance(x, (str, os.PathLike)):
        return ("path", os.path.realpath(os.fspath(x)))
    return ("object", id(x))


class ShapeBook:
    """Every distinct shape of many pairs, each loaded once with its geodesics prepared (`prepare_shape`; in
    ``workers`` processes over shapes when several, from ``cache`` when given). Two rounds when ``n_bases`` sets the
    radius: the targets' bases take the radius their sources found.

    Attributes:
      pairs: ``[(source, target)]`` indices into ``shapes``; shapes: one entry per distinct shape (a path is one
        shape however it is spelled; an object is one shape).
    """

    def __init__(self, pairs, config: MatchConfig, workers: int, cache: GeodesicCache | None):
        self.config, self.workers, self.cache = config, workers, cache
        self.index: dict = {}
        self.shapes: list[_Shape] = []
        self.pairs = [(self._add(s), self._add(t)) for s, t in pairs]
        src = sorted({s for s, _ in self.pairs})
        tgt = sorted({t for _, t in self.pairs})
        jobs: dict[int, set] = {}
        for s in src:
            jobs.setdefault(s, set()).update(jobs_of(config, "source"))
        if config.n_bases is None:
            for t in tgt:
                jobs.setdefault(t, set()).update(jobs_of(config, "target", float(config.radius)))
        # The tracked method's spectra are per shape too: computed here with the rest (in the workers, if any).
        self.spectrum_k = config.tracked.n_eigenpairs if config.method == "tracked" else None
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
        return self.config.load_options()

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
            state = prepare_shape(sh.geo, jobs, self.config, self.cache, spectrum_k=self.spectrum_k)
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
                futures[ex.submit(_shape_task, src, self._load_options(), jobs, self.config, cache_dir,
                                  self.spectrum_k)] = i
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
                for k, sp in state.spectra.items():
                    remember_spectrum(sh.geo.mesh, k, sp)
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
