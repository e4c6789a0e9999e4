"""Honest-evaluation helpers: relabel a target's vertices and move it rigidly, carrying the ground truth along.

With the target shuffled and moved, no stage can lean on vertex indices or on the shapes sharing a frame; the
ground-truth map is permuted with the vertices so scores stay exact.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..mesh import Mesh, inverse_permutation, load_mesh
from .groundtruth import VertexMap

__all__ = ["shuffle_and_move", "ShuffledTarget"]


class ShuffledTarget:
    """A target mesh with shuffled vertex order and a random rigid motion.

    Attributes:
      mesh: the new `Mesh` (name kept).
      order: ``[nv]``: new vertex ``a`` is old vertex ``order[a]``.
      rotation, translation: the rigid motion applied (x -> R x + t).
    """

    def __init__(self, mesh: Mesh, order: np.ndarray, rotation: np.ndarray, translation: np.ndarray):
        self.mesh, self.order, self.rotation, self.translation = mesh, order, rotation, translation

    def carry(self, gt: VertexMap) -> VertexMap:
        """The ground truth onto the shuffled target."""
        return gt.permuted_target(self.order)


def shuffle_and_move(target, *, seed: int = 0, shuffle: bool = True, move: bool = True) -> ShuffledTarget:
    """Relabel a mesh's vertices by a seeded random permutation and apply a seeded random rigid motion.

    Args:
      target: anything `load_mesh` accepts.
      seed: seed of the permutation and the motion.
      shuffle, move: turn either part off.

    Returns:
      `ShuffledTarget`; faces are re-indexed, so the surface is unchanged.
    """
    mesh = load_mesh(target)
    rng = np.random.default_rng(seed)
    nv = mesh.n_vertices
    order = rng.permutation(nv) if shuffle else np.arange(nv)
    inv = inverse_permutation(order)
    R = Rotation.random(random_state=rng).as_matrix() if move else np.eye(3)
    t = rng.normal(size=3) * float(np.ptp(mesh.vertices, axis=0).max()) if move else np.zeros(3)
    V = mesh.vertices[order] @ R.T + t
    F = inv[mesh.faces]
    return ShuffledTarget(load_mesh((V, F), name=mesh.name), order, R, t)
