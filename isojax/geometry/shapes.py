"""Per-shape state shared by every pair a shape is in: its diameter, its bases for each role and the Dijkstra rows
from them, kept in its `MeshGeodesics` and, optionally, in the disk cache (`isojax.geometry.geocache`).

`isojax.match_many` and the evaluation's Dask tasks prepare each shape once with `prepare_shape`; `bases_key` is
what names a shape's bases in its memo and in the cache.
"""

from __future__ import annotations

import json

import numpy as np

from ..config import MatchConfig
from ..errors import IsojaxError
from .geocache import GeodesicCache, ShapeState, mesh_key
from .geodesics import MeshGeodesics
from .sampling import sample_source, sample_target

__all__ = ["bases_key", "prepare_shape"]


def bases_key(config: MatchConfig, role: str, radius: float | None = None) -> str:
    """What chooses a shape's bases (the key of its memo and of the cache): the sampling options of
    `sample_source` (``role="source"``) or of `sample_target` at ``radius``."""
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
      jobs: ``("source", None)`` and/or ``("target", radius)``: `sample_source` / `sample_target` calls.
      config: the sampling options.
      cache: optional disk cache.
      with_rows: also return the rows from every base in ``sources``/``rows`` (to ship them to another process).

    Returns:
      the `ShapeState` of the jobs' bases; a job whose sampling failed has its `IsojaxError` in place of its `Bases`.
    """
    specs = {bases_key(config, role, radius): (role, radius) for role, radius in jobs}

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
                geo.memo[s] = sample_source(geo, config) if role == "source" else sample_target(geo, radius, config)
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
