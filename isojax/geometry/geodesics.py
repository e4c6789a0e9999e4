"""Stage 2: geodesic distances on the mesh's edge graph (scipy Dijkstra, float64).

`MeshGeodesics` keeps one mesh's sparse edge graph, its maximum-distance estimate and every full Dijkstra row it has
computed, so a mesh used in many pairs is never recomputed. Rows are computed from chosen sources only, never all pairs.
"""

from __future__ import annotations

import concurrent.futures
import functools
import multiprocessing
import operator

import numpy as np
from scipy.sparse import csgraph

from ..errors import ConfigError
from . import _dijkstra_worker, helper
from .mesh import Mesh, edge_graph, load_mesh

__all__ = ["MeshGeodesics", "geodesic_distances"]

# Below this many row entries (sources x vertices) a batch is not worth splitting between processes.
_MIN_PARALLEL_ENTRIES = 200_000


class MeshGeodesics:
    """Dijkstra distances on one mesh, with a cache of the rows computed so far.

    Distances run along mesh edges (the edge graph weighted by edge length), as in the paper. They over-estimate the
    true surface geodesic by a few percent (zig-zag paths), the same on both shapes of a pair.

    scipy's Dijkstra holds the GIL, so threads cannot share the work; ``workers=N`` splits large batches of rows
    between this process and N worker processes (a `concurrent.futures.ProcessPoolExecutor` started on first need,
    the graph shipped to each once by its initializer). It pays from a few hundred rows on; the rows are identical
    either way. Workers are started with the "spawn" method, so a script that uses them must guard its entry point with
    ``if __name__ == "__main__":``. `close` (or a ``with`` block) stops them; so does garbage collection. Without
    workers of its own, a batch of 8 rows or more (and at least 200K entries) is split with the session's helper process
    (`isojax.geometry.helper`, no guard needed) when that is free.

    Args:
      mesh: a validated `Mesh` (or anything `load_mesh` accepts).
      workers: worker processes for `rows` (None or 0: none, the default).

    Attributes:
      mesh: the mesh.
      graph: ``[nv, nv]`` symmetric csr matrix of edge lengths.
      workers: the number of worker processes.
      memo: results of deterministic computations on this mesh, keyed by what they depend on (`isojax.match_many`
        keeps the bases it samples here, so a shape in many batches is sampled once).
    """

    def __init__(self, mesh: Mesh | object, *, workers: int | None = None):
        self.mesh = mesh if isinstance(mesh, Mesh) else load_mesh(mesh)
        self.graph = edge_graph(self.mesh)
        self.workers = _check_workers(workers)
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._rows: dict[int, np.ndarray] = {}
        self._block: tuple[bytes, np.ndarray] | None = None  # the last batch returned by `rows`
        self.memo: dict = {}

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices

    @property
    def n_cached(self) -> int:
        """How many full rows are cached."""
        return len(self._rows)

    def rows(self, sources) -> np.ndarray:
        """Full Dijkstra rows, in mesh units.

        Args:
          sources: ``[s]`` vertex indices.

        Returns:
          ``[s, nv]`` float64 read-only distances from each source to every vertex. Rows not cached yet are computed
          in one scipy call and cached; asking again for the same sources returns the same array without a copy.
        """
        sources = np.asarray(sources, dtype=np.int64).reshape(-1)
        key = sources.tobytes()
        if self._block is not None and self._block[0] == key:
            return self._block[1]
        missing = np.array([s for s in dict.fromkeys(sources.tolist()) if s not in self._rows], dtype=np.int64)
        if missing.size:
            new = self._dijkstra(missing)
            new.setflags(write=False)
            for s, row in zip(missing.tolist(), new, strict=True):
                self._rows[s] = row  # views into one block: no copy
            if np.array_equal(missing, sources):
                self._block = (key, new)
                return new
        if sources.size == 0:
            return np.zeros((0, self.n_vertices))
        out = np.stack([self._rows[s] for s in sources.tolist()])
        out.setflags(write=False)
        self._block = (key, out)
        return out

    def rows_within(self, sources, limits, groups: int = 4) -> np.ndarray:
        """Dijkstra rows cut off at a distance (scipy's ``limit``): exact below each source's limit, inf beyond it.

        A row cut off at a third of the diameter costs about a third of a full one. Sources are computed in up to
        ``groups`` scipy calls, by increasing limit, each at the largest limit of its group (a row may be exact further
        than asked); every other group goes to the session's helper process when it is free, as `rows` splits a large
        batch. A source whose full row is cached gets that row. Nothing is cached: a caller that finds it needs an entry
        beyond a limit asks `rows` for the full row.

        Args:
          sources: ``[s]`` vertex indices; limits: ``[s]`` distances in mesh units (or one for all).

        Returns:
          ``[s, nv]`` float64 (mesh units).
        """
        sources = np.asarray(sources, dtype=np.int64).reshape(-1)
        limits = np.broadcast_to(np.asarray(limits, dtype=np.float64), sources.shape)
        out = np.empty((len(sources), self.n_vertices))
        todo = []
        for i, s in enumerate(sources.tolist()):
            row = self._rows.get(s)
            if row is None:
                todo.append(i)
            else:
                out[i] = row
        if not todo:
            return out
        todo = np.asarray(todo)[np.argsort(limits[todo], kind="stable")]
        parts = np.array_split(todo, min(groups, len(todo)))
        h = helper.get() if (self.workers == 0 and len(parts) > 1 and len(todo) >= 8
                             and len(todo) * self.n_vertices >= _MIN_PARALLEL_ENTRIES) else None
        away = {i: h.dijkstra(self.graph, sources[p], float(limits[p].max())) for i, p in enumerate(parts)
                if i % 2 == 1} if h is not None and h.idle else {}
        for i, part in enumerate(parts):
            if i not in away:
                out[part] = self._here(sources[part], float(limits[part].max()))
        for i, fut in away.items():
            try:
                out[parts[i]] = h.result(fut)
            except helper.HelperError:
                out[parts[i]] = self._here(sources[parts[i]], float(limits[parts[i]].max()))
        return out

    def _here(self, sources: np.ndarray, limit: float = np.inf) -> np.ndarray:
        """Dijkstra rows computed in this process (cut off at ``limit``)."""
        return csgraph.dijkstra(self.graph, directed=True, indices=sources, limit=limit)

    def _dijkstra(self, sources: np.ndarray) -> np.ndarray:
        if len(sources) * self.n_vertices < _MIN_PARALLEL_ENTRIES or len(sources) < 8:
            return self._here(sources)
        if self.workers == 0:  # no workers of its own: the session's helper process takes half when it is free
            h = helper.get()
            if h is None or not h.idle:
                return self._here(sources)
            cut = len(sources) // 2
            tail = h.dijkstra(self.graph, sources[cut:])
            head = self._here(sources[:cut])
            try:
                return np.concatenate([head, h.result(tail)])
            except helper.HelperError:
                return np.concatenate([head, self._here(sources[cut:])])
        chunks = np.array_split(sources, min(1 + self.workers, len(sources) // 4))
        try:
            futures = [self._executor().submit(_dijkstra_worker.rows, c) for c in chunks[1:]]
        except (concurrent.futures.BrokenExecutor, RuntimeError, OSError):
            futures = []
        out = [self._here(chunks[0])]  # this process does a share too
        for f, chunk in zip(futures, chunks[1:], strict=False):
            try:
                out.append(f.result())
            except (concurrent.futures.BrokenExecutor, OSError):  # a worker died: its share is computed here
                out.append(self._here(chunk))
        out += [self._here(c) for c in chunks[1 + len(futures):]]
        if self._pool is not None and getattr(self._pool, "_broken", False):
            self.close()  # the next batch starts a fresh pool
        return np.concatenate(out)

    def _executor(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._pool is None:
            g = self.graph
            self._pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=_dijkstra_worker.init, initargs=(g.indptr, g.indices, g.data, g.shape[0]))
        return self._pool

    def close(self) -> None:
        """Stop the worker processes, if any were started (the cached rows are kept)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> MeshGeodesics:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        pool = self.__dict__.get("_pool")
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def ball(self, source: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Vertices within ``radius`` (mesh units) of ``source``, by a Dijkstra cut off at the radius (not cached).

        Returns:
          ``(idx, dist)``: ``[b]`` vertex indices in increasing index order and their ``[b]`` distances.
        """
        if int(source) in self._rows:
            d = self._rows[int(source)]
        else:
            d = csgraph.dijkstra(self.graph, directed=True, indices=int(source), limit=float(radius))
        idx = np.flatnonzero(d <= radius)
        return idx, d[idx]

    def _farthest(self, values: np.ndarray) -> int:
        # argmax with near-ties broken by the vertices' coordinates, not their indices, so the choice does not depend
        # on the vertex order even on a symmetric mesh.
        top = np.flatnonzero(values >= values.max() * (1.0 - 1e-9))
        if len(top) == 1:
            return int(top[0])
        V = self.mesh.vertices[top]
        return int(top[np.lexsort((V[:, 2], V[:, 1], V[:, 0]))[-1]])

    @functools.cached_property
    def diameter(self) -> float:
        """Estimate of the maximum geodesic distance, the unit every distance is normalised by.

        An iterated double sweep: start at the vertex farthest (in 3D) from the centroid, run Dijkstra, move to the
        farthest vertex, and repeat while the distance grows (at most 6 rows, cached and reused). Near-ties are broken
        by coordinates, so the estimate depends neither on the vertex order nor on a translation. It is a lower bound
        of the true maximum: on the meshes of ../shared/data it equals the largest distance seen from hundreds of
        random sources; on a sphere, where every vertex is nearly as eccentric as any other, it can be a few percent
        low.
        """
        V = self.mesh.vertices
        cur = self._farthest(np.einsum("ij,ij->i", V - V.mean(0), V - V.mean(0)))
        best = 0.0
        for _ in range(6):
            row = self.rows([cur])[0]
            nxt = self._farthest(row)
            if row[nxt] <= best * (1.0 + 1e-12):
                break
            best = float(row[nxt])
            cur = nxt
        return best

    def normalized_rows(self, sources) -> np.ndarray:
        """`rows` divided by `diameter`: ``[s, nv]`` float64 in units of the maximum geodesic distance."""
        return self.rows(sources) / self.diameter

    def pairwise(self, base_idx) -> np.ndarray:
        """Normalised ``[n, n]`` float64 distances between the given vertices, symmetrised, zero diagonal."""
        base_idx = np.asarray(base_idx, dtype=np.int64)
        D = self.rows(base_idx)[:, base_idx] / self.diameter
        D = 0.5 * (D + D.T)
        np.fill_diagonal(D, 0.0)
        return D

    def nearest(self, sources) -> tuple[np.ndarray, np.ndarray]:
        """For every vertex, the nearest of ``sources`` (one multi-source Dijkstra).

        Returns:
          ``(which, dist)``: ``[nv]`` index into ``sources`` of the nearest one (-1 for a vertex no source reaches),
          and ``[nv]`` its normalised distance (inf there).
        """
        sources = np.asarray(sources, dtype=np.int64)
        dist, _, src = csgraph.dijkstra(self.graph, directed=True, indices=sources, min_only=True,
                                        return_predecessors=True)
        lookup = np.full(self.n_vertices, -1, dtype=np.int64)
        lookup[sources[::-1]] = np.arange(len(sources))[::-1]  # first occurrence wins for repeated sources
        return np.where(src >= 0, lookup[np.maximum(src, 0)], -1), dist / self.diameter

    def has_rows(self, sources) -> bool:
        """Whether the full rows of all ``sources`` are cached."""
        return all(int(s) in self._rows for s in np.asarray(sources).reshape(-1).tolist())

    def restore(self, diameter: float | None = None, sources=None, rows=None) -> None:
        """Take a diameter and full rows computed elsewhere (a worker process, the disk cache `isojax.geocache`).

        Args:
          diameter: the `diameter` estimate, or None to leave it alone.
          sources: ``[s]`` vertex indices; rows: ``[s, nv]`` their float64 Dijkstra rows, exactly what `rows` would
            compute (the caller vouches for them). Rows already cached are kept.
        """
        if diameter is not None:
            self.__dict__["diameter"] = float(diameter)
        if sources is None:
            return
        rows = np.asarray(rows, dtype=np.float64)
        sources = np.asarray(sources, dtype=np.int64).reshape(-1)
        if rows.shape != (len(sources), self.n_vertices):
            raise ValueError(f"{self.mesh.name}: {rows.shape} rows for {len(sources)} sources of {self.n_vertices} "
                             "vertices")
        rows.setflags(write=False)
        for s, row in zip(sources.tolist(), rows, strict=True):
            self._rows.setdefault(s, row)

    def cached_sources(self) -> frozenset:
        """The vertices whose full rows are cached now."""
        return frozenset(self._rows)

    def forget_rows_except(self, keep) -> None:
        """Drop every cached row whose source is not in ``keep`` (a set of vertices, e.g. an earlier
        `cached_sources`). `isojax.match_many` keeps a shape's base rows and drops what one pair's refinement added:
        about 800 rows (30 MB at 5K vertices) a pair, which over hundreds of pairs would fill the memory."""
        drop = [s for s in self._rows if s not in keep]
        for s in drop:
            del self._rows[s]
        if drop:
            self._block = None

    def clear(self) -> None:
        """Drop the cached rows (the diameter estimate is kept)."""
        keep = self.__dict__.get("diameter")
        self._rows.clear()
        self._block = None
        if keep is not None:
            self.__dict__["diameter"] = keep


def _check_workers(workers) -> int:
    if workers is None:
        return 0
    try:
        n = operator.index(workers)
    except TypeError:
        raise ConfigError(f"workers={workers!r} must be a whole number of worker processes (0 for none)") from None
    if n < 0:
        raise ConfigError(f"workers={n} must be at least 0 (0: compute every row in this process)")
    return n


def geodesic_distances(mesh, sources) -> np.ndarray:
    """One-shot normalised Dijkstra rows: ``[s, nv]`` float64 from each of ``sources`` to every vertex."""
    return MeshGeodesics(mesh).normalized_rows(sources)
