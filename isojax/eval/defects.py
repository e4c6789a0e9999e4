"""A defect battery: the defects real meshes carry, injected in code into a clean mesh, each with the repairs
`isojax.load_mesh` is expected to report and a ground truth back to the clean mesh.

    flap            a face on an edge, making it non-manifold          nonmanifold_edges
    dangling        a vertex used by no face                           unreferenced_vertices
    seam            a patch cut loose along its rim (duplicated rim)    duplicate_vertices
    zero_area       a T-junction filled by a flat face                  degenerate_faces
    sliver          a small floating component                         components
    pinch           a small closed blob touching one vertex            nonmanifold_vertices, components
    flipped_patch   a patch of faces wound the other way               winding
    hole            the faces of a small patch removed                 unreferenced_vertices, boundaries
    noise           every vertex moved by 0.1% of sqrt(area)           (none)
    decimated       fast-simplification to 60% of the faces            (none)
    remeshed        pymeshlab's isotropic remeshing                    (none)

`inject` returns a `Defective` mesh: its arrays (what a file would hold), the repair kinds expected, and ``truth``,
the vertex of the defective mesh each clean vertex corresponds to (identity where vertices are kept, the nearest
vertex after decimation or remeshing). The last two need the test extras (``fast-simplification``, ``pymeshlab``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

__all__ = ["DEFECTS", "Defective", "inject"]


class Defective(NamedTuple):
    """A mesh with one defect injected.

    Attributes:
      V, F: ``[n', 3]`` vertices and ``[m', 3]`` faces, as a file would hold them (the clean mesh's vertices first,
        in their order, unless decimated or remeshed).
      kinds: the `isojax.geometry.repair.Repair` kinds `load_mesh` should report, in its order.
      truth: ``[n]`` the vertex of this mesh each clean vertex corresponds to.
    """

    V: np.ndarray
    F: np.ndarray
    kinds: tuple
    truth: np.ndarray


def _graph(V, F):
    import scipy.sparse as sp

    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    return sp.csr_matrix((w, (e[:, 0], e[:, 1])), shape=(len(V), len(V))).maximum(
        sp.csr_matrix((w, (e[:, 1], e[:, 0])), shape=(len(V), len(V))))


def _patch(V, F, rng, fraction: float) -> np.ndarray:
    """``[m]`` bool: the faces whose corners all lie within a geodesic ball holding about ``fraction`` of the
    faces, around a random vertex."""
    c = int(rng.integers(len(V)))
    d = csgraph.dijkstra(_graph(V, F), indices=c)
    radius = np.quantile(d[F].max(axis=1), fraction)
    return d[F].max(axis=1) <= radius


def _scale(V, F) -> float:
    a, b = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    return float(np.sqrt(0.5 * np.linalg.norm(np.cross(a, b), axis=1).sum()))


def inject(V, F, defect: str, *, seed: int = 0) -> Defective:
    """The clean mesh ``(V, F)`` with ``defect`` (a key of `DEFECTS`) injected."""
    V, F = np.asarray(V, np.float64), np.asarray(F, np.int64)
    if defect not in DEFECTS:
        raise ValueError(f"unknown defect {defect!r}; choose from {', '.join(DEFECTS)}")
    return DEFECTS[defect](V, F, np.random.default_rng(seed))


def _same(n):
    return np.arange(n, dtype=np.int64)


def _flap(V, F, rng):
    f = int(rng.integers(len(F)))
    a, b, c = F[f]
    n = (np.cross(V[b] - V[a], V[c] - V[a]))
    top = (V[a] + V[b]) / 2 + 0.5 * np.linalg.norm(V[b] - V[a]) * n / np.linalg.norm(n)
    return Defective(np.vstack([V, top]), np.vstack([F, [[b, a, len(V)]]]), ("nonmanifold_edges",), _same(len(V)))


def _dangling(V, F, rng):
    p = V.min(0) + rng.uniform(size=3) * np.ptp(V, axis=0)
    return Defective(np.vstack([V, p]), F, ("unreferenced_vertices",), _same(len(V)))


def _seam(V, F, rng):
    inside = _patch(V, F, rng, 0.05)
    rim = np.intersect1d(F[inside].ravel(), F[~inside].ravel())
    copy = np.full(len(V), -1, dtype=np.int64)
    copy[rim] = len(V) + np.arange(len(rim))
    G = F.copy()
    sub = G[inside]
    G[inside] = np.where(copy[sub] >= 0, copy[sub], sub)
    return Defective(np.vstack([V, V[rim]]), G, ("duplicate_vertices",), _same(len(V)))


def _zero_area(V, F, rng):
    # Split one face's edge (a, b) at its midpoint m on one side only, and fill the T-junction with the flat (a, b, m).
    f = int(rng.integers(len(F)))
    a, b, c = F[f]
    m = len(V)
    G = np.vstack([np.delete(F, f, axis=0), [[a, m, c], [m, b, c], [a, b, m]]])
    return Defective(np.vstack([V, (V[a] + V[b]) / 2]), G, ("degenerate_faces",), _same(len(V)))


def _sliver(V, F, rng):
    s = 0.02 * _scale(V, F)
    p = V[int(rng.integers(len(V)))] + 0.05 * _scale(V, F)
    W = p + s * np.array([[0, 0, 0], [1, 0, 0], [0, 0.05, 0], [1, 0.05, 0.01]])
    n = len(V)
    G = np.array([[0, 1, 2], [1, 3, 2]]) + n
    return Defective(np.vstack([V, W]), np.vstack([F, G]), ("components",), _same(n))


def _pinch(V, F, rng):
    # A small tetrahedron sharing one vertex with the surface, outside it: two fans meet there.
    i = int(rng.integers(len(V)))
    s = 0.03 * _scale(V, F)
    nrm = V[i] - V.mean(0)
    nrm /= np.linalg.norm(nrm)
    t1 = np.cross(nrm, [1.0, 0, 0] if abs(nrm[0]) < 0.9 else [0, 1.0, 0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(nrm, t1)
    W = V[i] + s * np.stack([nrm + t1, nrm - 0.5 * t1 + t2, nrm - 0.5 * t1 - t2])
    n = len(V)
    a, b, c = n, n + 1, n + 2
    G = np.array([[i, b, a], [i, c, b], [i, a, c], [a, b, c]])
    return Defective(np.vstack([V, W]), np.vstack([F, G]), ("nonmanifold_vertices", "components"), _same(n))


def _flipped_patch(V, F, rng):
    inside = _patch(V, F, rng, 0.05)
    G = F.copy()
    G[inside] = G[inside][:, ::-1]
    return Defective(V, G, ("winding",), _same(len(V)))


def _hole(V, F, rng):
    inside = _patch(V, F, rng, 0.01)
    return Defective(V, F[~inside], ("unreferenced_vertices", "boundaries"), _same(len(V)))


def _noise(V, F, rng):
    return Defective(V + rng.normal(size=V.shape) * 1e-3 * _scale(V, F), F, (), _same(len(V)))


def _nearest(V, W):
    return cKDTree(W).query(V)[1].astype(np.int64)


def _decimated(V, F, rng):
    import fast_simplification

    W, G = fast_simplification.simplify(V, F, target_reduction=0.4)
    return Defective(np.asarray(W, np.float64), np.asarray(G, np.int64), (), _nearest(V, W))


def _remeshed(V, F, rng):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_isotropic_explicit_remeshing(iterations=3)
    m = ms.current_mesh()
    W, G = np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64)
    return Defective(W, G, (), _nearest(V, W))


DEFECTS = {
    "flap": _flap,
    "dangling": _dangling,
    "seam": _seam,
    "zero_area": _zero_area,
    "sliver": _sliver,
    "pinch": _pinch,
    "flipped_patch": _flipped_patch,
    "hole": _hole,
    "noise": _noise,
    "decimated": _decimated,
    "remeshed": _remeshed,
}
