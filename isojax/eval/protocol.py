"""The evaluation's protocols: relabel a target's vertices and move it rigidly, carrying the ground truth along.

With the target shuffled and moved, no stage can lean on vertex indices or on the shapes sharing a frame; the
ground-truth map is permuted with the vertices so scores stay exact. `PROTOCOLS` names the two protocols, and a
`ShapeCache` holds each shape of a run once, loaded (and, as a target, shuffled and moved) under one of them.
"""

from __future__ import annotations

import warnings
import zlib
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import IsojaxError, IsojaxWarning
from ..geometry.geodesics import MeshGeodesics
from ..geometry.mesh import Mesh, inverse_permutation, load_mesh, read_arrays
from .groundtruth import VertexMap

__all__ = ["PROTOCOLS", "shuffle_and_move", "ShuffledTarget", "ShapeCache"]

PROTOCOLS = {
    # Target shuffled and moved, bases sampled independently on each shape (seeded random rule).
    "honest": dict(shuffle=True, move=True, sampling="random"),
    # The paper's protocol: lowest-index sampling, no shuffle, no motion. On same-connectivity pairs the two base sets
    # then nearly coincide, which is what makes Table 1's low D_ground reachable.
    "paper": dict(shuffle=False, move=False, sampling="lowest"),
}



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

    The input is shuffled as it was read, before `load_mesh`'s repairs (a defective file stays defective, a point
    cloud a point cloud), and then loaded: the order runs over the file's vertices. The repairs (and their warnings)
    are those of the input as given, in its own vertex indices.

    Args:
      target: anything `load_mesh` accepts.
      seed: seed of the permutation and the motion.
      shuffle, move: turn either part off.

    Returns:
      `ShuffledTarget`; faces are re-indexed, so the surface is unchanged.
    """
    original = load_mesh(target)  # its repairs, warned about in the input's own indices
    name, V, F = read_arrays(target)
    V = np.asarray(V, dtype=np.float64)
    rng = np.random.default_rng(seed)
    nv = len(V)
    order = rng.permutation(nv) if shuffle else np.arange(nv)
    inv = inverse_permutation(order)
    R = Rotation.random(random_state=rng).as_matrix() if move else np.eye(3)
    t = rng.normal(size=3) * float(np.ptp(V, axis=0).max()) if move else np.zeros(3)
    V = V[order] @ R.T + t
    points = F is None or np.asarray(F).size == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IsojaxWarning)
        mesh = load_mesh(V if points else (V, inv[np.asarray(F, dtype=np.int64)]), name=name)
    return ShuffledTarget(mesh.replace(repairs=original.repairs), order, R, t)


class ShapeCache:
    """Geodesics per (shape, protocol): a shape used in many pairs is loaded, shuffled and its rows computed once.
    A shape that cannot be loaded raises its `IsojaxError` each time it is asked for (it is read once)."""

    def __init__(self, seed: int, shuffle: bool, move: bool):
        self.seed, self.shuffle, self.move, self._c = seed, shuffle, move, {}

    def _get(self, key, make):
        if key not in self._c:
            try:
                self._c[key] = make()
            except IsojaxError as e:
                self._c[key] = e
        value = self._c[key]
        if isinstance(value, Exception):
            raise value
        return value

    def source(self, path: Path) -> MeshGeodesics:
        return self._get(("src", path), lambda: MeshGeodesics(load_mesh(path)))

    def target(self, path: Path):
        def make():
            if self.shuffle or self.move:
                st = shuffle_and_move(path, seed=self.seed + zlib.crc32(str(path.name).encode()) % 100_000,
                                      shuffle=self.shuffle, move=self.move)
                return MeshGeodesics(st.mesh), st
            return MeshGeodesics(load_mesh(path)), None

        return self._get(("tgt", path), make)
