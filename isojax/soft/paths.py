"""Base-to-base geodesic distances that are differentiable in the vertex positions, along fixed shortest-path trees.

Dijkstra's shortest-path tree from each base is found once (scipy, float64). The distance between two bases is then
the length of one fixed edge path, a sum of edge lengths and so a smooth function of the vertices: gradients of the
soft D_iso (`isojax.soft`) reach the geometry itself. At the vertices the trees were grown on, the lengths equal
`MeshGeodesics.pairwise`; once the vertices move, they are the lengths of those paths, an upper bound of the new
shortest distances (grow the trees again on the moved mesh to tighten it).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.sparse import csgraph

from ..geometry.geodesics import MeshGeodesics

__all__ = ["TreePaths", "tree_paths", "path_lengths"]


@functools.partial(jax.jit, static_argnames=("n",))
def path_lengths(V: jax.Array, head: jax.Array, tail: jax.Array, pair: jax.Array, *, n: int) -> jax.Array:
    """``[n, n]`` lengths of the fixed paths between bases, in the units of ``V``.

    Args:
      V: ``[nv, 3]`` vertex positions.
      head, tail: ``[s]`` int, the two vertices of each path step (an edge of the mesh).
      pair: ``[s]`` int, the flat index ``i * n + j`` (i < j) of the base pair whose path the step belongs to.
      n: number of bases (static).

    Returns:
      symmetric ``[n, n]`` path lengths, zero diagonal. Recompiles when nv, s, n or the dtype change.
    """
    d = V[head] - V[tail]
    # Mesh edges have positive length; the floor only keeps the gradient finite for a collapsed one.
    length = jnp.sqrt(jnp.maximum(jnp.sum(d * d, axis=1), jnp.finfo(V.dtype).tiny))
    upper = jax.ops.segment_sum(length, pair, num_segments=n * n).reshape(n, n)
    return upper + upper.T


@dataclasses.dataclass(frozen=True, eq=False)
class TreePaths:
    """The fixed edge paths between every pair of bases of one mesh.

    Attributes:
      head, tail: ``[s]`` int32, the vertices of every path step.
      pair: ``[s]`` int32, ``i * n + j`` of the base pair (i < j) each step belongs to; the path from base i to
        base j is the one in base i's tree.
      n: number of bases.
      scale: the reference mesh's maximum geodesic distance (`MeshGeodesics.diameter`), the constant that
        `distances` divides by.
    """

    head: np.ndarray
    tail: np.ndarray
    pair: np.ndarray
    n: int
    scale: float

    def lengths(self, V) -> jax.Array:
        """``[n, n]`` path lengths for vertex positions ``V`` ``[nv, 3]``, in mesh units (differentiable in V)."""
        return path_lengths(jnp.asarray(V), self.head, self.tail, self.pair, n=self.n)

    def distances(self, V) -> jax.Array:
        """``[n, n]`` path lengths divided by the reference diameter: `MeshGeodesics.pairwise` at the reference V.

        The divisor is held constant, so scaling V scales these distances; that is what an optimisation of the
        geometry towards another shape's normalised distances needs.
        """
        return self.lengths(V) / self.scale


def tree_paths(geo: MeshGeodesics, base_idx) -> TreePaths:
    """The shortest-path trees of ``geo``'s mesh from each base, cut down to the paths between bases.

    Args:
      geo: the mesh's `MeshGeodesics` (its edge graph and diameter).
      base_idx: ``[n]`` base vertices.

    Returns:
      `TreePaths`; about n^2 / 2 paths of a few dozen edges each.
    """
    base_idx = np.asarray(base_idx, dtype=np.int64).reshape(-1)
    n = len(base_idx)
    _, pred = csgraph.dijkstra(geo.graph, directed=True, indices=base_idx, return_predecessors=True)
    heads, tails, pairs = [], [], []
    for i in range(n - 1):
        # Walk all the paths out of base i back to it at once, one edge per round.
        j = np.arange(i + 1, n)
        cur = base_idx[j]
        cur, j = cur[cur != base_idx[i]], j[cur != base_idx[i]]  # a repeated base is at distance 0
        while len(cur):
            nxt = pred[i, cur]
            heads.append(cur)
            tails.append(nxt)
            pairs.append(i * n + j)
            keep = nxt != base_idx[i]
            cur, j = nxt[keep], j[keep]
    cat = [np.concatenate(x).astype(np.int32) if x else np.zeros(0, np.int32) for x in (heads, tails, pairs)]
    return TreePaths(head=cat[0], tail=cat[1], pair=cat[2], n=n, scale=float(geo.diameter))
