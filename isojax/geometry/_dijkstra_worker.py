"""The task a Dijkstra worker process runs (see `MeshGeodesics(workers=N)`).

It imports only NumPy and SciPy, so a worker starts in a fraction of a second and never loads JAX. The mesh's graph
arrives once, through the pool's initializer, and stays in the worker.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.sparse import csgraph

_GRAPH = None


def init(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, n: int) -> None:
    """Pool initializer: keep the edge-length graph for every later task."""
    global _GRAPH
    _GRAPH = scipy.sparse.csr_matrix((data, indices, indptr), shape=(n, n))


def rows(sources: np.ndarray) -> np.ndarray:
    """``[s, nv]`` float64 Dijkstra rows from ``sources`` on the graph this worker holds."""
    return csgraph.dijkstra(_GRAPH, directed=True, indices=np.asarray(sources, dtype=np.int64))
